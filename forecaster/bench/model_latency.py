"""Model-only part of ``forecaster bench``: the bare predictor call, per runtime, batch, threads.

Each configuration is timed the same way: ``warmup`` untimed calls, then ``iterations``
calls of ``predictor.predict(observed, horizon)`` each timed with ``time.perf_counter_ns``,
spread over interleaved rounds (:func:`run_model_bench`).
``observed`` is a batch of real-looking windows (forward kinematics of smooth joint
rotations, or the checkpoint's mean pose in expmap), so the arithmetic is the service's.
Thread counts: ``torch.set_num_threads`` before each torch block, the session's intra-op
threads for onnxruntime.

Back-to-back calls find the caches, branch predictors and clock of a busy core; a
service with one 25 Hz stream calls the model once per 40 ms frame and sleeps in
between, and on this VM such a call takes ~2-3x longer. So each runtime is also timed
*paced*: batch 1, one thread, ``paced_calls`` calls ``pace_s`` apart (``paced`` in the
JSON): the figure to hold a one-stream end-to-end latency against.
"""

from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from forecaster.arguments import check_mirror_average
from forecaster.errors import ForecasterError
from forecaster.percentiles import summarize

Progress = Callable[[str], None]


@dataclass(frozen=True)
class ModelBenchConfig:
    """What the model-only bench times.

    Attributes:
        checkpoint: a shipped model name, a ``.pt`` checkpoint (exported to ONNX once, in
            memory, for onnxruntime), or an ``.onnx`` graph (onnxruntime only).
        runtimes: ``torch`` and/or ``onnx``.
        batches: batch sizes B.
        threads: intra-op thread counts.
        iterations: timed calls per configuration.
        warmup: untimed calls before them.
        horizon: frames predicted per call.
        paced_calls: calls of the paced timing (0 = none).
        pace_s: seconds from one paced call's start to the next (a 25 Hz frame period).
        rounds: the timed calls of each configuration are split over this many
            interleaved rounds (see :func:`run_model_bench`).
        mirror_average: ``model`` (as shipped), ``on`` or ``off``: time the call with the
            model's mirror averaging set so (``forecaster serve --mirror-average``).
    """

    checkpoint: str
    runtimes: tuple[str, ...] = ("torch", "onnx")
    batches: tuple[int, ...] = (1, 8, 32)
    threads: tuple[int, ...] = (1, 2)
    iterations: int = 200
    warmup: int = 20
    horizon: int = 25
    paced_calls: int = 50
    pace_s: float = 0.04
    rounds: int = 5
    mirror_average: str = "model"

    def __post_init__(self) -> None:
        if self.iterations < 1 or self.warmup < 0 or self.horizon < 1:
            raise ForecasterError("bench: iterations and horizon must be >= 1, warmup >= 0")
        if self.rounds < 1:
            raise ForecasterError("bench: rounds must be >= 1")
        if self.paced_calls < 0 or not self.pace_s > 0:
            raise ForecasterError("bench: paced calls must be >= 0 and the pace > 0 s")
        if min(self.batches, default=0) < 1 or min(self.threads, default=0) < 1:
            raise ForecasterError("bench: batch sizes and thread counts must be >= 1")
        check_mirror_average(self.mirror_average, "bench")


@dataclass
class Timing:
    """One configuration's measured call times."""

    runtime: str
    threads: int
    batch: int
    ns: np.ndarray  # (iterations,) int64 call times

    def summary(self) -> dict[str, Any]:
        """The JSON row: percentiles of the call in ms, and per forecast in the batch."""
        ms = self.ns / 1e6
        percentiles = summarize(ms, digits=4, suffix="_ms", with_max=False)
        return {
            "runtime": self.runtime,
            "threads": self.threads,
            "batch": self.batch,
            "iterations": int(len(ms)),
            **percentiles,
            "mean_ms": round(float(ms.mean()), 4),
            "per_forecast_p50_ms": round(float(np.median(ms)) / self.batch, 4),
        }


def load_runtime(checkpoint: str, runtime: str, threads: int) -> Any:
    """A predictor of ``checkpoint`` on ``runtime`` with ``threads`` intra-op threads.

    Raises:
        ForecasterError: the runtime is unavailable or the model cannot be loaded.
    """
    from forecaster.model.runtime import OnnxPredictor, load_predictor
    from forecaster.model.shipped import NAMES

    if runtime == "torch":
        import torch

        torch.set_num_threads(threads)
    elif checkpoint not in NAMES and checkpoint.endswith(".pt"):
        return OnnxPredictor(_exported(checkpoint), threads, Path(checkpoint).stem)
    return load_predictor(checkpoint, runtime, threads)


@functools.cache
def _exported(checkpoint: str) -> bytes:
    """The ONNX graph of a ``.pt`` checkpoint, exported once per bench."""
    from forecaster.model.export import export_checkpoint

    return export_checkpoint(checkpoint)


def sample_windows(predictor: Any, batch: int, frames: int, seed: int = 0) -> np.ndarray:
    """(batch, frames, D) raw observed features in the predictor's representation."""
    normalizer = predictor.normalizer
    rng = np.random.default_rng(seed)
    if predictor.representation == "xyz" and predictor.layout == "h36m17":
        from forecaster.bench.soak import synthetic_motion

        clip = synthetic_motion(frames + 4 * batch, 25.0, seed).reshape(frames + 4 * batch, -1)
        return np.stack([clip[4 * row : 4 * row + frames] for row in range(batch)])
    mean = np.asarray(normalizer.mean, np.float64)
    std = np.asarray(normalizer.std, np.float64)
    return mean + 0.5 * std * rng.standard_normal((batch, frames, mean.shape[0]))


