"""A Wiener filter of the observed window (``model.input_denoiser``).

Not in the AM-GAN paper. A live pose estimator adds jitter that a causal filter of each
coordinate alone removes poorly: human motion at 25 Hz bends within a few frames, so a
filter long enough to average the jitter lags the motion. Whole windows of poses, though,
are far from arbitrary: the T x D numbers of a window move together, and few directions
hold nearly all of their variance over the training data. The linear estimator with the
least mean square error of a clean window ``x`` from ``y = x + n``, with ``n`` i.i.d.
Gaussian of variance ``s^2`` per coordinate, is the Wiener filter (Wiener 1949; Kay 1993,
*Fundamentals of Statistical Signal Processing* vol. 1, ch. 12):

    x_hat = m + C (C + s^2 I)^-1 (y - m),

``m`` and ``C`` the mean and covariance of training windows: in the eigenbasis of ``C`` it
shrinks each coefficient of ``y - m`` by ``l / (l + s^2)``, ``l`` that coefficient's
variance. A full eigenbasis of (T D)^2 numbers costs two products with a 1050 x 1050
matrix per window (25 frames of h36m17), more than the model's whole real-time budget.
:class:`WindowDenoiser` uses a separable basis instead, the Karhunen-Loeve transform of
a Kronecker-structured covariance ``C ~ C_time (x) C_space`` (as image coding uses
separable bases; Jain 1989, *Fundamentals of Digital Image Processing*, ch. 5): the
eigenvectors ``U_t`` of the windows' covariance over frames and ``U_s`` of their
covariance over features, so a window's coefficients are ``U_t^T (y - m) U_s``, two
products with 25 x 25 and 42 x 42 matrices, and each coefficient keeps its own variance
``l_ij``, measured on the training windows. Clean input passes (``s = 0``: the identity).

The jitter level is estimated per window from the :data:`NOISE_SHARE` of the coefficients
with the least variance over the training data (slow changes of the fastest joints,
fast changes of still ones), which hold little motion and all the jitter: their mean
square, less their training variance, is ``s^2`` (``tests/model/test_denoising.py``
checks the estimate on real S11 windows).

The separable basis cannot hold how the joints move together from frame to frame, and the
last frames are what the decoder starts from. With ``recent_frames = L`` the last L frames
are estimated again by the exact Wiener filter of L-frame windows (the full eigenbasis of
their (L D)^2 covariance, 336 x 336 for 8 frames of h36m17), with the same jitter level.

Jitter in the camera's frame (``camera_noise``). An estimator jitters every joint where it
places it, the hip included, and the service makes each frame root-relative, so each joint
carries its own jitter less the hip's: per coordinate, a covariance ``a^2 I + b^2 1 1^T``
over the joints (``forecaster evaluate --noise-frame global``: ``a = b``). The shared part
moves every joint of a frame together, along the three directions ``q_c`` (the mean over
the joints of coordinate ``c``), where it adds ``J b^2`` (``J`` joints). With
``camera_noise`` the filter reads both levels from each window: the quiet coefficients
give ``a^2 + g b^2`` (``g`` their mean gain along ``q_c``), the quiet temporal coefficients
of the window's mean over the joints give ``a^2 + J b^2``; two equations, two unknowns.
The separable filter shrinks each coefficient by its own noise ``a^2 + g_k b^2``. The last
frames blend two exact filters by ``rho = b^2 / max(a^2, b^2)``: the i.i.d. one above
(``rho = 0``) and the exact Wiener filter of the noise ``s^2 (I + 1 1^T)``, ``s^2 =
max(a^2, b^2)`` (``rho = 1``), whitened by ``M = I + 1 1^T`` (Kay 1993, ch. 12: the filter
of ``M^-1/2 y``, ``x_hat = m + M^1/2 V diag(l / (l + s^2)) V^T M^-1/2 (y - m)``, ``V, l``
the eigenvectors and values of ``M^-1/2 C M^-1/2``). Both ends are exact: i.i.d. jitter
gets the filter above, camera-frame jitter its own.

The prior is fitted on the training subjects' windows (:func:`fit_window_prior`), in mm
(the model's normalised features times their training std), so the noise is isotropic
where the filter assumes it. Features are joints' x, y, z in turn (the xyz models').
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from forecaster.errors import ForecasterError

NOISE_SHARE = 0.4  # of the coefficients, those of least variance, read for the jitter level
MIN_VARIANCE_MM2 = 1e-9  # floor of a coefficient's variance (keeps its shrink factor defined)
CAMERA_FIELDS = ("common_", "camera_")  # the prior's fields of the camera-frame jitter model
LEVEL_SCALE_MM = 5.0  # the jitter std at which NoiseLevelInputs' feature is log 2


def set_buffers(module: nn.Module, values: dict[str, np.ndarray], label: str) -> None:
    """Copy fitted statistics into ``module``'s buffers of the same names.

    Raises:
        ForecasterError: naming ``label`` and the buffer, when an array's shape differs.
    """
    for name, value in values.items():
        buffer = getattr(module, name)
        array = np.asarray(value)
        if array.shape != tuple(buffer.shape):
            raise ForecasterError(
                f"{label} {name} must have shape {tuple(buffer.shape)}, got {array.shape}"
            )
        buffer.copy_(torch.as_tensor(array, dtype=buffer.dtype))


class WindowPrior(NamedTuple):
    """The statistics of training windows the filter needs (all in mm).

    Attributes:
        mean: (T, D) mean window.
        time_basis: (T, T) eigenvectors (columns) of the covariance over frames.
        space_basis: (D, D) eigenvectors (columns) of the covariance over features.
        variance: (T, D) mean square of each coefficient over the training windows.
        noise_mask: (T, D) 1 for the coefficients the jitter level is read from, else 0.
        recent_mean: (L D,) mean of the last L frames (L = 0: empty).
        recent_basis: (L D, L D) eigenvectors of their covariance.
        recent_variance: (L D,) its eigenvalues.
        common_gain: (D,) each feature-basis vector's squared length along the joints'
            mean directions ``q_c``, times J (0 to J).
        common_variance: (T, 3) mean square of the temporal coefficients of the windows'
            projections on ``q_c``.
        common_mask: (T, 3) 1 for those the shared jitter's level is read from.
        camera_in: (L D, L D) ``M^-1/2 V`` (module doc; L = 0: empty).
        camera_out: (L D, L D) ``M^1/2 V``.
        camera_variance: (L D,) ``l``.
    """

    mean: np.ndarray
    time_basis: np.ndarray
    space_basis: np.ndarray
    variance: np.ndarray
    noise_mask: np.ndarray
    recent_mean: np.ndarray
    recent_basis: np.ndarray
    recent_variance: np.ndarray
    common_gain: np.ndarray
    common_variance: np.ndarray
    common_mask: np.ndarray
    camera_in: np.ndarray
    camera_out: np.ndarray
    camera_variance: np.ndarray


def joint_means(n_features: int) -> np.ndarray:
    """(D, 3) orthonormal: the directions ``q_c`` that move every joint's coordinate ``c``
    together (features are joints' x, y, z in turn).

    Raises:
        ForecasterError: D is not a multiple of 3.
    """
    if n_features % 3:
        raise ForecasterError(f"camera-frame jitter needs x, y, z per joint, got {n_features}")
    directions = np.zeros((n_features, 3))
    for c in range(3):
        directions[c::3, c] = 1.0 / np.sqrt(n_features // 3)
    return directions


def quietest(variance: np.ndarray) -> np.ndarray:
    """1 where ``variance`` is among its :data:`NOISE_SHARE` smallest entries, else 0."""
    chosen = np.argsort(variance, axis=None)[: max(1, round(NOISE_SHARE * variance.size))]
    mask = np.zeros(variance.size)
    mask[chosen] = 1.0
    return mask.reshape(variance.shape)


def fit_window_prior(windows_mm: np.ndarray, recent_frames: int = 0) -> WindowPrior:
    """The prior of (N, T, D) training windows in mm (any offset): separable over the
    window, and exact over its last ``recent_frames`` frames (0: none)."""
    windows = np.asarray(windows_mm, np.float64)
    n, frames, features = windows.shape
    mean = windows.mean(axis=0)
    centred = windows - mean
    over_time = np.tensordot(centred, centred, axes=([0, 2], [0, 2])) / (n * features)
    over_space = np.tensordot(centred, centred, axes=([0, 1], [0, 1])) / (n * frames)
    time_basis = np.linalg.eigh(over_time)[1]
    space_basis = np.linalg.eigh(over_space)[1]
    coefficients = time_basis.T @ centred @ space_basis  # (N, T, D)
    variance = np.maximum(np.square(coefficients).mean(axis=0), MIN_VARIANCE_MM2)
    recent = centred[:, frames - recent_frames :].reshape(n, -1)
    covariance = recent.T @ recent / n
    recent_variance, recent_basis = np.linalg.eigh(covariance)
    size = recent.shape[1]
    if features % 3:  # not joints' positions: no camera-frame model (empty statistics)
        gain, shared, shared_mask = np.zeros(features), np.ones((frames, 3)), np.zeros((frames, 3))
        camera_in = camera_out = np.zeros((size, size))
        camera_variance = np.ones(size)
    else:
        means = joint_means(features)
        gain = (features // 3) * np.square(means.T @ space_basis).sum(axis=0)
        shared = np.maximum(
            np.square(time_basis.T @ centred @ means).mean(axis=0), MIN_VARIANCE_MM2
        )
        shared_mask = quietest(shared)
        # M = I + 1 1^T per coordinate over the joints = I + J P, P the projector on q_c
        projector = np.kron(np.eye(recent_frames), means @ means.T)
        joints = features // 3
        whiten = np.eye(size) + (1.0 / np.sqrt(1.0 + joints) - 1.0) * projector  # M^-1/2
        colour = np.eye(size) + (np.sqrt(1.0 + joints) - 1.0) * projector  # M^1/2
        camera_variance, basis = np.linalg.eigh(whiten @ covariance @ whiten)
        camera_in, camera_out = whiten @ basis, colour @ basis
    return WindowPrior(
        mean,
        time_basis,
        space_basis,
        variance,
        quietest(variance),
        mean[frames - recent_frames :].reshape(-1),
        recent_basis,
        np.maximum(recent_variance, MIN_VARIANCE_MM2),
        gain,
        shared,
        shared_mask,
        camera_in,
        camera_out,
        np.maximum(camera_variance, MIN_VARIANCE_MM2),
    )


class WindowDenoiser(nn.Module):
    """The separable Wiener filter of a window of normalised features (see module doc).

    Its statistics are buffers, set from the training data by :meth:`set_prior` and saved
    with the weights; nothing in it is trained.

    Args:
        frames: T, observed frames per window.
        n_features: D.
        recent_frames: L, the last frames estimated again by the exact filter (0: none).
        camera_noise: also model jitter in the camera's frame (module doc; needs L > 0).

    Raises:
        ForecasterError: ``camera_noise`` without recent frames, or D not a multiple of 3.
    """

    def __init__(
        self, frames: int, n_features: int, recent_frames: int = 0, camera_noise: bool = False
    ) -> None:
        super().__init__()
        size = recent_frames * n_features
        self.register_buffer("scale", torch.ones(n_features))  # mm per normalised unit
        self.register_buffer("mean", torch.zeros(frames, n_features))
        self.register_buffer("time_basis", torch.eye(frames))
        self.register_buffer("space_basis", torch.eye(n_features))
        self.register_buffer("variance", torch.ones(frames, n_features))
        self.register_buffer("noise_mask", torch.ones(frames, n_features))  # until set
        self.recent_frames = recent_frames
        if recent_frames:  # absent otherwise, so models without them keep their weights
            self.register_buffer("recent_mean", torch.zeros(size))
            self.register_buffer("recent_basis", torch.eye(size))
            self.register_buffer("recent_variance", torch.ones(size))
        self.camera_noise = camera_noise
        if camera_noise:  # likewise
            if not recent_frames:
                raise ForecasterError("the camera-frame jitter model needs recent frames")
            if n_features < 9:  # with fewer joints the two levels cannot be told apart
                raise ForecasterError(
                    f"the camera-frame jitter model needs 3 or more joints, got {n_features} "
                    "features"
                )
            means = torch.as_tensor(joint_means(n_features), dtype=torch.float32)
            self.register_buffer("joint_means", means, persistent=False)  # derived from D
            self.register_buffer("common_gain", torch.zeros(n_features))
            self.register_buffer("common_variance", torch.ones(frames, 3))
            self.register_buffer("common_mask", torch.ones(frames, 3))
            self.register_buffer("camera_in", torch.eye(size))
            self.register_buffer("camera_out", torch.eye(size))
            self.register_buffer("camera_variance", torch.ones(size))

    def set_prior(self, prior: WindowPrior, scale: np.ndarray) -> None:
        """Set the prior (mm) and the features' mm per normalised unit ``scale`` (D,).

        Raises:
            ForecasterError: the prior's shapes do not fit this filter.
        """
        values = {"scale": scale, **prior._asdict()}
        if not self.recent_frames:
            values = {k: v for k, v in values.items() if not k.startswith("recent_")}
        if not self.camera_noise:
            values = {k: v for k, v in values.items() if not k.startswith(CAMERA_FIELDS)}
        set_buffers(self, values, "input denoiser")

    def centred(self, observed: torch.Tensor) -> torch.Tensor:
        """(B, T, D) normalised windows -> the same less the prior's mean window, in mm."""
        return observed * self.scale - self.mean

    def coefficients(self, observed: torch.Tensor) -> torch.Tensor:
        """(B, T, D) normalised windows -> (B, T, D) their coefficients in the prior's basis."""
        return self.time_basis.t() @ self.centred(observed) @ self.space_basis

    def noise_variance(self, coefficients: torch.Tensor) -> torch.Tensor:
        """(B, 1, 1) the jitter variance s^2 (mm^2) read from windows' coefficients."""
        excess = (coefficients.square() - self.variance) * self.noise_mask
        return (excess.sum(dim=(1, 2), keepdim=True) / self.noise_mask.sum()).clamp_min(0.0)

    def noise_levels(
        self, centred: torch.Tensor, coefficients: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 1, 1) each: the i.i.d. jitter variance ``a^2`` and the camera-frame share
        ``b^2`` (mm^2; module doc) of (B, T, D) windows, given :meth:`centred` and
        their coefficients."""
        quiet = (coefficients.square() - self.variance) * self.noise_mask
        quiet = quiet.sum(dim=(1, 2), keepdim=True) / self.noise_mask.sum()  # a^2 + g b^2
        shared = self.time_basis.t() @ centred @ self.joint_means  # (B, T, 3)
        shared = (shared.square() - self.common_variance) * self.common_mask
        shared = shared.sum(dim=(1, 2), keepdim=True) / self.common_mask.sum()  # a^2 + J b^2
        gain = (self.noise_mask * self.common_gain).sum() / self.noise_mask.sum()
        joints = self.joint_means.shape[0] // 3
        common = ((shared - quiet) / (joints - gain)).clamp_min(0.0)
        return (quiet - gain * common).clamp_min(0.0), common

    def forward(self, observed: torch.Tensor) -> torch.Tensor:
        """Denoise (B, T, D) normalised windows; returns the same shape.

        Raises:
            ForecasterError: the windows are not T frames of D features.
        """
        return self.denoise(observed)[0]

    def denoise(self, observed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`forward`, and the jitter's std per coordinate read off each window, in
        mm: (B, 1), ``sqrt(a^2 + b^2)`` with the camera-frame model (a root-relative
        joint's jitter), ``s`` without.

        Raises:
            ForecasterError: the windows are not T frames of D features.
        """
        expected = tuple(self.mean.shape)
        if not torch.jit.is_tracing() and tuple(observed.shape[1:]) != expected:
            raise ForecasterError(
                f"the input denoiser reads windows of {expected[0]} frames of "
                f"{expected[1]} features, got {tuple(observed.shape[1:])}"
            )
        centred = self.centred(observed)
        coefficients = self.time_basis.t() @ centred @ self.space_basis
        if self.camera_noise:
            noise, common = self.noise_levels(centred, coefficients)  # (B, 1, 1) each
            keep = self.variance / (self.variance + noise + common * self.common_gain)
            level = torch.sqrt(noise + common)[:, 0]
        else:
            noise = self.noise_variance(coefficients)  # (B, 1, 1)
            keep = self.variance / (self.variance + noise)
            level = torch.sqrt(noise)[:, 0]
        clean = self.time_basis @ (coefficients * keep) @ self.space_basis.t() + self.mean
        recent = self.recent_frames
        if recent:  # the last frames again, from the exact filter of their covariance
            tail = (observed[:, -recent:] * self.scale).flatten(1) - self.recent_mean
            keep = self.recent_variance / (self.recent_variance + noise[:, 0])
            last = (tail @ self.recent_basis * keep) @ self.recent_basis.t()
            if self.camera_noise:  # and of camera-frame jitter, blended by its share
                larger = torch.maximum(noise, common)[:, 0]  # (B, 1) mm^2
                share = common[:, 0] / larger.clamp_min(MIN_VARIANCE_MM2)
                keep = self.camera_variance / (self.camera_variance + larger)
                camera = (tail @ self.camera_in * keep) @ self.camera_out.t()
                last = last + share * (camera - last)
            last = last + self.recent_mean
            clean = torch.cat([clean[:, :-recent], last.view(-1, recent, clean.shape[2])], 1)
        return clean / self.scale, level


class NoiseLevelInputs(nn.Module):
    """What the jitter level the denoiser reads adds to the forecast
    (``model.input_denoiser_level_inputs``; not in the AM-GAN paper).

    A model trained on clean and jittered windows alike hedges: on mocap it trusts the
    last frames less than it could. The level ``s`` the Wiener filter already estimates
    per window (:meth:`WindowDenoiser.denoise`; near 0 on mocap) says which kind a window
    is. Its feature ``f = log1p(s / LEVEL_SCALE_MM)`` shifts each chain decoder's input
    gates and initial state, and the linear forecast's blend frame by frame, by learned
    weights times ``f``: a noise-level input, as denoisers conditioned on the noise level
    take one (Zhang et al. 2018, FFDNet). Every weight starts at zero, so a model gains the
    inputs without changing its forecast until it trains.

    Args:
        chains: C, the decoders.
        hidden: H, each decoder's hidden units.
        predicted: T_fut, the blend's frames.
    """

    def __init__(self, chains: int, hidden: int, predicted: int) -> None:
        super().__init__()
        self.gates = nn.Parameter(torch.zeros(chains, 1, 3 * hidden))
        self.start = nn.Parameter(torch.zeros(chains, 1, hidden))
        self.mix = nn.Parameter(torch.zeros(predicted, 1))

    @staticmethod
    def feature(level_mm: torch.Tensor) -> torch.Tensor:
        """(B, 1) jitter std in mm -> (B, 1) the feature the weights multiply (a statistic
        of the input: no gradient flows back through it)."""
        return torch.log1p(level_mm.detach() / LEVEL_SCALE_MM)
