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
