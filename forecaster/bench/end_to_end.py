"""End-to-end part of ``forecaster bench``: replay -> serve -> subscriber, one process each.

For one stream count, :func:`run_e2e` starts ``forecaster serve`` on free
``tcp://127.0.0.1`` ports, a subscriber process (this module's :func:`main`, which records
the arrival time of every prediction with its header times) and ``forecaster replay
--loop`` publishing the streams at 25 Hz (recordings given as ``motion``, else synthetic
forward-kinematics motion). Once predictions flow and ``warmup_s`` has passed it measures
for ``duration_s``: the service's counts and statistics (``status`` / ``stats`` control
replies) before and after, its CPU time (``utime + stime`` of ``/proc/<pid>/stat``) and
resident memory (``VmRSS`` of ``/proc/<pid>/status``, the maximum over samples). Latency is
capture (the replayed frame's ``t_capture``) to arrival at the subscriber; every process
runs on the same host, so the clocks agree.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from forecaster.arguments import check_mirror_average
from forecaster.bench.soak import rss_kb
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.processes import Child, free_endpoint, start_child
from forecaster.percentiles import summarize
from forecaster.resources import SOURCE_ROOT

REPO = SOURCE_ROOT  # the child processes run ``-m`` from here
START_TIMEOUT_S = 120.0  # a loaded machine starts python and onnxruntime slowly
FIRST_PREDICTION_TIMEOUT_S = 30.0
RATE_HZ = 25.0
CLIP_S = 10.0  # length of the synthetic clip each stream loops
COLUMNS = ("arrival", "t_capture", "t_receive", "t_publish", "skipped")


@dataclass(frozen=True)
class E2EConfig:
    """One end-to-end run.

    Attributes:
        streams: concurrent streams, each at 25 Hz.
        duration_s: measured time.
        warmup_s: time between the first prediction and the start of measurement.
        predictor: ``forecaster serve --predictor``.
        checkpoint: ``--checkpoint`` (``predictor="model"``).
        runtime: ``--runtime`` (``predictor="model"``).
        motion: recordings the streams cycle through; synthetic motion when empty.
        profile: where the service writes a cProfile of its loop; None for none.
        sample_every_s: period of RSS samples.
        serve_config: a JSON file of StreamConfig fields for the service; None for none.
        subscriber_spin: the subscriber busy-polls for each next prediction
            (``PredictionSubscriber(spin=SpinConfig())``) instead of blocking.
        mirror_average: ``--mirror-average`` (``predictor="model"``).
    """

    streams: int
    duration_s: float = 20.0
    warmup_s: float = 1.0
    predictor: str = "model"
    checkpoint: str | None = None
    runtime: str = "onnx"
    motion: tuple[str, ...] = ()
    profile: str | None = None
    sample_every_s: float = 0.25
    serve_config: str | None = None
    subscriber_spin: bool = False
    mirror_average: str = "model"

    def __post_init__(self) -> None:
        if self.streams < 1 or not self.duration_s > 0 or self.warmup_s < 0:
            raise ForecasterError("bench: streams must be >= 1, duration > 0, warmup >= 0")
        check_mirror_average(self.mirror_average, "bench")


@dataclass
class _Window:
    """What the bench measures of the service over the timed window."""

    t0: float
    t1: float
    cpu_s: float
    rss_mb: list[float]
    status0: dict[str, Any]
    status1: dict[str, Any]
    stats: dict[str, Any]


@dataclass
class E2EResult:
    """A run's JSON summary and its raw capture-to-arrival latencies (ms)."""

    summary: dict[str, Any]
    latencies_ms: np.ndarray


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, from ``/proc/<pid>/stat``."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        raise ForecasterError(f"process {pid} is gone") from None
    fields = stat.rsplit(")", 1)[1].split()  # the command name may contain spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mb(pid: int) -> float:
    """Resident memory of a process in MiB (``forecaster.bench.soak.rss_kb`` reads /proc)."""
    return rss_kb(pid) / 1024


