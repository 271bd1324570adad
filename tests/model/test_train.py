"""Configs, training, checkpoints, resume, determinism, distributed training, real data."""

from __future__ import annotations

import ast
import csv
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

import forecaster
from forecaster.errors import ForecasterError
from forecaster.model import losses
from forecaster.model import train as train_module
from forecaster.model.checkpoint import load_checkpoint
from forecaster.model.config import (
    ModelConfig,
    RunConfig,
    TrainConfig,
    apply_overrides,
    load_config,
    preset,
)
from forecaster.model.train import Trainer, fit, loss_names, main
from forecaster.model.training_data import TrainingData, feature_scale, prepare_data
from tests.tiny_model import CONFIG as TINY_MODEL

SOURCE = Path(forecaster.__file__).resolve().parent

TINY = RunConfig(
    model=TINY_MODEL,
    train=TrainConfig(
        batch_size=4,
        steps=6,
        validate_every=3,
        checkpoint_every=3,
        log_every=2,
        val_windows=8,
        protocol_validation=False,
    ),
)


def synthetic_data(config: RunConfig, seed: int = 0, n_sequences: int = 3) -> TrainingData:
    """Smooth random xyz motion on the h36m17 layout (51 values, root joint at zero)."""
    rng = np.random.RandomState(seed)
    t = np.arange(120)[:, None] / 25.0
    sequences = []
    for _ in range(n_sequences):
        freq, phase, amp = rng.uniform(0.5, 2, 51), rng.uniform(0, 6, 51), rng.uniform(10, 90, 51)
        seq = amp * np.sin(2 * np.pi * freq * t + phase) + rng.uniform(-300, 300, 51)
        seq[:, :3] = 0.0
        sequences.append(seq)
    labels = list(range(n_sequences))
    return prepare_data(config, sequences, labels, sequences[:1], labels[:1])


def state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def assert_same_state(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def metric_rows(run: Path) -> list[dict]:
    with open(run / "metrics.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [{k: v for k, v in r.items() if k not in ("wall_s", "steps_per_s")} for r in rows]


# -- config --------------------------------------------------------------------------


def test_presets():
    assert preset("realtime") == RunConfig()
    paper = preset("paper")
    assert (paper.model.encoder_hidden, paper.model.decoder_hidden) == (1024, 1024)
    assert paper.model.agg_hidden == 1024
    assert (paper.model.local_critic_hidden, paper.model.global_critic_hidden) == (512, 1024)
    assert paper.model.critic_layers == 3
    assert (paper.train.lr, paper.train.batch_size) == (5e-5, 16)
    assert paper.train.gradient_penalty == 10
    with pytest.raises(ForecasterError, match="unknown preset"):
        preset("huge")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ({"model": {"hiden": 3}}, "config.model: unknown key 'hiden'"),
        ({"train": {"learning_rate": 1}}, "config.train: unknown key 'learning_rate'"),
        ({"optimiser": {}}, "config: unknown key 'optimiser'"),
        ({"train": {"steps": "many"}}, "config.train.steps must be int"),
        ({"train": {"steps": -1}}, "train.steps must be an integer >= 0"),
        ({"train": {"betas": [0.5]}}, "train.betas"),
        ({"model": {"representation": "quaternion"}}, "model.representation"),
        ({"model": {"input_smoothing_start_taps": 1}}, "model.input_smoothing_start_taps"),
        ({"model": {"input_smoothing_taps": 26}}, "model.input_smoothing_taps"),
        ({"model": {"input_smoothing_start_taps": 3}}, "needs model.input_smoothing_taps > 0"),
        ({"train": {"horizon_weight_power": -1}}, "train.horizon_weight_power must be >= 0"),
        ({"train": {"velocity_weight": float("nan")}}, "train.velocity_weight must be >= 0"),
        (
            {"train": {"augment_noise_camera_share": 1.5}},
            "train.augment_noise_camera_share must be in [0, 1]",
        ),
    ],
)
def test_config_file_rejects_bad_keys_and_values_naming_them(tmp_path, content, message):
    path = tmp_path / "run.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ForecasterError, match=re.escape(message)) as error:
        load_config(path)
    assert str(path) in str(error.value)


