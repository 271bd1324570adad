"""``forecaster record OUT``: write one stream's frames (or predictions) to a file.

The service echoes every accepted input frame on its output (topic ``frame.<stream>``),
so ``record`` subscribes there: a frame recording holds exactly the frames the service
accepted, with their capture times, and ``forecaster replay OUT`` replays it exactly.
``--kind pred`` records ``pred.<stream>`` instead. Without ``--stream`` the first
stream heard is recorded. Stops after ``--count`` messages, ``--duration`` seconds,
Ctrl-C or SIGTERM, then writes ``OUT`` (``.npz`` or ``.csv``; see
``forecaster/data/recordings.py``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from types import FrameType

import numpy as np

from forecaster.arguments import command_parser
from forecaster.data.recordings import Recording, save_frames, save_predictions
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.client import PredictionSubscriber
from forecaster.net.endpoints import (
    add_client_security_arguments,
    add_endpoint_arguments,
    client_keys_from,
    endpoint_list,
    endpoints_from,
)
from forecaster.net.wire import FRAME, PRED, Frame, Prediction

PROG = "forecaster record"
POLL_S = 0.1  # how often a waiting recorder checks for SIGTERM and the duration


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster record``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("out", metavar="OUT", help="output file, .npz or .csv")
    parser.add_argument("--stream", metavar="ID", help="stream to record (default: the first)")
    parser.add_argument(
        "--kind", choices=(FRAME, PRED), default=FRAME, help="frames (default) or predictions"
    )
    parser.add_argument("--count", type=int, metavar="N", help="stop after N messages")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    add_endpoint_arguments(parser)
    add_client_security_arguments(parser)
    return parser


def _collect(args: argparse.Namespace) -> list[Frame | Prediction]:
    wanted = Prediction if args.kind == PRED else Frame
    streams = None if args.stream is None else [args.stream]
    deadline = None if args.duration is None else time.monotonic() + args.duration
    stopping: list[int] = []

    def stop(signum: int, frame: FrameType | None) -> None:
        stopping.append(signum)

    signal.signal(signal.SIGTERM, stop)
    messages: list[Frame | Prediction] = []
    endpoint = endpoint_list(endpoints_from(args).predictions)
    curve = client_keys_from(args)
    with PredictionSubscriber(
        endpoint, streams=streams, kinds=(args.kind,), curve=curve
    ) as subscriber:
        print(
            f"{PROG}: recording {args.kind}.* from {', '.join(endpoint)}",
            file=sys.stderr,
            flush=True,
        )
        try:
            while not stopping and (args.count is None or len(messages) < args.count):
                if deadline is not None and time.monotonic() >= deadline:
                    break
                message = subscriber.receive(POLL_S)
                if not isinstance(message, wanted):
                    continue
                if messages and message.stream != messages[0].stream:
                    continue  # one stream a file
                messages.append(message)
        except KeyboardInterrupt:
            pass  # keep what was recorded
    return messages


def _record(args: argparse.Namespace) -> int:
    messages = _collect(args)
    if not messages:
        raise ForecasterError("nothing received; is 'forecaster serve' running with input?")
    if args.kind == PRED:
        save_predictions(args.out, messages)
    else:
        t = np.array([m.t_capture for m in messages], dtype=np.float64)
        joints = np.stack([m.joints for m in messages])
        save_frames(args.out, Recording(t, joints, messages[0].layout))
    print(f"{PROG}: wrote {len(messages)} messages of stream {messages[0].stream} to {args.out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster record``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _record(args))


if __name__ == "__main__":
    raise SystemExit(main())
