"""The Table 3 ablation driver (forecaster.reports.ablation): variants, resume rule, table."""

from __future__ import annotations

import json

import pytest

from forecaster.model.config import apply_overrides, load_config
from forecaster.model.network import AMGAN
from forecaster.reports import ablation


@pytest.fixture
def base(tmp_path):
    return load_config(ablation.base_config_path(tmp_path))


def test_base_is_the_shipped_benchmark_config_never_trained_on_s11(base):
    assert base.model.representation == "expmap"
    assert base.model.local_critics and base.model.global_critic and base.model.sub_gans
    assert base.train.train_on_validation is False  # the ablation is scored on S11
    assert base.train.init_from == ""  # retrained from scratch, not from other weights
    assert base.model.mirror_average is False  # the network alone is scored


def test_the_base_is_the_recorded_recipe_and_a_continuation_without_one_is_refused(
    tmp_path, monkeypatch
):
    from forecaster.errors import ForecasterError

    tuned = {"model": {}, "train": {"init_from": "runs/a/last.pt", "lr": 3e-4}}
    recipe = {"model": {"mirror_average": True}, "train": {"init_from": "", "lr": 2e-3}}
    stored = {"config": tuned, "recipe": recipe}
    monkeypatch.setattr("forecaster.model.checkpoint.read_checkpoint", lambda path: stored)
    written = json.loads(ablation.base_config_path(tmp_path / "with").read_text())
    assert written == {
        "model": {"mirror_average": False},
        "train": {"init_from": "", "lr": 2e-3, "train_on_validation": False},
    }
    stored["recipe"] = None  # packaged from a lineage that starts outside run folders
    with pytest.raises(ForecasterError, match="outside any run folder"):
        ablation.base_config_path(tmp_path / "outside")
    del stored["recipe"]  # packaged before recipes were recorded
    with pytest.raises(ForecasterError, match="continues other weights"):
        ablation.base_config_path(tmp_path / "without")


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
    run = tmp_path / "full" / "seed0"
    run.mkdir(parents=True)
    (run / "last.pt").write_bytes(b"")
    ablation.train_variant(tmp_path, "full", 4000, progress=False)
    assert calls == []
    ablation.train_variant(tmp_path, "full", 5000, progress=False)  # cut short: resume
    assert calls[-1] == ["--out", str(run), "--steps", "5000", "--resume",
                         "--no-progress"]  # fmt: skip
    ablation.train_variant(tmp_path, "single_gan", 4000, progress=False, seed=2)  # new run
    assert "model.sub_gans=false" in calls[-1] and "--config" in calls[-1]
    assert "train.seed=2" in calls[-1]
    assert calls[-1][1] == str(tmp_path / "single_gan" / "seed2")


def _run(value: float) -> dict:
    row = {h: value for h in ("80", "160", "320", "400", "560", "1000")}
    return {"walking": row, "discussion": row, "average": row}


def test_summary_is_the_mean_and_sample_spread_over_seeds():
    summary = ablation._summary([_run(0.4), _run(0.5), _run(0.6)], [0, 1, 2], [10, 10, 10])
    assert summary["mean"]["walking"]["80"] == pytest.approx(0.5)
    assert summary["spread"]["average"]["1000"] == pytest.approx(0.1)  # ddof=1
    assert ablation._summary([_run(0.4)], [0], [10])["spread"]["walking"]["80"] == 0


def test_markdown_table_has_a_row_per_variant_and_every_horizon():
    table = {"zero-velocity": ablation._summary([_run(0.9)], [], [])}
    for name in ablation.VARIANTS:
        table[name] = ablation._summary([_run(0.4), _run(0.6)], [0, 1], [10, 10])
    markdown = ablation.format_markdown(table)
    blocks = markdown.split("\n\n")
    assert len(blocks) == 3  # walking, discussion, mean over actions
    for block in blocks:
        lines = block.splitlines()
        assert len(lines) == 2 + len(table)
        assert all(line.count("|") == 3 + 6 for line in lines)
    assert "| AM-GAN (complete) | 2 | 0.500 ± 0.141 |" in markdown
    assert "| zero-velocity | - | 0.900 |" in markdown


def test_markdown_adds_the_wrap_free_mean_and_the_wrap_count_when_scored():
    def scored(value: float, wraps: float) -> dict:
        run = _run(value)
        run[ablation.WRAPPED] = {h: value - 0.1 for h in run["average"]}
        run[ablation.WRAPS] = {h: wraps for h in run["average"]}
        return run

    table = {"zero-velocity": ablation._summary([scored(0.9, 0)], [], [])}
    table["full"] = ablation._summary([scored(0.4, 1), scored(0.6, 2)], [0, 1], [10, 10])
    blocks = ablation.format_markdown(table).split("\n\n")
    assert len(blocks) == 5
    assert "wrapped to [-pi, pi] (diagnostic)" in blocks[3]
    assert "| AM-GAN (complete) | 2 | 0.400 ± 0.141 |" in blocks[3]
    assert "| AM-GAN (complete) | 2 | 1.5 ± 0.7 |" in blocks[4]


def test_scoring_nothing_is_one_clear_error(tmp_path, capsys):
    code = ablation.main(["--out", str(tmp_path), "--no-train"])
    assert code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has finished 4000 steps" in err[0]
    assert not (tmp_path / "ablation.json").exists()


def test_figure_draws_every_variant_with_error_bars(tmp_path):
    table = {"zero-velocity": ablation._summary([_run(0.9)], [], [])}
    for name in ablation.VARIANTS:
        table[name] = ablation._summary([_run(0.4), _run(0.6)], [0, 1], [10, 10])
    figure = ablation.ablation_figure(table)
    figure.savefig(tmp_path / "ablation.png")
    assert (tmp_path / "ablation.png").stat().st_size > 0
    axis = figure.axes[-1]
    assert len(axis.get_legend().get_texts()) == len(table)


def test_only_runs_that_reached_the_schedule_are_scored(tmp_path, monkeypatch):
    steps = {"seed0": 2000, "seed1": 1500}  # seed1 still training
    monkeypatch.setattr(
        "forecaster.model.checkpoint.read_checkpoint",
        lambda path: {"step": steps[path.parent.name]},
    )
    for seed in ("seed0", "seed1"):
        run = tmp_path / "full" / seed
        run.mkdir(parents=True)
        (run / "last.pt").write_bytes(b"")
    runs = ablation.finished_runs(tmp_path, (0, 1, 2), 2000)
    assert runs == {"full": [(0, tmp_path / "full" / "seed0" / "last.pt")]}
    assert ablation.finished_runs(tmp_path, (0, 1), 2500) == {}
