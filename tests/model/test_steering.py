"""The steering loss that makes control matter in training (forecaster.model.steering)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from forecaster.errors import ForecasterError
from forecaster.model.action_classifier import (
    VIEWS,
    ActionClassifier,
    ClassifierBank,
    ClassifierConfig,
    view_joints,
)
from forecaster.model.config import apply_overrides
from forecaster.model.control_inputs import PAPER_TRANSITION, transition_ramp
from forecaster.model.steering import STEER_TERMS, Steering
from forecaster.model.steering import _accel as steering_accel
from forecaster.model.steering import _speed as steering_speed
from forecaster.model.train import Trainer, fit
from tests.model.test_train import TINY, state, synthetic_data


def save_bank(path, arch: str = "cnn"):
    cfg = ClassifierConfig(hidden=8, layers=2, arch=arch)
    torch.manual_seed(0)
    models = {v: ActionClassifier(cfg, len(view_joints(v, cfg.layout))).eval() for v in VIEWS}
    ClassifierBank(cfg, models).save(path)
    return path


@pytest.fixture
def classifier_path(tmp_path):
    return save_bank(tmp_path / "steer.pt")


def steered(classifier_path, *extra):
    return apply_overrides(
        TINY, ["steer_weight=1.0", f"steer_classifier={classifier_path}", *extra]
    )


def perturb_generator(trainer):
    """An untrained decoder's output layer is zero: perturb it so gradients flow."""
    with torch.no_grad():
        for p in trainer.model.generator.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=torch.Generator().manual_seed(2)))


def steering_loss(trainer):
    """The steering loss and its terms on the trainer's last batch, with fixed draws."""
    observed, future, actions, labels, _ = trainer._batches(torch.Generator().manual_seed(0))[-1]
    out = trainer.model.generator.generate(observed, actions)
    return trainer.steering.loss(
        trainer.model, observed, future, actions, labels, out.mu, torch.Generator().manual_seed(1)
    )


def test_positions_invert_the_normaliser(classifier_path):
    config = steered(classifier_path)
    data = synthetic_data(config)
    trainer = Trainer(config, data)
    observed = data.validation[0][:3]  # (3, T, D) normalised
    mm = trainer.steering.positions(observed)
    expected = data.normalizer.denormalize(observed.numpy())
    assert mm.shape == (3, observed.shape[1], 17, 3)
    np.testing.assert_allclose(mm.flatten(2).numpy(), expected, atol=1e-3)


def test_controls_follow_the_control_api(classifier_path):
    config = steered(classifier_path)
    trainer = Trainer(config, synthetic_data(config))
    labels = torch.tensor([0, 1, 2, 3, 4, 5, 6, 7])
    rng = torch.Generator().manual_seed(0)
    donor, chain, targets, blend = trainer.steering.controls(8, labels, rng)
    ramp = torch.from_numpy(transition_ramp(PAPER_TRANSITION, config.model.predicted))
    assert (chain[:4] == -1).all() and ((chain[4:] >= 0) & (chain[4:] < 5)).all()
    for row in range(8):
        if chain[row] < 0:  # transfer: every chain ramps to the donor's action
            assert torch.equal(blend[row], ramp.expand(5, -1))
            assert (targets[row] == labels[donor[row]]).all()
        else:  # chain control: one chain at weight 1, the others untouched
            picked = torch.zeros(5, dtype=torch.bool)
            picked[chain[row]] = True
            assert (blend[row][picked] == 1).all() and (blend[row][~picked] == 0).all()
            assert (targets[row][picked] == labels[donor[row]]).all()
            assert (targets[row][~picked] == -1).all()


def test_steering_trains_the_action_pathway(classifier_path):
    """The steering loss reaches the action embeddings, which the plain losses barely do."""
    config = steered(classifier_path, "action_dropout=0.0")
    trainer = Trainer(config, synthetic_data(config))
    perturb_generator(trainer)
    total, terms = steering_loss(trainer)
    assert set(terms) == set(STEER_TERMS)
    assert all(torch.isfinite(v) for v in terms.values())
    total.backward()
    for chain in trainer.model.generator.chains:
        grad = chain.action_embedding.weight.grad
        assert grad is not None and grad.abs().sum() > 0


