"""What a packaged model records about how it was made (forecaster.release.package_model)."""

from __future__ import annotations

import json

from forecaster.model.config import RunConfig
from forecaster.release.package_model import from_scratch_recipe


def _run(folder, init_from: str, lr: float) -> dict:
    folder.mkdir()
    config = {"model": {}, "train": {"init_from": init_from, "lr": lr}}
    (folder / "config.json").write_text(json.dumps(config))
    (folder / "metrics.csv").write_text("step,wall_s\n1,0.5\n")
    return config


def test_the_recipe_is_the_oldest_run_of_the_lineage(tmp_path):
    base = RunConfig.from_dict(_run(tmp_path / "base", "", 2e-3)).to_dict()  # every field
    _run(tmp_path / "tune", str(tmp_path / "base" / "step5000.pt"), 3e-4)
    _run(tmp_path / "again", str(tmp_path / "tune" / "last.pt"), 1e-4)
    for run in ("again", "tune", "base"):
        recipe = from_scratch_recipe(tmp_path / run, {})
        assert recipe == base and recipe["train"]["lr"] == 2e-3


def test_no_recipe_for_weights_that_started_outside_a_run_folder(tmp_path):
    _run(tmp_path / "from_shipped", "forecaster/assets/models/default.pt", 3e-4)
    assert from_scratch_recipe(tmp_path / "from_shipped", {}) is None
    plain = RunConfig().to_dict()
    assert from_scratch_recipe(tmp_path / "not_a_run", plain) == plain


def test_the_proportions_stage_is_shipped_in_both_files_and_recorded(tmp_path, monkeypatch):
    from forecaster.model import training_data
    from forecaster.model.checkpoint import load_checkpoint, save_checkpoint
    from forecaster.model.config import TrainConfig
    from forecaster.model.runtime import load_predictor
    from forecaster.release.package_model import package
    from tests.model.test_train import synthetic_data
    from tests.tiny_model import CONFIG, tiny_model

    config = RunConfig(model=CONFIG, train=TrainConfig(protocol_validation=False))
    data = synthetic_data(config)
    monkeypatch.setattr(training_data, "load_data", lambda config, data_dir=None: data)
    model, _ = tiny_model()
    (tmp_path / "run").mkdir()
    save_checkpoint(tmp_path / "run" / "last.pt", model, config, 7, data.normalizer.to_dict())
    out = tmp_path / "pkg"
    package(tmp_path / "run", "default", out, None, None, "last.pt", normalize_proportions="model")
    _, meta = load_checkpoint(out / "default.pt")
    assert meta["config"].model.normalize_proportions == "model"
    assert meta["packaged_from"]["normalize_proportions"] == "model"
    assert load_predictor(str(out / "default.onnx"), "onnx").config.normalize_proportions == "model"
    package(tmp_path / "run", "default", out, None, None, "last.pt")  # as trained
    assert load_checkpoint(out / "default.pt")[1]["config"].model.normalize_proportions == "off"
