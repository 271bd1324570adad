"""A frozen teacher's forecast as a second ground truth (forecaster.model.distillation)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from forecaster.data.augmentation import mirror_chain_order, mirror_features
from forecaster.errors import ForecasterError
from forecaster.model import losses
from forecaster.model.checkpoint import load_checkpoint
from forecaster.model.config import TrainConfig, apply_overrides
from forecaster.model.distillation import Teacher
from forecaster.model.runtime import TorchPredictor
from forecaster.model.train import Trainer, fit, loss_names
from tests.model.test_train import TINY, state, synthetic_data


@pytest.fixture(scope="module")
def teacher_run(tmp_path_factory):
    """A wider tiny model trained on the student's data: (its last.pt, the data)."""
    data = synthetic_data(TINY)
    folder = tmp_path_factory.mktemp("teacher")
    config = apply_overrides(TINY, ["encoder_hidden=24", "decoder_hidden=24"])
    fit(config, data, folder, progress=False)
    return folder / "last.pt", data


def student(teacher_path, weight: float = 1.0):
    return apply_overrides(TINY, [f"teacher={teacher_path}", f"teacher_weight={weight}"])


def test_the_teacher_term_is_the_ground_truth_loss_to_the_teachers_forecast(teacher_run):
    _, data = teacher_run
    trainer = Trainer(TINY, data)
    observed, future = data.validation[0][:4], data.validation[1][:4]
    out = trainer.model.generator.generate(observed)
    train = TrainConfig(teacher="x", teacher_weight=0.5, horizon_weight_power=0.5)
    _, terms = losses.generator_objective(trainer.model, observed, future, out, train, None, future)
    # a teacher that forecasts the real future is scored exactly as the real future is
    torch.testing.assert_close(terms["gt_teacher"], terms["gt_pose"])
    total_with, _ = losses.generator_objective(
        trainer.model, observed, future, out, train, None, future
    )
    total_without, plain = losses.generator_objective(
        trainer.model, observed, future, out, train, None, None
    )
    assert "gt_teacher" not in plain
    torch.testing.assert_close(total_with - total_without, 0.5 * terms["gt_teacher"])


def test_the_teacher_forecasts_with_its_posterior_mean_and_stays_frozen(teacher_run):
    path, data = teacher_run
    trainer = Trainer(student(path), data)
    reference, _ = load_checkpoint(path)
    observed = data.validation[0][:3]
    actions = torch.zeros(3, len(reference.chain_names), dtype=torch.long)
    with torch.no_grad():
        expected = reference.generator(observed, actions)
    torch.testing.assert_close(trainer.teacher.forecast(observed, actions), expected)
    (member,) = trainer.teacher.members
    frozen = state(member.generator)
    logs = [trainer.train_step() for _ in range(2)]
    trainer.validate()
    assert all("gt_teacher" in row and row["gt_teacher"] > 0 for row in logs)
    after = state(member.generator)
    assert all(torch.equal(frozen[k], after[k]) for k in frozen)
    teacher = member.generator
    assert not teacher.training and not any(p.requires_grad for p in teacher.parameters())
    assert trainer.teacher.forecast(observed, actions).grad_fn is None


def test_the_teacher_moves_the_students_update(teacher_run):
    path, data = teacher_run
    updates = []
    for weight in (0.0, 5.0):
        config = student(path, weight) if weight else TINY
        trainer = Trainer(config, data)
        before = state(trainer.model.generator)
        trainer.train_step()
        after = state(trainer.model.generator)
        updates.append({k: after[k] - before[k] for k in before})
    assert any(not torch.allclose(updates[0][k], updates[1][k]) for k in updates[0])


def test_a_teacher_of_other_features_is_refused_in_one_line(teacher_run, tmp_path):
    path, _ = teacher_run
    other = synthetic_data(TINY, seed=3)  # another training set: another normaliser
    with pytest.raises(ForecasterError, match="normalised differently") as refused:
        Teacher(student(path), other)
    assert "\n" not in str(refused.value)
    longer = apply_overrides(TINY, ["predicted=5"])
    fit(longer, synthetic_data(longer), tmp_path / "long", progress=False)
    with pytest.raises(ForecasterError, match="model.predicted is 5"):
        Teacher(student(tmp_path / "long" / "last.pt"), synthetic_data(TINY))
    with pytest.raises(ForecasterError, match="checkpoint not found"):
        Teacher(student(tmp_path / "missing.pt"), synthetic_data(TINY))


