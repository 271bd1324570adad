"""``forecaster replay FILE...``: publish recorded motion as live frames, at real-time pace.

Each file becomes one stream (``--stream`` names them in order; by default the file name).
Frames keep their recorded spacing, divided by ``--speed``; capture timestamps are the
scheduled send times (``time.time()`` clock), so the service sees exactly the recorded
timing; each frame goes out within a few microseconds of its time (the last millisecond of
each wait is spun, ``forecaster.net.spin.sleep_until``). ``--loop`` restarts each stream at
its end with timestamps still increasing.
File formats: see ``forecaster/data/recordings.py``.
"""

from __future__ import annotations

import argparse
import heapq
import re
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from forecaster.arguments import command_parser
from forecaster.data.recordings import Recording, load_frames
from forecaster.data.skeleton import LAYOUTS
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.client import FramePublisher
from forecaster.net.endpoints import (
    add_client_security_arguments,
    add_endpoint_arguments,
    client_keys_from,
    endpoint_list,
    endpoints_from,
)
from forecaster.net.spin import sleep_until
from forecaster.net.wire import check_stream_id
from forecaster.serving.settings import StreamConfig

PROG = "forecaster replay"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster replay``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("files", nargs="+", metavar="FILE", help=".npz, .csv, .txt, .txt.gz")
    parser.add_argument(
        "--stream", action="append", metavar="ID", help="stream id, once per file, in order"
    )
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--loop", action="store_true", help="start again at the end, forever")
    parser.add_argument(
        "--layout", default=StreamConfig().layout, choices=LAYOUTS, help="skeleton layout"
    )
    parser.add_argument(
        "--settle", type=float, default=0.3, metavar="S", help="wait after connecting (s)"
    )
    add_endpoint_arguments(parser)
    add_client_security_arguments(parser)
    return parser


def stream_ids(files: list[str], given: list[str] | None) -> list[str]:
    """The stream id of each file: ``given`` in order, else the sanitised file name."""
    if given is not None:
        if len(given) != len(files):
            raise ForecasterError(f"{len(given)} --stream ids for {len(files)} files")
        if len(set(given)) != len(given):
            raise ForecasterError("--stream ids must differ")
        return [check_stream_id(name) for name in given]
    names: list[str] = []
    for file in files:
        stem = re.sub(r"\.(npz|csv|txt|txt\.gz)$", "", Path(file).name, flags=re.IGNORECASE)
        name = re.sub(r"[^A-Za-z0-9_-]", "_", stem)[:60] or "stream"
        candidate, n = name, 2
        while candidate in names:
            candidate, n = f"{name}_{n}", n + 1
        names.append(candidate)
    return names


def schedule(
    recordings: list[Recording], speed: float, loop: bool
) -> Iterator[tuple[float, int, int]]:
    """Yield ``(seconds after start, recording index, frame index)`` in time order.

    A looping recording's lap lasts its span plus its median frame interval (one model
    period for a single frame).
    """
    single_step = StreamConfig().frame_period_s
    heap: list[tuple[float, int, int, int]] = []
    periods = []
    for index, rec in enumerate(recordings):
        step = float(np.median(np.diff(rec.t))) if len(rec.t) > 1 else single_step
        periods.append((rec.t[-1] - rec.t[0] + step) / speed)
        heap.append((0.0, index, 0, 0))
    heapq.heapify(heap)
    while heap:
        due, index, frame, lap = heapq.heappop(heap)
        yield due, index, frame
        rec = recordings[index]
        if frame + 1 < len(rec.t):
            frame += 1
        elif loop:
            frame, lap = 0, lap + 1
        else:
            continue
        next_due = lap * periods[index] + (rec.t[frame] - rec.t[0]) / speed
        heapq.heappush(heap, (next_due, index, frame, lap))


def _replay(args: argparse.Namespace) -> int:
    if not args.speed > 0:
        raise ForecasterError("--speed must be > 0")
    endpoint = endpoint_list(endpoints_from(args).frames)  # before any file is read
    names = stream_ids(args.files, args.stream)
    recordings = [load_frames(file, args.layout) for file in args.files]
    total = sum(len(rec.t) for rec in recordings)
    targets = ", ".join(endpoint)
    print(f"{PROG}: {len(names)} streams ({', '.join(names)}), {total} frames -> {targets}")
    sent = 0
    curve = client_keys_from(args)
    with FramePublisher(endpoint, layout=args.layout, curve=curve) as publisher:
        time.sleep(args.settle)  # let the connection and subscription settle
        start_wall, start = time.time(), time.monotonic()
        for due, index, frame in schedule(recordings, args.speed, args.loop):
            sleep_until(start + due)
            joints = recordings[index].joints[frame]
            publisher.publish(names[index], joints, t_capture=start_wall + due)
            sent += 1
    print(f"{PROG}: published {sent} frames", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster replay``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _replay(args))


if __name__ == "__main__":
    raise SystemExit(main())
