"""``forecaster control CMD ...``: send one control command to the service, print the reply.

    forecaster control set_action walking [--transition-frames 10] [--stream cam0]
    forecaster control set_action none                      # clear the target action
    forecaster control override_chain left_arm=phoning right_arm=smoking [--stream cam0]
    forecaster control clear_overrides | reset | status | stats [--stream cam0]

Without ``--stream`` a command addresses every stream (and the default for new ones).
The service validates every command and names the valid choices in its reply; this
command prints the reply as JSON and exits 1 when it is an error.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.client import ControlClient
from forecaster.net.endpoints import (
    add_client_security_arguments,
    add_endpoint_arguments,
    client_keys_from,
    endpoints_from,
)

PROG = "forecaster control"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster control``."""
    parser = command_parser(
        PROG,
        __doc__.split("\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
    )
    parser.add_argument("cmd", metavar="CMD", help="the command (the service lists them)")
    parser.add_argument("args", nargs="*", metavar="ARG", help="ACTION, or CHAIN=ACTION pairs")
    parser.add_argument("--stream", metavar="ID", help="address one stream (default: all)")
    parser.add_argument("--transition-frames", type=int, metavar="N", help="for set_action")
    parser.add_argument("--timeout", type=float, default=1.0, metavar="S", help="per attempt")
    parser.add_argument("--retries", type=int, default=2, metavar="N", help="after a timeout")
    add_endpoint_arguments(parser)
    add_client_security_arguments(parser)
    return parser


def request_params(cmd: str, args: list[str], transition_frames: int | None) -> dict[str, Any]:
    """The request parameters of a command line (anything else is the service's to judge)."""
    if cmd == "set_action":
        if len(args) != 1:
            raise ForecasterError("set_action takes one ACTION (or 'none')")
        params: dict[str, Any] = {"action": None if args[0] == "none" else args[0]}
        if transition_frames is not None:
            params["transition_frames"] = transition_frames
        return params
    if transition_frames is not None:
        raise ForecasterError("--transition-frames is for set_action only")
    if cmd == "override_chain":
        pairs = [arg.partition("=") for arg in args]
        if not pairs or any(not chain or not sep or not action for chain, sep, action in pairs):
            raise ForecasterError("override_chain takes CHAIN=ACTION pairs, e.g. left_arm=eating")
        return {"overrides": {chain: action for chain, _, action in pairs}}
    if args:
        raise ForecasterError(f"{cmd} takes no arguments, got {' '.join(args)}")
    return {}


def _control(args: argparse.Namespace) -> int:
    params = request_params(args.cmd, args.args, args.transition_frames)
    endpoint = endpoints_from(args).control
    curve = client_keys_from(args)
    with ControlClient(
        endpoint, timeout_s=args.timeout, retries=args.retries, curve=curve
    ) as client:
        reply = client.request(args.cmd, args.stream, **params)
    print(json.dumps(reply, indent=2, sort_keys=True))
    if not reply.get("ok"):
        print(f"{PROG}: error: {reply.get('error')}", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster control``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _control(args))


if __name__ == "__main__":
    raise SystemExit(main())
