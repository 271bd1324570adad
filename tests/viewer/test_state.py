"""The viewer's per-stream state: latest only, bounded windows, counts and summaries."""

from __future__ import annotations

import numpy as np

from forecaster.net.wire import ErrorReport, Frame, Prediction
from forecaster.viewer.state import StreamTable, ViewerConfig

JOINTS = 17


def prediction(stream: str, seq: int, t: float, revision: int = 0, skipped: int = 0) -> Prediction:
    joints = np.full((25, JOINTS, 3), float(seq), np.float32)
    controls = {"action": None, "transition_frames": 0, "overrides": {}, "revision": revision}
    return Prediction(
        stream, seq, seq, t, t + 0.001, t + 0.003, 25.0, "test", controls, skipped, joints
    )


def frame(stream: str, seq: int, t: float) -> Frame:
    return Frame(stream, seq, t, np.full((JOINTS, 3), seq + 0.04, np.float32))


def test_only_the_latest_messages_are_kept_and_windows_are_bounded() -> None:
    table = StreamTable(ViewerConfig(stats_window=50))
    for seq in range(1000):
        table.observe(frame("cam0", seq, seq * 0.04), seq * 0.04 + 0.01, seq * 0.04)
        table.observe(prediction("cam0", seq, seq * 0.04), seq * 0.04 + 0.01, seq * 0.04)
    state = table._streams["cam0"]
    assert state.prediction.seq == 999 and state.frame.seq == 999
    assert len(state.arrivals) == len(state.service_ms) == len(state.end_to_end_ms) == 50
    assert table.version("cam0") == 2000
    detail = table.detail("cam0", 999 * 0.04)
    assert detail["prediction"]["seq"] == 999 and len(detail["prediction"]["joints"]) == 25 * 51
    assert detail["frame"]["joints"][:2] == [999.0, 999.0]  # rounded to 0.1 mm


def test_summary_reports_rate_latency_skipped_missed_and_controls() -> None:
    table = StreamTable(ViewerConfig(rate_window_s=2.0))
    for seq in [*range(0, 50), *range(52, 100)]:  # two predictions lost on the way
        t = seq * 0.04
        table.observe(prediction("cam0", seq, t, revision=3, skipped=1), t + 0.010, t)
    (summary,) = table.summaries(now=99 * 0.04 + 0.001)
    assert summary["stream"] == "cam0" and summary["missed"] == 2
    assert summary["rate_hz"] == 24.0  # 50-99 arrived in the last 2 s, less 52 and 53
    assert summary["skipped"] == 98 and summary["predictions"] == 98
    assert summary["service_ms"]["p50"] == 2.0 and summary["end_to_end_ms"]["p99"] == 10.0
    assert summary["revision"] == 3 and summary["controls"]["overrides"] == {}


def test_a_restarted_stream_is_not_counted_as_lost() -> None:
    table = StreamTable(ViewerConfig())
    for seq in (10, 11, 0, 1):  # the service restarted: its seq starts again at 0
        table.observe(prediction("cam0", seq, 1.0 + seq), 2.0 + seq, 1.0 + seq)
    assert table.summaries(20.0)[0]["missed"] == 0


def test_streams_beyond_the_limit_are_ignored_and_silent_ones_forgotten() -> None:
    table = StreamTable(ViewerConfig(max_streams=3, forget_after_s=10.0))
    for index in range(5):
        table.observe(frame(f"cam{index}", 0, 0.0), 0.0, now=float(index))
    assert [s["stream"] for s in table.summaries(5.0)] == ["cam0", "cam1", "cam2"]
    assert table.ignored == 2
    assert table.forget_silent(now=10.5) == ["cam0"]
    assert table.feed_summary(now=12.0)["streams"] == 2


def test_error_reports_and_gaps_show_in_the_summary() -> None:
    table = StreamTable(ViewerConfig())
    assert table.feed_summary(0.0)["silent_s"] is None
    report = ErrorReport("cam0", "non_finite", "joint positions contain NaN", 1.0, 4)
    table.observe(report, 1.0, 1.0)
    (summary,) = table.summaries(now=4.5)
    assert summary["error"] == "non_finite: joint positions contain NaN"
    assert summary["age_s"] == 3.5 and summary["rate_hz"] == 0.0
    assert table.feed_summary(4.5)["silent_s"] == 3.5
    assert table.horizon("cam0") is None and table.horizon(None) is None
