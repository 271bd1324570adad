"""The model in the service: controls -> one batched call, the canonical frame
(equivariance, Kabsch, canonical input), and ``forecaster serve --predictor model``."""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from forecaster.control.stream_controls import Controls
from forecaster.data.canonical_frame import CanonicalFrame, Template, fit_rotation
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError
from forecaster.model.control_inputs import row_control_inputs, transition_ramp
from forecaster.model.runtime import TorchPredictor
from forecaster.net.wire import Prediction
from forecaster.serving.model_predictor import ModelStreamPredictor
from forecaster.serving.predictors import make_stream_predictor
from tests.pipeline_harness import clients, running_service, send_and_wait, tcp_endpoints
from tests.tiny_model import save_tiny_checkpoint, synthetic_frames, tiny_predictor

ROWS = [
    Controls(),
    Controls(action="walking", transition_frames=10),
    Controls(action="sitting", transition_frames=0, overrides=(("right_arm", "eating"),)),
]


def random_rotations(count: int, seed: int) -> np.ndarray:
    """(count, 3, 3) random proper rotations."""
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((count, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def test_controls_become_per_row_blends():
    inputs = row_control_inputs(ROWS, CHAIN_NAMES, 25)
    assert inputs.blend.shape == (3, 5, 25) and (inputs.actions == -1).all()
    assert (inputs.blend[0] == 0).all() and (inputs.target_actions[0] == -1).all()
    np.testing.assert_allclose(inputs.blend[1], np.tile(transition_ramp(10, 25), (5, 1)))
    assert (inputs.blend[2] == 1).all()
    assert inputs.target_actions[2].tolist() == [9, 9, 1, 9, 9]  # sitting, eating on the arm
    assert row_control_inputs([Controls()] * 2, CHAIN_NAMES, 25).blend is None


def test_fit_rotation_recovers_rigid_rotations_and_never_reflects():
    template = Template.from_normalizer(tiny_predictor().normalizer, "h36m17")
    pose = template.positions
    rotations = random_rotations(6, 0)
    bodies = np.einsum("kj,bij->bki", pose, rotations)  # pose @ R^T: rotated poses
    fitted = fit_rotation(bodies, template)
    np.testing.assert_allclose(
        np.einsum("bki,bij->bkj", bodies, fitted), pose[None].repeat(6, 0), atol=1e-9
    )
    mirrored = fit_rotation(pose[None] * [-1, 1, 1], template)
    assert np.linalg.det(mirrored[0]) == pytest.approx(1.0)
    np.testing.assert_array_equal(fit_rotation(np.zeros((1, 17, 3)), template)[0], np.eye(3))
    # the root, constant in training, weighs most
    assert template.weights[0] == template.weights.max() == 1.0 and (template.weights > 0).all()


def test_predictions_move_with_a_rigid_motion_of_the_input():
    predictor = ModelStreamPredictor(tiny_predictor(), "h36m17")
    observed = synthetic_frames(3, 25, seed=4) + np.array([0.0, 0.0, 900.0] * 17)
    rotations, shifts = random_rotations(3, 1), np.random.default_rng(2).uniform(-3e3, 3e3, (3, 3))

    def move(frames: np.ndarray) -> np.ndarray:
        joints = frames.reshape(3, frames.shape[1], 17, 3)
        moved = np.einsum("btji,bki->btjk", joints, rotations) + shifts[:, None, None]
        return moved.reshape(frames.shape)

    plain = predictor.predict(observed.astype(np.float32), 25, ROWS)
    moved = predictor.predict(move(observed).astype(np.float32), 25, ROWS)
    np.testing.assert_allclose(moved, move(plain.astype(np.float64)), atol=0.05)  # mm
    assert plain.shape == (3, 25, 51) and plain.dtype == np.float32


def test_one_model_call_per_tick_for_every_row():
    calls = []
    inner = tiny_predictor()
    original = inner.predict

    def spy(observed, horizon, *args):
        calls.append(observed.shape[0])
        return original(observed, horizon, *args)

    inner.predict = spy
    ModelStreamPredictor(inner, "h36m17").predict(
        synthetic_frames(3, 25).astype(np.float32), 25, ROWS
    )
    assert calls == [3]


def test_the_service_mirror_averages_a_model_when_asked(tmp_path):
    from forecaster.model.runtime import load_predictor, set_mirror_average

    checkpoint = str(save_tiny_checkpoint(tmp_path / "served.pt"))
    observed = (synthetic_frames(3, 25, seed=5) + 500.0).astype(np.float32)
    served = {
        choice: make_stream_predictor("model", checkpoint, "onnx", "h36m17", choice)
        for choice in ("model", "on", "off")
    }
    assert [served[c].mirror_average for c in ("model", "on", "off")] == [False, True, False]
    reference = load_predictor(checkpoint, "onnx")
    set_mirror_average(reference, "on")  # forecaster evaluate --mirror-average on
    on = served["on"].predict(observed, 25, ROWS)
    expected = ModelStreamPredictor(reference, "h36m17").predict(observed, 25, ROWS)
    np.testing.assert_allclose(on, expected, atol=1e-4)
    off = served["off"].predict(observed, 25, ROWS)
    np.testing.assert_array_equal(off, served["model"].predict(observed, 25, ROWS))
    assert np.abs(on - off).max() > 0.01  # mm: the tiny model is not mirror-symmetric
    # a model shipped mirror-averaged (as the benchmark is): "model" keeps it, "off" drops it
    shipped_on = str(save_tiny_checkpoint(tmp_path / "mirrored.pt", mirror_average=True))
    kept = make_stream_predictor("model", shipped_on, "onnx", "h36m17")
    dropped = make_stream_predictor("model", shipped_on, "onnx", "h36m17", "off")
    assert kept.mirror_average and not dropped.mirror_average
    as_shipped, plain = load_predictor(shipped_on, "onnx"), load_predictor(shipped_on, "onnx")
    assert as_shipped.config.mirror_average
    set_mirror_average(plain, "off")
    kept_forecast = kept.predict(observed, 25, ROWS)
    np.testing.assert_allclose(
        kept_forecast, ModelStreamPredictor(as_shipped, "h36m17").predict(observed, 25, ROWS),
        atol=1e-4,
    )  # fmt: skip
    dropped_forecast = dropped.predict(observed, 25, ROWS)
    np.testing.assert_allclose(
        dropped_forecast, ModelStreamPredictor(plain, "h36m17").predict(observed, 25, ROWS),
        atol=1e-4,
    )  # fmt: skip
    assert np.abs(kept_forecast - dropped_forecast).max() > 0.01
    with pytest.raises(ForecasterError, match="not a baseline"):
        make_stream_predictor("zero-velocity", None, "onnx", "h36m17", "on")
    with pytest.raises(ForecasterError, match="model, on or off"):
        make_stream_predictor("model", checkpoint, "onnx", "h36m17", "yes")


def test_the_model_must_fit_the_service_layout():
    with pytest.raises(ForecasterError, match="h36m32"):
        ModelStreamPredictor(tiny_predictor(), "h36m32")
    with pytest.raises(ForecasterError, match="not found"):
        make_stream_predictor("model", "/nonexistent.onnx", "onnx", "h36m17")


def test_canonicalisation_barely_changes_the_error_on_canonical_h36m(trained_checkpoint, data_dir):
    from forecaster.data.features import to_features
    from forecaster.data.h36m import ACTIONS, load_subjects

    predictor = TorchPredictor.from_checkpoint(trained_checkpoint)
    sequences = load_subjects(data_dir, ["S11"], ACTIONS, (1,))
    windows = [
        to_features(seq[start : start + 50], "xyz", "h36m17")
        for seq in sequences.values()
        for start in range(0, len(seq) - 50, 97)
    ]
    windows = np.stack(windows)
    observed, future = windows[:, :25], windows[:, 25:]

    def error(prediction: np.ndarray) -> float:
        diff = (prediction - future).reshape(len(future), 25, 17, 3)
        return float(np.linalg.norm(diff, axis=-1).mean())

    controls = [Controls()] * len(observed)
    plain = error(
        ModelStreamPredictor(predictor, "h36m17", canonical=False).predict(observed, 25, controls)
    )
    canonical = error(ModelStreamPredictor(predictor, "h36m17").predict(observed, 25, controls))
    print(f"canonical H3.6M S11, {len(observed)} windows: {plain:.2f} mm -> {canonical:.2f} mm")
    assert abs(canonical / plain - 1) < 0.05


def test_frame_maps_are_inverse_rigid_transforms():
    window = synthetic_frames(2, 5).reshape(2, 5, 17, 3) + 100.0
    template = Template.from_normalizer(tiny_predictor().normalizer, "h36m17")
    frame = CanonicalFrame.fit(window, template, "h36m17")
    model_frame = frame.to_model(window)
    np.testing.assert_allclose(model_frame[:, :, 0], 0.0, atol=1e-9)  # hip at the origin
    back = frame.to_stream(model_frame[:, -1:])
    np.testing.assert_allclose(back[:, 0], window[:, -1], atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("runtime, mirror", [("onnx", "on"), ("torch", "model")])
def test_serve_with_the_model_predictor_end_to_end(tmp_path: Path, runtime: str, mirror: str):
    checkpoint = save_tiny_checkpoint(tmp_path / "served.pt")
    endpoints = tcp_endpoints()
    config = {"silence_timeout_s": 5.0, "poll_interval_s": 0.02}
    args = ["--checkpoint", str(checkpoint), "--runtime", runtime, "--mirror-average", mirror]
    frames = synthetic_frames(1, 30)[0].reshape(30, 17, 3).astype(np.float32) + 500.0
    with running_service(tmp_path, endpoints, config, "model", args) as service:
        shown = runtime + (", mirror-averaged" if mirror == "on" else "")
        assert f"predictor served ({shown})" in service.output()
        with clients(endpoints, ["live"]) as bundle:
            reply = bundle.control.request("set_action", action="walking")
            assert reply["ok"], reply
            state = bundle.control.request("status")["state"]
            assert (state["runtime"], state["mirror_average"]) == (runtime, mirror == "on")
            assert (state["normalize_proportions"], state["model_proportions"]) == ("off", "off")
            start = time.time()
            answer = None
            for seq, joints in enumerate(frames):
                expect = Prediction if seq >= 24 else None
                if expect is None:
                    bundle.publisher.publish("live", joints, start + seq / 25, seq=seq)
                    continue
                answer = send_and_wait(bundle, "live", seq, joints, start + seq / 25, Prediction)
            assert isinstance(answer, Prediction) and answer.model == "served"
            assert answer.joints.shape == (25, 17, 3) and np.isfinite(answer.joints).all()
            assert answer.controls["action"] == "walking"
            # the root stays at the last observed hip: the prediction is in the stream's frame
            np.testing.assert_allclose(answer.joints[:, 0], frames[None, -1, 0].repeat(25, 0))


def test_a_stored_template_is_used_only_for_the_current_joints():
    normalizer = tiny_predictor().normalizer
    derived = Template.from_normalizer(normalizer, "h36m17")
    moved = Template(derived.positions + 1.0, derived.weights)
    stored = moved.to_dict("h36m17")
    np.testing.assert_array_equal(
        Template.for_model(stored, normalizer, "h36m17").positions, moved.positions
    )
    stale = {"joints_32": [0, 1, 6, 12], "positions_mm": np.zeros((4, 3)).tolist()}
    for old in (stale, None):  # a template of another kind (no weights), or none
        np.testing.assert_array_equal(
            Template.for_model(old, normalizer, "h36m17").positions, derived.positions
        )


@pytest.mark.parametrize("runtime", ["torch", "onnx"])
def test_a_checkpoint_without_a_latent_bank_is_served_with_a_note(tmp_path, runtime):
    from forecaster.errors import ForecasterNote
    from forecaster.model.checkpoint import read_checkpoint, save_checkpoint
    from forecaster.model.config import RunConfig
    from forecaster.model.export import export_checkpoint
    from forecaster.model.runtime import load_predictor
    from tests.tiny_model import CONFIG, tiny_model

    packaged = save_tiny_checkpoint(tmp_path / "packaged.pt")
    model, normalizer = tiny_model()
    run = tmp_path / "last.pt"  # as forecaster train writes it: no bank
    save_checkpoint(run, model, RunConfig(model=CONFIG), 3, normalizer.to_dict())
    assert "latent_bank" not in read_checkpoint(run)
    assert load_predictor(str(packaged), runtime).has_latent_bank is True
    assert load_predictor(str(run), runtime).has_latent_bank is False
    sources = [run]
    if runtime == "onnx":  # a graph exported from the run says so in its metadata too
        graph = tmp_path / "last.onnx"
        graph.write_bytes(export_checkpoint(run))
        sources.append(graph)
    for source in sources:
        with pytest.warns(ForecasterNote, match="no latent bank.*package-model"):
            make_stream_predictor("model", str(source), runtime, "h36m17")
    with warnings.catch_warnings():
        warnings.simplefilter("error", ForecasterNote)
        make_stream_predictor("model", str(packaged), runtime, "h36m17")
        if runtime == "onnx":  # the shipped graph (its metadata may predate the field)
            make_stream_predictor("model", None, runtime, "h36m17")


def test_the_service_on_onnxruntime_does_not_load_torch():
    # torch costs the service ~170 MB of memory; the shipped graph runs without it
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from forecaster.serving.predictors import make_stream_predictor\n"
        "make_stream_predictor('model', None, 'onnx', 'h36m17')\n"
        "make_stream_predictor('model', 'default', 'onnx', 'h36m17')\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
