"""The 1€ filter on a stream's incoming joints, per coordinate, by capture time.

Casiez, Roussel and Vogel, "1€ Filter: A Simple Speed-based Low-pass Filter for Noisy
Input in Interactive Systems", CHI 2012. An exponential low-pass filter whose cutoff
rises with the (low-passed) speed of the signal: slow motion is smoothed hard (jitter
gone), fast motion passes with little lag. With ``T_e`` the time since the previous
sample, each sample ``x_i``:

    alpha(f_c) = 1 / (1 + tau / T_e),   tau = 1 / (2 pi f_c)
    dx_i  = (x_i - x^_{i-1}) / T_e;     dx^_i = alpha(d_cutoff) dx_i + (1 - alpha) dx^_{i-1}
    f_c   = min_cutoff + beta |dx^_i|
    x^_i  = alpha(f_c) x_i + (1 - alpha(f_c)) x^_{i-1}

The first sample (and the first after :meth:`OneEuroFilter.reset`) passes unchanged.

Why not the authors' PyPI package (``OneEuroFilter``): it filters one float per Python
object, so a 17-joint frame would take 51 objects and 51 calls on the service's per-frame
path, and its ``reset`` keeps the previous filtered value for the next speed estimate.
This is the same recurrence, vectorised over every coordinate of a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError


@dataclass(frozen=True)
class OneEuroConfig:
    """The filter's parameters (the paper's names).

    Attributes:
        enabled: whether the service filters its input.
        min_cutoff_hz: cutoff at rest; lower removes more jitter and lags more.
        beta: cutoff gained per mm/s of speed; higher lags less on fast motion.
        d_cutoff_hz: cutoff of the speed estimate.
    """

    enabled: bool = False
    min_cutoff_hz: float = 1.0
    beta: float = 0.0
    d_cutoff_hz: float = 1.0

    def __post_init__(self) -> None:
        if not (self.min_cutoff_hz > 0 and self.d_cutoff_hz > 0 and self.beta >= 0):
            raise ForecasterError("1€ filter: the cutoffs must be > 0 Hz and beta >= 0")


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray | float:
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


class OneEuroFilter:
    """One stream's filter state over arrays of any fixed shape. Not thread-safe."""

    def __init__(self, config: OneEuroConfig) -> None:
        self.config = config
        self._t: float | None = None
        self._x = self._dx = np.zeros(0)

    def reset(self) -> None:
        """Forget the past: the next sample passes unchanged."""
        self._t = None

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        """Filter the sample ``x`` captured at ``t`` seconds; returns ``x``'s shape and dtype."""
        value = np.asarray(x, dtype=np.float64)
        if self._t is None or self._x.shape != value.shape:  # first sample: start here
            self._x, self._dx, self._t = value.copy(), np.zeros_like(value), t
            return self._x.astype(np.asarray(x).dtype)
        if not t > self._t:  # no time has passed: nothing to update (the buffer rejects it)
            return self._x.astype(np.asarray(x).dtype)
        cfg = self.config
        dt = t - self._t
        a_d = _alpha(cfg.d_cutoff_hz, dt)
        self._dx = a_d * (value - self._x) / dt + (1.0 - a_d) * self._dx
        a = _alpha(cfg.min_cutoff_hz + cfg.beta * np.abs(self._dx), dt)
        self._x = a * value + (1.0 - a) * self._x
        self._t = t
        return self._x.astype(np.asarray(x).dtype)
