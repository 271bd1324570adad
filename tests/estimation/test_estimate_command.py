"""``forecaster estimate`` end to end: photograph sequence -> real ``serve`` -> predictions,
the overlay video, and one clear line for each bad source."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from forecaster.bench.estimator import write_sequence
from forecaster.net.client import PredictionSubscriber
from forecaster.net.wire import FRAME, PRED, Frame, Prediction
from tests.pipeline_harness import REPO, endpoint_args, ipc_endpoints, running_service

CONFIG = {"silence_timeout_s": 5.0, "poll_interval_s": 0.02, "interpolate_gap_s": 0.25}
PROCESS_TIMEOUT_S = 120
FRAMES = 40  # 8 s at FPS: well over the 1 s the service needs before its first prediction
# slow enough that a busy machine still estimates every frame in time (late ones are dropped
# to stay live, by design); the service resamples the stream to its 25 Hz
FPS = "5"


def _estimate(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "forecaster.cli", "estimate", *args]
    return subprocess.run(
        command, cwd=REPO, capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S, env=env
    )


def _drain(subscriber: PredictionSubscriber) -> list:
    got, message = [], subscriber.receive(2.0)
    while message is not None:
        got.append(message)
        message = subscriber.receive(0.5)
    return got


def test_image_sequence_yields_predictions_and_an_overlay_video(
    astronaut: Path, tmp_path: Path
) -> None:
    import cv2

    frames = write_sequence(astronaut, tmp_path / "frames", FRAMES)
    endpoints = ipc_endpoints(tmp_path)
    video = tmp_path / "overlay.mp4"
    with (
        running_service(tmp_path / "serve", endpoints, CONFIG),
        PredictionSubscriber(
            endpoints["predictions"], streams=["cam7"], kinds=(PRED, FRAME)
        ) as subscriber,
    ):
        args = ["--images", str(frames), "--fps", FPS, "--stream", "cam7", "--render", str(video)]
        result = _estimate(*args, *endpoint_args(endpoints))
        assert result.returncode == 0, result.stderr
        received = _drain(subscriber)
    echoed = [m for m in received if isinstance(m, Frame)]
    predictions = [m for m in received if isinstance(m, Prediction)]
    summary = re.search(
        r"(\d+) frames, (\d+) published.*p50 [\d.]+ ms, p99 [\d.]+ ms", result.stderr
    )
    assert summary, result.stderr
    published = int(summary.group(2))
    assert published >= FRAMES // 2 and len(echoed) == published  # every one accepted
    assert predictions, f"no predictions; estimate said: {result.stderr}"
    assert all(p.stream == "cam7" and p.layout == "h36m17" for p in predictions)
    joints = np.stack([f.joints for f in echoed])
    assert np.all(np.isfinite(joints)) and np.all(joints[:, 10, 1] > joints[:, 0, 1])  # head up
    capture = cv2.VideoCapture(str(video))
    written, first = 0, None
    while True:
        ok, image = capture.read()
        if not ok:
            break
        first = image if first is None else first
        written += 1
    capture.release()
    assert written == int(summary.group(1))
    original = cv2.imread(str(sorted(frames.iterdir())[0]))
    assert first.shape == original.shape
    assert np.abs(first.astype(int) - original).max() > 100  # the skeleton is drawn on it


@pytest.mark.parametrize(
    ("source", "expected"),
    [
        (["--camera", "97"], "cannot open camera 97"),
        (["--video", "{tmp}/broken.mp4"], "video {tmp}/broken.mp4"),
        (["--video", "{tmp}/none.mp4"], "no such video file"),
        (["--images", "{tmp}/empty"], "no images"),
    ],
)
def test_bad_source_ends_in_one_line(
    estimator: Path, tmp_path: Path, source: list[str], expected: str
) -> None:
    (tmp_path / "broken.mp4").write_bytes(os.urandom(4096))
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("not an image")
    args = [part.format(tmp=tmp_path) for part in source]
    result = _estimate(*args, "--settle", "0", *endpoint_args(ipc_endpoints(tmp_path)))
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and len(lines) == 1, result.stderr
    assert lines[0].startswith("forecaster estimate: error: ")
    assert expected.format(tmp=tmp_path) in lines[0]


def test_missing_estimator_environment_ends_in_one_line(tmp_path: Path) -> None:
    env = {**os.environ, "FORECASTER_ESTIMATOR_PYTHON": str(tmp_path / "no" / "python")}
    result = _estimate("--images", str(tmp_path), "--settle", "0", env=env)
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1 and len(lines) == 1, result.stderr
    assert "pose estimator's environment is missing" in lines[0]


def test_video_is_estimated_frame_by_frame(astronaut: Path, tmp_path: Path) -> None:
    import cv2

    from forecaster.viz.video import VideoWriter

    frames = write_sequence(astronaut, tmp_path / "frames", 12)
    with VideoWriter(tmp_path / "clip.mp4", fps=50.0) as video:
        for path in sorted(frames.iterdir()):
            video.write(cv2.imread(str(path)))
    # no service: the publisher drops the frames (ZMQ_IMMEDIATE), the estimate runs all the same
    result = _estimate(
        "--video", str(video.path), "--settle", "0", "--frames", "ipc:///nonexistent"
    )
    assert result.returncode == 0, result.stderr
    assert f"video {video.path} at 50 fps" in result.stdout
    summary = re.search(
        r"(\d+) frames, (\d+) published, 0 without a person, (\d+) skipped", result.stderr
    )
    assert summary, result.stderr
    estimated, published, skipped = (int(g) for g in summary.groups())
    assert estimated == published and estimated + skipped == 12
