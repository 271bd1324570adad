"""What a training run reads: normalised training windows and fixed validation windows.

:func:`load_data` loads the training subjects (S1, S6, S7, S8, S9; with
``train.train_on_validation`` S11 too) and the validation subject (S11), converts them to
the run's representation, fits the normaliser on the training subjects only (a run that
starts from ``train.init_from`` keeps that checkpoint's) and draws the windows. Scoring a
generator on them is :mod:`forecaster.model.validation`.
:func:`augment_batch` applies the run's training augmentations (``TrainConfig.augment_*``,
:mod:`forecaster.data.augmentation`) to a batch.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from forecaster.data.augmentation import (
    add_noise,
    mirror,
    mirror_expmap,
    resample_speed,
    rotate_vertical,
    scale_bones,
    speed_frames,
)
from forecaster.data.features import (
    Normalizer,
    WindowDataset,
    feature_chains,
    to_features,
    used_chains,
)
from forecaster.data.h36m import (
    TRAIN_SUBJECTS,
    VALIDATION_SUBJECTS,
    action_index,
    default_data_dir,
    downsample,
    load_subjects,
)
from forecaster.data.skeleton import EXPMAP_GLOBAL_VALUES
from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import read_checkpoint
from forecaster.model.config import SCALED_LOSSES, RunConfig, TrainConfig
from forecaster.model.denoising import WindowPrior, fit_window_prior
from forecaster.model.linear_forecast import RIDGE, LinearFit, fit_linear_forecast
from forecaster.model.losses import joint_feature_scale

TRAIN_WINDOWS = 1 << 20  # windows of one pass; the training stream wraps around after it
VALIDATION_SEED = 0  # the S11 windows are the same for every run
PRIOR_STRIDE = 4  # frames between the training windows the input denoiser's prior reads


@dataclass(frozen=True)
class TrainingData:
    """Training windows, validation windows and the normaliser.

    Attributes:
        train: random training windows of normalised modelled features.
        validation: fixed windows ``(observed (N, T_obs, D), future (N, T_fut, D),
            action (N,))``, normalised.
        normalizer: fitted on the training subjects.
        chain_dims: chain name -> indices into the D modelled features.
        velocity_std: (D,) std of frame-to-frame velocities of the normalised training
            sequences (the model scales its velocity inputs by its inverse).
        protocol_sequences: raw 25 Hz S11 sequences for the benchmark protocol, or None.
        window_prior: the input denoiser's statistics of observed-length training windows
            in mm (``model.input_denoiser``), or None.
        linear_fit: the linear forecast's regression (``model.linear_forecast_frames``),
            or None.
    """

    train: WindowDataset
    validation: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
    normalizer: Normalizer
    chain_dims: dict[str, list[int]]
    velocity_std: np.ndarray
    protocol_sequences: dict[tuple[str, str, int], np.ndarray] | None = None
    window_prior: WindowPrior | None = None
    linear_fit: LinearFit | None = None


def training_windows_unnormalised(
    normalized: list[np.ndarray], std: np.ndarray, length: int
) -> np.ndarray:
    """(N, length, D) every :data:`PRIOR_STRIDE`-th window of ``length`` frames of the
    normalised training sequences, in the features' units (times ``std``, (D,); mm for
    xyz, rad for expmap, up to an offset): what the input denoiser's prior and the linear
    forecast are fitted on."""
    windows = [
        seq[start : start + length] * std
        for seq in normalized
        for start in range(0, len(seq) - length + 1, PRIOR_STRIDE)
    ]
    return np.stack(windows)


def training_window_prior(
    normalized: list[np.ndarray], std: np.ndarray, frames: int, recent_frames: int = 0
) -> WindowPrior:
    """The input denoiser's prior: :func:`training_windows_unnormalised` of ``frames``
    frames (mm), exact over the last ``recent_frames``."""
    return fit_window_prior(training_windows_unnormalised(normalized, std, frames), recent_frames)


def training_linear_fit(
    normalized: list[np.ndarray], std: np.ndarray, frames: int, predicted: int, ridge: float
) -> LinearFit:
    """The linear forecast's regression: :func:`training_windows_unnormalised` of
    ``frames`` observed and ``predicted`` future frames, penalty ``ridge`` (units^2)."""
    windows = training_windows_unnormalised(normalized, std, frames + predicted)
    return fit_linear_forecast(windows, frames, predicted, ridge)


def prepare_data(
    config: RunConfig,
    train_features: list[np.ndarray],
    train_labels: list[int],
    val_features: list[np.ndarray],
    val_labels: list[int],
    protocol_sequences: dict[tuple[str, str, int], np.ndarray] | None = None,
    normalizer: Normalizer | None = None,
) -> TrainingData:
    """Normalise feature sequences and draw the windows.

    Args:
        config: the run (representation, layout, frame counts, seed, validation size).
        train_features: (T, D_raw) raw feature sequences to train on.
        train_labels: their action indices.
        val_features: (T, D_raw) raw feature sequences to validate on.
        val_labels: their action indices.
        protocol_sequences: raw S11 sequences for the benchmark protocol, if wanted.
        normalizer: the statistics to normalise with (default: fitted on
            ``train_features``).
    """
    model, train = config.model, config.train
    if normalizer is None:
        normalizer = Normalizer.fit(train_features)
    chains = used_chains(feature_chains(model.representation, model.layout), normalizer.used)
    normalized = [normalizer.normalize(f) for f in train_features]
    velocity_std = np.concatenate([np.diff(seq, axis=0) for seq in normalized]).std(axis=0)
    windows = WindowDataset(
        normalized,
        train_labels,
        model.observed,
        training_span(config) - model.observed,  # longer with speed augmentation
        TRAIN_WINDOWS,
        train.seed,
    )
    fixed = WindowDataset(
        [normalizer.normalize(f) for f in val_features],
        val_labels,
        model.observed,
        model.predicted,
        train.val_windows,
        VALIDATION_SEED,
    )
    validation = tuple(torch.stack(column) for column in zip(*fixed, strict=True))
    prior = None
    if model.input_denoiser:
        std = normalizer.std[normalizer.used]
        prior = training_window_prior(
            normalized, std, model.observed, model.input_denoiser_recent_frames
        )
    linear = None
    if model.linear_forecast_frames:
        std = normalizer.std[normalizer.used]
        linear = training_linear_fit(
            normalized,
            std,
            model.linear_forecast_frames,
            model.predicted,
            RIDGE[model.representation],
        )
    return TrainingData(
        windows, validation, normalizer, chains, velocity_std, protocol_sequences, prior, linear
    )


def load_data(config: RunConfig, data_dir: str | Path | None = None) -> TrainingData:
    """Load Human3.6M for a run (see the module docstring).

    Raises:
        ForecasterError: the data directory is missing or holds no usable sequence.
    """
    root = Path(data_dir) if data_dir else default_data_dir()
    model = config.model

    # one load for both splits, so missing files make one note, not one per split
    odd_frames = config.train.odd_frame_sequences
    recorded = load_subjects(root, TRAIN_SUBJECTS + VALIDATION_SUBJECTS, recorded_rate=odd_frames)
    raw = {key: downsample(seq) for key, seq in recorded.items()} if odd_frames else recorded

    def features(
        sequences: dict, subjects: tuple[str, ...]
    ) -> tuple[list[np.ndarray], list[int], dict]:
        chosen = {key: seq for key, seq in sequences.items() if key[0] in subjects}
        if not chosen:
            raise ForecasterError(f"no sequences found under {root} for subjects {list(subjects)}")
        feats = [to_features(seq, model.representation, model.layout) for seq in chosen.values()]
        return feats, [action_index(action) for _, action, _ in chosen], chosen

    subjects = TRAIN_SUBJECTS + (VALIDATION_SUBJECTS if config.train.train_on_validation else ())
    train_features, train_labels, _ = features(raw, subjects)
    if odd_frames:  # the recordings' other 25 Hz sequences, after the standard ones
        odd = {key: downsample(seq, phase=1) for key, seq in recorded.items() if key[0] in subjects}
        odd_features, odd_labels, _ = features(odd, subjects)
        train_features, train_labels = train_features + odd_features, train_labels + odd_labels
    val_features, val_labels, val_raw = features(raw, VALIDATION_SUBJECTS)
    protocol = val_raw if config.train.protocol_validation else None
    start = starting_normalizer(config.train.init_from, train_features[0].shape[1])
    return prepare_data(
        config, train_features, train_labels, val_features, val_labels, protocol, start
    )


def starting_normalizer(init_from: str, n_features: int) -> Normalizer | None:
    """The statistics ``train.init_from``'s weights were fitted to (None without one): a
    run that starts from trained weights reads its features as they did, even where its
    own training set differs (``train.odd_frame_sequences``, ``train.train_on_validation``).

    Raises:
        ForecasterError: naming the file, when it is no checkpoint or holds another
            feature set than this run's ``n_features`` raw features.
    """
    if not init_from:
        return None
    normalizer = Normalizer.from_dict(read_checkpoint(init_from)["normalizer"])
    if normalizer.mean.shape[-1] != n_features:
        raise ForecasterError(
            f"{init_from}: train.init_from normalises {normalizer.mean.shape[-1]} features, "
            f"this run's representation has {n_features} (same model.* settings needed)"
        )
    return normalizer


def feature_scale(config: RunConfig, data: TrainingData) -> torch.Tensor | None:
    """The ``mpjpe``, ``radians`` or ``l1_radians`` ground-truth loss's (D,) feature scale
    (``losses.joint_feature_scale``) for a run that uses one, else None (the
    representation each needs is checked by :class:`RunConfig`).

    ``radians`` scales the joint angles by their std over the mean std of the joint angles;
    the root's six values (its position in mm and its orientation, which the Euler metric
    zeroes) keep their plain normalised weight, 1, so the root's millimetres do not swamp
    the angles. ``l1_radians`` takes the mean of that scale and 1 (every scale is positive,
    so ``|d| (1 + s) / 2`` is the mean of the two losses).

    Raises:
        ForecasterError: ``mpjpe`` on features that are not whole joints.
    """
    kind = config.train.ground_truth_loss
    if kind not in SCALED_LOSSES:
        return None
    used = data.normalizer.used
    std = torch.from_numpy(data.normalizer.std[used].astype(np.float32))
    if kind in ("radians", "l1_radians"):
        root = torch.from_numpy(np.flatnonzero(used) < EXPMAP_GLOBAL_VALUES)
        scale = torch.ones_like(std)
        scale[~root] = joint_feature_scale(std[~root])
        return scale if kind == "radians" else (1 + scale) / 2
    if used.size % 3 or not (used.reshape(-1, 3).all(1) == used.reshape(-1, 3).any(1)).all():
        raise ForecasterError("train.ground_truth_loss=mpjpe needs whole joints in the features")
    return joint_feature_scale(std)


def training_span(config: RunConfig) -> int:
    """Frames of one training window as drawn: ``observed + predicted``, more with speed
    augmentation (which resamples them to ``observed + predicted``)."""
    span = config.model.observed + config.model.predicted
    speed = config.train.augment_speed
    return speed_frames(span, 1 + speed) if speed > 0 else span


def augments(train: TrainConfig) -> bool:
    """Whether a run augments its training batches at all."""
    return bool(train.augment_speed or train.augment_noise_rad) or _augments_positions(train)


def _augments_positions(train: TrainConfig) -> bool:
    return bool(
        train.augment_mirror
        or train.augment_rotation_deg
        or train.augment_noise_mm
        or train.augment_bone_scale
    )


class AugmentedBatch(NamedTuple):
    """What :func:`augment_batch` makes of a batch.

    Attributes:
        observed: (B, T_obs, D) float32, normalised: what the model reads.
        future: (B, predicted, D) float32, normalised: what it is scored against.
        mirrored: (B,) bool, which windows were mirrored.
        clean_observed: (B, T_obs, D) the observed frames before the bone-scale and noise
            perturbations (mirrored, rotated and resampled as ``observed`` is): what a
            teacher reads under ``train.teacher_reads_clean``.
    """

    observed: torch.Tensor
    future: torch.Tensor
    mirrored: torch.Tensor
    clean_observed: torch.Tensor


def augment_batch(
    observed: torch.Tensor,
    future: torch.Tensor,
    config: RunConfig,
    normalizer: Normalizer,
    rng: np.random.Generator,
) -> AugmentedBatch:
    """Apply the run's augmentations to a batch of normalised training windows.

    Speed first (on the normalised features: linear in time), then, on xyz positions in
    mm, mirroring and rotation (whole window), then bone scale and noise on the observed
    frames only (the perturbation ``forecaster evaluate`` measures: the forecast is scored
    against clean motion), on a share ``augment_perturbed_share`` of the windows. Each
    perturbed window's noise std is uniform in ``[0, augment_noise_mm]``, so the model also
    keeps seeing clean and lightly jittered input (with ``augment_split_perturbations`` a
    perturbed window gets both, bone scale alone or jitter alone, a third each); a share
    ``augment_noise_camera_share`` of them is jittered in the camera's frame (the root's
    draw subtracted from every joint, as the service's root-relative frames carry an
    estimator's hip jitter). An expmap run mirrors in joint angles
    (:func:`~forecaster.data.augmentation.mirror_expmap`), jitters the observed angles with
    ``augment_noise_rad`` as xyz runs jitter positions (the position-only augmentations
    are refused with the config, :class:`RunConfig`).

    Args:
        observed: (B, T_obs, D) normalised.
        future: (B, T, D) normalised; T = ``training_span - T_obs`` frames.
        rng: this step's generator.

    Returns:
        The :class:`AugmentedBatch`.
    """
    model, train = config.model, config.train
    n_obs, n_fut = model.observed, model.predicted
    batch = observed.shape[0]
    window = torch.cat([observed, future], 1).numpy()
    flip = np.zeros(batch, dtype=bool)
    clean = None
    if train.augment_speed > 0:
        speed = rng.uniform(1 - train.augment_speed, 1 + train.augment_speed, batch)
        window = resample_speed(window, speed, n_obs + n_fut)
    if model.representation == "expmap" and (train.augment_mirror or train.augment_noise_rad):
        raw = normalizer.denormalize(window)
        if train.augment_mirror:
            flip = rng.random(batch) < train.augment_mirror
            raw[flip] = mirror_expmap(raw[flip])
        if train.augment_noise_rad:
            clean = normalizer.normalize(raw[:, :n_obs])
            sigma = rng.uniform(0.0, train.augment_noise_rad, (batch, 1, 1))
            sigma[rng.random(batch) >= train.augment_perturbed_share] = 0.0
            # (B, T_obs, joints, 3) angles after the root's pose, which is left alone
            angles = raw[:, :n_obs, EXPMAP_GLOBAL_VALUES:].reshape(batch, n_obs, -1, 3)
            jittered = add_noise(angles, sigma[..., None], rng)
            raw[:, :n_obs, EXPMAP_GLOBAL_VALUES:] = jittered.reshape(batch, n_obs, -1)
        window = normalizer.normalize(raw)
    elif _augments_positions(train):
        raw = normalizer.denormalize(window)
        xyz = raw.reshape(raw.shape[:2] + (-1, 3))
        flip = rng.random(batch) < train.augment_mirror
        if flip.any():
            xyz[flip] = mirror(xyz[flip], model.layout)
        if train.augment_rotation_deg > 0:
            limit = np.deg2rad(train.augment_rotation_deg)
            xyz = rotate_vertical(xyz, rng.uniform(-limit, limit, batch))
        seen = scale_bones(xyz[:, :n_obs], model.layout, train.augment_bone_scale, rng)
        sigma = rng.uniform(0.0, train.augment_noise_mm, (batch, 1, 1, 1))
        perturbed = rng.random(batch) < train.augment_perturbed_share
        scaled, jittered = perturbed, perturbed
        if train.augment_split_perturbations:  # 0 both, 1 bone scale alone, 2 jitter alone
            kind = rng.integers(0, 3, batch)
            scaled, jittered = perturbed & (kind != 2), perturbed & (kind != 1)
        seen[~scaled] = xyz[~scaled, :n_obs]
        sigma[~jittered] = 0.0
        camera = (  # no draw without it, so earlier runs keep their random streams
            rng.random(batch) < train.augment_noise_camera_share
            if train.augment_noise_camera_share
            else False
        )
        clean = normalizer.normalize(xyz[:, :n_obs].reshape(batch, n_obs, -1))
        xyz[:, :n_obs] = add_noise(seen, sigma, rng, camera)
        window = normalizer.normalize(xyz.reshape(raw.shape))
    window = torch.from_numpy(np.ascontiguousarray(window, dtype=np.float32))
    observed = window[:, :n_obs]
    if clean is not None:
        clean = torch.from_numpy(np.ascontiguousarray(clean, dtype=np.float32))
    return AugmentedBatch(
        observed,
        window[:, n_obs : n_obs + n_fut],
        torch.from_numpy(flip),
        observed if clean is None else clean,
    )
