"""Model cards follow a fine-tuned run back to the runs its weights started from."""

from __future__ import annotations

import json

from forecaster.release.model_card import lineage, train_commands


def _run(folder, init_from: str, steps: int, wall_s: float) -> None:
    folder.mkdir()
    config = {"model": {}, "train": {"init_from": init_from, "steer_weight": 0.5}}
    (folder / "config.json").write_text(json.dumps(config))
    (folder / "metrics.csv").write_text(f"step,wall_s\n1,0.5\n{steps},{wall_s}\n")


def test_lineage_follows_init_from_and_stops_at_a_plain_file_or_a_loop(tmp_path):
    _run(tmp_path / "base", "", 14000, 3000.0)
    _run(tmp_path / "tune", str(tmp_path / "base" / "last.pt"), 6000, 1500.0)
    _run(tmp_path / "tune2", str(tmp_path / "tune" / "last.pt"), 5000, 1200.0)
    chain = lineage(tmp_path / "tune2")
    assert [run.name for run, _, _ in chain] == ["tune2", "tune", "base"]
    assert chain[-1][2][-1] == {"step": "14000", "wall_s": "3000.0"}
    _run(tmp_path / "outside", str(tmp_path / "weights.pt"), 10, 1.0)
    assert [run.name for run, _, _ in lineage(tmp_path / "outside")] == ["outside"]
    _run(tmp_path / "loop", str(tmp_path / "loop" / "last.pt"), 10, 1.0)
    assert len(lineage(tmp_path / "loop")) == 1


def test_train_commands_rebuild_each_run_from_its_parent(tmp_path):
    from forecaster.model.config import apply_overrides, preset

    base = tmp_path / "base"
    tune = tmp_path / "tune"
    configs = {
        base: apply_overrides(preset("realtime"), ["train.steps=100", "model.latent=8"]),
        tune: apply_overrides(
            preset("realtime"), ["train.steps=50", "model.latent=8", "train.lr=0.0003"]
        ),
    }
    for folder, config in configs.items():
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps(config.to_dict()))
    chain = [(tune, configs[tune].to_dict(), []), (base, configs[base].to_dict(), [])]
    first, second = train_commands(chain)
    assert (
        first == f"forecaster train --out {base} --preset realtime --steps 100 --set model.latent=8"
    )
    assert second == (
        f"forecaster train --out {tune} --config {base}/config.json --steps 50 "
        "--set train.lr=0.0003"
    )


def test_every_steering_bank_gets_its_rebuild_command(tmp_path):
    import torch

    from forecaster.model.action_classifier import (
        VIEWS,
        ActionClassifier,
        ClassifierBank,
        ClassifierConfig,
        view_joints,
    )
    from forecaster.release.model_card import _steering_classifier_lines

    paths = []
    for arch, seed in (("cnn", 1), ("gru", 3)):
        cfg = ClassifierConfig(hidden=8, layers=2, seed=seed, arch=arch)
        torch.manual_seed(seed)
        models = {v: ActionClassifier(cfg, len(view_joints(v, cfg.layout))) for v in VIEWS}
        paths.append(tmp_path / f"{arch}.pt")
        ClassifierBank(cfg, models).save(paths[-1])
    missing = tmp_path / "gone.pt"
    config = {"train": {"steer_classifier": f"{paths[0]}, {paths[1]},{missing}"}}
    lines = _steering_classifier_lines([(tmp_path, config, [])])
    assert len(lines) == 3
    assert "--seed 1 --hidden 8 --kernel 5 --arch cnn --layers 2" in "".join(lines)
    assert "--seed 3 --hidden 8 --kernel 5 --arch gru --layers 2" in "".join(lines)
    assert any("gone.pt` (not on this machine)" in line for line in lines)


def test_card_names_a_start_outside_run_folders_and_weights_that_saw_s11(tmp_path):
    from forecaster.release.model_card import _data_line, _start_line

    _run(tmp_path / "base", "", 100, 10.0)
    _run(tmp_path / "tune", str(tmp_path / "base" / "last.pt"), 50, 5.0)
    assert _start_line(lineage(tmp_path / "tune")) == []  # the chain reaches a fresh run
    _run(tmp_path / "from_shipped", "forecaster/assets/models/default.pt", 50, 5.0)
    (line,) = _start_line(lineage(tmp_path / "from_shipped"))
    assert "`forecaster/assets/models/default.pt` (not a run folder" in line
    assert "These weights saw S11" in _data_line({"train_on_validation": True})
    unseen = _data_line({"train_on_validation": False})
    assert (
        "S11" in unseen
        and "saw S11" not in unseen
        and "S5 (the test subject) is never read" in unseen
    )


