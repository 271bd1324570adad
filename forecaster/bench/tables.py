"""The bench report for people: a text table, the targets, and latency histograms.

The targets are those the service is designed for (``README.md``, *Performance*); they
are reported, never asserted: figures depend on the machine and its load.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from forecaster.bench.end_to_end import E2EResult
from forecaster.bench.model_latency import Timing

ONNX_P50_MS = 3.0  # onnxruntime, 1 thread, batch 1
ONNX_SPEEDUP = 3.0  # over torch eager, same setting
ONE_STREAM_P99_MS = 10.0
OVERHEAD_P50_MS = 1.0
MANY_STREAMS_P99_MS = 40.0  # at 32 streams, with no skipped frame
RSS_MB = 500.0


def _fmt(value: Any, width: int, digits: int = 2) -> str:
    if value is None:
        return f"{'-':>{width}}"
    if isinstance(value, float):
        return f"{value:>{width}.{digits}f}"
    return f"{value!s:>{width}}"


def model_lines(model: Mapping[str, Any]) -> list[str]:
    """The model-only table."""
    lines = [f"model only: {model['checkpoint']} (horizon {model['horizon']})"]
    lines.append("runtime  threads  batch   p50 ms   p90 ms   p99 ms  per forecast ms")
    for row in model["runs"]:
        lines.append(
            f"{row['runtime']:<7} {row['threads']:>8} {row['batch']:>6} "
            f"{_fmt(row['p50_ms'], 8, 3)} {_fmt(row['p90_ms'], 8, 3)} "
            f"{_fmt(row['p99_ms'], 8, 3)} {_fmt(row['per_forecast_p50_ms'], 16, 3)}"
        )
    for row in model.get("paced", []):
        lines.append(
            f"{row['runtime']:<7} {1:>8} {1:>6} {_fmt(row['p50_ms'], 8, 3)} "
            f"{_fmt(row['p90_ms'], 8, 3)} {_fmt(row['p99_ms'], 8, 3)}  paced: a call per frame"
        )
    for runtime, reason in model["skipped"].items():
        lines.append(f"{runtime}: not measured: {reason}")
    if model["onnx_speedup_p50"]:
        pairs = ", ".join(f"{key} {value:g}x" for key, value in model["onnx_speedup_p50"].items())
        lines.append(f"onnxruntime speed-up over torch (p50): {pairs}")
    return lines


def e2e_lines(e2e: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The end-to-end table."""
    lines = ["end to end: capture -> prediction received (ms), service CPU and memory"]
    served = next(iter(e2e.values()), {})
    if "model" in served:  # as the service's status reply says, not as asked
        averaged = ", mirror-averaged" if served.get("mirror_average") else ""
        lines[0] += f"; served: {served['model']} ({served.get('runtime')}{averaged})"
    lines.append(
        "streams    p50    p90    p99    max   pred/s (of)  skipped  infer p50  overhead p50"
        "  cpu %  rss MB"
    )
    for streams, row in e2e.items():
        lines.append(
            f"{streams:>7} {_fmt(row.get('p50_ms'), 6)} {_fmt(row.get('p90_ms'), 6)} "
            f"{_fmt(row.get('p99_ms'), 6)} {_fmt(row.get('max_ms'), 6)} "
            f"{_fmt(row.get('pred_per_s'), 8, 1)} {_fmt(row.get('expected_per_s'), 4, 0)} "
            f"{_fmt(row.get('skipped'), 8)} {_fmt(row.get('inference_p50_ms'), 10, 3)} "
            f"{_fmt(row.get('overhead_p50_ms'), 13, 3)} {_fmt(row.get('cpu_pct'), 6, 1)} "
            f"{_fmt(row.get('rss_mb'), 7, 1)}"
        )
    lines.append("p50 legs (ms): replay -> service | in service (inference) | -> subscriber")
    for streams, row in e2e.items():
        lines.append(
            f"{streams:>7} {_fmt(row.get('to_service_p50_ms'), 9, 3)} | "
            f"{_fmt(row.get('service_p50_ms'), 7, 3)} ({_fmt(row.get('inference_p50_ms'), 1, 3)})"
            f" | {_fmt(row.get('to_subscriber_p50_ms'), 1, 3)}"
        )
    return lines


