"""``forecaster render`` and ``forecaster listen --render``: readable videos and PNGs."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from forecaster.data.recordings import (
    Recording,
    load_predictions,
    save_frames,
    save_predictions,
)
from forecaster.data.skeleton import forward_kinematics, layout_joints
from forecaster.errors import ForecasterError
from forecaster.net.wire import Prediction
from forecaster.reports import evaluate
from forecaster.viz import render
from forecaster.viz import render_command as render_cli
from pipelines import listen
from tests.pipeline_harness import clients, running_service, tcp_endpoints

HORIZON = 25


def walk(frames: int = 60, layout: str = "h36m17") -> np.ndarray:
    """(frames, J, 3) mm: forward kinematics of a smooth swing of the limbs."""
    expmap = np.zeros((frames, 99))
    phase = np.linspace(0, 4 * np.pi, frames)
    expmap[:, 6] = 0.5 * np.sin(phase)  # right hip
    expmap[:, 21] = -0.5 * np.sin(phase)  # left hip
    expmap[:, 78] = 0.6 * np.cos(phase)  # an arm
    return forward_kinematics(expmap)[:, list(layout_joints(layout))].astype(np.float32)


def predictions(frames: np.ndarray, count: int, overrides: dict | None = None) -> list[Prediction]:
    out = []
    for n in range(count):
        controls = {"action": "walking", "transition_frames": 5, "overrides": overrides or {},
                    "revision": 1}  # fmt: skip
        future = frames[n + 1 : n + 1 + HORIZON]
        out.append(Prediction("cam0", n, n, n * 0.04, 0.0, 0.0, 25.0, "test", controls, 0, future))
    return out


def video_frames(path) -> tuple[int, tuple[int, int]]:
    """Frames read back with OpenCV (counted by decoding), and the frame size."""
    capture = cv2.VideoCapture(str(path))
    count, size = 0, (0, 0)
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                return count, size
            count, size = count + 1, image.shape[:2]
    finally:
        capture.release()


def test_a_frame_recording_renders_to_video_and_strip(tmp_path):
    poses = walk(60)
    source = tmp_path / "frames.npz"
    save_frames(source, Recording(np.arange(60) * 0.04, poses, "h36m17"))
    assert render_cli.main([str(source), "--out", str(tmp_path / "f.mp4"), "--count", "30"]) == 0
    assert video_frames(tmp_path / "f.mp4") == (30, (480, 640))
    assert render_cli.main([str(source), "--out", str(tmp_path / "f.png"), "--step", "5"]) == 0
    image = cv2.imread(str(tmp_path / "f.png"))
    assert image is not None and image.shape[1] > 3 * image.shape[0]  # a row of 12 poses


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_a_prediction_recording_renders_with_and_without_frames(tmp_path, suffix):
    poses = walk(60)
    save_frames(tmp_path / "frames.npz", Recording(np.arange(60) * 0.04, poses, "h36m17"))
    source = tmp_path / f"pred{suffix}"
    save_predictions(source, predictions(poses, 20, {"right_arm": "phoning"}))
    loaded = load_predictions(source)
    assert loaded.joints.shape == (20, HORIZON, 17, 3)
    np.testing.assert_allclose(loaded.joints[3], poses[4 : 4 + HORIZON], atol=1e-3)
    assert list(loaded.input_seq) == list(range(20))
    alone, beside = tmp_path / "alone.mp4", tmp_path / "beside.mp4"
    assert render_cli.main([str(source), "--out", str(alone)]) == 0
    frames = ["--frames", str(tmp_path / "frames.npz")]
    assert render_cli.main([str(source), "--out", str(beside), *frames]) == 0
    assert video_frames(alone)[0] == video_frames(beside)[0] == 20
    strip = tmp_path / "one.png"
    assert render_cli.main([str(source), "--out", str(strip), "--index", "12", *frames]) == 0
    assert cv2.imread(str(strip)) is not None


def test_evaluate_predictions_render_per_action(tmp_path):
    rng = np.random.RandomState(0)
    expmap = rng.uniform(-0.2, 0.2, size=(8, HORIZON, 99))
    saved = tmp_path / "eval.npz"
    np.savez(saved, walking=expmap, walking__index=np.arange(8) + 100,
             walking__subaction=np.ones(8, int), eating=expmap,
             eating__index=np.arange(8) + 50, eating__subaction=np.ones(8, int))  # fmt: skip
    assert render_cli.detect_kind(saved) == "evaluation"
    assert render_cli.main([str(saved), "--out", str(tmp_path / "e.png")]) == 0
    sheet = cv2.imread(str(tmp_path / "e.png"))
    assert sheet is not None and sheet.shape[0] > 400  # two strips, one above the other
    out = tmp_path / "e.mp4"
    assert render_cli.main([str(saved), "--out", str(out), "--actions", "eating"]) == 0
    assert video_frames(out)[0] == HORIZON


def test_saved_evaluate_predictions_render_with_observed_frames(tmp_path, data_dir):
    saved = tmp_path / "eval.npz"
    argv = ["--data-dir", str(data_dir), "--actions", "walking", "--save-predictions", str(saved)]
    assert evaluate.main(argv) == 0
    out = tmp_path / "e.mp4"
    args = [str(saved), "--out", str(out), "--data-dir", str(data_dir), "--observed", "10"]
    assert render_cli.main([*args, "--subject", "S11", "--window", "3"]) == 0
    assert video_frames(out)[0] == 10 + HORIZON


def test_control_strip_colours_transition_and_controlled_chain(tmp_path):
    poses = walk(40)
    image = render_cli.render_control_strip(
        poses[:10], poses[10:35], 8, "right_arm", tmp_path / "fig.png", title="right arm"
    )
    assert (tmp_path / "fig.png").is_file()
    colours = {tuple(int(v) for v in px) for px in image.reshape(-1, 3)}
    for colour in (render.OBSERVED, render.TRANSITION, render.PREDICTED, render.HIGHLIGHT):
        assert colour in colours
    arrays = tmp_path / "control.npz"
    np.savez(arrays, observed=poses[:10], predicted=poses[10:35], n_transition=8,
             highlight="left_leg", title="from arrays")  # fmt: skip
    assert render_cli.detect_kind(arrays) == "control"
    assert render_cli.main([str(arrays), "--out", str(tmp_path / "c.png")]) == 0
    assert cv2.imread(str(tmp_path / "c.png")) is not None
    assert render_cli.main([str(arrays), "--out", str(tmp_path / "c.mp4")]) == 1


def test_bad_inputs_fail_with_a_message(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    np.savez(junk, something=np.zeros(3))
    with pytest.raises(ForecasterError, match="neither a recording"):
        render_cli.detect_kind(junk)
    assert render_cli.main([str(junk), "--out", str(tmp_path / "x.png")]) == 1
    assert render_cli.main([str(junk), "--out", str(tmp_path / "x.gif")]) == 1
    assert render_cli.main([str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.png")]) == 1
    assert "forecaster render: error:" in capsys.readouterr().err


@pytest.mark.slow
def test_listen_renders_a_live_stream(tmp_path):
    endpoints = tcp_endpoints()
    out = tmp_path / "live.mp4"
    poses = walk(100)
    argv = ["--render", str(out), "--stream", "cam0", "--duration", "30", "--count", "10"]
    argv += ["--predictions", endpoints["predictions"]]
    codes: list[int] = []
    with running_service(tmp_path, endpoints, {}) as _, clients(endpoints, ["cam0"]) as bundle:
        thread = threading.Thread(target=lambda: codes.append(listen.main(argv)), daemon=True)
        thread.start()
        time.sleep(1.0)  # the listener's subscription settles
        start = time.time()
        for k, pose in enumerate(poses):
            bundle.publisher.publish("cam0", pose, start + 0.04 * k)
            time.sleep(0.04)
        thread.join(30)
    assert codes == [0]
    count, size = video_frames(out)
    assert count >= 10 and size == (480, 640)
