"""Scoring a live prediction stream against the recording it was fed (``forecaster demo``).

``forecaster replay`` publishes a clip's frames with ``seq`` 0, 1, 2, ... (and, looping,
carries on counting), so a prediction answering input frame ``input_seq`` forecasts clip
frames ``input_seq % T + 1`` onwards, whose real values are known. Only predictions made
with no control active are scored (a steered forecast is meant to differ from the clip),
and only those whose whole future lies within one lap of the clip.

The error is the mean per-joint position error over all joints of the stream's layout, in
mm (:func:`forecaster.evaluation.protocols.mpjpe`), at lead times in ms; the zero-velocity forecast
of the same windows is given beside it for scale.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from forecaster.evaluation.protocols import FRAME_MS, mpjpe
from forecaster.net.wire import Prediction
from forecaster.percentiles import summarize

HORIZONS_MS: tuple[int, ...] = (80, 400, 1000)


def percentiles(values: Iterable[float], qs: Sequence[int] = (50, 99)) -> dict[str, float | None]:
    """``{"p50": ..., "p99": ...}`` of ``values`` (None where there are none)."""
    return summarize(values, qs, digits=None, with_max=False)


def no_control(controls: Mapping[str, Any]) -> bool:
    """Whether a prediction header's controls leave the model alone."""
    return controls.get("action") is None and not controls.get("overrides")


def score_against_clip(
    predictions: Sequence[Prediction],
    clip: np.ndarray,
    horizons_ms: tuple[int, ...] = HORIZONS_MS,
) -> dict[str, Any]:
    """Error of a stream's uncontrolled predictions against the clip's real future.

    Args:
        predictions: the stream's predictions, each (H, J, 3) mm at 25 Hz.
        clip: (T, J, 3) mm, the frames replayed, in order.
        horizons_ms: lead times to report; each needs ``ms / 40 <= H``.

    Returns:
        ``{"windows": N, "mpjpe_mm": {ms: error}, "zero_velocity_mm": {ms: error}}``;
        the two maps are empty when no prediction qualifies.
    """
    clip = np.asarray(clip, dtype=np.float64)
    length = len(clip)
    predicted, truth, last = [], [], []
    for pred in predictions:
        if not no_control(pred.controls) or pred.horizon * FRAME_MS < max(horizons_ms):
            continue
        index = pred.input_seq % length
        if index + pred.horizon >= length:
            continue  # the future wraps around to the clip's start
        predicted.append(pred.joints)
        truth.append(clip[index + 1 : index + 1 + pred.horizon])
        last.append(clip[index])
    if not predicted:
        return {"windows": 0, "mpjpe_mm": {}, "zero_velocity_mm": {}}
    pred_arr = np.stack(predicted).astype(np.float64)  # (N, H, J, 3)
    true_arr = np.stack(truth)
    still = np.repeat(np.stack(last)[:, None], pred_arr.shape[1], axis=1)
    joints = range(clip.shape[1])
    return {
        "windows": len(predicted),
        "mpjpe_mm": mpjpe(pred_arr, true_arr, joints, horizons_ms),
        "zero_velocity_mm": mpjpe(still, true_arr, joints, horizons_ms),
    }