def test_several_teachers_give_the_mean_of_their_forecasts(teacher_run, tmp_path):
    from tests.model.test_steering import save_bank

    path, data = teacher_run
    second = tmp_path / "second"
    fit(apply_overrides(TINY, ["seed=5"]), data, second, progress=False)
    options = ["teacher_mirror_average=true"]
    one, two = (
        Teacher(apply_overrides(student(p), options), data) for p in (path, second / "last.pt")
    )
    both = Teacher(apply_overrides(student(f"{path}, {second / 'last.pt'}"), options), data)
    assert len(both.members) == 2
    observed = data.validation[0][:4]
    codes = torch.tensor([[0, 1, 2, 0, 1], [-1] * 5, [2, 2, 2, 2, 2], [-1, 0, -1, 1, -1]])
    a, b = one.forecast(observed, codes), two.forecast(observed, codes)
    assert (a - b).abs().max() > 1e-3  # two models that differ
    torch.testing.assert_close(both.forecast(observed, codes), (a + b) / 2)
    # under control: the mean of the two members' controlled forecasts, same draws
    rows = 2
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(rows, 5, TINY.model.latent, generator=g)
    targets = torch.tensor([[1, 1, 1, 1, 1], [0, 2, 0, 2, 0]])
    blend = torch.ones(rows, 5, TINY.model.predicted)
    donor = torch.tensor([2, 3])
    args = (observed, codes[:rows], noise, targets, blend, donor)
    torch.testing.assert_close(
        both.controlled(*args), (one.controlled(*args) + two.controlled(*args)) / 2
    )
    # the run trains with it, and a missing member is named
    bank = save_bank(tmp_path / "steer.pt")
    steered = [*options, "steer_weight=1.0", f"steer_classifier={bank}", "teacher_steer_weight=1"]
    trainer = Trainer(apply_overrides(student(f"{path},{second / 'last.pt'}"), steered), data)
    assert trainer.train_step()["gt_teacher"] > 0
    with pytest.raises(ForecasterError, match="checkpoint not found") as refused:
        Teacher(student(f"{path},{tmp_path / 'missing.pt'}"), data)
    assert "missing.pt" in str(refused.value)
    with pytest.raises(ForecasterError, match="names no checkpoint"):
        Teacher(student(" , "), data)


def test_teacher_settings_that_would_do_nothing_are_refused():
    with pytest.raises(ForecasterError, match="needs train.teacher "):
        TrainConfig(teacher_weight=1.0)
    with pytest.raises(ForecasterError, match="needs train.teacher_weight"):
        TrainConfig(teacher="x.pt")
    with pytest.raises(ForecasterError, match="teacher_reads_clean needs train.teacher "):
        TrainConfig(teacher_reads_clean=True, augment_noise_mm=5.0)
    with pytest.raises(ForecasterError, match="teacher reads what the model reads"):
        TrainConfig(teacher="x.pt", teacher_weight=1.0, teacher_reads_clean=True)
    for perturbation in ({"augment_bone_scale": 0.1}, {"augment_noise_rad": 0.05}):
        TrainConfig(teacher="x.pt", teacher_weight=1.0, teacher_reads_clean=True, **perturbation)
    with pytest.raises(ForecasterError, match="augment_noise_rad must be >= 0, got nan"):
        TrainConfig(augment_noise_rad=float("nan"))
    with pytest.raises(ForecasterError, match="teacher_mirror_average needs train.teacher "):
        TrainConfig(teacher_mirror_average=True)
    with pytest.raises(ForecasterError, match="needs train.teacher_mirror_average"):
        TrainConfig(teacher="x.pt", teacher_weight=1.0, teacher_mirror_unlabelled_only=True)
    mirrored = dict(teacher="x.pt", teacher_weight=1.0, teacher_mirror_average=True)
    with pytest.raises(ForecasterError, match="label-free windows to average"):
        TrainConfig(**mirrored, teacher_mirror_unlabelled_only=True)
    TrainConfig(
        **mirrored,
        teacher_mirror_unlabelled_only=True,
        augment_mirror=0.5,
        augment_mirror_unlabelled=True,
    )


@pytest.mark.parametrize("reads_clean", [False, True])
def test_the_teacher_reads_the_clean_window_only_when_asked(teacher_run, reads_clean, tmp_path):
    """Both of the teacher's forecasts (uncontrolled and, under steering, controlled)."""
    from tests.model.test_steering import save_bank

    path, data = teacher_run
    options = [
        "augment_noise_mm=30",
        "augment_bone_scale=0.1",
        f"teacher_reads_clean={str(reads_clean).lower()}",
        "steer_weight=1.0",
        f"steer_classifier={save_bank(tmp_path / 'steer.pt')}",
        "teacher_steer_weight=1.0",
    ]
    trainer = Trainer(apply_overrides(student(path), options), data)
    observed, _, _, _, clean = trainer._batches(torch.Generator().manual_seed(0))[-1]
    assert (observed - clean).abs().mean() > 0.01
    seen, seen_controlled = [], []
    forecast, controlled = trainer.teacher.forecast, trainer.teacher.controlled
    trainer.teacher.forecast = lambda x, actions: seen.append(x) or forecast(x, actions)
    trainer.teacher.controlled = lambda x, *rest: seen_controlled.append(x) or controlled(x, *rest)
    trainer.step = 0  # the batch drawn above is step 0's
    trainer.train_step()
    wanted = clean if reads_clean else observed
    torch.testing.assert_close(seen[0], wanted)
    torch.testing.assert_close(seen_controlled[0], wanted)


