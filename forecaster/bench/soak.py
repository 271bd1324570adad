"""``forecaster soak``: hold many streams against a real service and watch it.

Also run as ``forecaster bench --soak``. Starts ``forecaster serve`` (by default the
shipped model on onnxruntime, as ``forecaster bench`` does) as a subprocess on free
``tcp://127.0.0.1`` ports, drives
``--streams`` streams at ``--rate`` Hz from one publisher thread (h36m17 positions: real
recordings or Human3.6M sequences given with ``--motion``, else synthetic motion made by
forward kinematics of smooth joint rotations), subscribes to every prediction and error,
and samples the service's resident memory (``VmRSS`` of ``/proc/<pid>/status``) every
``--sample-every`` seconds. At the end it asks the service for its counts, stops it with
SIGTERM (it must exit 0) and reports, per ``--window`` of time, the latency percentiles
(p50/p90/p99/max, ms) of capture-to-arrival here and of receive-to-publish in the
service, the prediction rate and skipped and lost predictions; RSS first/baseline/last/
max; errors. ``--json`` prints the report as JSON; a PNG of RSS and latency over time is
written to ``--png``. The exit code is 1 when a check fails (errors, RSS growth beyond
``--max-rss-growth-mb`` after ``--warmup``, a prediction rate under ``--min-rate``
(95 %) of streams x rate, or an unclean service exit).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from forecaster.arguments import at_least, command_parser, more_than
from forecaster.bench.soak_config import SoakConfig
from forecaster.bench.soak_report import Samples, build_report, summary_lines, write_plot
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.processes import Child, free_endpoint, start_child
from forecaster.resources import SOURCE_ROOT
from forecaster.serving.predictors import PREDICTORS, RUNTIMES

PROG = "forecaster soak"
REPO = SOURCE_ROOT
LAYOUT = "h36m17"
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0

if TYPE_CHECKING:
    from forecaster.net.client import PredictionSubscriber


def rss_kb(pid: int) -> int:
    """Resident set size of a process in KiB, from ``/proc/<pid>/status``."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        raise ForecasterError(f"process {pid} is gone") from None
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise ForecasterError(f"no VmRSS for process {pid}")


def synthetic_motion(frames: int, rate_hz: float, seed: int) -> np.ndarray:
    """Smooth made-up motion with true bone lengths that loops without a jump.

    Every joint rotates by up to 0.1 rad with its own phase, at a whole number of cycles
    per clip nearest to 0.2-1.0 Hz, so frame ``frames`` would equal frame 0.

    Returns:
        (frames, 17, 3) float32 h36m17 positions in mm (forward kinematics).
    """
    from forecaster.data.skeleton import forward_kinematics, layout_joints

    rng = np.random.default_rng(seed)
    clip_s = frames / rate_hz
    cycles = np.maximum(1, np.round(rng.uniform(0.2, 1.0, 93) * clip_s))
    phase = rng.uniform(0, 2 * np.pi, 93)
    t = np.arange(frames)[:, None] / rate_hz
    expmap = np.zeros((frames, 99))
    expmap[:, 6:] = 0.1 * np.sin(2 * np.pi * cycles / clip_s * t + phase)  # (T, 93) rotations
    xyz = forward_kinematics(expmap).reshape(frames, 32, 3)
    return xyz[:, list(layout_joints(LAYOUT))].astype(np.float32)


def load_motion(config: SoakConfig) -> list[np.ndarray]:
    """The clips the streams cycle through: (T, 17, 3) float32 each."""
    if not config.motion:
        frames = max(2, int(10 * config.rate_hz))
        return [synthetic_motion(frames, config.rate_hz, seed) for seed in range(4)]
    from forecaster.data.recordings import load_frames

    return [load_frames(path, LAYOUT).joints for path in config.motion]


