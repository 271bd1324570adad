"""What a training run reads: normalised windows, fixed validation windows, their scores.

:func:`load_data` loads the training subjects (S1, S6, S7, S8, S9) and the validation
subject (S11), converts them to the run's representation, fits the normaliser on the
training subjects only and draws the windows. :func:`validation_error` scores a
generator on the fixed S11 windows in model space and, where ``forecaster.evaluation.evaluate``
is available, with the benchmark protocol (srnn8 for expmap, dense256 for xyz).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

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
    load_subjects,
)
from forecaster.evaluation.protocols import HORIZONS_MS, horizon_frames
from forecaster.model.config import RunConfig
from forecaster.model.network import Generator

TRAIN_WINDOWS = 1 << 20  # windows of one pass; the training stream wraps around after it
VALIDATION_SEED = 0  # the S11 windows are the same for every run
VALIDATION_BATCH = 256
EXPMAP_GLOBAL = 6  # root translation and rotation: not scored (as srnn8 zeroes them)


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
    """

    train: WindowDataset
    validation: tuple[torch.Tensor, torch.Tensor, torch.Tensor]
    normalizer: Normalizer
    chain_dims: dict[str, list[int]]
    velocity_std: np.ndarray
    protocol_sequences: dict[tuple[str, str, int], np.ndarray] | None = None


def prepare_data(
    config: RunConfig,
    train_features: list[np.ndarray],
    train_labels: list[int],
    val_features: list[np.ndarray],
    val_labels: list[int],
    protocol_sequences: dict[tuple[str, str, int], np.ndarray] | None = None,
) -> TrainingData:
    """Normalise feature sequences and draw the windows.

    Args:
        config: the run (representation, layout, frame counts, seed, validation size).
        train_features: (T, D_raw) raw feature sequences to train on.
        train_labels: their action indices.
        val_features: (T, D_raw) raw feature sequences to validate on.
        val_labels: their action indices.
        protocol_sequences: raw S11 sequences for the benchmark protocol, if wanted.
    """
    model, train = config.model, config.train
    normalizer = Normalizer.fit(train_features)
    chains = used_chains(feature_chains(model.representation, model.layout), normalizer.used)
    normalized = [normalizer.normalize(f) for f in train_features]
    velocity_std = np.concatenate([np.diff(seq, axis=0) for seq in normalized]).std(axis=0)
    windows = WindowDataset(
        normalized,
        train_labels,
        model.observed,
        model.predicted,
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
    return TrainingData(windows, validation, normalizer, chains, velocity_std, protocol_sequences)


def load_data(config: RunConfig, data_dir: str | Path | None = None) -> TrainingData:
    """Load Human3.6M for a run (see the module docstring).

    Raises:
        ForecasterError: the data directory is missing or holds no usable sequence.
    """
    root = Path(data_dir) if data_dir else default_data_dir()
    model = config.model

    def features(subjects: tuple[str, ...]) -> tuple[list[np.ndarray], list[int], dict]:
        raw = load_subjects(root, subjects)
        feats = [to_features(seq, model.representation, model.layout) for seq in raw.values()]
        return feats, [action_index(action) for _, action, _ in raw], raw

    train_features, train_labels, _ = features(TRAIN_SUBJECTS)
    val_features, val_labels, val_raw = features(VALIDATION_SUBJECTS)
    protocol = val_raw if config.train.protocol_validation else None
    return prepare_data(config, train_features, train_labels, val_features, val_labels, protocol)


def benchmark_protocol(config: RunConfig) -> str:
    """The protocol a model is benchmarked with: srnn8 (expmap) or dense256 (xyz)."""
    return "srnn8" if config.model.representation == "expmap" else "dense256"


def validation_error(generator: Generator, config: RunConfig, data: TrainingData) -> dict:
    """Score a generator on the fixed validation windows (call in eval mode).

    Returns:
        ``val_gt`` (the training ground-truth loss, normalised units), ``val_err_<ms>``
        at the benchmark horizons and ``val_err_mean`` over all predicted frames (mm per
        joint for xyz, expmap radians without the global dims for expmap), the same mean
        with no action labels (``val_err_mean_nolabel``), and ``<protocol>_<ms>`` when
        the benchmark protocol ran.
    """
    observed, future, action = data.validation
    labels = action[:, None].repeat(1, len(generator.chain_names))
    with torch.inference_mode():
        predicted = _predict(generator, observed, labels)
        unlabelled = _predict(generator, observed, torch.full_like(labels, -1))
    difference = predicted - future
    if config.train.ground_truth_loss == "l1":
        gt = difference.abs().mean()
    else:
        gt = difference.pow(2).mean()
    per_frame = _frame_error(predicted, future, config, data.normalizer)  # (T_fut,)
    metrics = {"val_gt": float(gt), "val_err_mean": float(per_frame.mean())}
    for ms, frame in zip(HORIZONS_MS, horizon_frames(), strict=True):
        if frame < per_frame.shape[0]:
            metrics[f"val_err_{ms}"] = float(per_frame[frame])
    metrics["val_err_mean_nolabel"] = float(
        _frame_error(unlabelled, future, config, data.normalizer).mean()
    )
    metrics.update(_protocol_scores(generator, config, data))
    return metrics


def _predict(generator: Generator, observed: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    noise = torch.zeros(observed.shape[0], len(generator.chain_names), generator.latent)
    parts = [
        generator(
            observed[i : i + VALIDATION_BATCH],
            actions[i : i + VALIDATION_BATCH],
            noise[i : i + VALIDATION_BATCH],
        )
        for i in range(0, observed.shape[0], VALIDATION_BATCH)
    ]
    return torch.cat(parts)


def _frame_error(
    predicted: torch.Tensor, future: torch.Tensor, config: RunConfig, normalizer: Normalizer
) -> np.ndarray:
    """(N, T, D) normalised predictions and truth -> (T,) mean error in raw units."""
    pred = normalizer.denormalize(predicted.numpy())  # unused dims: the mean in both
    true = normalizer.denormalize(future.numpy())
    if config.model.representation == "xyz":
        joints = normalizer.used.reshape(-1, 3).any(axis=1)
        shape = pred.shape[:2] + (-1, 3)
        error = np.linalg.norm(pred.reshape(shape) - true.reshape(shape), axis=-1)
        return error[:, :, joints].mean(axis=(0, 2))
    error = np.linalg.norm(pred[..., EXPMAP_GLOBAL:] - true[..., EXPMAP_GLOBAL:], axis=-1)
    return error.mean(axis=0)


def _protocol_scores(generator: Generator, config: RunConfig, data: TrainingData) -> dict:
    """The benchmark protocol's per-horizon averages, or {} where unavailable."""
    if data.protocol_sequences is None:
        return {}
    try:
        from forecaster.evaluation.evaluate import evaluate_predictor
    except ImportError:
        return {}
    from forecaster.evaluation.protocols import average
    from forecaster.model.runtime import TorchPredictor

    predictor = TorchPredictor(generator, data.normalizer, config.model)
    protocol = benchmark_protocol(config)
    evaluation = evaluate_predictor(
        predictor,
        protocol,
        subject=VALIDATION_SUBJECTS[0],
        observed=config.model.observed,
        sequences=data.protocol_sequences,
    )
    return {f"{protocol}_{ms}": value for ms, value in average(evaluation.results).items()}