def test_a_cards_srnn8_table_names_its_wrapped_cells():
    from forecaster.evaluation.protocols import HORIZONS_MS
    from forecaster.evaluation.scoring import Evaluation
    from forecaster.release.model_card import _table

    row = {str(h): 0.5 for h in HORIZONS_MS}
    windows = {"posing": [[1, 100 + i] for i in range(8)]}
    ev = Evaluation("srnn8", "S11", "m", "euler", {"posing": dict(row)}, indices=windows)
    plain = _table(ev)
    assert plain[-1].startswith("| **average** |")
    ev.wraps = {"posing": {"1000": 2}}
    wrapped = _table(ev)
    assert wrapped[: len(plain)] == plain
    assert wrapped[-2:] == [
        "",
        "Windows with an Euler angle off by more than pi, scored across the wrap as the "
        "protocol does: posing 1000 ms (2 of 8).",
    ]


def test_the_package_command_is_printed_as_it_was_recorded():
    from forecaster.release.model_card import _package_lines

    assert _package_lines("default", None) == []
    recorded = {"run": "runs/r", "checkpoint": "step5000.pt", "mirror_average": True}
    assert _package_lines("benchmark", recorded) == [
        "forecaster package-model --run runs/r --name benchmark --checkpoint step5000.pt "
        "--mirror-average"
    ]
    plain = _package_lines("default", {**recorded, "mirror_average": False})
    assert plain[0].endswith("--checkpoint step5000.pt")
    proportions = {**recorded, "mirror_average": False, "normalize_proportions": "model"}
    assert _package_lines("default", proportions)[0].endswith(
        "--checkpoint step5000.pt --normalize-proportions model"
    )


def test_a_validated_checkpoint_the_run_lacks_is_one_error_line(tmp_path, capsys):
    from forecaster.release.model_card import main

    _run(tmp_path / "shipped", "", 100, 10.0)
    _run(tmp_path / "schedule", "", 100, 10.0)
    (tmp_path / "schedule" / "best.pt").write_bytes(b"")
    argv = ["--name", "benchmark", "--run", str(tmp_path / "shipped")]
    argv += ["--validated-run", str(tmp_path / "schedule"), "--validated-checkpoint", "last.pt"]
    assert main(argv) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.endswith(f"{tmp_path / 'schedule'} holds no last.pt (not a training run's file)")
    assert main([*argv[:4], "--validated-checkpoint", "last.pt"]) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.endswith("--validated-checkpoint needs --validated-run")


def test_the_wall_time_line_gives_the_runs_own_rate_and_claims_no_neighbours():
    from forecaster.release.model_card import _wall_time_line

    line = _wall_time_line(5000, 1500.0)
    assert "25.0 min on one CPU core, 3.33 steps/s" in line
    assert "side by side" not in line
    assert "steps/s" not in _wall_time_line(0, 0.0)
    assert "25.0 min on 2 CPU threads" in _wall_time_line(5000, 1500.0, threads=2)


def test_the_configuration_names_the_inference_settings_packaging_changed():
    from dataclasses import replace

    from forecaster.model.config import ModelConfig
    from forecaster.release.model_card import _shipped_settings_lines

    shipped = replace(ModelConfig(), normalize_proportions="model")
    assert _shipped_settings_lines({"normalize_proportions": "model"}, shipped) == [
        "The run's `config.json`:",
        "",
    ]
    for trained in ({}, {"normalize_proportions": "off"}):  # a run from before the field
        (line, _) = _shipped_settings_lines(trained, shipped)
        assert '`model.normalize_proportions="model"`' in line and "mirror_average" not in line
    both = replace(shipped, mirror_average=True)
    (line, _) = _shipped_settings_lines({"mirror_average": False}, both)
    assert "`model.mirror_average=true` and `model.normalize_proportions" in line