class StreamDriver:
    """Publishes ``streams`` streams at ``rate_hz`` from one thread with one
    :class:`~forecaster.net.client.FramePublisher`; stream ``i`` plays clip ``i % clips``
    from its own offset, looping. Start and stop from one thread; ``sent`` and ``late``
    are read after :meth:`stop`.
    """

    def __init__(
        self, endpoint: str, streams: int, rate_hz: float, clips: list[np.ndarray]
    ) -> None:
        self._endpoint = endpoint
        self._names = [f"s{index:03d}" for index in range(streams)]
        self._period = 1.0 / rate_hz
        self._clips = clips
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-publisher", daemon=True)
        self.sent = 0
        self.late = 0  # ticks that started over one period behind schedule

    def start(self) -> None:
        """Start publishing."""
        self._thread.start()

    def stop(self) -> None:
        """Stop publishing and wait for the thread."""
        self._stop.set()
        self._thread.join(10)

    def _run(self) -> None:
        from forecaster.net.client import FramePublisher

        with FramePublisher(self._endpoint, layout=LAYOUT) as publisher:
            start = time.monotonic()
            tick = 0
            while not self._stop.is_set():
                for index, name in enumerate(self._names):
                    clip = self._clips[index % len(self._clips)]
                    publisher.publish(name, clip[(tick + 7 * index) % len(clip)])
                self.sent += len(self._names)
                tick += 1
                delay = start + tick * self._period - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                elif delay < -self._period:
                    self.late += 1


def start_serve(config: SoakConfig, log: Path) -> tuple[Child, dict[str, str]]:
    """Start ``forecaster serve`` on free loopback ports; wait until it is ready."""
    ends = {role: free_endpoint() for role in ("frames", "predictions", "control")}
    args = ["--predictor", config.predictor, "--runtime", config.runtime]
    if config.predictor == "model" and config.checkpoint:
        args += ["--checkpoint", config.checkpoint]
    args += [arg for role, end in ends.items() for arg in (f"--{role}", end)]
    serve = start_child("the service", "pipelines.serve", args, log, grace_s=STOP_TIMEOUT_S)
    try:
        serve.wait_for("ready", START_TIMEOUT_S)
    except ForecasterError:
        serve.stop()
        raise
    return serve, ends


def _collect(
    config: SoakConfig, pid: int, ends: dict[str, str], driver: StreamDriver
) -> tuple[Samples, int, int]:
    """Drive and measure for ``duration_s``; return the samples, missed and rejected."""
    from forecaster.net.client import PredictionSubscriber
    from forecaster.net.wire import ERROR, PRED

    samples = Samples()
    with PredictionSubscriber(ends["predictions"], kinds=(PRED, ERROR)) as subscriber:
        time.sleep(0.3)  # the subscription reaches the service before the first frame
        start = time.time()
        driver.start()
        try:
            _measure(config, pid, subscriber, samples, start)
        finally:
            driver.stop()
        return samples, subscriber.missed, subscriber.rejected


def _measure(
    config: SoakConfig, pid: int, subscriber: PredictionSubscriber, samples: Samples, start: float
) -> None:
    from forecaster.net.wire import ErrorReport, Prediction

    next_sample = 0.0
    while (now := time.time() - start) < config.duration_s:
        if now >= next_sample:
            samples.rss.append((round(now, 3), rss_kb(pid)))
            next_sample += config.sample_every_s
        message = subscriber.receive(min(0.1, max(0.0, next_sample - now)))
        arrival = time.time()
        if isinstance(message, Prediction):
            samples.arrival.append(arrival - start)
            samples.end_to_end_ms.append((arrival - message.t_capture) * 1e3)
            samples.service_ms.append((message.t_publish - message.t_receive) * 1e3)
            samples.skipped.append(message.skipped)
        elif isinstance(message, ErrorReport):
            samples.error_codes[message.code] += 1
    samples.rss.append((round(time.time() - start, 3), rss_kb(pid)))


