"""``forecaster listen``: print the service's predictions, or a live summary of them.

``--json`` prints one JSON object per message (header fields plus ``joints``, nested
[horizon][joint][xyz] lists in mm rounded to 0.001); otherwise a summary line per stream
every ``--interval`` seconds: prediction rate, service latency (receive to publish) and
end-to-end latency (capture to arrival here; meaningful where both clocks agree).
``--render OUT.mp4`` also draws one stream (``--stream``, else the first heard) into a
video as it arrives (``forecaster/viz/live_render.py``): each echoed input frame with the
newest forecast as ghosts, the controls and the latency.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.client import PredictionSubscriber
from forecaster.net.endpoints import (
    add_client_security_arguments,
    add_endpoint_arguments,
    client_keys_from,
    endpoint_list,
    endpoints_from,
)
from forecaster.net.wire import ERROR, FRAME, PRED, ErrorReport, Frame, Message, Prediction

PROG = "forecaster listen"
JSON_DECIMALS = 3
HINT_AFTER_S = 5.0  # silence this long at the start gets one hint line on stderr


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster listen``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("--json", action="store_true", help="one JSON object per line")
    parser.add_argument("--count", type=int, metavar="N", help="stop after N predictions")
    parser.add_argument("--stream", action="append", metavar="ID", help="only these streams")
    parser.add_argument("--errors", action="store_true", help="also show error reports")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument(
        "--interval", type=float, default=1.0, metavar="S", help="summary period (s)"
    )
    parser.add_argument(
        "--render", metavar="OUT.mp4", help="also render the stream to a video as it arrives"
    )
    add_endpoint_arguments(parser)
    add_client_security_arguments(parser)
    return parser


@contextmanager
def _render_to(args: argparse.Namespace) -> Iterator[Any]:
    """A ``StreamRenderer`` writing ``--render``'s video (None without it); closed at the end."""
    if not args.render:
        yield None
        return
    from forecaster.viz.live_render import StreamRenderer  # OpenCV only when rendering

    stream = args.stream[0] if args.stream else None
    with StreamRenderer(args.render, stream=stream, keep_up=True) as renderer:
        yield renderer
    print(
        f"{PROG}: rendered {renderer.frames_written} frames to {renderer.path} "
        f"({renderer.left_out} left out to keep up)",
        file=sys.stderr,
    )


def to_json(message: Message) -> dict[str, Any]:
    """A message as a JSON-ready dict (``kind`` first)."""
    if isinstance(message, ErrorReport):
        return {"kind": ERROR, **message.__dict__, "choices": list(message.choices)}
    if not isinstance(message, Prediction):
        raise TypeError(f"cannot show {type(message).__name__}")
    fields = {k: v for k, v in message.__dict__.items() if k != "joints"}
    joints = np.round(message.joints.astype(np.float64), JSON_DECIMALS)
    return {"kind": PRED, **fields, "horizon": message.horizon, "joints": joints.tolist()}


@dataclass
class _Summary:
    """Per-stream counts since the last summary line."""

    predictions: int = 0
    errors: int = 0
    skipped: int = 0
    service_ms: list[float] = field(default_factory=list)
    end_to_end_ms: list[float] = field(default_factory=list)


def _summary_lines(summaries: dict[str, _Summary], elapsed: float) -> list[str]:
    lines = []
    for name in sorted(summaries):
        s = summaries[name]
        service = np.median(s.service_ms) if s.service_ms else float("nan")
        end_to_end = np.median(s.end_to_end_ms) if s.end_to_end_ms else float("nan")
        lines.append(
            f"{name}: {s.predictions / elapsed:5.1f} pred/s  service p50 {service:6.2f} ms  "
            f"end-to-end p50 {end_to_end:7.2f} ms  skipped {s.skipped}  errors {s.errors}"
        )
    return lines


def _listen(args: argparse.Namespace) -> int:
    kinds = (PRED, ERROR) if args.errors else (PRED,)
    kinds += (FRAME,) if args.render else ()  # the video shows the echoed input frames
    endpoint = endpoint_list(endpoints_from(args).predictions)
    deadline = None if args.duration is None else time.monotonic() + args.duration
    received = 0
    summaries: dict[str, _Summary] = {}
    last_summary = started = time.monotonic()
    heard = hinted = False
    curve = client_keys_from(args)
    with (
        PredictionSubscriber(endpoint, streams=args.stream, kinds=kinds, curve=curve) as subscriber,
        _render_to(args) as renderer,
    ):
        print(f"{PROG}: listening on {', '.join(endpoint)}", file=sys.stderr, flush=True)
        while args.count is None or received < args.count:
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            wait = args.interval if deadline is None else min(args.interval, deadline - now)
            message = subscriber.receive(max(0.0, wait))
            arrival = time.time()
            heard = heard or message is not None
            if not (heard or hinted) and time.monotonic() - started >= HINT_AFTER_S:
                hinted = True
                print(f"{PROG}: {_silence_hint(endpoint, time.monotonic() - started)}",
                      file=sys.stderr, flush=True)  # fmt: skip
            if message is not None and renderer is not None:
                renderer.feed(message, arrival)
            if message is not None and not isinstance(message, Frame):
                received += isinstance(message, Prediction)
                if args.json:
                    print(json.dumps(to_json(message)), flush=True)
                else:
                    _count(summaries.setdefault(message.stream, _Summary()), message, arrival)
            if not args.json and time.monotonic() - last_summary >= args.interval:
                elapsed, last_summary = time.monotonic() - last_summary, time.monotonic()
                for line in _summary_lines(summaries, elapsed) or ["(no predictions)"]:
                    print(line, flush=True)
                summaries = {}
    if args.count is not None and received < args.count:
        raise ForecasterError(f"received {received} of {args.count} predictions in time")
    return 0


def _silence_hint(endpoint: list[str], waited_s: float) -> str:
    return (
        f"no predictions yet from {', '.join(endpoint)} after {waited_s:.0f} s: is "
        "'forecaster serve' running there, and is a stream publishing to it "
        "(e.g. 'forecaster replay FILE')?"
    )


def _count(summary: _Summary, message: Message, arrival: float) -> None:
    if isinstance(message, ErrorReport):
        summary.errors += 1
        return
    summary.predictions += 1
    summary.skipped += message.skipped
    summary.service_ms.append((message.t_publish - message.t_receive) * 1e3)
    summary.end_to_end_ms.append((arrival - message.t_capture) * 1e3)


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster listen``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _listen(args))


if __name__ == "__main__":
    raise SystemExit(main())
