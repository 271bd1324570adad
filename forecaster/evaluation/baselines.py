"""The predictor interface and the two standard baselines.

A predictor maps a batch of observed frames to a batch of future frames in the
same feature layout and units (expmap radians or xyz millimetres, unnormalised):

    observed (B, T_obs, D)  ->  future (B, T_future, D)

The baselines are those of Martinez et al. 2017 ("On human motion prediction using
recurrent neural networks", CVPR): zero-velocity repeats the last observed frame,
constant-velocity extrapolates the last observed velocity.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from forecaster.errors import ForecasterError


@runtime_checkable
class Predictor(Protocol):
    """Anything that forecasts future frames from observed frames, batched."""

    name: str

    def predict(self, observed: np.ndarray, horizon: int) -> np.ndarray:
        """Forecast ``horizon`` frames.

        Args:
            observed: (B, T_obs, D) observed frames, oldest first.
            horizon: number of future frames to produce.

        Returns:
            (B, horizon, D) future frames, same dtype family and units as ``observed``.
        """
        ...


def _check(observed: np.ndarray, horizon: int) -> None:
    if observed.ndim != 3 or observed.shape[1] < 1:
        raise ForecasterError(f"observed frames must be (B, T, D), got shape {observed.shape}")
    if horizon < 1:
        raise ForecasterError(f"horizon must be >= 1, got {horizon}")


class ZeroVelocity:
    """Every predicted frame equals the last observed frame."""

    name = "zero-velocity"

    def predict(self, observed: np.ndarray, horizon: int) -> np.ndarray:
        _check(observed, horizon)
        return np.repeat(observed[:, -1:, :], horizon, axis=1)


class ConstantVelocity:
    """Extrapolates the last observed frame-to-frame velocity linearly."""

    name = "constant-velocity"

    def predict(self, observed: np.ndarray, horizon: int) -> np.ndarray:
        _check(observed, horizon)
        last = observed[:, -1:, :]
        if observed.shape[1] < 2:
            return np.repeat(last, horizon, axis=1)
        velocity = observed[:, -1:, :] - observed[:, -2:-1, :]
        steps = np.arange(1, horizon + 1, dtype=observed.dtype).reshape(1, horizon, 1)
        return last + steps * velocity


BASELINES: dict[str, type] = {
    ZeroVelocity.name: ZeroVelocity,
    ConstantVelocity.name: ConstantVelocity,
}


def make_baseline(name: str) -> Predictor:
    """Build a baseline predictor by name; unknown names list the valid ones."""
    try:
        return BASELINES[name]()
    except KeyError:
        raise ForecasterError(
            f"unknown predictor {name!r}; choose one of: {', '.join(sorted(BASELINES))}"
        ) from None