def run_soak(config: SoakConfig) -> dict[str, Any]:
    """Run one soak: start the service, drive it, measure, stop it; return the report.

    Raises:
        ForecasterError: the service would not start, or a motion file is unusable.
    """
    from forecaster.net.client import ControlClient

    clips = load_motion(config)
    with tempfile.TemporaryDirectory(prefix="soak-") as folder:
        log = Path(folder) / "serve.log"
        serve, ends = start_serve(config, log)
        try:
            driver = StreamDriver(ends["frames"], config.streams, config.rate_hz, clips)
            samples, missed, rejected = _collect(config, serve.pid, ends, driver)
            with ControlClient(ends["control"], timeout_s=5.0) as control:
                status = control.request("status")["state"]
                stats = control.request("stats")["state"]
        finally:
            exit_code = serve.stop()
        final = [line for line in log.read_text().splitlines() if "final stats" in line]
    extra = {
        "frames_sent": driver.sent,
        "late_ticks": driver.late,
        "missed": missed,
        "rejected": rejected,
        "service_status": {key: status[key] for key in ("totals", "errors", "batches")},
        "service_latency_ms": stats["latency_ms"],
        "service_inference_ms": stats["inference_ms"],
        "service_batch_size": stats["batch_size"],
        "service_final_stats": json.loads(final[-1].split("final stats ", 1)[1]) if final else None,
        "service_exit_code": exit_code,
    }
    report = build_report(config, samples, extra)
    if config.png:
        write_plot(report, samples, config.png)
    return report


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of the soak run."""
    d = SoakConfig()
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument(
        "--streams", type=at_least(1), default=d.streams, help="streams driven at once"
    )
    parser.add_argument("--rate", type=more_than(0), default=d.rate_hz, help="Hz per stream")
    parser.add_argument("--duration", type=more_than(0), default=d.duration_s, help="seconds")
    parser.add_argument(
        "--sample-every",
        type=more_than(0),
        default=d.sample_every_s,
        metavar="S",
        help="seconds between RSS samples",
    )
    parser.add_argument(
        "--window",
        type=more_than(0),
        default=d.window_s,
        metavar="S",
        help="seconds per latency window of the report",
    )
    parser.add_argument(
        "--warmup",
        type=at_least(0, float),
        default=d.warmup_s,
        metavar="S",
        help="seconds before the RSS baseline and the rate check",
    )
    parser.add_argument(
        "--max-rss-growth-mb",
        type=at_least(0, float),
        default=d.max_rss_growth_mb,
        metavar="MB",
        help="most growth of the service's RSS after warm-up that passes",
    )
    parser.add_argument(
        "--min-rate",
        type=at_least(0, float),
        default=d.min_rate_fraction,
        metavar="FRACTION",
        help="least predictions/s, as a share of streams x rate, that passes",
    )
    parser.add_argument(
        "--predictor",
        choices=PREDICTORS,
        default=d.predictor,
        help="the service's predictor (a baseline is quicker to start, but no real soak)",
    )
    parser.add_argument(
        "--checkpoint",
        default=d.checkpoint,
        metavar="NAME_OR_PATH",
        help="for --predictor model: a shipped name or a checkpoint",
    )
    parser.add_argument(
        "--runtime", choices=RUNTIMES, default=d.runtime, help="for --predictor model"
    )
    parser.add_argument(
        "--motion",
        nargs="+",
        default=[],
        metavar="FILE",
        help="recordings or Human3.6M .txt files the streams replay (default: synthetic)",
    )
    parser.add_argument("--png", default="soak.png", help="plot file ('' for none)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--soak", action="store_true", help=argparse.SUPPRESS)  # bench's flag
    return parser


def config_from(args: argparse.Namespace) -> SoakConfig:
    """The :class:`SoakConfig` of parsed command-line arguments."""
    return SoakConfig(
        streams=args.streams,
        rate_hz=args.rate,
        duration_s=args.duration,
        sample_every_s=args.sample_every,
        window_s=args.window,
        warmup_s=args.warmup,
        max_rss_growth_mb=args.max_rss_growth_mb,
        min_rate_fraction=args.min_rate,
        predictor=args.predictor,
        checkpoint=args.checkpoint,
        runtime=args.runtime,
        motion=tuple(args.motion),
        png=args.png or None,
    )


def _soak(args: argparse.Namespace) -> int:
    report = run_soak(config_from(args))
    if args.json:
        print(json.dumps(report))
    else:
        print("\n".join(summary_lines(report)), flush=True)
    return 0 if report["ok"] else 1


def main(argv: list[str] | None = None) -> int:
    """Run a soak; returns 0 when every check passed."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _soak(args))


if __name__ == "__main__":
    raise SystemExit(main())
