"""The endpoint and security flags every pipeline takes, with the same defaults.

Who binds and who connects (documented once, here and in ``docs/protocol.md``):

- ``--frames``: ``forecaster serve`` binds a SUB socket; publishers (``replay``, pose
  estimators via ``FramePublisher``) connect PUB sockets.
- ``--predictions``: ``serve`` binds a PUB socket; ``listen``, ``record`` and
  ``PredictionSubscriber`` connect SUB sockets.
- ``--control``: ``serve`` binds a ROUTER socket; ``control`` and ``ControlClient``
  connect REQ sockets.

Security (``forecaster/net/security.py``): ``serve`` binds loopback addresses only, unless
given ``--curve-dir DIR`` (CurveZMQ; keys from ``forecaster keys --out DIR``) or
``--insecure``. With CurveZMQ on, every client needs ``--curve-dir`` too (it reads the
service's public key and ``--curve-client NAME``'s key pair there).
"""

from __future__ import annotations

import argparse
import re
from dataclasses import dataclass

from forecaster.errors import ForecasterError
from forecaster.net.keys import (
    DEFAULT_CLIENT,
    ClientKeys,
    ServerKeys,
    load_client_keys,
    load_server_keys,
)


@dataclass(frozen=True)
class Endpoints:
    """The three service endpoints."""

    frames: str
    predictions: str
    control: str


# Where serve binds and every client connects unless told otherwise (docs/protocol.md).
DEFAULT_ENDPOINTS = Endpoints(
    frames="tcp://127.0.0.1:5570",
    predictions="tcp://127.0.0.1:5571",
    control="tcp://127.0.0.1:5572",
)
DEFAULT_SOCKET_HWM = 1000  # ZeroMQ high-water mark of the frame and prediction sockets


def add_endpoint_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--frames``, ``--predictions`` and ``--control`` to a command's parser."""
    defaults = DEFAULT_ENDPOINTS
    group = parser.add_argument_group("endpoints (the same defaults for every command)")
    group.add_argument(
        "--frames",
        metavar="ENDPOINT",
        help=f"frame input, bound by serve (default {defaults.frames}; publishers: "
        "a comma-separated list connects to every shard)",
    )
    group.add_argument(
        "--predictions",
        metavar="ENDPOINT",
        help=f"prediction output, bound by serve (default {defaults.predictions}; "
        "subscribers: a comma-separated list connects to every shard)",
    )
    group.add_argument(
        "--control",
        metavar="ENDPOINT",
        help=f"control requests, bound by serve (default {defaults.control})",
    )


ENDPOINT_FORMS = "tcp://HOST:PORT, ipc://PATH or inproc://NAME"
# the transports the service and its clients use; HOST may be a name, an IPv4 address, an
# [IPv6] address or * (bind: every interface), PORT a number or * (bind: any free port)
_ENDPOINT = re.compile(r"tcp://(\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(\d{1,5}|\*)|(ipc|inproc)://\S+")


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it has one of the forms in :data:`ENDPOINT_FORMS`.

    Checked before anything binds or connects, so a mistake such as a missing
    ``tcp://`` is named as such (ZeroMQ would say only "Invalid argument").

    Raises:
        ForecasterError: naming the endpoint and the expected forms.
    """
    if not _ENDPOINT.fullmatch(endpoint):
        raise ForecasterError(f"bad endpoint {endpoint!r}: expected {ENDPOINT_FORMS}")
    if endpoint.startswith("tcp://") and not endpoint.endswith("*"):
        if int(endpoint.rpartition(":")[2]) > 65535:
            raise ForecasterError(f"bad endpoint {endpoint!r}: the port must be at most 65535")
    return endpoint


def endpoints_from(args: argparse.Namespace, defaults: Endpoints = DEFAULT_ENDPOINTS) -> Endpoints:
    """The endpoints given on the command line, else ``defaults``.

    Raises:
        ForecasterError: an endpoint (or an entry of a comma-separated list) that is not
            of a form in :data:`ENDPOINT_FORMS`.
    """
    ends = Endpoints(
        frames=args.frames or defaults.frames,
        predictions=args.predictions or defaults.predictions,
        control=args.control or defaults.control,
    )
    for value in (ends.frames, ends.predictions, ends.control):
        endpoint_list(value)
    return ends


def endpoint_list(value: str) -> list[str]:
    """A client's endpoints: a comma-separated list connects to every shard of a service
    sharded over several ``serve`` instances (``docs/protocol.md``, "Scale-out").

    Raises:
        ForecasterError: an empty entry in the list, or one not of a form in
            :data:`ENDPOINT_FORMS`.
    """
    endpoints = [part.strip() for part in value.split(",")]
    if not all(endpoints):
        raise ForecasterError(f"empty endpoint in {value!r}; separate endpoints by commas")
    return [check_endpoint(endpoint) for endpoint in endpoints]


def add_client_security_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--curve-dir`` and ``--curve-client`` to a client command's parser."""
    group = parser.add_argument_group("security (CurveZMQ, for a service run with --curve-dir)")
    group.add_argument(
        "--curve-dir",
        metavar="DIR",
        help="key folder from 'forecaster keys': server.key and this client's key pair",
    )
    group.add_argument(
        "--curve-client",
        metavar="NAME",
        default=DEFAULT_CLIENT,
        help=f"this client's key pair NAME.key_secret in --curve-dir (default {DEFAULT_CLIENT})",
    )


def add_server_security_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--curve-dir``, ``--curve-allowed`` and ``--insecure`` to ``serve``'s parser."""
    group = parser.add_argument_group("security (loopback only unless one of these is given)")
    group.add_argument(
        "--curve-dir",
        metavar="DIR",
        help="CurveZMQ: encrypt, and admit only the client keys in DIR/authorized "
        "(DIR holds server.key_secret; create it with 'forecaster keys --out DIR')",
    )
    group.add_argument(
        "--curve-allowed",
        metavar="DIR",
        help="folder of authorized client public keys (default: DIR/authorized)",
    )
    group.add_argument(
        "--insecure",
        action="store_true",
        help="allow binding non-loopback addresses without CurveZMQ (trusted networks only)",
    )


def client_keys_from(args: argparse.Namespace) -> ClientKeys | None:
    """The client's CurveZMQ keys named on the command line, or None without ``--curve-dir``."""
    if args.curve_dir is None:
        return None
    return load_client_keys(args.curve_dir, args.curve_client)


def server_keys_from(args: argparse.Namespace) -> ServerKeys | None:
    """The service's CurveZMQ keys named on the command line, or None without ``--curve-dir``."""
    if args.curve_dir is None:
        if args.curve_allowed is not None:
            raise ForecasterError("--curve-allowed needs --curve-dir")
        return None
    return load_server_keys(args.curve_dir, args.curve_allowed)
