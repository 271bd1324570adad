"""Control measurement: the pure metrics, the classifiers, and evaluate-control end to end."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from forecaster.data.h36m import ACTIONS, load_subjects
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError, ForecasterNote
from forecaster.evaluation import control_metrics as cm
from forecaster.model.action_classifier import (
    VIEWS,
    ActionClassifier,
    ClassifierBank,
    ClassifierConfig,
    view_joints,
)
from forecaster.reports import control_eval as evaluate_control
from forecaster.viz.render_command import main as render_main
from tests.tiny_model import save_tiny_checkpoint

RNG = np.random.default_rng(3)


def tiny_bank(seed: int = 0, arch: str = "cnn") -> ClassifierBank:
    cfg = ClassifierConfig(hidden=8, layers=2, seed=seed, arch=arch)
    torch.manual_seed(seed)
    models = {v: ActionClassifier(cfg, len(view_joints(v, cfg.layout))).eval() for v in VIEWS}
    return ClassifierBank(cfg, models)


# -- metrics -------------------------------------------------------------------------


def test_speed_and_acceleration_of_uniform_motion():
    steps = np.arange(10, dtype=float)[:, None, None] * np.array([3.0, 4.0, 0.0])  # 5 mm/frame
    xyz = np.broadcast_to(steps, (10, 17, 3))
    np.testing.assert_allclose(cm.joint_speed(xyz), 5.0)
    np.testing.assert_allclose(cm.joint_accel(xyz), 0.0, atol=1e-12)
    speed, accel = cm.real_motion_p99([xyz, xyz])
    assert speed == pytest.approx(5.0) and accel == pytest.approx(0.0, abs=1e-12)


def test_bone_error_is_zero_for_a_rigid_motion_and_grows_with_stretch():
    pose = RNG.normal(0, 200, (17, 3))
    moved = np.stack([pose + [10.0 * t, 0, 0] for t in range(5)])[None]  # (1, 5, 17, 3)
    assert cm.bone_length_error(moved, pose[None], "h36m17") == pytest.approx(0, abs=1e-9)
    assert cm.bone_length_error(moved * 1.1, pose[None], "h36m17") > 1.0


def test_apd_and_best_of_k():
    truth = RNG.normal(0, 100, (2, 25, 17, 3))
    same = np.repeat(truth[:, None], 4, axis=1)
    assert cm.average_pairwise_distance(same) == 0.0
    samples = (
        same + RNG.normal(0, 1, same.shape) * np.array([50, 1, 20, 80])[None, :, None, None, None]
    )
    assert cm.average_pairwise_distance(samples) > 0
    best = cm.best_of_k_error(samples, truth, [0, 9, 24])
    single = np.linalg.norm(samples[:, 0] - truth, axis=-1).mean(-1)[:, [0, 9, 24]].mean(0)
    assert (best <= single + 1e-9).all() and (best < 3).all()  # sample 1 (noise 1 mm) wins


# -- classifiers ---------------------------------------------------------------------


def test_chain_views_partition_the_body_view():
    joints = [j for chain in CHAIN_NAMES for j in view_joints(chain, "h36m17")]
    assert sorted(joints) == view_joints("body", "h36m17")
    with pytest.raises(ForecasterError, match="unknown view"):
        view_joints("tail", "h36m17")


@pytest.mark.parametrize("arch", ["cnn", "gru", "mlp"])
def test_classifier_bank_round_trip_and_any_window_length(tmp_path, arch):
    bank = tiny_bank(arch=arch)
    windows = RNG.normal(0, 300, (3, 19, 17, 3))
    before = {v: bank.predict(windows, v) for v in VIEWS}
    bank.save(tmp_path / "c.pt")
    loaded = ClassifierBank.load(tmp_path / "c.pt")
    for view in VIEWS:
        assert np.array_equal(loaded.predict(windows, view), before[view])
        assert loaded.predict(windows[:, :8], view).shape == (3,)
    assert set(before["body"]) <= set(range(len(ACTIONS)))
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ForecasterError, match="cannot load classifier"):
        ClassifierBank.load(tmp_path / "bad.pt")
    assert loaded.cfg.arch == arch


def test_classifier_families_differ_and_unknown_one_is_refused():
    cnn, gru = tiny_bank(arch="cnn"), tiny_bank(arch="gru")
    assert isinstance(gru.models["body"].body, torch.nn.GRU)
    assert not any(isinstance(m, torch.nn.GRU) for m in cnn.models["body"].modules())
    with pytest.raises(ForecasterError, match="cnn, gru, mlp"):
        ActionClassifier(ClassifierConfig(arch="transformer"), 17)


# -- end to end ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def s11(data_dir):
    return load_subjects(data_dir, ["S11"], ["walking", "eating", "sitting", "directions"])


def test_evaluate_control_runs_end_to_end_on_a_tiny_model(tmp_path, s11):
    from forecaster.model.runtime import TorchPredictor

    predictor = TorchPredictor.from_checkpoint(save_tiny_checkpoint(tmp_path / "tiny.pt"))
    bank = tiny_bank()
    summary, tables = evaluate_control.evaluate_control(
        predictor, bank, s11, "S11", 6, progress=False, cross_check={"same": bank}
    )
    for key in ("transfer_success", "chain_success", "uncontrolled_kept"):
        assert 0.0 <= summary[key] <= 1.0, key
        assert summary["cross_check"]["same"][key] == summary[key]  # same judge, same verdict
    assert summary["cross_check"]["same"]["arch"] == "cnn"
    by_target = summary["transfer_success_by_target"]
    assert set(by_target) == {"walking", "eating", "sitting", "directions"}
    assert np.mean(list(by_target.values())) == pytest.approx(summary["transfer_success"])
    assert summary["max_speed_ratio"] > 0 and summary["max_accel_ratio"] >= 0
    assert summary["apd"] > 0  # the tiny model's posterior has spread: samples differ
    assert set(summary["best_of_10"]) == set(summary["single_sample"])
    pairs = set(tables["transfer"])
    assert len(pairs) == 4 * 3 and all(s != t for s, t in pairs)  # every ordered pair, s != t
    json.dumps(summary)  # the --json output is plain JSON
    crossed, _ = evaluate_control.evaluate_control(
        predictor, bank, s11, "S11", 6, progress=False,
        cross_check={"g": tiny_bank(arch="gru"), "m": tiny_bank(arch="mlp")},
    )  # fmt: skip
    assert [crossed["cross_check"][k]["arch"] for k in ("g", "m")] == ["gru", "mlp"]
    assert crossed["transfer_success"] == summary["transfer_success"]  # primary unchanged


def test_success_is_set_against_the_judges_accuracy_on_real_motion(s11):
    bank = tiny_bank()
    scores = {"transfer_success": 0.25, "chain_success": 0.1}
    ref = evaluate_control.real_reference(bank, s11, scores)
    assert 0 <= ref["classifier_accuracy"] <= 1 and 0 <= ref["chain_classifier_accuracy"] <= 1
    for key, acc, success in (("transfer_vs_real", "classifier_accuracy", 0.25),
                              ("chain_vs_real", "chain_classifier_accuracy", 0.1)):  # fmt: skip
        expected = success / ref[acc] if ref[acc] else None
        assert ref[key] == (pytest.approx(expected) if expected is not None else None)


def test_examples_render_as_control_strips(tmp_path, s11):
    from forecaster.model.runtime import TorchPredictor

    predictor = TorchPredictor.from_checkpoint(save_tiny_checkpoint(tmp_path / "tiny.pt"))
    evaluate_control.write_examples(predictor, s11, "S11", 6, tmp_path / "ex")
    chain = np.load(tmp_path / "ex" / "chain.npz")
    assert str(chain["highlight"]) == "right_arm" and int(chain["n_transition"]) == 0
    assert chain["observed"].shape == (25, 17, 3) and chain["predicted"].shape == (25, 17, 3)
    for name in evaluate_control.EXAMPLES:
        out = tmp_path / f"{name}.png"
        assert render_main([str(tmp_path / "ex" / f"{name}.npz"), "--out", str(out)]) == 0
        assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_control_notes_the_test_subject_and_goes_on(tmp_path, capsys):
    # no S5 data here: the run gets past the note and stops at the data, not at a refusal
    assert evaluate_control.main(["--subject", "S5", "--data-dir", str(tmp_path)]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "note: S5 is the held-out test subject" in err[0]
    assert "error: no sequences found" in err[1]


def test_cross_check_banks_need_distinct_names_and_every_view(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for folder in ("a", "b"):
        tiny_bank().save(tmp_path / folder / "judge.pt")
    args = ["--cross-check", str(tmp_path / "a" / "judge.pt"), str(tmp_path / "b" / "judge.pt")]
    assert evaluate_control.main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "distinct file names" in err[0]
    partial = tiny_bank()
    partial.models = {"body": partial.models["body"]}
    partial.save(tmp_path / "body_only.pt")
    assert evaluate_control.main(["--cross-check", str(tmp_path / "body_only.pt")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lacks the views torso" in err[0]


def test_a_run_checkpoint_is_scored_with_the_bank_package_model_would_ship(tmp_path, monkeypatch):
    from forecaster.control.forecast import build_latent_bank, forecast
    from forecaster.model import training_data
    from forecaster.model.checkpoint import load_checkpoint, save_checkpoint
    from forecaster.model.config import RunConfig, TrainConfig
    from forecaster.release.package_model import package
    from tests.model.test_train import synthetic_data
    from tests.tiny_model import CONFIG, tiny_model

    config = RunConfig(model=CONFIG, train=TrainConfig(protocol_validation=False))
    data = synthetic_data(config)
    monkeypatch.setattr(training_data, "load_data", lambda config, data_dir=None: data)
    model, _ = tiny_model()
    run = tmp_path / "run"
    run.mkdir()
    # as forecaster train writes it: the run's normaliser, no latent bank
    save_checkpoint(run / "last.pt", model, config, 7, data.normalizer.to_dict())
    package(run, "default", tmp_path / "pkg", None, None, checkpoint="last.pt")
    expected = build_latent_bank(model.generator, data)
    assert expected.abs().sum() > 0
    shipped, meta = load_checkpoint(tmp_path / "pkg" / "default.pt")
    torch.testing.assert_close(shipped.generator.latent_bank, expected)
    assert meta["recipe"] == config.to_dict()  # no run folder around it: its own config

    window = RNG.normal(0, 50, (1, CONFIG.observed, 51)) + 200.0
    window[..., :3] = 0.0
    for runtime in ("torch", "onnx"):
        with pytest.warns(ForecasterNote, match="has no latent bank"):
            predictor = evaluate_control.load_as_packaged(str(run / "last.pt"), runtime, None)
        with warnings.catch_warnings():
            warnings.simplefilter("error", ForecasterNote)  # a packaged file: no note
            packaged = evaluate_control.load_as_packaged(
                str(tmp_path / "pkg" / "default.pt"), runtime, None
            )
        for action in ACTIONS[:3]:  # the synthetic data's labels: rows of the bank with windows
            moved = forecast(predictor, window, action=action, seed=0)
            as_shipped = forecast(packaged, window, action=action, seed=0)
            np.testing.assert_allclose(moved, as_shipped, atol=1e-3)
    # loaded as it is, the run's checkpoint aims every transfer at zeros: other forecasts
    from forecaster.model.runtime import TorchPredictor

    bare = forecast(
        TorchPredictor.from_checkpoint(run / "last.pt"), window, action=ACTIONS[1], seed=0
    )
    as_shipped = forecast(packaged, window, action=ACTIONS[1], seed=0)
    assert np.abs(bare - as_shipped).max() > 1.0
