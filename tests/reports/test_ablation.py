"""The Table 3 ablation driver (forecaster.reports.ablation): variants, resume rule, table."""

from __future__ import annotations

import pytest

from forecaster.model.config import apply_overrides, load_config
from forecaster.model.network import AMGAN
from forecaster.reports import ablation


@pytest.fixture
def base(tmp_path):
    return load_config(ablation.base_config_path(tmp_path))


def test_base_is_the_shipped_benchmark_config(base):
    assert base.model.representation == "expmap"
    assert base.model.local_critics and base.model.global_critic and base.model.sub_gans


@pytest.mark.parametrize("variant", list(ablation.VARIANTS))
def test_each_variant_switches_off_what_it_names(base, variant):
    config = apply_overrides(base, list(ablation.VARIANTS[variant]))
    model = AMGAN(config.model, 12, {"a": list(range(6)), "b": list(range(6, 12))})
    chains = len(model.chain_names)
    assert chains == (1 if variant == "single_gan" else 2)
    assert (len(model.local_critics) > 0) == (variant in ("full", "no_global_critic"))
    assert (model.global_critic is not None) == (variant != "no_global_critic")


def test_finished_runs_are_not_trained_again(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr("forecaster.model.train.main", lambda args: calls.append(args) or 0)
    monkeypatch.setattr("forecaster.model.checkpoint.read_checkpoint", lambda path: {"step": 4000})
    (tmp_path / "base_config.json").write_text("{}")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "last.pt").write_bytes(b"")
    ablation.train_variant(tmp_path, "full", 4000, progress=False)
    assert calls == []
    ablation.train_variant(tmp_path, "full", 5000, progress=False)  # cut short: resume
    assert calls[-1] == ["--out", str(tmp_path / "full"), "--steps", "5000", "--resume",
                         "--no-progress"]  # fmt: skip
    ablation.train_variant(tmp_path, "single_gan", 4000, progress=False)  # new run
    assert "model.sub_gans=false" in calls[-1] and "--config" in calls[-1]


def test_markdown_table_has_a_row_per_variant_and_every_horizon():
    row = {h: 0.5 for h in ("80", "160", "320", "400", "560", "1000")}
    table = {
        name: {"step": 4000, "walking": row, "discussion": row, "average": row}
        for name in ("zero-velocity", *ablation.VARIANTS)
    }
    blocks = ablation.format_markdown(table).split("\n\n")
    assert len(blocks) == 3  # walking, discussion, mean over actions
    for block in blocks:
        lines = block.splitlines()
        assert len(lines) == 2 + len(table)
        assert all(line.count("|") == 2 + 6 for line in lines)


def test_scoring_nothing_is_one_clear_error(tmp_path, capsys):
    code = ablation.main(["--out", str(tmp_path), "--no-train"])
    assert code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no finished variant" in err[0]
    assert not (tmp_path / "ablation.json").exists()
