"""Turning a soak run's measurements into its report, summary lines and plot.

``forecaster/bench/soak.py`` measures; this module computes per-window latency percentiles
(ms), RSS figures and the pass/fail checks, and draws RSS and latency over time
(matplotlib, Agg backend, imported only when a plot is written).
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from forecaster.percentiles import summarize

if TYPE_CHECKING:
    from forecaster.bench.soak_config import SoakConfig


@dataclass
class Samples:
    """Everything a soak run measures (arrival times in s from the start of traffic)."""

    arrival: array = field(default_factory=lambda: array("d"))
    end_to_end_ms: array = field(default_factory=lambda: array("d"))
    service_ms: array = field(default_factory=lambda: array("d"))
    skipped: array = field(default_factory=lambda: array("q"))
    rss: list[tuple[float, int]] = field(default_factory=list)
    error_codes: Counter = field(default_factory=Counter)


def _percentiles(values: np.ndarray) -> dict[str, float]:
    return summarize(values) if len(values) else {}


def _windows(config: SoakConfig, samples: Samples) -> list[dict[str, Any]]:
    arrival = np.frombuffer(samples.arrival, np.float64)
    e2e = np.frombuffer(samples.end_to_end_ms, np.float64)
    service = np.frombuffer(samples.service_ms, np.float64)
    skipped = np.frombuffer(samples.skipped, np.int64)
    windows = []
    for index in range(math.ceil(config.duration_s / config.window_s)):
        lo, hi = index * config.window_s, min((index + 1) * config.window_s, config.duration_s)
        inside = (arrival >= lo) & (arrival < hi)
        windows.append(
            {
                "t_start_s": lo,
                "t_end_s": hi,
                "predictions": int(inside.sum()),
                "predictions_per_s": round(float(inside.sum()) / (hi - lo), 2),
                "skipped": int(skipped[inside].sum()),
                "end_to_end_ms": _percentiles(e2e[inside]),
                "service_ms": _percentiles(service[inside]),
            }
        )
    return windows


def _rss_summary(config: SoakConfig, rss: list[tuple[float, int]]) -> dict[str, Any]:
    values = [kb for _, kb in rss]
    first = next((i for i, (t, _) in enumerate(rss) if t >= config.warmup_s), len(rss) - 1)
    baseline = values[first]
    return {
        "first_kb": values[0],
        "baseline_kb": baseline,
        "last_kb": values[-1],
        "max_kb": max(values),
        "growth_mb": round((max(values[first:]) - baseline) / 1024, 2),
        "samples": [list(sample) for sample in rss],
    }


def build_report(config: SoakConfig, samples: Samples, extra: dict[str, Any]) -> dict[str, Any]:
    """The report of a run: totals, per-window figures, RSS, errors and checks.

    Args:
        config: the run's settings.
        samples: what was measured.
        extra: figures gathered elsewhere (service status and stats, driver counts,
            ``rejected``, ``service_exit_code``), merged into the report.
    """
    rss = _rss_summary(config, samples.rss)
    service_errors = sum(extra["service_status"].get("errors", {}).values())
    errors = {
        "service": service_errors,
        "reports": dict(samples.error_codes),
        "undecodable": extra.pop("rejected"),
    }
    predictions = len(samples.arrival)
    per_s = predictions / config.duration_s
    steady_from = min(config.warmup_s, config.duration_s / 2)  # buffers fill in the first second
    arrival = np.frombuffer(samples.arrival, np.float64)
    steady_per_s = (arrival >= steady_from).sum() / (config.duration_s - steady_from)
    checks = {
        "no_errors": bool(
            service_errors == 0 and not samples.error_codes and not errors["undecodable"]
        ),
        "rss_growth": bool(rss["growth_mb"] <= config.max_rss_growth_mb),
        "rate": bool(steady_per_s >= config.min_rate_fraction * config.streams * config.rate_hz),
        "clean_exit": extra["service_exit_code"] == 0,
    }
    return {
        "config": asdict(config),
        "predictions": predictions,
        "predictions_per_s": round(per_s, 2),
        "steady_predictions_per_s": round(float(steady_per_s), 2),
        "expected_per_s": config.streams * config.rate_hz,
        "skipped": int(np.frombuffer(samples.skipped, np.int64).sum()),
        "end_to_end_ms": _percentiles(np.frombuffer(samples.end_to_end_ms, np.float64)),
        "service_ms": _percentiles(np.frombuffer(samples.service_ms, np.float64)),
        "windows": _windows(config, samples),
        "rss": rss,
        "errors": errors,
        **extra,
        "checks": checks,
        "ok": all(checks.values()),
    }


def write_plot(report: dict[str, Any], samples: Samples, path: str) -> None:
    """Plot RSS and per-second latency percentiles over the run (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arrival = np.frombuffer(samples.arrival, np.float64)
    e2e = np.frombuffer(samples.end_to_end_ms, np.float64)
    seconds = np.floor(arrival).astype(int)
    ticks = np.unique(seconds)
    p50 = [np.percentile(e2e[seconds == s], 50) for s in ticks]
    p99 = [np.percentile(e2e[seconds == s], 99) for s in ticks]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    t_rss = [t for t, _ in report["rss"]["samples"]]
    top.plot(t_rss, [kb / 1024 for _, kb in report["rss"]["samples"]], marker="o")
    top.set_ylabel("service RSS (MiB)")
    config = report["config"]
    top.set_title(
        f"soak: {config['streams']} streams x {config['rate_hz']:g} Hz, {config['predictor']}"
    )
    bottom.plot(ticks, p50, label="p50")
    bottom.plot(ticks, p99, label="p99")
    bottom.set_ylabel("capture to arrival (ms)")
    bottom.set_xlabel("time (s)")
    bottom.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def summary_lines(report: dict[str, Any]) -> list[str]:
    """A human-readable summary of a report."""
    rss, config = report["rss"], report["config"]
    lines = [
        f"{config['streams']} streams x {config['rate_hz']:g} Hz for {config['duration_s']:g} s "
        f"({config['predictor']}): {report['predictions']} predictions, "
        f"{report['predictions_per_s']}/s ({report['steady_predictions_per_s']}/s after "
        f"warm-up) of {report['expected_per_s']:g} expected",
        f"RSS KiB first {rss['first_kb']} baseline {rss['baseline_kb']} last {rss['last_kb']} "
        f"max {rss['max_kb']} (growth {rss['growth_mb']} MiB after warm-up)",
        f"errors {report['errors']}, skipped {report['skipped']}, missed {report['missed']}",
        "window      pred/s  e2e p50/p90/p99/max ms        service p50/p99 ms",
    ]
    for w in report["windows"]:
        e2e, svc = w["end_to_end_ms"], w["service_ms"]
        lines.append(
            f"{w['t_start_s']:5.0f}-{w['t_end_s']:<5.0f} {w['predictions_per_s']:7.1f}  "
            f"{e2e.get('p50', 0):6.2f} {e2e.get('p90', 0):6.2f} {e2e.get('p99', 0):6.2f} "
            f"{e2e.get('max', 0):7.2f}    {svc.get('p50', 0):6.3f} {svc.get('p99', 0):6.3f}"
        )
    lines.append(f"checks {report['checks']}: {'PASS' if report['ok'] else 'FAIL'}")
    return lines