def test_several_steering_banks_each_score_the_forecast(classifier_path, tmp_path):
    """An ensemble's loss is the mean of its members' cross-entropies."""
    gru = save_bank(tmp_path / "gru.pt", "gru")
    losses = {}
    for name, paths in (("cnn", f"{classifier_path}"), ("gru", f"{gru}"),
                        ("both", f"{classifier_path}, {gru}")):  # fmt: skip
        config = steered(paths, "action_dropout=0.0")
        trainer = Trainer(config, synthetic_data(config))
        assert len(trainer.steering.banks) == (2 if name == "both" else 1)
        _, terms = steering_loss(trainer)
        losses[name] = terms["steer_action"].item()
    assert losses["both"] == pytest.approx((losses["cnn"] + losses["gru"]) / 2, rel=1e-5)


def test_steered_run_logs_its_terms_and_stays_deterministic(classifier_path, tmp_path):
    config = steered(classifier_path)
    data = synthetic_data(config)
    a = fit(config, data, tmp_path / "a", progress=False)
    b = fit(config, data, tmp_path / "b", progress=False)
    header = (tmp_path / "a" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert set(STEER_TERMS) <= set(header)
    for key, value in state(a.model).items():
        assert torch.equal(value, state(b.model)[key]), key


def test_init_from_starts_from_a_checkpoint(classifier_path, tmp_path):
    data = synthetic_data(TINY)
    first = fit(TINY, data, tmp_path / "first", progress=False)
    config = steered(classifier_path, f"init_from={tmp_path / 'first' / 'last.pt'}")
    second = Trainer(config, data)
    for key, value in state(first.model).items():
        assert torch.equal(value, state(second.model)[key]), key
    assert second.step == 0


def test_steering_needs_a_classifier_and_an_xyz_model(classifier_path):
    with pytest.raises(ForecasterError, match="steer_classifier"):
        apply_overrides(TINY, ["steer_weight=0.5"])
    config = steered(classifier_path, "sub_gans=false")
    with pytest.raises(ForecasterError, match="chains"):
        Trainer(config, synthetic_data(config))
    with pytest.raises(ForecasterError, match="cannot load classifier"):
        Steering(steered("/nonexistent/steer.pt"), None, None)  # type: ignore[arg-type]
    with pytest.raises(ForecasterError, match="names no classifier"):
        Steering(steered(" , "), None, None)  # type: ignore[arg-type]


def test_acceleration_hinge_threshold_is_real_motion_and_penalises_jumps(classifier_path):
    config = steered(classifier_path, "steer_accel=1.0")
    data = synthetic_data(config)
    steering = Trainer(config, data).steering
    real = torch.stack([data.train[i][0] for i in range(64)])
    accel = steering_accel(steering.positions(real))
    assert 0 < steering.accel_limit <= float(accel.max())
    assert float((accel > steering.accel_limit).float().mean()) < 0.05  # ~1 % above it


def test_speed_hinge_threshold_is_real_motion_and_enters_the_loss_with_its_weight(
    classifier_path,
):
    losses = {}
    for weight in (0.0, 3.0):
        config = steered(classifier_path, "action_dropout=0.0", f"steer_speed={weight}")
        data = synthetic_data(config)
        trainer = Trainer(config, data)
        steering = trainer.steering
        real = torch.stack([data.train[i][0] for i in range(64)])
        speed = steering_speed(steering.positions(real))
        assert 0 < steering.speed_limit <= float(speed.max())
        assert float((speed > steering.speed_limit).float().mean()) < 0.05  # ~1 % above it
        steering.speed_limit = 0.0  # every moving joint is over it: the hinge is the mean speed
        perturb_generator(trainer)
        total, terms = steering_loss(trainer)
        losses[weight] = (total.item(), terms["steer_speed"].item())
    (plain, term), (hinged, same_term) = losses[0.0], losses[3.0]
    assert term > 0 and same_term == pytest.approx(term)
    assert hinged - plain == pytest.approx(3.0 * term, rel=1e-4)
