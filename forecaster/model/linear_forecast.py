"""A linear forecast blended with the network's (``model.linear_forecast_frames``).

Not in the AM-GAN paper. The best linear predictor of the next frames from the last few is
hard to beat at short horizons, and it errs differently from a recurrent network: on S11
the least-squares linear forecast from the last 5 frames scores 10.0 mm at 80 ms against
the Session 12 network's 10.6, and their blend is below both at every horizon
(docs/results.md). :class:`LinearForecast` holds that predictor, a ridge regression
(Hoerl & Kennard 1970) of the ``T_fut`` future frames on the last ``L`` observed frames,
fitted once on the training windows in the features' own units, mm for xyz and rad for
expmap (:func:`fit_linear_forecast`, penalty :data:`RIDGE`; nothing of it is trained),
and blends the two forecasts frame by frame,

    future_t = m_t * network_t + (1 - m_t) * linear_t,   m_t = sigmoid(a_t),

the logits ``a_t`` learned with the rest of the generator (they start at
``model.linear_forecast_mix``), so the critics and the losses judge the blend. It reads
the observed window after the input denoiser, where the model has one. The linear forecast
continues the observed motion and knows nothing of control: a chain steered toward a
target action (the generator's ``blend``, weight ``w`` per chain and step) follows the
network by ``m_t + (1 - m_t) w`` instead, so a fully steered chain is the network's alone
and an unsteered forecast is the blend above, bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from forecaster.model.denoising import set_buffers

# ridge penalty per input coordinate, in the features' units squared: 1 mm^2 for positions;
# 1e-7 rad^2 for expmap angles, where the linear forecast alone stops changing on S11 as
# the penalty shrinks (larger ones smooth away its short-horizon accuracy)
RIDGE: dict[str, float] = {"xyz": 1.0, "expmap": 1e-7}


class LinearFit(NamedTuple):
    """The regression, in the features' units (mm or rad).

    Attributes:
        input_mean: (L D,) mean of the last L observed frames over the training windows.
        output_mean: (T_fut D,) mean of the future frames.
        weight: (L D, T_fut D) ridge coefficients of the centred future on the centred past.
    """

    input_mean: np.ndarray
    output_mean: np.ndarray
    weight: np.ndarray


def fit_linear_forecast(
    windows: np.ndarray, frames: int, predicted: int, ridge: float = RIDGE["xyz"]
) -> LinearFit:
    """Ridge regression of each window's last ``predicted`` frames on the ``frames`` before
    them: (N, >= frames + predicted, D) windows in the features' units (any offset),
    ``ridge`` in those units squared."""
    windows = np.asarray(windows, np.float64)
    n = len(windows)
    past = windows[:, -predicted - frames : -predicted].reshape(n, -1)
    future = windows[:, -predicted:].reshape(n, -1)
    input_mean, output_mean = past.mean(axis=0), future.mean(axis=0)
    x, y = past - input_mean, future - output_mean
    gram = x.T @ x / n + ridge * np.eye(x.shape[1])
    return LinearFit(input_mean, output_mean, np.linalg.solve(gram, x.T @ y / n))


class LinearForecast(nn.Module):
    """The linear forecast of normalised features and its blend with the network's.

    Args:
        frames: L, observed frames it reads (the last ones).
        predicted: T_fut.
        n_features: D.
        mix: the network's initial weight in the blend, in (0, 1), every frame.
    """

    def __init__(self, frames: int, predicted: int, n_features: int, mix: float) -> None:
        super().__init__()
        self.frames = frames
        self.register_buffer("scale", torch.ones(n_features))  # units per normalised unit
        self.register_buffer("input_mean", torch.zeros(frames * n_features))
        self.register_buffer("output_mean", torch.zeros(predicted * n_features))
        self.register_buffer("weight", torch.zeros(frames * n_features, predicted * n_features))
        self.mix_logit = nn.Parameter(torch.full((predicted, 1), math.log(mix / (1 - mix))))

    def set_fit(self, fit: LinearFit, scale: np.ndarray) -> None:
        """Set the regression (feature units) and the features' units per normalised unit
        ``scale`` (D,).

        Raises:
            ForecasterError: the regression's shapes do not fit this layer.
        """
        set_buffers(self, {"scale": scale, **fit._asdict()}, "linear forecast")

    def linear(self, observed: torch.Tensor) -> torch.Tensor:
        """(B, T_obs, D) normalised windows -> (B, T_fut, D) the linear forecast."""
        past = (observed[:, -self.frames :] * self.scale).flatten(1) - self.input_mean
        future = torch.addmm(self.output_mean, past, self.weight)  # feature units
        return future.view(observed.shape[0], -1, self.scale.shape[0]) / self.scale

    def forward(
        self,
        observed: torch.Tensor,
        network: torch.Tensor,
        steer: torch.Tensor | None = None,
        shift: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Blend: (B, T_obs, D) observed and (B, T_fut, D) the network's forecast
        (normalised) -> (B, T_fut, D). ``steer`` (B, T_fut, D): each feature's control
        weight (its chain's), or None (no control). ``shift`` (B, T_fut, 1): what each
        window adds to the blend's logits (``denoising.NoiseLevelInputs``), or None."""
        linear = self.linear(observed)
        logit = self.mix_logit if shift is None else self.mix_logit + shift
        mix = torch.sigmoid(logit)
        if steer is not None:
            mix = mix + (1 - mix) * steer
        return linear + mix * (network - linear)