def targets(report: Mapping[str, Any]) -> list[tuple[str, bool | None]]:
    """Each design target with whether it was met (None: not measured here)."""
    p50 = {(r["runtime"], r["threads"], r["batch"]): r["p50_ms"] for r in _runs(report)}
    onnx, torch = p50.get(("onnx", 1, 1)), p50.get(("torch", 1, 1))
    one, many = report["e2e"].get("1"), report["e2e"].get("32")

    def check(row: Any, test: Any) -> bool | None:
        return None if row is None else bool(test(row))

    return [
        (
            f"onnxruntime 1 thread batch 1 p50 <= {ONNX_P50_MS:g} ms",
            check(onnx, lambda v: v <= ONNX_P50_MS),
        ),
        (
            f"onnxruntime >= {ONNX_SPEEDUP:g}x faster than torch eager (1 thread, batch 1)",
            None if onnx is None or torch is None else torch >= ONNX_SPEEDUP * onnx,
        ),
        (
            f"1 stream p99 <= {ONE_STREAM_P99_MS:g} ms",
            check(one, _below("p99_ms", ONE_STREAM_P99_MS)),
        ),
        (
            f"1 stream pipeline overhead p50 <= {OVERHEAD_P50_MS:g} ms",
            check(one, _below("overhead_p50_ms", OVERHEAD_P50_MS)),
        ),
        ("32 streams: no skipped frame", check(many, lambda row: row["skipped"] == 0)),
        (
            f"32 streams p99 <= {MANY_STREAMS_P99_MS:g} ms",
            check(many, _below("p99_ms", MANY_STREAMS_P99_MS)),
        ),
        (f"32 streams RSS <= {RSS_MB:g} MB", check(many, _below("rss_mb", RSS_MB))),
    ]


def _below(key: str, limit: float) -> Any:
    return lambda row: row.get(key) is not None and row[key] <= limit


def transport_lines(transport: Mapping[str, Any]) -> list[str]:
    """The floor under the end-to-end overhead (``forecaster/bench/transport.py``)."""
    return [
        "transport floor: the same two ZeroMQ hops, bare (blocking receivers, no msgpack)",
        f"  send -> arrival p50 {_fmt(transport.get('p50_ms'), 1, 3)} ms "
        f"(hop 1 {_fmt(transport.get('hop1_p50_ms'), 1, 3)}, "
        f"hop 2 {_fmt(transport.get('hop2_p50_ms'), 1, 3)}), "
        f"p99 {_fmt(transport.get('p99_ms'), 1, 3)} ms over {transport.get('messages')} messages"
        f"{f', {lost} lost' if (lost := transport.get('lost')) else ''}",
    ]


def _runs(report: Mapping[str, Any]) -> list[dict[str, Any]]:
    return report["model"]["runs"] if report.get("model") else []


def table_lines(report: Mapping[str, Any]) -> list[str]:
    """The whole report as text."""
    m = report["machine"]
    lines = [f"machine: {m['cores']} cores, {m['cpu']}, load average {m['load_avg_1m']}"]
    if report.get("model"):
        lines += ["", *model_lines(report["model"])]
    if report.get("transport"):
        lines += ["", *transport_lines(report["transport"])]
    if report["e2e"]:
        lines += ["", *e2e_lines(report["e2e"])]
    lines += ["", "targets (reported, not asserted):"]
    marks = {True: "met", False: "MISSED", None: "not measured"}
    lines += [f"  {marks[met]:<12} {name}" for name, met in targets(report)]
    return lines


def write_histograms(
    path: str | Path, timings: Sequence[Timing], results: Mapping[str, E2EResult]
) -> None:
    """Latency histograms: the model call at batch 1 per runtime and thread count, and
    capture-to-arrival per stream count (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.5))
    for timing in timings:
        if timing.batch == 1:
            label = f"{timing.runtime}, {timing.threads} thread(s)"
            left.hist(timing.ns / 1e6, bins=60, histtype="step", label=label)
    left.set(title="model call, batch 1", xlabel="ms", ylabel="calls")
    for streams, result in results.items():
        if len(result.latencies_ms):
            right.hist(result.latencies_ms, bins=60, histtype="step", label=f"{streams} streams")
    right.set(title="end to end: capture -> prediction received", xlabel="ms", ylabel="predictions")
    for axes in (left, right):
        if axes.get_legend_handles_labels()[0]:
            axes.legend()
        else:
            axes.text(0.5, 0.5, "not measured", ha="center", transform=axes.transAxes)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
