"""forecaster replay in-process: stream ids, the schedule, several files as several streams."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
import zmq

from forecaster.data.recordings import Recording, save_frames
from forecaster.errors import ForecasterError
from forecaster.net.wire import WireLimits, decode_frame
from pipelines import replay
from tests.pipeline_harness import free_port


def _recording(frames: int, step: float, value: float) -> Recording:
    joints = np.full((frames, 17, 3), value, np.float32) + np.arange(frames)[:, None, None]
    return Recording(np.arange(frames) * step, joints.astype(np.float32), "h36m17")


def test_stream_ids() -> None:
    assert replay.stream_ids(["a/walking_1.txt.gz", "b/walking_1.npz", "x y.csv"], None) == [
        "walking_1",
        "walking_1_2",
        "x_y",
    ]
    assert replay.stream_ids(["a.npz"], ["cam0"]) == ["cam0"]
    with pytest.raises(ForecasterError, match="2 --stream ids for 1 files"):
        replay.stream_ids(["a.npz"], ["a", "b"])
    with pytest.raises(ForecasterError, match="stream id"):
        replay.stream_ids(["a.npz"], ["bad id"])


def test_schedule_speed_and_loop() -> None:
    fast, slow = _recording(3, 0.04, 0), _recording(2, 0.1, 0)
    once = list(replay.schedule([fast, slow], speed=2.0, loop=False))
    assert [(round(t, 6), i, f) for t, i, f in once] == [
        (0.0, 0, 0),
        (0.0, 1, 0),
        (0.02, 0, 1),
        (0.04, 0, 2),
        (0.05, 1, 1),
    ]
    looped = replay.schedule([fast], speed=1.0, loop=True)
    times = [round(next(looped)[0], 6) for _ in range(7)]
    assert times == [0.0, 0.04, 0.08, 0.12, 0.16, 0.2, 0.24]  # lap = span + one step


def test_several_files_become_several_streams(tmp_path: Path) -> None:
    save_frames(tmp_path / "one.npz", _recording(5, 0.04, 10.0))
    save_frames(tmp_path / "two.csv", _recording(4, 0.04, 20.0))
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.bind(endpoint)
    try:
        argv = [str(tmp_path / "one.npz"), str(tmp_path / "two.csv"), "--frames", endpoint]
        result: list[int] = []
        thread = threading.Thread(target=lambda: result.append(replay.main(argv)))
        thread.start()
        frames = []
        while sub.poll(3000) and len(frames) < 9:
            frames.append(decode_frame(sub.recv_multipart(), WireLimits()))
        thread.join(10)
    finally:
        sub.close()
        context.term()
    assert result == [0]
    by_stream = {s: [f for f in frames if f.stream == s] for s in ("one", "two")}
    assert [f.seq for f in by_stream["one"]] == [0, 1, 2, 3, 4]
    assert [float(f.joints[0, 0]) for f in by_stream["two"]] == [20.0, 21.0, 22.0, 23.0]
    times = np.array([f.t_capture for f in by_stream["one"]])
    np.testing.assert_allclose(np.diff(times), 0.04, atol=1e-6)  # the recorded spacing


def test_bad_arguments_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert replay.main([str(tmp_path / "missing.npz"), "--settle", "0"]) == 1
    assert "forecaster replay: error:" in capsys.readouterr().err
    assert replay.main([str(tmp_path / "x.npz"), "--speed", "0"]) == 1
