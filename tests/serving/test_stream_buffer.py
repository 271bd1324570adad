"""The per-stream buffer: pass-through at 25 Hz, resampling, gaps, and rejected frames."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forecaster.net.wire import WireError
from forecaster.serving.settings import StreamConfig
from forecaster.serving.stream_buffer import Gap, StreamBuffer

CONFIG = StreamConfig()
VELOCITY = np.linspace(-300.0, 300.0, 51).reshape(17, 3)  # mm/s, a different one per value


def linear(t: float) -> np.ndarray:
    """A pose moving at constant velocity: exact under linear interpolation."""
    return (100.0 + VELOCITY * t).astype(np.float32)


def feed(buffer: StreamBuffer, times: np.ndarray) -> list[Gap]:
    return [buffer.push(seq, float(t), linear(float(t))) for seq, t in enumerate(times)]


def expected_window(t_newest: float) -> np.ndarray:
    instants = t_newest - np.arange(24, -1, -1) / 25.0
    return np.stack([100.0 + VELOCITY * t for t in instants])


def test_input_at_the_model_rate_passes_through_unchanged() -> None:
    buffer = StreamBuffer(CONFIG)
    frames = np.random.default_rng(1).normal(size=(40, 17, 3)).astype(np.float32)
    t0 = 1.7e9  # epoch seconds: float64 rounding must not matter
    for seq, frame in enumerate(frames):
        assert buffer.fill == min(seq, 25)
        buffer.push(seq, t0 + seq * 0.04, frame)
    assert buffer.full
    np.testing.assert_array_equal(buffer.window(), frames[-25:])
    assert buffer.input_rate_hz == pytest.approx(25.0)


def test_buffer_fills_after_25_frames() -> None:
    buffer = StreamBuffer(CONFIG)
    feed(buffer, np.arange(24) * 0.04)
    assert buffer.fill == 24 and not buffer.full
    with pytest.raises(ValueError):
        buffer.window()
    feed_more = buffer.push(24, 24 * 0.04, linear(0.96))
    assert feed_more is Gap.NONE and buffer.full


@pytest.mark.parametrize("rate", [30.0, 50.0, 60.0, 20.0])
def test_other_rates_are_resampled(rate: float) -> None:
    buffer = StreamBuffer(CONFIG)
    times = 5.0 + np.arange(int(2.5 * rate)) / rate
    feed(buffer, times)
    np.testing.assert_allclose(buffer.window(), expected_window(times[-1]), atol=1e-3)
    assert buffer.input_rate_hz == pytest.approx(rate, rel=1e-6)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-0.012, 0.012), min_size=60, max_size=60))
def test_jittered_input_is_resampled_by_capture_time(jitter: list[float]) -> None:
    buffer = StreamBuffer(CONFIG)
    times = 2.0 + np.arange(60) / 30.0 + np.asarray(jitter)  # 30 Hz, +-12 ms: still ordered
    feed(buffer, times)
    # instants within time_tolerance_s of a frame take it as is: off by <= speed * tolerance
    atol = np.abs(VELOCITY).max() * CONFIG.time_tolerance_s + 1e-3
    np.testing.assert_allclose(buffer.window(), expected_window(times[-1]), atol=atol)


def test_short_gap_is_interpolated() -> None:
    buffer = StreamBuffer(CONFIG)
    times = np.concatenate([np.arange(20) * 0.04, 0.76 + 0.16 + np.arange(10) * 0.04])
    gaps = feed(buffer, times)
    assert gaps.count(Gap.INTERPOLATED) == 1 and Gap.HELD not in gaps
    np.testing.assert_allclose(buffer.window(), expected_window(times[-1]), atol=1e-3)


def test_medium_gap_holds_the_last_pose() -> None:
    buffer = StreamBuffer(CONFIG)
    feed(buffer, np.arange(30) * 0.04)
    last = linear(29 * 0.04)
    t_new = 29 * 0.04 + 0.4  # above interpolate_gap_s (0.2), below reset_gap_s (0.5)
    assert buffer.push(30, t_new, linear(t_new)) is Gap.HELD
    window = buffer.window()
    np.testing.assert_array_equal(window[-2], last)  # held until one period before
    np.testing.assert_array_equal(window[-1], linear(t_new))
    np.testing.assert_allclose(window[-10], last)


def test_long_gap_resets_the_buffer() -> None:
    buffer = StreamBuffer(CONFIG)
    feed(buffer, np.arange(30) * 0.04)
    assert buffer.push(30, 30 * 0.04 + 0.6, linear(0.0)) is Gap.RESET
    assert buffer.fill == 1


def test_publisher_restart_resets_the_buffer() -> None:
    buffer = StreamBuffer(CONFIG)
    feed(buffer, np.arange(30) * 0.04)
    buffer.check(0, 30 * 0.04)  # a lower seq with a later time is accepted ...
    assert buffer.push(0, 30 * 0.04, linear(0.0)) is Gap.RESET  # ... and restarts
    assert buffer.fill == 1 and buffer.last_seq == 0


def test_rejected_frames_change_nothing() -> None:
    buffer = StreamBuffer(CONFIG)
    feed(buffer, np.arange(30) * 0.04)
    before = buffer.window().copy()
    for seq, t, code in [
        (29, 2.0, "duplicate_seq"),
        (30, 29 * 0.04, "duplicate_time"),
        (30, 1.0, "non_monotonic_time"),
    ]:
        with pytest.raises(WireError) as caught:
            buffer.check(seq, t)
        assert caught.value.code == code
    np.testing.assert_array_equal(buffer.window(), before)
    assert buffer.last_seq == 29


def test_history_stays_bounded() -> None:
    buffer = StreamBuffer(CONFIG)
    feed(buffer, np.arange(2000) / 100.0)  # 100 Hz for 20 s
    assert len(buffer._history) <= 100 + 2


def test_single_frame_buffer() -> None:
    buffer = StreamBuffer(dataclasses.replace(CONFIG, buffer_frames=1))
    buffer.push(0, 0.0, linear(0.0))
    np.testing.assert_array_equal(buffer.window(), linear(0.0)[None])


def test_history_arrays_match_a_deque_through_compaction_growth_and_reshape():
    from collections import deque

    from forecaster.serving.stream_buffer import _History

    rng = np.random.default_rng(5)
    history, model = _History(4), deque()
    for step in range(400):
        if model and rng.random() < 0.3 + 0.4 * (step > 200):  # later: drop faster than add
            history.popleft()
            model.popleft()
        else:
            frame = rng.normal(size=(17, 3)).astype(np.float32)
            history.append(float(step), frame)
            model.append((float(step), frame))
        assert len(history) == len(model)
        if model:
            assert history.time(0) == model[0][0] and history.time(-1) == model[-1][0]
            np.testing.assert_array_equal(history.times, [t for t, _ in model])
            np.testing.assert_array_equal(history.frames, np.stack([f for _, f in model]))
    history.append(1e4, np.zeros((22, 3), np.float32))  # another joint count starts afresh
    assert len(history) == 1 and history.frames.shape == (1, 22, 3)
