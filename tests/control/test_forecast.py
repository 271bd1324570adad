"""Controlled forecasting: every mode's shapes, chain isolation, the ramp, continuity,
sampling, name errors, the latent bank."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from forecaster.control.forecast import build_latent_bank, forecast
from forecaster.data.features import WindowDataset
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import load_checkpoint, save_checkpoint
from forecaster.model.config import RunConfig
from forecaster.model.control_inputs import control_inputs, transition_ramp
from forecaster.model.runtime import TorchPredictor
from tests.tiny_model import CONFIG, synthetic_frames, tiny_model, tiny_predictor

MODES = {
    "none": {},
    "transfer": {"action": "walking"},
    "chains": {"chain_actions": {"right_arm": "eating"}},
    "both": {"action": "sitting", "transition": 3, "chain_actions": {"left_leg": "posing"}},
    "labelled": {"source_action": "greeting", "action": "walking", "transition": 0},
}


@pytest.fixture(scope="module")
def predictor() -> TorchPredictor:
    return tiny_predictor()


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(("batch", "samples", "horizon"), [(1, 1, 25), (3, 1, 10), (2, 4, 40)])
def test_shapes_for_every_mode(predictor, mode, batch, samples, horizon):
    observed = synthetic_frames(batch, 30)
    future = forecast(predictor, observed, horizon, samples=samples, seed=1, **MODES[mode])
    assert future.shape == (batch, samples, horizon, 51) and future.dtype == np.float64
    assert np.isfinite(future).all()


def test_no_control_equals_plain_predict(predictor):
    observed = synthetic_frames(3, 30)
    np.testing.assert_array_equal(
        forecast(predictor, observed)[:, 0], predictor.predict(observed, 25)
    )


def test_every_mode_changes_the_forecast_and_batches_rows_independently(predictor):
    observed = synthetic_frames(3, 30)
    plain = forecast(predictor, observed)
    for mode, kwargs in MODES.items():
        controlled = forecast(predictor, observed, **kwargs)
        assert mode == "none" or not np.allclose(controlled, plain), mode
        alone = forecast(predictor, observed[1:2], **kwargs)
        np.testing.assert_allclose(controlled[1:2], alone, atol=1e-3)  # mm


def test_transition_ramp_reaches_the_target_after_the_transition_frames():
    np.testing.assert_allclose(transition_ramp(6, 9), [1, 2, 3, 4, 5, 6, 7, 7, 7] / np.float32(7))
    np.testing.assert_array_equal(transition_ramp(0, 4), np.ones(4))
    inputs = control_inputs(CHAIN_NAMES, 2, 9, "walking", 6, {"right_arm": "eating"}, "posing")
    assert inputs.blend.shape == (2, 5, 9)
    np.testing.assert_array_equal(inputs.blend[:, CHAIN_NAMES.index("right_arm")], 1.0)
    np.testing.assert_allclose(inputs.blend[0, 0], transition_ramp(6, 9))
    assert (inputs.actions == 7).all()  # posing, the observed motion's label
    assert inputs.target_actions[0].tolist() == [0, 0, 1, 0, 0]  # walking, eating on the arm
    assert control_inputs(CHAIN_NAMES, 2, 9).blend is None
    with pytest.raises(ForecasterError, match=">= 0"):
        transition_ramp(-1, 5)


def test_all_chains_controlled_equals_transfer_without_the_ramp(predictor):
    observed = synthetic_frames(2, 30)
    every = forecast(predictor, observed, chain_actions=dict.fromkeys(CHAIN_NAMES, "walking"))
    transfer = forecast(predictor, observed, action="walking", transition=0)
    np.testing.assert_array_equal(every, transfer)


def test_chain_control_leaves_the_other_chains_decoders_untouched():
    model, normalizer = tiny_model()
    g = model.generator
    observed = torch.from_numpy(normalizer.normalize(synthetic_frames(3, 25)))
    noise = torch.randn(3, 5, CONFIG.latent, generator=torch.Generator().manual_seed(0))
    inputs = control_inputs(
        g.chain_names, 3, CONFIG.predicted, chain_actions={"right_arm": "eating"}
    )
    with torch.no_grad():
        plain = g.generate(observed, torch.from_numpy(inputs.actions), noise)
        steered = g.generate(
            observed,
            torch.from_numpy(inputs.actions),
            noise,
            torch.from_numpy(inputs.target_actions),
            torch.from_numpy(inputs.blend),
        )
    arm = CHAIN_NAMES.index("right_arm")
    plain_parts, steered_parts = g.split(plain.chains), g.split(steered.chains)
    for j in range(len(CHAIN_NAMES)):
        if j == arm:
            assert not torch.allclose(plain_parts[j], steered_parts[j])
        else:  # bit for bit: their decoders saw exactly the uncontrolled inputs
            assert torch.equal(plain_parts[j], steered_parts[j]), CHAIN_NAMES[j]
    assert not torch.allclose(plain.future, steered.future)  # aggregation sees the new arm


def test_untrained_model_starts_every_mode_at_the_last_observed_frame():
    model, normalizer = tiny_model(scale=0.0)  # untrained weights, random latent bank
    predictor = TorchPredictor(model.generator, normalizer, CONFIG)
    observed = synthetic_frames(2, 30)
    for kwargs in MODES.values():
        future = forecast(predictor, observed, 10, samples=2, seed=0, **kwargs)
        np.testing.assert_allclose(
            future, np.broadcast_to(observed[:, None, -1:], future.shape), atol=1e-3
        )


def test_transfer_is_continuous_with_the_last_observed_frame(trained_checkpoint, data_dir):
    from forecaster.data.features import to_features
    from forecaster.data.h36m import load_subjects

    predictor = TorchPredictor.from_checkpoint(trained_checkpoint)
    sequences = load_subjects(data_dir, ["S11"], ["walking", "eating", "sitting"], (1,))
    windows = [
        to_features(seq[start : start + 25], "xyz", "h36m17")
        for seq in sequences.values()
        for start in range(0, 400, 50)
    ]
    observed = np.stack(windows)

    def first_jump(**kwargs) -> float:
        first = forecast(predictor, observed, 5, **kwargs)[:, 0, 0]
        step = (first - observed[:, -1]).reshape(len(observed), -1, 3)
        return float(np.linalg.norm(step, axis=-1).mean())

    observed_step = np.linalg.norm(
        (observed[:, -1] - observed[:, -2]).reshape(len(observed), -1, 3), axis=-1
    ).mean()
    plain = first_jump()
    for target in ("walking", "sitting", "directions"):
        jump = first_jump(action=target, transition=6)
        assert jump < max(2.0 * plain, 3.0 * observed_step), (target, jump, plain)


def test_samples_are_seeded_draws_and_one_sample_is_the_mean(predictor):
    observed = synthetic_frames(2, 30)
    a = forecast(predictor, observed, action="walking", samples=3, seed=5)
    b = forecast(predictor, observed, action="walking", samples=3, seed=5)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[:, 0], a[:, 1])
    c = forecast(predictor, observed, action="walking", samples=3, seed=6)
    assert not np.allclose(a, c)
    mean = forecast(predictor, observed, action="walking")
    np.testing.assert_array_equal(mean, forecast(predictor, observed, action="walking"))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"action": "flying"}, "unknown action 'flying'; choose one of: walking"),
        ({"source_action": "flying"}, "unknown action 'flying'"),
        ({"chain_actions": {"tail": "walking"}}, "unknown chain 'tail'.*torso, left_arm"),
        ({"chain_actions": {"torso": "flying"}}, "unknown action 'flying'"),
        ({"samples": 0}, "samples must be >= 1"),
        ({"transition": -2, "action": "walking"}, "transition must be >= 0"),
    ],
)
def test_unknown_names_fail_listing_the_valid_ones(predictor, kwargs, message):
    with pytest.raises(ForecasterError, match=message):
        forecast(predictor, synthetic_frames(1, 30), **kwargs)


class _Data:
    """The one attribute of TrainingData that build_latent_bank reads."""

    def __init__(self, train: WindowDataset) -> None:
        self.train = train


def test_latent_bank_is_the_mean_posterior_per_chain_and_action():
    model, normalizer = tiny_model()
    g = model.generator
    sequences = [normalizer.normalize(s) for s in synthetic_frames(3, 60, seed=3)]
    dataset = WindowDataset(sequences, [0, 0, 4], 25, 25, length=40, seed=0)
    bank = build_latent_bank(g, _Data(dataset), windows=30)
    assert bank.shape == (5, CONFIG.n_actions + 1, CONFIG.latent)
    items = [dataset[i] for i in range(30)]
    mu, _ = g.posterior(torch.stack([item[0] for item in items]))
    labels = torch.stack([item[2] for item in items])
    for action in (0, 4):
        torch.testing.assert_close(bank[:, action], mu[labels == action].mean(0))
    assert (bank[:, [1, 2, 3, 5, CONFIG.n_actions]] == 0).all()


def test_latent_bank_travels_in_checkpoint_metadata_not_the_state_dict(tmp_path):
    model, normalizer = tiny_model()
    assert "generator.latent_bank" not in model.state_dict()
    bank = model.generator.latent_bank.clone()
    path = tmp_path / "banked.pt"
    save_checkpoint(
        path, model, RunConfig(model=CONFIG), 1, normalizer.to_dict(), extra={"latent_bank": bank}
    )
    loaded, meta = load_checkpoint(path)
    assert torch.equal(loaded.generator.latent_bank, bank) and "latent_bank" in meta
    save_checkpoint(path, model, RunConfig(model=CONFIG), 1, normalizer.to_dict())
    assert (load_checkpoint(path)[0].generator.latent_bank == 0).all()  # default: zeros
    with pytest.raises(ForecasterError, match="latent bank must have shape"):
        model.generator.set_latent_bank(torch.zeros(5, 3, CONFIG.latent))