def _motion_files(config: E2EConfig, folder: Path) -> list[str]:
    if config.motion:
        return [config.motion[index % len(config.motion)] for index in range(config.streams)]
    from forecaster.bench.soak import synthetic_motion
    from forecaster.data.recordings import Recording, save_frames

    frames = int(CLIP_S * RATE_HZ)
    path = folder / "synthetic.npz"
    t = np.arange(frames) / RATE_HZ
    save_frames(path, Recording(t, synthetic_motion(frames, RATE_HZ, 0), "h36m17"))
    return [str(path)] * config.streams


def _serve_args(config: E2EConfig, ends: dict[str, str]) -> list[str]:
    command = ["--predictor", config.predictor, "--runtime", config.runtime]
    if config.checkpoint:
        command += ["--checkpoint", config.checkpoint]
    if config.mirror_average != "model":
        command += ["--mirror-average", config.mirror_average]
    if config.profile:
        command += ["--profile", config.profile]
    if config.serve_config:
        command += ["--config", str(Path(config.serve_config).resolve())]
    return command + [arg for role, end in ends.items() for arg in (f"--{role}", end)]


def _wait_for_predictions(control: Any, serve: Child) -> None:
    deadline = time.monotonic() + FIRST_PREDICTION_TIMEOUT_S
    while control.request("status")["state"]["totals"]["predictions"] < 1:
        if serve.process.poll() is not None or time.monotonic() > deadline:
            raise ForecasterError(f"no predictions from the service:\n{serve.tail()}")
        time.sleep(0.05)


def run_e2e(config: E2EConfig, progress: Callable[[str], None] | None = None) -> E2EResult:
    """Run one end-to-end measurement (see the module docstring).

    Raises:
        ForecasterError: a process did not start, or no predictions came.
    """
    from forecaster.net.client import ControlClient

    say = progress or (lambda line: print(f"bench: {line}", file=sys.stderr, flush=True))
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        folder = Path(tmp)
        ends = {role: free_endpoint() for role in ("frames", "predictions", "control")}
        files = _motion_files(config, folder)
        serve_args = _serve_args(config, ends)
        serve = start_child("forecaster serve", "pipelines.serve", serve_args, folder / "serve.log")
        processes = [serve]
        try:
            serve.wait_for("ready", START_TIMEOUT_S)
            arrivals = folder / "arrivals.npy"
            listen = [ends["predictions"], "--out", str(arrivals)]
            listen += ["--spin"] if config.subscriber_spin else []
            me = "forecaster.bench.end_to_end"
            subscriber = start_child("subscriber", me, listen, folder / "sub.log")
            processes.append(subscriber)
            subscriber.wait_for("ready", START_TIMEOUT_S)
            replay = [*files, "--loop", "--frames", ends["frames"]]
            replay += [arg for i in range(config.streams) for arg in ("--stream", f"s{i:03d}")]
            processes.append(
                start_child("replay", "pipelines.replay", replay, folder / "replay.log")
            )
            with ControlClient(ends["control"], timeout_s=5.0) as control:
                _wait_for_predictions(control, serve)
                time.sleep(config.warmup_s)
                measured = _measure(config, serve.pid, control, say)
            for process in reversed(processes[1:]):  # replay first, then the subscriber
                process.stop(signal.SIGINT)
            exit_code = serve.stop()
        finally:
            for process in processes:
                process.stop(signal.SIGKILL)
        rows = np.load(arrivals) if arrivals.is_file() else np.empty((0, len(COLUMNS)))
    return _summarise(config, measured, rows, exit_code)


def _measure(config: E2EConfig, pid: int, control: Any, say: Callable[[str], None]) -> _Window:
    status0 = control.request("status")["state"]
    cpu0, t0 = cpu_seconds(pid), time.time()
    rss = [rss_mb(pid)]
    next_report = t0 + 1.0
    while (now := time.time()) < t0 + config.duration_s:
        time.sleep(min(config.sample_every_s, t0 + config.duration_s - now))
        rss.append(rss_mb(pid))
        if time.time() >= next_report:
            elapsed = time.time() - t0
            say(f"e2e {config.streams} streams: {elapsed:4.0f} / {config.duration_s:g} s")
            next_report += 1.0
    status1 = control.request("status")["state"]
    stats = control.request("stats")["state"]
    cpu1, t1 = cpu_seconds(pid), time.time()
    return _Window(t0, t1, cpu1 - cpu0, rss, status0, status1, stats)


