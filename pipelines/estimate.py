"""``forecaster estimate``: live 3D pose from a camera, a video or an image folder.

Runs the offline pose estimator (MediaPipe Pose, in its own environment: ``make
estimator``) on each frame at the source's own pace (a camera's rate, a video's frame
rate, an image folder at ``--fps``), maps its landmarks to ``h36m17`` in mm, retargets
them to the model's skeleton and publishes them on ``--stream`` with their capture time,
like ``forecaster replay`` does with recordings. ``--render OUT.mp4`` writes the frames
with the published pose and the stream's newest forecast drawn over them. At exit one
line on stderr gives the frame counts and the estimator's time per frame (p50, p99).
Mapping, frames, the visibility rule and measurements: ``docs/estimator.md``.
"""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import ExitStack

import numpy as np

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.estimation.mapping import LAYOUT, joint_visibility, to_h36m17
from forecaster.estimation.pose import PoseMapper
from forecaster.estimation.session import Estimate, EstimatorProcess
from forecaster.estimation.visibility import VisibilityRule
from forecaster.net.client import FramePublisher, PredictionSubscriber
from forecaster.net.endpoints import (
    add_client_security_arguments,
    add_endpoint_arguments,
    client_keys_from,
    endpoint_list,
    endpoints_from,
)
from forecaster.net.wire import Prediction, check_stream_id
from forecaster.percentiles import summarize

PROG = "forecaster estimate"
DEFAULT_STREAM = "camera"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster estimate``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    source = parser.add_argument_group("source (one of)").add_mutually_exclusive_group(
        required=True
    )
    source.add_argument("--camera", type=int, metavar="N", help="camera number (OpenCV's)")
    source.add_argument("--video", metavar="FILE", help="a video file, played at its frame rate")
    source.add_argument("--images", metavar="DIR", help="a folder of images, in name order")
    parser.add_argument(
        "--fps", type=float, metavar="F", help="pace of --images (default 25) or of --video"
    )
    parser.add_argument("--loop", action="store_true", help="restart a video or folder at its end")
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--stream", default=DEFAULT_STREAM, metavar="ID", help="stream id")
    rule = VisibilityRule()
    parser.add_argument(
        "--visibility",
        type=float,
        default=rule.threshold,
        metavar="V",
        help=f"joints below this visibility hold their last good direction "
        f"(default {rule.threshold})",
    )
    parser.add_argument(
        "--hold-frames",
        type=int,
        default=rule.max_hold_frames,
        metavar="N",
        help=f"for at most N frames (default {rule.max_hold_frames})",
    )
    parser.add_argument(
        "--render", metavar="OUT.mp4", help="write the frames with the pose and the forecast"
    )
    parser.add_argument(
        "--settle", type=float, default=0.3, metavar="S", help="wait after connecting (s)"
    )
    add_endpoint_arguments(parser)
    add_client_security_arguments(parser)
    return parser


def source_arguments(args: argparse.Namespace) -> list[str]:
    """The worker's options for the source given on the command line."""
    if args.max_frames is not None and args.max_frames < 1:
        raise ForecasterError("--max-frames must be >= 1")
    if args.fps is not None and not args.fps > 0:
        raise ForecasterError("--fps must be > 0")
    if args.camera is not None:
        out = ["--camera", str(args.camera)]
    elif args.video is not None:
        out = ["--video", args.video]
    else:
        out = ["--images", args.images]
    out += [] if args.fps is None else ["--fps", str(args.fps)]
    out += ["--loop"] if args.loop else []
    return out + ([] if args.max_frames is None else ["--max-frames", str(args.max_frames)])


class _Overlay:
    """``--render``: the frames with their pose and the stream's newest forecast, drawn
    by ``forecaster/viz/overlay.py``; the forecasts come from a subscriber of the stream."""

    def __init__(self, args: argparse.Namespace, fps: float, stack: ExitStack) -> None:
        from forecaster.viz.overlay import OverlayRenderer  # OpenCV only when rendering

        endpoints = endpoint_list(endpoints_from(args).predictions)
        self._subscriber = stack.enter_context(
            PredictionSubscriber(endpoints, streams=[args.stream], curve=client_keys_from(args))
        )
        self._renderer = stack.enter_context(OverlayRenderer(args.render, fps, LAYOUT, args.stream))
        stack.callback(self._report)
        self._stream, self._threshold = args.stream, args.visibility
        self._forecast: Prediction | None = None

    def add(self, estimate: Estimate, joints: np.ndarray | None) -> None:
        """Draw one frame (with its published ``joints``, None without a person)."""
        if estimate.image is None:
            return
        self._forecast = self._subscriber.latest(0.0).get(self._stream, self._forecast)
        age_ms = None if self._forecast is None else (time.time() - self._forecast.t_capture) * 1e3
        pixels = weights = None
        if joints is not None and estimate.pixels is not None and estimate.world is not None:
            pixels = to_h36m17(estimate.pixels)
            weights = joint_visibility(estimate.world[:, 3]) >= self._threshold
        self._renderer.add(
            estimate.image, estimate.index, joints, pixels, weights, self._forecast, age_ms
        )

    def _report(self) -> None:
        path, count = self._renderer.path, self._renderer.frames_written
        print(f"{PROG}: rendered {count} frames to {path}", file=sys.stderr)


def _estimate(args: argparse.Namespace) -> int:
    stream = check_stream_id(args.stream)
    mapper = PoseMapper(VisibilityRule(args.visibility, args.hold_frames))
    worker_args = source_arguments(args)
    endpoint = endpoint_list(endpoints_from(args).frames)
    curve = client_keys_from(args)
    times: list[float] = []
    published = no_person = 0
    with ExitStack() as stack:
        publisher = stack.enter_context(FramePublisher(endpoint, layout=LAYOUT, curve=curve))
        time.sleep(args.settle)  # let the connection settle before the source's clock starts
        worker = stack.enter_context(EstimatorProcess(worker_args, send_frames=bool(args.render)))
        print(f"{PROG}: {worker.source} -> stream {stream} at {', '.join(endpoint)}", flush=True)
        overlay = _Overlay(args, worker.fps, stack) if args.render else None
        try:
            for estimate in worker:
                times.append(estimate.estimate_s)
                joints = None
                if estimate.world is not None:
                    joints = mapper(estimate.world)
                    publisher.publish(stream, joints, t_capture=estimate.t_capture)
                    published += 1
                else:
                    no_person += 1
                if overlay is not None:
                    overlay.add(estimate, joints)
        finally:
            if times:  # not after a source that never delivered: its error says it all
                ms = summarize(np.asarray(times) * 1e3, (50, 99), digits=1, with_max=False)
                print(
                    f"{PROG}: {len(times)} frames, {published} published, {no_person} without "
                    f"a person, {worker.skipped} skipped to keep pace, {mapper.hold.held} joint "
                    f"holds; estimation p50 {ms['p50']:.1f} ms, p99 {ms['p99']:.1f} ms",
                    file=sys.stderr,
                    flush=True,
                )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster estimate``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _estimate(args))


if __name__ == "__main__":
    raise SystemExit(main())
