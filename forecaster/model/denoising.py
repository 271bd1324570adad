"""A Wiener filter of the observed window (``model.input_denoiser_components``).

Not in the AM-GAN paper. A live pose estimator adds jitter that a causal filter of each
coordinate alone removes poorly: human motion at 25 Hz bends within a few frames, so a
filter long enough to average the jitter lags the motion. Whole windows of poses, though,
are far from arbitrary: the T x D numbers of a window move together, and a few hundred
directions hold nearly all of their variance over the training data. The linear
estimator with the least mean square error of a clean window ``x`` from ``y = x + n``,
with ``n`` i.i.d. Gaussian of variance ``s^2`` per coordinate, is the Wiener filter
(Wiener 1949; Kay 1993, *Fundamentals of Statistical Signal Processing* vol. 1, ch. 12):

    x_hat = m + C (C + s^2 I)^-1 (y - m),

``m`` and ``C`` the mean and covariance of training windows. In the eigenbasis of ``C``
(``C = U diag(l) U^T``) it shrinks each component of ``y - m`` by ``l_k / (l_k + s^2)``.
:class:`WindowDenoiser` keeps the leading ``K`` eigenvectors and gives the rest one
shrink factor, ``t / (t + s^2)`` with ``t`` their mean eigenvalue, so clean input passes
(``s = 0``: the identity) and the trailing directions, which hold jitter and almost no
motion, are removed under noise. The noise level is estimated per window from the same
trailing directions: their mean square is ``t + s^2``, averaged over the T D - K of them
(794 for 25 frames of h36m17 and K = 256), so the estimate is tight
(``tests/model/test_denoising.py`` checks it on real S11 windows).

The prior is fitted on the training subjects' windows (:func:`fit_window_prior`), in mm
(the model's normalised features times their training std), so the noise is isotropic
where the filter assumes it. Cost per window: two products with a (T D, K) matrix.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from forecaster.errors import ForecasterError


class WindowPrior(NamedTuple):
    """The statistics of training windows the filter needs (all in mm).

    Attributes:
        mean: (T D,) mean window.
        basis: (T D, K) leading eigenvectors of the window covariance.
        variance: (K,) their eigenvalues.
        tail_variance: mean eigenvalue of the remaining T D - K directions.
    """

    mean: np.ndarray
    basis: np.ndarray
    variance: np.ndarray
    tail_variance: float


def fit_window_prior(windows_mm: np.ndarray, components: int) -> WindowPrior:
    """The mean, leading eigenvectors and eigenvalues of flattened windows.

    Args:
        windows_mm: (N, T, D) training windows in mm (any offset; the mean is removed).
        components: K, eigenvectors kept, fewer than T D.

    Returns:
        The :class:`WindowPrior`.
    """
    flat = np.asarray(windows_mm, np.float64).reshape(len(windows_mm), -1)
    size = flat.shape[1]
    if not 0 < components < size:
        raise ValueError(f"components must be in [1, {size - 1}], got {components}")
    mean = flat.mean(axis=0)
    centred = flat - mean
    covariance = centred.T @ centred / max(len(flat) - 1, 1)
    eigenvalues, eigenvectors = np.linalg.eigh(covariance)  # ascending
    eigenvalues = np.clip(eigenvalues[::-1], 0.0, None)
    eigenvectors = eigenvectors[:, ::-1]
    return WindowPrior(
        mean=mean,
        basis=eigenvectors[:, :components],
        variance=eigenvalues[:components],
        tail_variance=float(eigenvalues[components:].mean()),
    )


class WindowDenoiser(nn.Module):
    """The truncated Wiener filter of a window of normalised features (see module doc).

    Its statistics are buffers, set from the training data by :meth:`set_prior` and saved
    with the weights; nothing in it is trained.

    Args:
        frames: T, observed frames per window.
        n_features: D.
        components: K, leading eigenvectors kept.
    """

    def __init__(self, frames: int, n_features: int, components: int) -> None:
        super().__init__()
        size = frames * n_features
        self.register_buffer("scale", torch.ones(n_features))  # mm per normalised unit
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("basis", torch.zeros(size, components))
        self.register_buffer("variance", torch.ones(components))
        self.register_buffer("tail_variance", torch.ones(()))

    def set_prior(self, prior: WindowPrior, scale: np.ndarray) -> None:
        """Set the prior (mm) and the features' mm per normalised unit ``scale`` (D,)."""
        for name, value in (
            ("scale", scale),
            ("mean", prior.mean),
            ("basis", prior.basis),
            ("variance", prior.variance),
            ("tail_variance", prior.tail_variance),
        ):
            buffer = getattr(self, name)
            buffer.copy_(torch.as_tensor(np.array(value), dtype=buffer.dtype).view_as(buffer))

    def noise_variance(self, centred: torch.Tensor, coded: torch.Tensor) -> torch.Tensor:
        """(B, 1) the jitter variance s^2 (mm^2) of windows ``centred`` (B, T D) minus the
        mean, ``coded`` (B, K) their leading components: the trailing directions' mean
        square less their prior variance."""
        tail = centred.square().sum(-1, keepdim=True) - coded.square().sum(-1, keepdim=True)
        tail_size = centred.shape[-1] - coded.shape[-1]
        return (tail / tail_size - self.tail_variance).clamp_min(0.0)

    def forward(self, observed: torch.Tensor) -> torch.Tensor:
        """Denoise (B, T, D) normalised windows; returns the same shape.

        Raises:
            ForecasterError: the windows are not T frames of D features.
        """
        shape = observed.shape
        size, features = self.mean.shape[0], self.scale.shape[0]
        if not torch.jit.is_tracing() and (shape[1] * shape[2], shape[2]) != (size, features):
            raise ForecasterError(
                f"the input denoiser reads windows of {size // features} frames of "
                f"{features} features, got {shape[1]} x {shape[2]}"
            )
        centred = (observed * self.scale).flatten(1) - self.mean  # (B, T D), mm
        coded = centred @ self.basis  # (B, K)
        noise = self.noise_variance(centred, coded)
        tail_keep = self.tail_variance / (self.tail_variance + noise)  # (B, 1)
        keep = self.variance / (self.variance + noise)  # (B, K)
        # mean + keep * (leading part) + tail_keep * (the rest), with one back-projection
        clean = self.mean + tail_keep * centred + ((keep - tail_keep) * coded) @ self.basis.t()
        return clean.view(shape) / self.scale