def _summarise(config: E2EConfig, window: _Window, rows: np.ndarray, exit_code: int) -> E2EResult:
    t0, t1, stats, status1 = window.t0, window.t1, window.stats, window.status1
    inside = rows[(rows[:, 0] >= t0) & (rows[:, 0] < t1)]
    latency = (inside[:, 0] - inside[:, 1]) * 1e3
    service = (inside[:, 3] - inside[:, 2]) * 1e3
    percentiles = summarize(latency, suffix="_ms")
    inference = stats["inference_ms"]
    totals0, totals1 = window.status0["totals"], status1["totals"]
    summary = {
        "streams": config.streams,
        "duration_s": round(t1 - t0, 3),
        "predictions": int(len(inside)),
        "pred_per_s": round(len(inside) / (t1 - t0), 2),
        "expected_per_s": config.streams * RATE_HZ,
        **percentiles,
        "service_p50_ms": round_ms(_median(service)),
        # the two transport legs: replay (scheduled capture time) -> service receive, and
        # service publish -> subscriber (decoded)
        "to_service_p50_ms": round_ms(_median((inside[:, 2] - inside[:, 1]) * 1e3)),
        "to_subscriber_p50_ms": round_ms(_median((inside[:, 0] - inside[:, 3]) * 1e3)),
        "inference_p50_ms": inference.get("p50"),
        "inference_p99_ms": inference.get("p99"),
        "batch_p50": stats["batch_size"].get("p50"),
        "overhead_p50_ms": (
            round_ms(percentiles["p50_ms"] - inference["p50"])
            if "p50" in inference and percentiles["p50_ms"] is not None
            else None
        ),
        "skipped": totals1["skipped"] - totals0["skipped"],
        "frames": totals1["frames"] - totals0["frames"],
        "errors": status1["errors"],
        "rss_mb": round(max(window.rss_mb), 1),
        "cpu_pct": round(100 * window.cpu_s / (t1 - t0), 1),
        "model": status1["model"],
        "runtime": status1["runtime"],
        "mirror_average": status1["mirror_average"],  # in effect, as the service says
        "service_exit_code": exit_code,
    }
    return E2EResult(summary, latency)


def _median(values: np.ndarray) -> float:
    return float(np.median(values)) if len(values) else np.nan


def round_ms(value: float) -> float | None:
    """Milliseconds to 3 decimals for the JSON report; None for NaN (nothing measured)."""
    return None if not np.isfinite(value) else round(float(value), 3)


# -- the subscriber process -------------------------------------------------------------


def _subscribe(args: argparse.Namespace) -> int:
    from forecaster.net.client import PredictionSubscriber
    from forecaster.net.wire import Prediction

    stopping: list[int] = []

    def stop(signum: int, frame: FrameType | None) -> None:
        stopping.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, stop)
    values = array("d")
    from forecaster.net.spin import SpinConfig

    spin = SpinConfig() if args.spin else None
    with PredictionSubscriber(args.predictions, spin=spin) as subscriber:
        print("bench subscriber: ready", flush=True)
        while not stopping:
            message = subscriber.receive(0.1)
            arrival = time.time()
            if isinstance(message, Prediction):
                values.extend((arrival, message.t_capture, message.t_receive, message.t_publish))
                values.append(message.skipped)
    table = np.frombuffer(values, np.float64).reshape(-1, len(COLUMNS))
    with open(args.out, "wb") as handle:  # np.save would append .npy to other names
        np.save(handle, table)
    print(f"bench subscriber: {len(table)} predictions, {subscriber.missed} missed", flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    """The bench's subscriber process: record prediction arrivals until SIGINT/SIGTERM."""
    parser = argparse.ArgumentParser(prog="forecaster.bench.end_to_end", description=main.__doc__)
    parser.add_argument("predictions", help="the service's prediction endpoint")
    parser.add_argument("--out", required=True, help=".npy file of (arrival, t_capture, ...)")
    parser.add_argument("--spin", action="store_true", help="busy-poll for each prediction")
    args = parser.parse_args(argv)
    return run_guarded("bench subscriber", lambda: _subscribe(args))


if __name__ == "__main__":
    raise SystemExit(main())
