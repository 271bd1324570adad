"""Training with augmentation and an EMA of the generator: the EMA is what validation
scores and what checkpoints store; the raw weights resume the run."""

from __future__ import annotations

import numpy as np
import torch

from forecaster.model.checkpoint import load_checkpoint, read_checkpoint
from forecaster.model.config import apply_overrides
from forecaster.model.train import Trainer, fit
from forecaster.model.training_data import augment_batch
from tests.model.test_train import TINY, assert_same_state, state, synthetic_data

EMA = apply_overrides(TINY, ["ema_decay=0.5"])


def test_ema_weights_are_what_is_saved_and_loaded(tmp_path, monkeypatch) -> None:
    checked: list[str] = []
    original = Trainer.save

    def save_and_check(self, path, with_training):
        original(self, path, with_training)
        model, _ = load_checkpoint(path)  # what loading gives: the EMA, not the raw weights
        loaded = model.state_dict()
        for key, value in self.ema.module.state_dict().items():
            assert torch.equal(loaded[f"generator.{key}"], value), (path.name, key)
        if with_training:
            raw = read_checkpoint(path)["training"]["raw_model"]
            assert_same_state(raw, state(self.model))
        checked.append(path.name)

    monkeypatch.setattr(Trainer, "save", save_and_check)
    trainer = fit(EMA, synthetic_data(EMA), tmp_path, progress=False)
    assert {"last.pt", "best.pt"} <= set(checked)
    ema = trainer.ema.module.state_dict()
    raw = trainer.model.generator.state_dict()
    assert any(not torch.equal(ema[k], raw[k]) for k in ema)


def test_validation_scores_the_ema(tmp_path) -> None:
    trainer = fit(EMA, synthetic_data(EMA), tmp_path, progress=False)
    scored = trainer.validate()["val_err_mean"]
    trainer.model.generator.load_state_dict(trainer.ema.module.state_dict())
    trainer.ema = None
    assert trainer.validate()["val_err_mean"] == scored


def test_noise_and_bone_scale_touch_only_the_observed_frames() -> None:
    config = apply_overrides(TINY, ["augment_noise_mm=20", "augment_bone_scale=0.1"])
    data = synthetic_data(config)
    observed, future, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(8)],
                                                          strict=True))  # fmt: skip
    rng = np.random.default_rng(0)
    aug_obs, aug_fut = augment_batch(observed, future, config, data.normalizer, rng)
    assert aug_obs.shape == observed.shape and aug_fut.shape == future.shape
    torch.testing.assert_close(aug_fut, future, atol=1e-4, rtol=0)
    assert (aug_obs - observed).abs().mean() > 0.01


def test_off_by_default_so_existing_runs_reproduce() -> None:
    data = synthetic_data(TINY)
    trainer = Trainer(TINY, data)
    assert trainer.ema is None and not trainer._augment
    observed, future, _, _ = trainer._batches(torch.Generator().manual_seed(0))[0]
    items = [data.train[i] for i in range(TINY.train.batch_size)]
    torch.testing.assert_close(observed, torch.stack([o for o, _, _ in items]))
    torch.testing.assert_close(future, torch.stack([f for _, f, _ in items]))
