"""Scoring a generator during training, on the run's fixed S11 validation windows.

:func:`validation_error` scores in model space and, where the run keeps the raw S11
sequences, with the benchmark protocol of :mod:`forecaster.evaluation` (srnn8 for
expmap, dense256 for xyz): the same numbers ``forecaster evaluate`` reports.
"""

from __future__ import annotations

import numpy as np
import torch

from forecaster.data.features import Normalizer
from forecaster.data.h36m import VALIDATION_SUBJECTS
from forecaster.data.skeleton import EXPMAP_GLOBAL_VALUES
from forecaster.evaluation.protocols import HORIZONS_MS, average, horizon_frames
from forecaster.evaluation.scoring import evaluate_predictor
from forecaster.model.config import RunConfig
from forecaster.model.losses import ground_truth
from forecaster.model.network import Generator
from forecaster.model.runtime import TorchPredictor
from forecaster.model.training_data import TrainingData, feature_scale

VALIDATION_BATCH = 256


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
    gt = ground_truth(
        predicted, future, config.train.ground_truth_loss, feature_scale(config, data)
    )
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
    # the root's position and orientation are not scored (as srnn8 zeroes them)
    angles = slice(EXPMAP_GLOBAL_VALUES, None)
    error = np.linalg.norm(pred[..., angles] - true[..., angles], axis=-1)
    return error.mean(axis=0)


def _protocol_scores(generator: Generator, config: RunConfig, data: TrainingData) -> dict:
    """The benchmark protocol's per-horizon averages, or {} where unavailable."""
    if data.protocol_sequences is None:
        return {}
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
