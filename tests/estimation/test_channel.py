"""The worker's pipe protocol, and the worker's pace arithmetic (no estimator needed)."""

from __future__ import annotations

import io

import numpy as np
import pytest

from forecaster.estimation import channel, worker


def test_message_round_trip() -> None:
    buffer = io.BytesIO()
    world = np.arange(132, dtype=np.float32).reshape(33, 4)
    image = np.full((4, 5, 3), 7, np.uint8)
    channel.write_message(buffer, {"kind": "pose", "index": 3}, world=world, image=image)
    channel.write_message(buffer, {"kind": "end", "frames": 1, "skipped": 0})
    buffer.seek(0)
    header, arrays = channel.read_message(buffer)
    assert header == {"kind": "pose", "index": 3}
    np.testing.assert_array_equal(arrays["world"], world)
    np.testing.assert_array_equal(arrays["image"], image)
    assert channel.read_message(buffer)[0]["kind"] == "end"
    with pytest.raises(channel.ChannelClosed):
        channel.read_message(buffer)


def test_truncated_message_is_closed() -> None:
    buffer = io.BytesIO()
    channel.write_message(buffer, {"kind": "pose"}, world=np.zeros((33, 4), np.float32))
    cut = io.BytesIO(buffer.getvalue()[:-10])
    with pytest.raises(channel.ChannelClosed):
        channel.read_message(cut)


class _Frames(worker._Source):
    """Three numbered frames."""

    fps = 100.0

    def __init__(self) -> None:
        self.next = 0

    def read(self):
        self.next += 1
        return self.next if self.next <= 3 else None

    def rewind(self) -> bool:
        self.next = 0
        return True


def test_capture_times_are_the_frames_due_times_and_laps_continue() -> None:
    counts = {"skipped": 0}
    out = []
    for index, t_capture, frame in worker.paced(_Frames(), loop=True, counts=counts):
        out.append((index, t_capture, frame))
        if len(out) + counts["skipped"] >= 7:
            break
    times = np.array([t for _, t, _ in out])
    assert np.all(np.diff(times) > 0)
    # every capture time is the start plus a whole number of periods: a lap is 3 periods
    steps = (times - times[0]) * 100.0
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-3)  # float64 of ~1.8e9 s
    assert {frame for _, _, frame in out} <= {1, 2, 3}