def test_config_file_applies_on_top_of_a_preset(tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps({"model": {"latent": 8}, "train": {"betas": [0.9, 0.99]}}))
    config = load_config(path, preset("paper"))
    assert config.model.latent == 8 and config.train.betas == (0.9, 0.99)
    assert config.model.encoder_hidden == 1024
    assert RunConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config


def test_overrides():
    config = apply_overrides(RunConfig(), ["latent=8", "train.lr=3e-4", "global_critic=false"])
    assert config.model.latent == 8 and config.train.lr == 3e-4
    assert config.model.global_critic is False
    for bad, message in (("latent", "key=value"), ("nope=1", "unknown config key 'nope'")):
        with pytest.raises(ForecasterError, match=message):
            apply_overrides(RunConfig(), [bad])


def _attribute_reads(path: Path) -> set[str]:
    """Names read as ``something.name`` anywhere in a module (its syntax tree, not its text)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {
        node.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load)
    }


def test_every_config_field_is_read_somewhere():
    config_module = SOURCE / "model" / "config.py"
    reads = set().union(*(_attribute_reads(p) for p in SOURCE.rglob("*.py") if p != config_module))
    # the config module may read a field itself (validation in __post_init__, derived values)
    tree = ast.parse(config_module.read_text(encoding="utf-8"))
    self_reads = {
        node.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Attribute)
        and isinstance(node.value, ast.Name)
        and node.value.id == "self"
        and isinstance(node.ctx, ast.Load)
    }
    for cls in (ModelConfig, TrainConfig):
        for field in dataclasses.fields(cls):
            assert field.name in reads | self_reads, f"{cls.__name__}.{field.name} is never read"


# -- training ------------------------------------------------------------------------


def test_mpjpe_loss_weighs_each_joint_by_its_mm_and_needs_positions():
    config = apply_overrides(TINY, ["ground_truth_loss=mpjpe"])
    data = synthetic_data(config)
    scale = feature_scale(config, data)
    std = data.normalizer.std[data.normalizer.used]
    assert scale.shape == (data.normalizer.n_used,)
    np.testing.assert_allclose(scale.numpy() * std.mean(), std, rtol=1e-5)
    # the loss of a batch is the mean joint error in mm over the mean std
    observed, future, _ = data.validation
    shifted = future.clone()
    shifted[..., 0] += 1.0  # one feature off by one normalised unit = std[0] mm
    loss = losses.ground_truth(shifted, future, "mpjpe", scale)
    joints = data.normalizer.n_used // 3
    assert float(loss) == pytest.approx(std[0] / std.mean() / joints, rel=1e-5)
    assert feature_scale(TINY, data) is None
    with pytest.raises(ForecasterError, match="mpjpe needs the xyz representation"):
        RunConfig(dataclasses.replace(config.model, representation="expmap"), config.train)


def test_radians_loss_weighs_each_angle_by_its_radians_and_needs_expmap():
    config = apply_overrides(TINY, ["representation=expmap", "layout=h36m32",
                                    "ground_truth_loss=radians"])  # fmt: skip
    rng = np.random.default_rng(0)
    spread = rng.uniform(0.01, 0.5, 99)  # still and moving angles
    spread[:3] = 500.0  # the root's position, in mm: it must not swamp the angles
    sequences = [rng.normal(0, 1, (80, 99)) * spread for _ in range(2)]
    data = prepare_data(config, sequences, [0, 1], sequences[:1], [0])
    scale = feature_scale(config, data).numpy()
    used = np.flatnonzero(data.normalizer.used)
    std = data.normalizer.std[used]
    root, angles = used < 6, used >= 6
    np.testing.assert_array_equal(scale[root], 1.0)  # the root keeps its normalised weight
    np.testing.assert_allclose(scale[angles] * std[angles].mean(), std[angles], rtol=1e-5)
    observed, future, _ = data.validation
    first = int(np.flatnonzero(angles)[0])
    shifted = future.clone()
    shifted[..., first] += 1.0  # one angle off by one normalised unit = its std in rad
    loss = losses.ground_truth(shifted, future, "radians", torch.from_numpy(scale))
    expected = std[first] / std[angles].mean() / data.normalizer.n_used
    assert float(loss) == pytest.approx(expected, rel=1e-5)
    scale = torch.from_numpy(scale)
    # the same error on a still angle and on a moving one counts by its radians
    still = int(np.flatnonzero(angles)[np.argmin(std[angles])])
    moving = int(np.flatnonzero(angles)[np.argmax(std[angles])])
    errors = []
    for index in (still, moving):
        off = future.clone()
        off[..., index] += 1.0
        errors.append(float(losses.ground_truth(off, future, "radians", scale)))
    assert errors[1] / errors[0] == pytest.approx(std[moving] / std[still], rel=1e-4)
    with pytest.raises(ForecasterError, match="radians needs the expmap representation"):
        apply_overrides(TINY, ["ground_truth_loss=radians"])
    trainer = Trainer(config, data)
    assert np.isfinite(trainer.train_step()["loss"])
    mixed = apply_overrides(config, ["ground_truth_loss=l1_radians"])
    mixed_scale = feature_scale(mixed, data)
    torch.testing.assert_close(mixed_scale, (1 + scale) / 2)  # every feature, the root at 1
    assert (mixed_scale[torch.from_numpy(root)] == 1).all()
    error = torch.randn(future.shape, generator=torch.Generator().manual_seed(3))
    both = losses.ground_truth(future + error, future, "l1_radians", mixed_scale)
    l1 = losses.ground_truth(future + error, future, "l1")
    radians = losses.ground_truth(future + error, future, "radians", scale)
    assert float(both) == pytest.approx((float(l1) + float(radians)) / 2, rel=1e-5)
    both = losses.ground_truth(shifted, future, "l1_radians", mixed_scale)
    l1 = losses.ground_truth(shifted, future, "l1")
    radians = losses.ground_truth(shifted, future, "radians", scale)
    assert float(both) == pytest.approx((float(l1) + float(radians)) / 2, rel=1e-5)
    with pytest.raises(ForecasterError, match="l1_radians needs the expmap representation"):
        apply_overrides(TINY, ["ground_truth_loss=l1_radians"])


def test_default_config_trains_one_step_and_validates():
    config = apply_overrides(RunConfig(), ["val_windows=8", "protocol_validation=false"])
    trainer = Trainer(config, synthetic_data(config))
    before = state(trainer.model)
    logs = trainer.train_step()
    assert trainer.step == 1
    assert all(np.isfinite(v) for v in logs.values())
    assert {"loss", "gt_pose", "w_chain", "critic_w_pose", "gp_local"} <= logs.keys()
    assert any(not torch.equal(before[k], v) for k, v in trainer.model.state_dict().items())
    metrics = trainer.validate()
    assert np.isfinite(metrics["val_err_mean"]) and "val_err_80" in metrics


def test_weight_decay_shrinks_each_generator_weight_by_lr_times_decay_of_itself():
    data = synthetic_data(TINY)
    plain, decayed = (
        Trainer(apply_overrides(TINY, [f"weight_decay={wd}"]), data) for wd in (0, 0.5)
    )
    before = {k: v.clone() for k, v in plain.model.generator.state_dict().items()}
    critics = {k: v.clone() for k, v in plain.model.state_dict().items() if "critic" in k}
    lr = plain.learning_rate(0)
    plain.train_step()
    decayed.train_step()
    after_plain, after_decayed = (
        plain.model.generator.state_dict(),
        decayed.model.generator.state_dict(),
    )
    params = {name for name, _ in plain.model.generator.named_parameters()}
    assert params
    for name in params:  # same gradients at the first step: AdamW only adds -lr*wd*w
        torch.testing.assert_close(
            after_plain[name] - after_decayed[name], lr * 0.5 * before[name], atol=1e-6, rtol=1e-4
        )
    for name, value in decayed.model.state_dict().items():
        if name in critics:  # the critics are not decayed
            torch.testing.assert_close(value, plain.model.state_dict()[name])
    with pytest.raises(ForecasterError, match="weight_decay"):
        apply_overrides(TINY, ["weight_decay=-1"])


@pytest.mark.parametrize(
    "switches",
    [
        ["local_critics=false", "global_critic=false"],
        ["sub_gans=false"],
        ["action_conditioning=false", "critic_sees_observed=false"],
        ["critic_steps=2", "ground_truth_loss=l2"],
        ["ground_truth_loss=mpjpe", "velocity_weight=0.5"],
        ["ground_truth_loss=mpjpe", "bone_weight=0.5"],
    ],
)
def test_ablations_train(switches):
    config = apply_overrides(TINY, switches)
    trainer = Trainer(config, synthetic_data(config))
    logs = trainer.train_step()
    assert np.isfinite(logs["loss"])
    assert ("w_chain" in logs) == config.model.local_critics
    assert ("gt_bone" in logs) == (config.train.bone_weight > 0)


def test_bone_weight_adds_the_forecasts_bone_length_error_against_the_real_future():
    config = apply_overrides(TINY, ["bone_weight=3.0"])
    data = synthetic_data(config)
    trainer = Trainer(config, data)
    observed, future = data.validation[0][:4], data.validation[1][:4]
    out = trainer.model.generator.generate(observed)
    total, terms = losses.generator_objective(
        trainer.model, observed, future, out, config.train, None, None, trainer.positions
    )
    plain = dataclasses.replace(config.train, bone_weight=0.0)
    total_plain, _ = losses.generator_objective(trainer.model, observed, future, out, plain)
    positions = trainer.positions
    expected = positions.bones(positions(out.future)) - positions.bones(positions(future))
    assert terms["gt_bone"] > 0
    torch.testing.assert_close(terms["gt_bone"], expected.abs().mean())
    torch.testing.assert_close(total, total_plain + 3.0 * terms["gt_bone"])
    assert "gt_bone" in loss_names(config)
    with pytest.raises(ForecasterError, match="joint positions"):
        losses.generator_objective(trainer.model, observed, future, out, config.train)
    with pytest.raises(ForecasterError, match="bone_weight scores the forecast's bone lengths"):
        apply_overrides(TINY, ["representation=expmap", "layout=h36m32", "bone_weight=1"])


def test_same_seed_same_run_and_another_seed_differs(tmp_path):
    data = synthetic_data(TINY)
    runs = [fit(TINY, data, tmp_path / name, progress=False) for name in ("a", "b")]
    assert_same_state(state(runs[0].model), state(runs[1].model))
    assert metric_rows(tmp_path / "a") == metric_rows(tmp_path / "b")
    other = fit(apply_overrides(TINY, ["seed=1"]), data, tmp_path / "c", progress=False)
    assert not torch.equal(
        other.model.generator.aggregation.hidden.weight,
        runs[0].model.generator.aggregation.hidden.weight,
    )


def test_run_directory_and_checkpoint_round_trip(tmp_path):
    trainer = fit(TINY, synthetic_data(TINY), tmp_path, progress=False)
    for name in ("config.json", "metrics.csv", "curves.png", "last.pt", "best.pt"):
        assert (tmp_path / name).is_file(), name
    assert RunConfig.from_dict(json.loads((tmp_path / "config.json").read_text())) == TINY
    model, meta = load_checkpoint(tmp_path / "last.pt")
    assert meta["step"] == TINY.train.steps and meta["config"] == TINY
    assert meta["chain_dims"] == trainer.data.chain_dims
    assert meta["normalizer"] == trainer.data.normalizer.to_dict()
    assert_same_state(state(model), state(trainer.model))
    observed = trainer.data.validation[0][:2]
    trainer.model.eval()
    with torch.no_grad():
        torch.testing.assert_close(model.generator(observed), trainer.model.generator(observed))
    rows = metric_rows(tmp_path)
    validated = [int(r["step"]) for r in rows if r["val_err_mean"]]
    assert validated == [0, 3, 6]
    assert [int(r["step"]) for r in rows if r["loss"]] == [2, 4, 6]
    steps = [int(r["step"]) for r in rows]
    assert steps == sorted(set(steps))  # one row per step: the last step's losses and scores
    assert rows[-1]["loss"] and rows[-1]["val_err_mean"]


def test_init_from_may_lack_the_input_smoother_and_refuses_other_mismatches(tmp_path):
    data = synthetic_data(TINY)
    fit(TINY, data, tmp_path / "plain", progress=False)
    start = f"init_from={tmp_path / 'plain' / 'last.pt'}"
    smoothed = Trainer(apply_overrides(TINY, [start, "input_smoothing_taps=3"]), data)
    plain = Trainer(apply_overrides(TINY, [start]), data)
    weights = state(smoothed.model)
    for key, value in state(plain.model).items():
        assert torch.equal(value, weights.pop(key)), key
    assert {k.split(".")[1] for k in weights} == {"input_smoother"}
    with pytest.raises(ForecasterError, match="init_from does not fit"):
        Trainer(apply_overrides(TINY, [start, "latent=5"]), data)


def test_init_from_a_plain_aggregation_widens_it_with_zeros_so_the_forecast_is_unchanged(tmp_path):
    data = synthetic_data(TINY)
    fit(TINY, data, tmp_path / "plain", progress=False)
    start = f"init_from={tmp_path / 'plain' / 'last.pt'}"
    plain = Trainer(apply_overrides(TINY, [start]), data).model.generator.eval()
    wide = Trainer(apply_overrides(TINY, [start, "aggregation_observed_frames=6"]), data)
    generator = wide.model.generator.eval()
    weight = generator.aggregation.hidden.weight
    n_features = data.validation[0].shape[-1]
    assert weight.shape[1] == plain.aggregation.hidden.weight.shape[1] + 6 * n_features
    assert (weight[:, -6 * n_features :] == 0).all()
    observed = data.validation[0][:4]
    with torch.no_grad():
        torch.testing.assert_close(generator(observed), plain(observed))
    fit(apply_overrides(TINY, ["aggregation_observed_frames=6"]), data, tmp_path / "six",
        progress=False)  # fmt: skip
    narrower = f"init_from={tmp_path / 'six' / 'last.pt'}"
    with pytest.raises(ForecasterError, match="init_from does not fit"):
        Trainer(apply_overrides(TINY, [narrower, "aggregation_observed_frames=8"]), data)


def test_checkpoint_errors_name_the_file(tmp_path):
    fit(TINY, synthetic_data(TINY), tmp_path, progress=False)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((tmp_path / "last.pt").read_bytes()[:2000])
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    for path in (tmp_path / "missing.pt", truncated, text, other):
        with pytest.raises(ForecasterError, match=re.escape(path.name)):
            load_checkpoint(path)


@pytest.mark.parametrize(
    "extra",
    [
        [],
        [
            "ema_decay=0.5",
            "augment_noise_mm=10",
            "augment_mirror=0.5",
            "augment_bone_scale=0.1",
            "augment_speed=0.1",
            "augment_rotation_deg=20",
        ],
    ],  # fmt: skip
)
def test_resume_after_a_kill_continues_exactly(tmp_path, monkeypatch, extra):
    config = apply_overrides(TINY, ["log_every=3", *extra])  # rows match where intervals align
    data = synthetic_data(config)
    straight = fit(config, data, tmp_path / "straight", progress=False)
    original = Trainer.train_step

    def killed_after_step_3(self):
        if self.step == 4:
            raise KeyboardInterrupt
        return original(self)

    monkeypatch.setattr(Trainer, "train_step", killed_after_step_3)
    with pytest.raises(KeyboardInterrupt):
        fit(config, data, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(Trainer, "train_step", original)
    resumed = fit(config, data, tmp_path / "resumed", resume=True, progress=False)
    assert resumed.step == straight.step == config.train.steps
    assert_same_state(state(resumed.model), state(straight.model))
    assert_same_state(
        resumed.generator_optimizer.state_dict()["state"][0],
        straight.generator_optimizer.state_dict()["state"][0],
    )
    assert metric_rows(tmp_path / "resumed") == metric_rows(tmp_path / "straight")
    if straight.ema is not None:  # the moving average resumes too
        assert_same_state(state(resumed.ema.module), state(straight.ema.module))


def test_cli_reports_user_errors_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"model": {"hidden": 5}}))
    assert main(["--out", str(tmp_path / "run"), "--config", str(bad)]) == 1
    assert "config.model: unknown key 'hidden'" in capsys.readouterr().err
    assert main(["--out", str(tmp_path / "run"), "--resume"]) == 1
    assert "checkpoint not found" in capsys.readouterr().err
    fit(TINY, synthetic_data(TINY), tmp_path / "done", progress=False)
    assert main(["--out", str(tmp_path / "done")]) == 1
    assert "already holds a run" in capsys.readouterr().err


def test_a_config_file_is_judged_with_its_set_values(tmp_path):
    file = tmp_path / "jitter.json"  # valid only on expmap, which --set chooses
    file.write_text(json.dumps({"train": {"augment_noise_rad": 0.02, "lr": 0.01}}))
    parser = train_module.build_parser()
    args = parser.parse_args(
        ["--out", str(tmp_path / "run"), "--config", str(file), "--steps", "7"]
        + ["--set", "model.representation=expmap", "--set", "layout=h36m32", "--set", "lr=0.005"]
    )
    config = train_module.resolve_config(args)
    assert config.model.representation == "expmap" and config.model.layout == "h36m32"
    assert config.train.augment_noise_rad == 0.02
    assert config.train.lr == 0.005 and config.train.steps == 7  # --set, then --steps win
    alone = parser.parse_args(["--out", str(tmp_path / "run"), "--config", str(file)])
    with pytest.raises(ForecasterError, match=r"jitter.json: train.augment_noise_rad"):
        train_module.resolve_config(alone)


def test_cli_resume_refuses_a_changed_config(tmp_path, capsys):
    fit(TINY, synthetic_data(TINY), tmp_path, progress=False)
    args = train_module.build_parser().parse_args(
        ["--out", str(tmp_path), "--resume", "--set", "latent=8", "--steps", "9"]
    )
    with pytest.raises(ForecasterError, match="model.latent"):
        train_module.resolve_config(args)
    args = train_module.build_parser().parse_args(
        ["--out", str(tmp_path), "--resume", "--steps", "9"]
    )
    assert train_module.resolve_config(args) == apply_overrides(TINY, ["steps=9"])


# -- distributed ---------------------------------------------------------------------


def _distributed_worker(rank: int, world: int, folder: str) -> None:
    dist.init_process_group(
        "gloo", init_method=f"file://{folder}/rendezvous", rank=rank, world_size=world
    )
    try:
        config = apply_overrides(TINY, ["steps=3"])
        trainer = fit(config, synthetic_data(config), Path(folder) / "run", progress=False)
        torch.save(trainer.model.state_dict(), Path(folder) / f"rank{rank}.pt")
    finally:
        dist.destroy_process_group()


def test_distributed_processes_keep_identical_parameters(tmp_path):
    mp.spawn(_distributed_worker, args=(2, str(tmp_path)), nprocs=2, join=True)
    ranks = [torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in range(2)]
    assert_same_state(ranks[0], ranks[1])
    single = fit(
        apply_overrides(TINY, ["steps=3"]), synthetic_data(TINY), tmp_path / "one", progress=False
    )
    # two processes average gradients over twice the windows: a different run
    assert not torch.equal(
        single.model.generator.aggregation.hidden.weight,
        ranks[0]["generator.aggregation.hidden.weight"],
    )
    assert (tmp_path / "run" / "last.pt").is_file()


# -- real data -----------------------------------------------------------------------


def test_tiny_model_beats_zero_velocity_on_one_real_sequence(data_dir, tmp_path):
    from forecaster.data.features import to_features
    from forecaster.data.h36m import downsample, read_sequence

    path = data_dir / "S1" / "walking_1.txt.gz"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    config = apply_overrides(
        TINY,
        [
            "encoder_hidden=32",
            "decoder_hidden=32",
            "latent=8",
            "agg_hidden=64",
            "batch_size=16",
            "steps=300",
            "lr=3e-3",
            "val_windows=128",
            "validate_every=300",
            "checkpoint_every=300",
            "log_every=100",
        ],
    )
    features = to_features(downsample(read_sequence(path)), "xyz", "h36m17")
    data = prepare_data(config, [features], [0], [features], [0])
    fit(config, data, tmp_path, progress=False)
    rows = [r for r in metric_rows(tmp_path) if r["val_err_mean"]]
    zero_velocity, trained = rows[0], rows[-1]
    assert int(zero_velocity["step"]) == 0 and int(trained["step"]) == 300
    for key in ("val_err_80", "val_err_160", "val_err_400", "val_err_mean"):
        assert float(trained[key]) < 0.8 * float(zero_velocity[key]), key


def test_protocol_validation_of_an_untrained_model_is_the_golden_zero_velocity(data_dir, golden):
    from forecaster.data.features import to_features
    from forecaster.data.h36m import load_subjects
    from forecaster.evaluation.protocols import average

    config = apply_overrides(TINY, ["representation=expmap", "layout=h36m32"])
    s11 = load_subjects(data_dir, ["S11"])
    features = [to_features(seq, "expmap", "h36m32") for seq in s11.values()]
    data = prepare_data(config, features, [0] * len(features), features[:1], [0], s11)
    metrics = Trainer(config, data).validate()
    expected = average(golden["srnn8_euler"]["zero_velocity"])
    for ms, value in expected.items():
        assert metrics[f"srnn8_{ms}"] == pytest.approx(value, abs=1e-3), ms


def test_train_on_validation_adds_s11_to_the_training_windows(monkeypatch):
    from forecaster.model import training_data

    rng = np.random.RandomState(0)
    subjects = ("S1", "S6", "S7", "S8", "S9", "S11")
    raw = {(s, "walking", 1): rng.normal(0, 0.1, (60 + 10 * i, 99)) for i, s in enumerate(subjects)}
    asked: list[tuple[str, ...]] = []

    def fake_load(root, wanted, recorded_rate=False):
        asked.append(tuple(wanted))
        return {key: seq for key, seq in raw.items() if key[0] in wanted}

    monkeypatch.setattr(training_data, "load_subjects", fake_load)
    config = apply_overrides(TINY, ["model.representation=expmap", "model.layout=h36m32"])
    frames = {}
    for on in (False, True):
        run = apply_overrides(config, [f"train_on_validation={str(on).lower()}"])
        data = training_data.load_data(run, "unused")
        frames[on] = data.train._data.shape[0]
    assert "S5" not in {s for wanted in asked for s in wanted}
    assert frames[True] - frames[False] == raw[("S11", "walking", 1)].shape[0]


RECORDED_SUBJECTS = ("S1", "S6", "S7", "S8", "S9", "S11")


def fake_recordings(monkeypatch, seed: int) -> dict:
    """50 Hz random walking recordings of every subject but S5, served by
    ``training_data.load_subjects`` (its 25 Hz even frames unless ``recorded_rate``)."""
    from forecaster.model import training_data

    rng = np.random.RandomState(seed)
    recorded = {(s, "walking", 1): rng.normal(0, 0.1, (121 + 10 * i, 99)) for i, s in
                enumerate(RECORDED_SUBJECTS)}  # fmt: skip

    def fake_load(root, wanted, recorded_rate=False):
        out = {key: seq for key, seq in recorded.items() if key[0] in wanted}
        return out if recorded_rate else {key: seq[::2] for key, seq in out.items()}

    monkeypatch.setattr(training_data, "load_subjects", fake_load)
    return recorded


def test_odd_frame_sequences_add_each_recordings_odd_frames_to_training_only(monkeypatch):
    from forecaster.data.features import to_features
    from forecaster.model import training_data

    recorded = fake_recordings(monkeypatch, 1)
    subjects = RECORDED_SUBJECTS
    config = apply_overrides(TINY, ["model.representation=expmap", "model.layout=h36m32"])
    plain = training_data.load_data(config, "unused")
    both = training_data.load_data(apply_overrides(config, ["odd_frame_sequences=true"]), "unused")
    train = [recorded[(s, "walking", 1)] for s in subjects[:-1]]
    even = np.concatenate([to_features(seq[::2], "expmap", "h36m32") for seq in train])
    odd = np.concatenate([to_features(seq[1::2], "expmap", "h36m32") for seq in train])
    used = plain.normalizer.used
    np.testing.assert_allclose(plain.train._data, plain.normalizer.normalize(even)[:, used],
                               rtol=1e-5, atol=1e-5)  # fmt: skip
    expected = np.concatenate([even, odd])
    np.testing.assert_allclose(both.train._data, both.normalizer.normalize(expected)[:, used],
                               rtol=1e-5, atol=1e-5)  # fmt: skip
    for a, b in zip(plain.validation, both.validation, strict=True):  # S11: the even frames
        torch.testing.assert_close(
            plain.normalizer.denormalize(a.numpy()) if a.dim() == 3 else a,
            both.normalizer.denormalize(b.numpy()) if b.dim() == 3 else b,
        )


def test_a_run_from_init_from_reads_its_features_with_that_checkpoints_normaliser(
    monkeypatch, tmp_path
):
    from forecaster.model import training_data
    from forecaster.model.distillation import Teacher

    fake_recordings(monkeypatch, 2)
    config = apply_overrides(TINY, ["model.representation=expmap", "model.layout=h36m32"])
    plain = training_data.load_data(config, "unused")
    start = tmp_path / "start.pt"
    fit(apply_overrides(config, ["steps=0"]), plain, tmp_path / "run", progress=False)
    (tmp_path / "run" / "last.pt").rename(start)
    odd = apply_overrides(config, ["odd_frame_sequences=true"])
    own = training_data.load_data(odd, "unused").normalizer
    assert not own.matches(plain.normalizer)  # twice the frames: other statistics
    inherited = training_data.load_data(apply_overrides(odd, [f"init_from={start}"]), "unused")
    assert inherited.normalizer.matches(plain.normalizer)
    # and the teacher that is the starting model reads the same features
    Teacher(apply_overrides(odd, [f"teacher={start}", "teacher_weight=1"]), inherited)
    xyz = apply_overrides(TINY, ["model.representation=xyz", "model.layout=h36m17"])
    with pytest.raises(ForecasterError, match="normalises 99 features"):
        training_data.load_data(apply_overrides(xyz, [f"init_from={start}"]), "unused")
