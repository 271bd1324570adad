"""The learned input smoother of the observed frames (``model.input_smoothing_taps``).

Not in the AM-GAN paper: a causal, roughness-gated smoothing that the generator applies
before anything reads the observed frames, so jittered pose-estimator input is smoothed
while clean mocap passes nearly untouched (docs/robustness.md). The filters start as
least-squares line fits (Savitzky and Golay 1964, degree 1).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

MIN_ROUGHNESS = 1e-6  # floor of a feature's mean square second difference before its log
# InputSmoother's gates start as sigmoid(3 log roughness - 1.5); on S11 validation windows
# (docs/robustness.md) 0.04 on average for mocap (median log roughness -2.9, 95th
# percentile 0.1: gate 0.24 there), 0.8 at 5 mm of jitter, 1.0 at 10 mm
GATE_SLOPE, GATE_OFFSET = 3.0, -1.5


class InputSmoother(nn.Module):
    """A learned, roughness-gated causal smoothing of the observed frames.

    Per feature, causal filters over the last frames (the first frame repeated before
    the window): ``k`` over ``taps`` frames for what the encoders read, and over
    ``start_taps`` frames ``k_s`` for the frame the decoder starts from and ``k_v`` for its
    start velocity. All start as the least-squares line through their frames (Savitzky
    and Golay 1964, degree 1, evaluated at the last frame: its value and its slope),
    which is unbiased for motion at constant speed; a short start filter lags less on
    fast clean motion, a long encoder filter removes more jitter. What the encoders read
    is ``x + g (k * x - x)``; the decoder starts from ``x_T + g_s (k_s * x - x_T)`` and
    ``d + g_s (k_v * x - d)``, with ``d`` the last frame-to-frame difference. The gates
    ``g`` and ``g_s`` in (0, 1) are logistic functions of the window's log roughness: the
    mean over features of the log of each feature's mean square second difference, in
    unit-variance velocity units. I.i.d. jitter of std s adds 6 s^2 to each squared
    second difference of every feature, which lifts the roughness of mocap by orders of
    magnitude, while fast motion lifts only the features of the joints that move fast;
    so the gates leave clean input nearly alone (on average 0.04 on S11 mocap at
    initialisation) and smooth estimator input (0.8 at 5 mm, 1.0 at 10 mm).
    Without them the GRUs read the jitter's frame-to-frame differences as motion and
    extrapolate them.

    Args:
        n_features: D.
        taps: the encoder filter's length (frames), at least 2.
        start_taps: the start filters' length (frames), at least 2; 0 = ``taps``.
    """

    def __init__(self, n_features: int, taps: int, start_taps: int = 0) -> None:
        super().__init__()
        value = line_fit_weights(taps)[0]
        start_value, start_slope = line_fit_weights(start_taps or taps)
        self.kernel = nn.Parameter(value.expand(n_features, -1).clone())
        self.start_kernel = nn.Parameter(start_value.expand(n_features, -1).clone())
        self.velocity_kernel = nn.Parameter(start_slope.expand(n_features, -1).clone())
        self.gate_slope = nn.Parameter(torch.tensor(GATE_SLOPE))
        self.gate_offset = nn.Parameter(torch.tensor(GATE_OFFSET))
        self.start_gate_slope = nn.Parameter(torch.tensor(GATE_SLOPE))
        self.start_gate_offset = nn.Parameter(torch.tensor(GATE_OFFSET))

    def forward(
        self, observed: torch.Tensor, velocity_scale: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Smooth a window.

        Args:
            observed: (B, T, D) normalised frames.
            velocity_scale: (D,) inverse velocity std (normalised units).

        Returns:
            (B, T, D) the frames as the encoders read them, and (B, D) the frame and the
            velocity the decoder starts from.
        """
        taps = self.kernel.shape[1]
        padded = torch.cat([observed[:, :1].expand(-1, taps - 1, -1), observed], dim=1)
        # per feature, sum_k padded[t + k] kernel[k]: a depthwise cross-correlation
        smoothed = F.conv1d(
            padded.transpose(1, 2), self.kernel[:, None], groups=self.kernel.shape[0]
        ).transpose(1, 2)  # (B, length, D)
        recent = observed[:, -self.start_kernel.shape[1] :]  # (B, start_taps, D)
        start = (recent * self.start_kernel.t()).sum(dim=1)
        velocity = (recent * self.velocity_kernel.t()).sum(dim=1)
        accel = (observed[:, 2:] - 2 * observed[:, 1:-1] + observed[:, :-2]) * velocity_scale
        # the mean over features of their log mean square: a few joints in fast motion
        # move it less than jitter on every joint does
        rough = torch.log(accel.square().mean(dim=1) + MIN_ROUGHNESS).mean(dim=1, keepdim=True)
        gate = torch.sigmoid(self.gate_slope * rough + self.gate_offset)
        start_gate = torch.sigmoid(self.start_gate_slope * rough + self.start_gate_offset)
        last, step = observed[:, -1], observed[:, -1] - observed[:, -2]
        frames = observed + gate[:, :, None] * (smoothed - observed)
        return frames, last + start_gate * (start - last), step + start_gate * (velocity - step)


def line_fit_weights(taps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights over frames ``t - taps + 1 .. t`` whose dot products with a signal are the
    value and the slope at ``t`` of its least-squares line (oldest frame first)."""
    t = torch.arange(1 - taps, 1, dtype=torch.float64)
    design = torch.stack([torch.ones_like(t), t], dim=1)  # (taps, 2)
    weights = torch.linalg.pinv(design)  # (2, taps): intercept (the value at t), slope
    return weights[0].float(), weights[1].float()
