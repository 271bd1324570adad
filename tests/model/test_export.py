"""ONNX export: onnxruntime equals torch on real S11 windows in every control mode, the GRU
``linear_before_reset`` guard, self-contained metadata, loading by path and by name."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper

from forecaster.data.features import to_features
from forecaster.data.h36m import load_subjects
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError
from forecaster.model import shipped as manifest
from forecaster.model.checkpoint import load_checkpoint
from forecaster.model.control_inputs import control_inputs
from forecaster.model.export import OPSET, check_gru_nodes, export_model, main, read_metadata
from forecaster.model.runtime import OnnxPredictor, TorchPredictor, load_predictor
from tests.tiny_model import CONFIG, save_tiny_checkpoint, tiny_model

TOLERANCE = 1e-4  # model (normalised) units
ACTIONS = ("walking", "eating", "sitting", "directions")


@pytest.fixture(scope="module")
def s11_windows(data_dir) -> np.ndarray:
    """(16, 25, 51) raw xyz windows of real S11 motion."""
    sequences = load_subjects(data_dir, ["S11"], ACTIONS, (1,))
    return np.stack(
        [
            to_features(seq[start : start + 25], "xyz", "h36m17")
            for seq in sequences.values()
            for start in (0, 100, 200, 300)
        ]
    )


@pytest.fixture(scope="module")
def exported(tmp_path_factory, s11_windows):
    """(torch predictor, onnx predictor, onnx path) of a tiny model normalised on S11."""
    folder = tmp_path_factory.mktemp("onnx")
    path = save_tiny_checkpoint(folder / "tiny.pt", frames=s11_windows)
    model, meta = load_checkpoint(path)
    onnx_path = folder / "tiny.onnx"
    onnx_path.write_bytes(export_model(model, meta, "tiny"))
    return TorchPredictor.from_checkpoint(path), OnnxPredictor(onnx_path), onnx_path


def mode_inputs(mode: str, batch: int, chain_names) -> dict:
    """The generator inputs of one control mode, as numpy arrays."""
    rng = np.random.default_rng(7)
    if mode == "transfer":
        inputs = control_inputs(chain_names, batch, CONFIG.predicted, "walking", 6)
    elif mode == "chains":
        inputs = control_inputs(
            chain_names, batch, CONFIG.predicted, None, 6, {"left_arm": "eating"}
        )
    else:
        inputs = control_inputs(chain_names, batch, CONFIG.predicted, source_action="sitting")
    noise = np.zeros((batch, len(chain_names), CONFIG.latent), np.float32)
    if mode == "samples":
        noise = rng.standard_normal(noise.shape).astype(np.float32)
    blend = inputs.blend
    if blend is None:
        blend = np.zeros((batch, len(chain_names), CONFIG.predicted), np.float32)
    return {
        "actions": inputs.actions,
        "noise": noise,
        "target_actions": inputs.target_actions,
        "blend": blend,
    }


@pytest.mark.parametrize("mode", ["none", "transfer", "chains", "samples"])
def test_onnxruntime_equals_torch_on_real_windows_in_every_mode(exported, s11_windows, mode):
    torch_predictor, onnx_predictor, _ = exported
    normalizer = torch_predictor.normalizer
    window = normalizer.normalize(s11_windows)
    for batch in (len(window), 1):  # the batch axis is dynamic
        feed = mode_inputs(mode, batch, torch_predictor.chain_names)
        (graph_out,) = onnx_predictor.session.run(None, {"observed": window[:batch], **feed})
        with torch.no_grad():
            blend = None if mode == "none" else torch.from_numpy(feed["blend"])
            expected = torch_predictor.generator(
                torch.from_numpy(window[:batch]),
                torch.from_numpy(feed["actions"]),
                torch.from_numpy(feed["noise"]),
                torch.from_numpy(feed["target_actions"]),
                blend,
            ).numpy()
        assert np.abs(graph_out - expected).max() <= TOLERANCE, mode
    feed = mode_inputs(mode, len(window), torch_predictor.chain_names)
    for horizon in (25, 40):  # the predictors, roll-out included, in model units
        blend = np.concatenate([feed["blend"], feed["blend"][..., -1:].repeat(15, 2)], 2)
        args = (feed["actions"], feed["noise"], feed["target_actions"], blend[..., :horizon])
        a = onnx_predictor.predict(s11_windows, horizon, *args)
        b = torch_predictor.predict(s11_windows, horizon, *args)
        assert np.abs((a - b) / normalizer.std).max() <= TOLERANCE, (mode, horizon)


def test_the_graph_has_no_gru_with_the_wrong_reset_and_the_guard_catches_one(exported):
    graph = onnx.load(str(exported[2]))
    assert graph.opset_import[0].version >= OPSET >= 17
    grus = [node for node in graph.graph.node if node.op_type == "GRU"]
    assert len(grus) == len(CHAIN_NAMES)  # the encoders: one GRU node per chain
    check_gru_nodes(graph)  # and each computes PyTorch's GRU (the parity tests agree)
    for reset in (0, None):  # explicitly 0, and absent (the ONNX default is 0)
        attributes = {"hidden_size": 4} | ({} if reset is None else {"linear_before_reset": reset})
        node = helper.make_node("GRU", ["x", "w", "r"], ["y"], name="gru0", **attributes)
        fake = helper.make_model(
            helper.make_graph(
                [node],
                "g",
                [helper.make_tensor_value_info(n, TensorProto.FLOAT, None) for n in "xwr"],
                [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
            )
        )
        with pytest.raises(ForecasterError, match="gru0 .linear_before_reset=0"):
            check_gru_nodes(fake)


def test_torch_onnx_writes_pytorch_grus_with_linear_before_reset_1(tmp_path):
    """The trap itself: whatever this torch version's exporter writes for nn.GRU must pass
    the guard and match torch numerically."""
    ort = pytest.importorskip("onnxruntime")
    gru = torch.nn.GRU(3, 5, batch_first=True).eval()
    x = torch.randn(2, 7, 3, generator=torch.Generator().manual_seed(0))
    path = tmp_path / "gru.onnx"
    torch.onnx.export(gru, (x,), str(path), opset_version=OPSET, dynamo=False)
    graph = onnx.load(str(path))
    nodes = [node for node in graph.graph.node if node.op_type == "GRU"]
    assert nodes, "expected the exporter to write an ONNX GRU node"
    check_gru_nodes(graph)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {session.get_inputs()[0].name: x.numpy()})[0]
    with torch.no_grad():
        np.testing.assert_allclose(got, gru(x)[0].numpy(), atol=1e-5)


def test_the_onnx_file_alone_serves_and_loads_by_path_and_by_name(exported, tmp_path, monkeypatch):
    torch_predictor, onnx_predictor, path = exported
    meta = read_metadata(path)
    assert meta["chain_names"] == list(torch_predictor.chain_names)
    assert (meta["representation"], meta["layout"], meta["horizon"]) == ("xyz", "h36m17", 25)
    np.testing.assert_array_equal(onnx_predictor.normalizer.mean, torch_predictor.normalizer.mean)
    np.testing.assert_array_equal(onnx_predictor.normalizer.used, torch_predictor.normalizer.used)
    assert onnx_predictor.runtime == "onnx" and onnx_predictor.name == "tiny"
    by_path = load_predictor(str(path), runtime="onnx")
    assert by_path.chain_names == torch_predictor.chain_names
    (tmp_path / "default.onnx").write_bytes(path.read_bytes())
    manifest.write_manifest(tmp_path)
    monkeypatch.setattr(manifest, "MODELS_DIR", tmp_path)
    assert load_predictor("default", runtime="onnx").name == "default"
    with pytest.raises(ForecasterError, match="runtime onnx"):
        load_predictor(str(path), runtime="torch")
    with pytest.raises(ForecasterError, match="not a readable ONNX"):
        read_metadata(b"not a model")


def test_a_checkpoint_runs_on_onnx_exported_in_memory(tmp_path):
    path = save_tiny_checkpoint(tmp_path / "mem.pt")
    observed = np.asarray(tiny_model()[1].mean)[None, None].repeat(25, 1)
    a = load_predictor(str(path), runtime="onnx").predict(
        observed, 25, target_actions=2, blend=np.ones((1, 5, 25))
    )
    b = load_predictor(str(path), runtime="torch").predict(
        observed, 25, target_actions=2, blend=np.ones((1, 5, 25))
    )
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_export_onnx_command(tmp_path, capsys):
    checkpoint = save_tiny_checkpoint(tmp_path / "cli.pt")
    out = tmp_path / "cli.onnx"
    assert main(["--checkpoint", str(checkpoint), "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert OnnxPredictor(out).name == "cli"
    assert main(["--checkpoint", str(tmp_path / "missing.pt"), "--out", str(out)]) == 1
    assert "not found" in capsys.readouterr().err