def test_the_mirror_averaged_teacher_forecasts_what_the_served_mirror_average_does(teacher_run):
    path, data = teacher_run
    config = apply_overrides(student(path), ["teacher_mirror_average=true"])
    teacher = Teacher(config, data)
    reference, _ = load_checkpoint(path)
    served = TorchPredictor(
        reference.generator,
        data.normalizer,
        dataclasses.replace(config.model, mirror_average=True),
    )
    observed = data.validation[0][:3]
    assert len(reference.chain_names) == 5  # torso, two arms, two legs
    codes = np.array([[0, 1, 2, 0, 1], [1, 1, 1, 1, 1], [-1, 2, -1, 0, 0]])  # differ by chain
    raw = data.normalizer.denormalize(observed.numpy())
    expected = served.predict(raw, config.model.predicted, actions=codes)
    got = teacher.forecast(observed, torch.from_numpy(codes))
    np.testing.assert_allclose(
        data.normalizer.denormalize(got.numpy()), expected, rtol=1e-4, atol=1e-3
    )

    # mirror-averaged: the forecast of a mirrored window is the mirror image of the forecast
    def mirror(frames):  # normalised features -> their mirror image, normalised
        flipped = mirror_features(data.normalizer.denormalize(frames.numpy()), "xyz", "h36m17")
        return torch.from_numpy(data.normalizer.normalize(flipped))

    swap = list(mirror_chain_order(reference.chain_names))
    mirrored = teacher.forecast(mirror(observed), torch.from_numpy(codes[:, swap]))
    torch.testing.assert_close(mirror(mirrored), got, rtol=1e-4, atol=1e-4)
    # and it is not the plain forecast (the two members differ)
    plain = Teacher(student(path), data).forecast(observed, torch.from_numpy(codes))
    assert (plain - got).abs().max() > 1e-4
    # unlabelled only: the row without any label is averaged, the labelled rows are plain
    only = apply_overrides(
        config,
        [
            "augment_mirror=0.5",
            "augment_mirror_unlabelled=true",
            "teacher_mirror_unlabelled_only=true",
        ],
    )
    mixed = Teacher(only, data).forecast(observed, torch.from_numpy(codes))
    codes[2] = -1
    unlabelled = Teacher(only, data).forecast(observed, torch.from_numpy(codes))
    torch.testing.assert_close(mixed, plain)
    torch.testing.assert_close(unlabelled[:2], plain[:2])
    averaged = teacher.forecast(observed, torch.from_numpy(codes))
    torch.testing.assert_close(unlabelled[2], averaged[2])
    assert (unlabelled[2] - Teacher(student(path), data).forecast(
        observed, torch.from_numpy(codes))[2]).abs().max() > 1e-4  # fmt: skip


def test_the_steered_forecasts_are_scored_against_the_teachers_under_the_same_controls(
    teacher_run, tmp_path
):
    from tests.model.test_steering import save_bank

    path, data = teacher_run
    bank = save_bank(tmp_path / "steer.pt")
    options = [
        "steer_weight=1.0",
        f"steer_classifier={bank}",
        "action_dropout=0.0",
        "teacher_steer_weight=2.0",
    ]
    with pytest.raises(ForecasterError, match="teacher_steer_weight needs"):
        apply_overrides(TINY, options[:3] + ["teacher_steer_weight=2.0"])
    with pytest.raises(ForecasterError, match="teacher_steer_weight needs"):  # no steering
        apply_overrides(student(path), ["teacher_steer_weight=2.0"])
    wider = apply_overrides(student(path), ["encoder_hidden=24", "decoder_hidden=24"])
    # a student that starts as its teacher: the same controlled forecast, a zero term
    same = Trainer(apply_overrides(wider, [*options, f"init_from={path}"]), data)
    # a student of other weights: the term is its distance from the teacher's forecast
    other = Trainer(apply_overrides(wider, options), data)
    for trainer, zero in ((same, True), (other, False)):
        trainer.model.eval()  # z = the posterior mean, as the teacher forecasts
        observed, future, actions, labels, clean = trainer._batches(
            torch.Generator().manual_seed(0)
        )[-1]
        out = trainer.model.generator.generate(observed, actions)

        def controlled(rows, noise, targets, blend, donor, teacher=trainer.teacher, seen=clean,
                       labelled=actions):  # fmt: skip
            return teacher.controlled(seen, labelled[:rows], noise, targets, blend, donor)

        rng = torch.Generator().manual_seed(1)
        total, terms = trainer.steering.loss(
            trainer.model, observed, future, actions, labels, out.mu, rng, controlled,
            trainer.feature_scale,
        )  # fmt: skip
        rng = torch.Generator().manual_seed(1)
        plain, _ = trainer.steering.loss(
            trainer.model, observed, future, actions, labels, out.mu, rng
        )
        assert torch.isclose(total - plain, 2.0 * terms["steer_teacher"], atol=1e-6)
        if zero:
            assert terms["steer_teacher"].item() < 1e-5
        else:
            assert terms["steer_teacher"].item() > 1e-3
    logs = other.train_step()
    assert "steer_teacher" in logs and "steer_teacher" in loss_names(other.config)
