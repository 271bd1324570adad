"""Training with augmentation and an EMA of the generator: the EMA is what validation
scores and what checkpoints store; the raw weights resume the run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from forecaster.data.augmentation import tree_paths
from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import load_checkpoint, read_checkpoint
from forecaster.model.config import RunConfig, apply_overrides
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


@pytest.mark.parametrize("decay", ["0.5", "0.9"])  # 0.9: float rounding truncated indices
def test_validation_scores_the_ema(tmp_path, decay) -> None:
    config = apply_overrides(TINY, [f"ema_decay={decay}"])
    trainer = fit(config, synthetic_data(config), tmp_path, progress=False)
    for name, value in trainer.model.generator.named_buffers():  # the feature orders
        if not value.is_floating_point():
            assert torch.equal(dict(trainer.ema.module.named_buffers())[name], value), name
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
    aug_obs, aug_fut, mirrored, clean = augment_batch(
        observed, future, config, data.normalizer, rng
    )
    assert not mirrored.any()
    assert aug_obs.shape == observed.shape and aug_fut.shape == future.shape
    torch.testing.assert_close(aug_fut, future, atol=1e-4, rtol=0)
    assert (aug_obs - observed).abs().mean() > 0.01
    torch.testing.assert_close(clean, observed, atol=1e-4, rtol=0)  # what a teacher reads


def test_the_clean_observed_frames_are_resampled_mirrored_and_rotated_but_not_perturbed() -> None:
    whole_window = ["augment_mirror=0.5", "augment_rotation_deg=30", "augment_speed=0.1"]
    config = apply_overrides(TINY, ["augment_noise_mm=20", "augment_bone_scale=0.1", *whole_window])
    data = synthetic_data(config)
    observed, future, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(16)],
                                                          strict=True))  # fmt: skip
    plain = apply_overrides(TINY, whole_window)  # the same draws, no perturbation after
    batch = augment_batch(observed, future, config, data.normalizer, np.random.default_rng(4))
    mirrored_only = augment_batch(
        observed, future, plain, data.normalizer, np.random.default_rng(4)
    )
    assert batch.mirrored.any() and not batch.mirrored.all()
    torch.testing.assert_close(batch.mirrored, mirrored_only.mirrored)
    torch.testing.assert_close(batch.clean_observed, mirrored_only.observed, atol=1e-4, rtol=0)
    assert (batch.observed - batch.clean_observed).abs().mean() > 0.01


def test_the_perturbed_share_leaves_the_other_windows_clean() -> None:
    config = apply_overrides(
        TINY, ["augment_noise_mm=20", "augment_bone_scale=0.1", "augment_perturbed_share=0.5"]
    )
    data = synthetic_data(config)
    observed, _, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(64)],
                                                   strict=True))  # fmt: skip
    future = torch.stack([data.train[i][1] for i in range(64)])
    aug_obs, _, _, _ = augment_batch(
        observed, future, config, data.normalizer, np.random.default_rng(0)
    )
    moved = (aug_obs - observed).abs().amax(dim=(1, 2)) > 1e-4
    assert 16 < int(moved.sum()) < 48  # about half of the 64 windows
    torch.testing.assert_close(aug_obs[~moved], observed[~moved], atol=1e-4, rtol=0)


@pytest.mark.parametrize("split", [False, True])
def test_split_perturbations_give_a_third_each_both_bone_scale_alone_jitter_alone(split) -> None:
    # wide bone scale and 2 mm jitter, so each window's kind shows in its bone lengths: a
    # constant ratio to the clean lengths far from 1 is scale alone, a ratio that varies over
    # time far from 1 both, one near 1 jitter alone
    options = ["augment_noise_mm=2", "augment_bone_scale=0.5", "augment_perturbed_share=0.5"]
    config = apply_overrides(TINY, options + [f"augment_split_perturbations={str(split).lower()}"])
    data = synthetic_data(config)
    n = min(len(data.train), 240)
    observed, future, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(n)],
                                                       strict=True))  # fmt: skip
    batch = augment_batch(observed, future, config, data.normalizer, np.random.default_rng(3))
    _, parents, children, _ = tree_paths(config.model.layout)

    def lengths(x: torch.Tensor) -> np.ndarray:
        xyz = data.normalizer.denormalize(x.numpy()).reshape(n, x.shape[1], -1, 3)
        return np.linalg.norm(xyz[:, :, children] - xyz[:, :, parents], axis=-1)

    clean = lengths(batch.clean_observed)
    bones = clean.min(axis=(0, 1)) > 10.0  # bones to unused joints have no length
    ratio = lengths(batch.observed)[..., bones] / clean[..., bones]
    moved = (batch.observed - batch.clean_observed).abs().amax(dim=(1, 2)).numpy() > 1e-4
    steady = ratio.std(axis=1).max(axis=1) < 1e-5
    scaled = np.abs(ratio.mean(axis=1) - 1).max(axis=1) > 0.06
    kinds = [moved & steady & scaled, moved & ~steady & scaled, moved & ~steady & ~scaled]
    assert not (moved & steady & ~scaled).any()  # every moved window is scaled or jittered
    counts = [int(k.sum()) for k in kinds]
    if split:
        assert all(0.2 < c / moved.sum() < 0.47 for c in counts), counts
    else:
        assert counts[0] == counts[2] == 0 and counts[1] == moved.sum(), counts


def test_split_perturbations_need_both_perturbations() -> None:
    with pytest.raises(ForecasterError, match="augment_split_perturbations needs"):
        apply_overrides(TINY, ["augment_noise_mm=20", "augment_split_perturbations=true"])


def test_camera_frame_jitter_moves_every_joint_of_a_frame_together() -> None:
    options = ["augment_noise_mm=20", "augment_noise_camera_share=1.0"]
    config = apply_overrides(TINY, options)
    data = synthetic_data(config)
    observed, future, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(32)],
                                                        strict=True))  # fmt: skip

    def jitter(config: RunConfig) -> np.ndarray:
        aug_obs, _, _, _ = augment_batch(
            observed, future, config, data.normalizer, np.random.default_rng(0)
        )
        moved = data.normalizer.denormalize(aug_obs.numpy()) - data.normalizer.denormalize(
            observed.numpy()
        )
        return moved.reshape(32, observed.shape[1], -1, 3)[:, :, data.normalizer.used[::3]]

    # through the root's draw, two joints' jitter correlates by 1/2 in the camera's frame
    camera, relative = jitter(config), jitter(apply_overrides(TINY, options[:1]))
    pair = [np.corrcoef(n[:, :, 0].ravel(), n[:, :, 1].ravel())[0, 1] for n in (camera, relative)]
    assert pair[0] == pytest.approx(0.5, abs=0.08) and abs(pair[1]) < 0.08


def test_off_by_default_so_existing_runs_reproduce() -> None:
    data = synthetic_data(TINY)
    trainer = Trainer(TINY, data)
    assert trainer.ema is None and not trainer._augment
    observed, future, _, _, _ = trainer._batches(torch.Generator().manual_seed(0))[0]
    items = [data.train[i] for i in range(TINY.train.batch_size)]
    torch.testing.assert_close(observed, torch.stack([o for o, _, _ in items]))
    torch.testing.assert_close(future, torch.stack([f for _, f, _ in items]))


def test_expmap_runs_mirror_joint_angles_and_refuse_position_augmentations() -> None:
    from forecaster.data.augmentation import mirror_expmap
    from forecaster.errors import ForecasterError
    from forecaster.model.training_data import prepare_data

    rng = np.random.default_rng(0)
    sequences = [rng.normal(0, 0.3, (80, 99)) for _ in range(2)]
    config = apply_overrides(TINY, ["representation=expmap", "layout=h36m32",
                                    "augment_mirror=0.5"])  # fmt: skip
    data = prepare_data(config, sequences, [0, 1], sequences[:1], [0])
    observed, future, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(16)],
                                                          strict=True))  # fmt: skip
    aug_obs, aug_fut, mirrored, _ = augment_batch(observed, future, config, data.normalizer,
                                                  np.random.default_rng(3))  # fmt: skip
    before = data.normalizer.denormalize(torch.cat([observed, future], 1).numpy())
    after = data.normalizer.denormalize(torch.cat([aug_obs, aug_fut], 1).numpy())
    same = np.isclose(after, before, atol=1e-4).all(axis=(1, 2))
    flipped = np.isclose(after, mirror_expmap(before), atol=1e-4).all(axis=(1, 2))
    assert (same ^ flipped).all() and same.any() and flipped.any()
    np.testing.assert_array_equal(mirrored.numpy(), flipped)
    # refused with the config, before any data is read; every offending option named
    with pytest.raises(ForecasterError, match="augment_noise_mm, train.augment_bone_scale need"):
        apply_overrides(config, ["augment_noise_mm=5", "augment_bone_scale=0.1"])
    with pytest.raises(ForecasterError, match="augment_rotation_deg need the xyz"):
        apply_overrides(config, ["augment_rotation_deg=10"])
    # one --set that changes both the representation and an option checks the result only
    assert apply_overrides(config, ["representation=xyz", "layout=h36m17", "augment_noise_mm=5"])


def test_expmap_jitter_touches_only_the_observed_angles_of_the_perturbed_share() -> None:
    from forecaster.errors import ForecasterError
    from forecaster.model.training_data import prepare_data

    rng = np.random.default_rng(0)
    sequences = [rng.normal(0, 0.3, (80, 99)) for _ in range(2)]
    options = ["representation=expmap", "layout=h36m32", "augment_mirror=0.5"]
    plain = apply_overrides(TINY, options)
    config = apply_overrides(plain, ["augment_noise_rad=0.1", "augment_perturbed_share=0.5"])
    data = prepare_data(config, sequences, [0, 1], sequences[:1], [0])
    observed, future, _ = (torch.stack(c) for c in zip(*[data.train[i] for i in range(64)],
                                                          strict=True))  # fmt: skip
    batch = augment_batch(observed, future, config, data.normalizer, np.random.default_rng(3))
    mirrored_only = augment_batch(
        observed, future, plain, data.normalizer, np.random.default_rng(3)
    )
    # the same mirroring draws; the future and the clean copy are the mirrored windows
    torch.testing.assert_close(batch.mirrored, mirrored_only.mirrored)
    torch.testing.assert_close(batch.future, mirrored_only.future, atol=1e-4, rtol=0)
    torch.testing.assert_close(batch.clean_observed, mirrored_only.observed, atol=1e-4, rtol=0)
    moved = data.normalizer.denormalize(batch.observed.numpy()) - data.normalizer.denormalize(
        batch.clean_observed.numpy()
    )
    np.testing.assert_allclose(moved[..., :6], 0.0, atol=1e-4)  # the root's pose: untouched
    jittered = np.abs(moved).max(axis=(1, 2)) > 1e-4
    assert 16 < int(jittered.sum()) < 48  # about half of the 64 windows
    sigma = moved[jittered][..., 6:][..., data.normalizer.used[6:]].std(axis=(1, 2))
    assert sigma.max() <= 0.11 and sigma.min() < 0.03 and sigma.max() > 0.07  # U[0, 0.1] rad
    with pytest.raises(ForecasterError, match="jitters expmap angles"):
        apply_overrides(TINY, ["augment_noise_rad=0.1"])
    with pytest.raises(ForecasterError, match="must be >= 0"):
        apply_overrides(config, ["augment_noise_rad=-1"])


def test_mirrored_windows_can_train_without_their_action_label() -> None:
    options = ["augment_mirror=0.5", "action_dropout=0", "batch_size=16"]
    for unlabelled in (False, True):
        flag = f"augment_mirror_unlabelled={str(unlabelled).lower()}"
        config = apply_overrides(TINY, [*options, flag])
        data = synthetic_data(config)
        trainer = Trainer(config, data)
        observed, _, actions, labels, _ = trainer._batches(torch.Generator().manual_seed(0))[0]
        clean = torch.stack([data.train[i][0] for i in range(config.train.batch_size)])
        mirrored = (observed - clean).abs().amax(dim=(1, 2)) > 1e-4
        assert mirrored.any() and not mirrored.all()
        unlabelled_rows = (actions == -1).all(1)
        assert ((actions == -1).any(1) == unlabelled_rows).all()  # all chains or none
        expected = mirrored if unlabelled else torch.zeros_like(mirrored)
        assert torch.equal(unlabelled_rows, expected)
        assert (labels >= 0).all()  # the true labels stay (steering uses them)
