"""``forecaster view``: a live viewer of the service's streams, with its controls, in a browser.

Serves a local web page (``forecaster/viewer/static``, nothing from the internet) on
``--http`` (default 127.0.0.1:8765): the stream list with rates and latencies, the
selected stream's skeleton and its forecast as fading ghosts in 3D, a latency plot and a
control panel. Subscribes to the service's predictions and echoed frames like
``forecaster listen`` and sends control requests like ``forecaster control`` (the same
endpoint and CurveZMQ flags). The page can send control commands and carries no login, so
the viewer serves loopback addresses only, unless ``--insecure`` is given (trusted
networks only; an SSH tunnel to a loopback viewer is the safe way to watch from afar).
SIGINT and SIGTERM stop it.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import logging
import signal
import sys
import threading

from aiohttp import web
from aiohttp.http_exceptions import HttpProcessingError

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.endpoints import (
    add_client_security_arguments,
    add_endpoint_arguments,
    client_keys_from,
    endpoint_list,
    endpoints_from,
)
from forecaster.net.security import is_loopback
from forecaster.viewer.server import Viewer
from forecaster.viewer.state import ViewerConfig

PROG = "forecaster view"
DEFAULT_HTTP = "127.0.0.1:8765"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster view``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument(
        "--http",
        default=DEFAULT_HTTP,
        metavar="HOST:PORT",
        help=f"where the page is served (default {DEFAULT_HTTP}; port 0 picks a free one)",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="allow a non-loopback --http address (no login: trusted networks only)",
    )
    parser.add_argument(
        "--fps",
        type=float,
        default=ViewerConfig().fps,
        metavar="N",
        help=f"most skeleton updates per second per tab (default {ViewerConfig().fps:g})",
    )
    add_endpoint_arguments(parser)
    add_client_security_arguments(parser)
    return parser


def parse_http(value: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` for IPv6) as ``(host, port)``.

    Raises:
        ForecasterError: a malformed address or a port outside 0-65535.
    """
    host, sep, port = value.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ForecasterError(f"--http must be HOST:PORT with a port in 0-65535, got {value!r}")
    return host, int(port)


def check_http_bind(host: str, port: int, insecure: bool) -> str | None:
    """The bind rule of ``serve`` for the page: loopback only, unless ``insecure``.

    Returns:
        A warning to print for an allowed non-loopback address, or None.

    Raises:
        ForecasterError: a non-loopback address without ``insecure``.
    """
    shown = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    if is_loopback(f"tcp://{shown}"):
        return None
    if not insecure:
        raise ForecasterError(
            f"refusing to serve the viewer on {shown}: not a loopback address, and the page "
            "sends control commands without a login. Reach a loopback viewer through an SSH "
            "tunnel, or, on a trusted network only, add --insecure"
        )
    return (
        f"WARNING: --insecure: the viewer on {shown} is reachable from other hosts without "
        "authentication; anyone who can connect can watch the streams and send commands"
    )


class _HttpLogFormatter(logging.Formatter):
    """aiohttp's log lines as ``forecaster view: ...``; a malformed request from a client is
    one line (it is the client's mistake), anything else keeps its traceback (ours)."""

    def format(self, record: logging.LogRecord) -> str:
        error = record.exc_info[1] if record.exc_info else None
        if isinstance(error, HttpProcessingError):
            reason = " ".join(str(error.message).split())[:120]
            return f"{PROG}: {record.getMessage()}: HTTP {error.code}: {reason}"
        return f"{PROG}: {super().format(record)}"


def _log_http_errors() -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_HttpLogFormatter())
    logger = logging.getLogger("aiohttp")
    if not logger.handlers:
        logger.addHandler(handler)
        logger.propagate = False


async def _serve(viewer: Viewer, host: str, port: int) -> None:
    runner = web.AppRunner(viewer.application(), handle_signals=False, access_log=None)
    await runner.setup()  # starts the feed: a bad endpoint fails here
    try:
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as error:
            raise ForecasterError(f"cannot serve on {host}:{port}: {error.strerror}") from None
        bound_host, bound_port = runner.addresses[0][:2]
        shown = f"[{bound_host}]" if ":" in bound_host else bound_host
        print(
            f"{PROG}: http://{shown}:{bound_port}/  (predictions "
            f"{', '.join(viewer.feed.endpoints)}, control {viewer.relay.endpoint})\n"
            f"{PROG}: ready",
            flush=True,
        )
        await _until_signalled()
    finally:
        await runner.cleanup()
    print(f"{PROG}: stopped", flush=True)


async def _until_signalled() -> None:
    stop = asyncio.Event()
    if threading.current_thread() is threading.main_thread():
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
    await stop.wait()


def _view(args: argparse.Namespace) -> int:
    host, port = parse_http(args.http)
    warning = check_http_bind(host, port, args.insecure)
    if warning:
        print(f"{PROG}: {warning}", file=sys.stderr, flush=True)
    if not args.fps > 0:
        raise ForecasterError("--fps must be > 0")
    config = dataclasses.replace(ViewerConfig(), fps=args.fps)
    ends = endpoints_from(args)
    viewer = Viewer(config, endpoint_list(ends.predictions), ends.control, client_keys_from(args))
    _log_http_errors()
    asyncio.run(_serve(viewer, host, port))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster view``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _view(args))


if __name__ == "__main__":
    raise SystemExit(main())
