"""The service's predictors: one call for all of them, and the one place that picks one.

The service calls every predictor the same way:

    predict(observed (B, T_obs, D), horizon, controls: Sequence[Controls]) -> (B, horizon, D)

one :class:`~forecaster.control.stream_controls.Controls` per batch row. The baselines
ignore it (:class:`IgnoresControls`); the AM-GAN model turns it into per-chain
transfer/override blends (:class:`~forecaster.serving.model_predictor.ModelStreamPredictor`).
:func:`make_stream_predictor` is the one place where a predictor is chosen.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from forecaster.control.stream_controls import Controls
from forecaster.errors import ForecasterError, note
from forecaster.evaluation.baselines import BASELINES, Predictor, make_baseline

PREDICTORS: tuple[str, ...] = (*sorted(BASELINES), "model")
RUNTIMES: tuple[str, ...] = ("onnx", "torch")


class StreamPredictor(Protocol):
    """A batched predictor that receives each row's controls."""

    name: str
    runtime: str
    mirror_average: bool  # each forecast averaged with its mirror image's (a model's setting)
    normalize_proportions: str  # the model's own proportions stage (model.normalize_proportions)

    def predict(
        self, observed: np.ndarray, horizon: int, controls: Sequence[Controls]
    ) -> np.ndarray:
        """Forecast ``horizon`` frames for each row.

        Args:
            observed: (B, T_obs, D) float32 frames, oldest first.
            horizon: frames to predict.
            controls: B control states, one per row.

        Returns:
            (B, horizon, D) float32.
        """
        ...


class IgnoresControls:
    """Wraps a control-free :class:`~forecaster.evaluation.baselines.Predictor` (the baselines)."""

    runtime = "numpy"
    mirror_average = False  # a baseline has nothing to mirror-average
    normalize_proportions = "off"  # nor a proportions stage of its own

    def __init__(self, predictor: Predictor) -> None:
        self._predictor = predictor
        self.name = predictor.name

    def predict(
        self, observed: np.ndarray, horizon: int, controls: Sequence[Controls]
    ) -> np.ndarray:
        """Forecast, ignoring ``controls``; see :meth:`StreamPredictor.predict`."""
        del controls  # a baseline cannot be steered
        return self._predictor.predict(observed, horizon).astype(np.float32, copy=False)


def make_stream_predictor(
    name: str,
    checkpoint: str | None,
    runtime: str,
    layout: str,
    mirror_average: str = "model",
) -> StreamPredictor:
    """Build the service's predictor.

    Args:
        name: one of :data:`PREDICTORS`.
        checkpoint: checkpoint name or path (``model`` only).
        runtime: ``onnx`` or ``torch`` (``model`` only).
        layout: skeleton layout of the frames the service receives.
        mirror_average: ``model`` (as the model was shipped), ``on`` or ``off`` (``model``
            only): average each forecast with the mirrored forecast of the mirrored window,
            twice the rows in every model call.

    Raises:
        ForecasterError: for an unknown name or runtime, a model that cannot be loaded, or
            ``mirror_average`` other than ``model`` for a baseline.
    """
    if runtime not in RUNTIMES:
        raise ForecasterError(f"unknown runtime {runtime!r}; choose one of: {', '.join(RUNTIMES)}")
    if name == "model":
        return _make_model_predictor(checkpoint, runtime, layout, mirror_average)
    if name not in BASELINES:
        raise ForecasterError(f"unknown predictor {name!r}; choose one of: {', '.join(PREDICTORS)}")
    from forecaster.model.runtime import set_mirror_average  # refuses on/off for a baseline

    baseline = make_baseline(name)
    set_mirror_average(baseline, mirror_average)
    return IgnoresControls(baseline)


def _make_model_predictor(
    checkpoint: str | None, runtime: str, layout: str, mirror_average: str
) -> StreamPredictor:
    """The trained AM-GAN behind the :class:`StreamPredictor` interface.

    ``checkpoint`` None is the shipped ``default`` model; each row's controls become the
    model's transfer/chain-control inputs and windows move into the model's canonical
    frame (``forecaster.serving.model_predictor``).
    """
    from forecaster.model.runtime import (  # torch and onnxruntime: lazily
        load_predictor,
        set_mirror_average,
    )
    from forecaster.serving.model_predictor import ModelStreamPredictor

    if runtime == "torch":  # one inference thread, as the onnxruntime session has: the
        import torch  # ZeroMQ I/O threads and co-located producers share the cores

        torch.set_num_threads(1)
    predictor = load_predictor(checkpoint or "default", runtime)
    set_mirror_average(predictor, mirror_average)
    if predictor.has_latent_bank is False:  # the file was read once, by load_predictor
        note(
            f"{checkpoint} has no latent bank (a training run's checkpoint): set_action "
            "and chain overrides will aim at no action in particular; package it first "
            "(forecaster package-model)"
        )
    return ModelStreamPredictor(predictor, layout)
