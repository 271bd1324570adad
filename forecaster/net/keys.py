"""``forecaster keys --out DIR``: CurveZMQ key pairs for the service and its clients.

One folder holds everything a deployment needs, written by ``zmq.auth.create_certificates``:

    DIR/server.key            the service's public key (every client needs it)
    DIR/server.key_secret     the service's secret key (only the service host)
    DIR/NAME.key_secret       a client's key pair (only that client's host), NAME.key beside it
    DIR/authorized/NAME.key   the public keys the service accepts (``serve --curve-dir``)

``serve --curve-dir DIR`` reads ``server.key_secret`` and ``authorized/``; every client
(``replay``, ``listen``, ``control``, ``record``, the classes of ``forecaster.net.client``)
reads ``server.key`` and ``NAME.key_secret`` (``--curve-client NAME``, default
``client``). Running the command again with new ``--client`` names adds clients and keeps
the server's key; removing ``authorized/NAME.key`` (and restarting the service) revokes one.
Secret files are written with mode 0600.
"""

from __future__ import annotations

import argparse
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded

PROG = "forecaster keys"
SERVER = "server"
DEFAULT_CLIENT = "client"
AUTHORIZED = "authorized"
PUBLIC, SECRET = ".key", ".key_secret"
_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


@dataclass(frozen=True)
class ServerKeys:
    """What a CurveZMQ service needs.

    Attributes:
        public: the service's z85 public key.
        secret: its z85 secret key.
        authorized: folder of the client public keys (``*.key``) that may connect.
    """

    public: bytes
    secret: bytes
    authorized: Path


@dataclass(frozen=True)
class ClientKeys:
    """What a CurveZMQ client needs: its own key pair and the service's public key (z85)."""

    public: bytes
    secret: bytes
    server_public: bytes


def _check_name(name: str) -> str:
    if not _NAME.fullmatch(name) or name in (SERVER, AUTHORIZED):
        raise ForecasterError(
            f"client name must be 1-64 characters of A-Z a-z 0-9 _ - (not {SERVER!r} or "
            f"{AUTHORIZED!r}), got {name!r}"
        )
    return name


def _create_pair(folder: Path, name: str) -> Path:
    public, secret = zmq.auth.create_certificates(folder, name)
    os.chmod(secret, 0o600)
    return Path(public)


def create_keys(
    out: str | Path, clients: Sequence[str] = (DEFAULT_CLIENT,), force: bool = False
) -> list[Path]:
    """Write the server key pair (unless present) and one key pair per client.

    Args:
        out: the key folder (created with mode 0700 where absent).
        clients: client names; each gets ``NAME.key``/``NAME.key_secret`` and is
            authorized (``authorized/NAME.key``).
        force: replace existing key files instead of refusing (client) or keeping (server).

    Returns:
        The files written.

    Raises:
        ForecasterError: a bad client name, or an existing client key without ``force``.
    """
    if not zmq.has("curve"):
        raise ForecasterError("this libzmq was built without CurveZMQ support")
    folder = Path(out)
    names = [_check_name(name) for name in clients]
    if len(set(names)) != len(names):
        raise ForecasterError("client names must differ")
    for name in names:
        if (folder / f"{name}{SECRET}").exists() and not force:
            raise ForecasterError(f"{folder / (name + SECRET)} exists; use --force to replace it")
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        (folder / AUTHORIZED).mkdir(mode=0o700, exist_ok=True)
        written = []
        if force or not (folder / f"{SERVER}{SECRET}").exists():
            public = _create_pair(folder, SERVER)
            written += [public, public.with_suffix(SECRET)]
        for name in names:
            public = _create_pair(folder, name)
            authorized = folder / AUTHORIZED / public.name
            authorized.write_bytes(public.read_bytes())
            written += [public, public.with_suffix(SECRET), authorized]
    except OSError as error:
        raise ForecasterError(f"cannot write keys to {folder}: {error}") from None
    return written


def _load(path: Path, need_secret: bool) -> tuple[bytes, bytes | None]:
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as error:
        raise ForecasterError(
            f"cannot read CurveZMQ key {path}: {error} (create keys with '{PROG} --out DIR')"
        ) from None
    if need_secret and not secret:
        raise ForecasterError(f"{path} holds no secret key")
    return public, secret


def load_server_keys(curve_dir: str | Path, authorized: str | Path | None = None) -> ServerKeys:
    """The service's keys from a folder written by :func:`create_keys`.

    Args:
        curve_dir: the key folder (``server.key_secret`` is read).
        authorized: folder of allowed client public keys (default ``curve_dir/authorized``).

    Raises:
        ForecasterError: a missing or unreadable key, or no authorized client key.
    """
    folder = Path(curve_dir)
    public, secret = _load(folder / f"{SERVER}{SECRET}", need_secret=True)
    allowed = folder / AUTHORIZED if authorized is None else Path(authorized)
    if not allowed.is_dir() or not any(allowed.glob(f"*{PUBLIC}")):
        raise ForecasterError(
            f"no authorized client keys (*{PUBLIC}) in {allowed}; add some with "
            f"'{PROG} --out {folder} --client NAME'"
        )
    for key in sorted(allowed.glob(f"*{PUBLIC}")):
        _load(key, need_secret=False)  # an unreadable key would silently deny everyone
    assert secret is not None
    return ServerKeys(public, secret, allowed)


def load_client_keys(curve_dir: str | Path, name: str = DEFAULT_CLIENT) -> ClientKeys:
    """A client's keys: ``NAME.key_secret`` and ``server.key`` from ``curve_dir``.

    Raises:
        ForecasterError: a missing or unreadable key.
    """
    folder = Path(curve_dir)
    public, secret = _load(folder / f"{_check_name(name)}{SECRET}", need_secret=True)
    server_public, _ = _load(folder / f"{SERVER}{PUBLIC}", need_secret=False)
    assert secret is not None
    return ClientKeys(public, secret, server_public)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster keys``."""
    parser = command_parser(
        PROG,
        __doc__.split("\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
    )
    parser.add_argument("--out", required=True, metavar="DIR", help="key folder")
    parser.add_argument(
        "--client",
        action="append",
        metavar="NAME",
        help=f"a client key pair to create and authorize (repeatable; default {DEFAULT_CLIENT})",
    )
    parser.add_argument("--force", action="store_true", help="replace existing keys")
    return parser


def _keys(args: argparse.Namespace) -> int:
    written = create_keys(args.out, args.client or [DEFAULT_CLIENT], args.force)
    for path in written:
        print(path)
    print(
        f"{PROG}: serve with --curve-dir {args.out}; give clients --curve-dir with "
        f"{SERVER}{PUBLIC} and their NAME{SECRET}",
        flush=True,
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster keys``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _keys(args))


if __name__ == "__main__":
    raise SystemExit(main())