def time_calls(call: Callable[[], object], iterations: int, warmup: int) -> np.ndarray:
    """(iterations,) int64 nanoseconds of ``call()``, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        call()
    times = np.empty(iterations, np.int64)
    clock = time.perf_counter_ns
    for index in range(iterations):
        start = clock()
        call()
        times[index] = clock() - start
    return times


def time_paced(call: Callable[[], object], calls: int, pace_s: float) -> np.ndarray:
    """(calls,) int64 nanoseconds of ``call()`` started every ``pace_s`` seconds (sleeping
    in between, as a service waiting for its next frame does), after one untimed call."""
    call()
    times = np.empty(calls, np.int64)
    clock = time.perf_counter_ns
    due = time.monotonic()
    for index in range(calls):
        due += pace_s
        time.sleep(max(0.0, due - time.monotonic()))
        start = clock()
        call()
        times[index] = clock() - start
    return times


def run_model_bench(config: ModelBenchConfig, progress: Progress | None = None) -> dict[str, Any]:
    """Time every (runtime, threads, batch) configuration, interleaved.

    A shared machine's speed drifts by tens of percent over seconds, so the timed calls
    are spread over ``rounds`` rounds, each round timing every configuration in turn
    (and the paced calls of each runtime): a slow spell slows them all alike, and the
    torch / onnxruntime ratios compare like with like.

    Returns:
        ``{"checkpoint", "mirror_average" (the choice), "horizon", "runs": [row, ...],
        "skipped": {runtime: reason}, "onnx_speedup_p50": {"t1_b1": torch p50 / onnx p50,
        ...}, "paced": [row, ...]}``
        plus ``timings``, the raw :class:`Timing` list (not JSON; for the histogram).
    """
    from forecaster.model.runtime import set_mirror_average

    say = progress or (lambda line: print(f"bench: {line}", file=sys.stderr, flush=True))
    unavailable: dict[str, str] = {}
    predictors: dict[tuple[str, int], Any] = {}
    for runtime in config.runtimes:
        for threads in config.threads:
            try:
                predictor = load_runtime(config.checkpoint, runtime, threads)
                set_mirror_average(predictor, config.mirror_average)
                predictors[(runtime, threads)] = predictor
            except ForecasterError as error:
                unavailable[runtime] = str(error)
                say(f"model {runtime}: skipped: {error}")
                break
    samples: dict[tuple[str, int, int], list[np.ndarray]] = {}
    paced_samples: dict[str, list[np.ndarray]] = {}
    for round_index in range(config.rounds):
        per_round = _share(config.iterations, config.rounds, round_index)
        paced_per_round = _share(config.paced_calls, config.rounds, round_index)
        say(f"model: round {round_index + 1} of {config.rounds}")
        for (runtime, threads), predictor in predictors.items():
            _set_torch_threads(runtime, threads)
            if threads == 1 and paced_per_round:
                observed = sample_windows(predictor, 1, predictor.config.observed)
                paced_samples.setdefault(runtime, []).append(
                    time_paced(
                        lambda p=predictor, x=observed: p.predict(x, config.horizon),
                        paced_per_round,
                        config.pace_s,
                    )
                )
            for batch in config.batches:
                observed = sample_windows(predictor, batch, predictor.config.observed)
                samples.setdefault((runtime, threads, batch), []).append(
                    time_calls(
                        lambda p=predictor, x=observed: p.predict(x, config.horizon),
                        per_round,
                        config.warmup if round_index == 0 else min(config.warmup, 2),
                    )
                )
    timings = [Timing(rt, th, b, np.concatenate(ns)) for (rt, th, b), ns in samples.items()]
    for timing in timings:
        row = timing.summary()
        say(
            f"model {timing.runtime:5} {timing.threads} thread(s) batch {timing.batch:3}: "
            f"p50 {row['p50_ms']:8.3f} ms  p99 {row['p99_ms']:8.3f} ms"
        )
    paced = [Timing(rt, 1, 1, np.concatenate(ns)).summary() for rt, ns in paced_samples.items()]
    for row in paced:
        say(
            f"model {row['runtime']:5} 1 thread(s) batch   1, a call every "
            f"{config.pace_s * 1e3:.0f} ms: p50 {row['p50_ms']:8.3f} ms  "
            f"p99 {row['p99_ms']:8.3f} ms"
        )
    return {
        "checkpoint": config.checkpoint,
        "mirror_average": config.mirror_average,
        "horizon": config.horizon,
        "runs": [timing.summary() for timing in timings],
        "skipped": unavailable,
        "onnx_speedup_p50": _speedups(timings),
        "paced": paced,
        "timings": timings,
    }


def _share(total: int, parts: int, index: int) -> int:
    """Part ``index`` of ``total`` split as evenly as can be over ``parts``."""
    return total // parts + (index < total % parts)


def _set_torch_threads(runtime: str, threads: int) -> None:
    """torch's intra-op threads are per process: set them before each torch block."""
    if runtime == "torch":
        import torch

        torch.set_num_threads(threads)


def _speedups(timings: Sequence[Timing]) -> dict[str, float]:
    p50 = {(t.runtime, t.threads, t.batch): float(np.median(t.ns)) for t in timings}
    return {
        f"t{threads}_b{batch}": round(torch_ns / p50[("onnx", threads, batch)], 2)
        for (runtime, threads, batch), torch_ns in p50.items()
        if runtime == "torch" and ("onnx", threads, batch) in p50
    }
