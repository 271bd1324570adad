"""The mean forecast of several predictors (``forecaster evaluate --checkpoint A B ...``).

An ensemble of independently trained models, each called on the same windows and their
forecasts averaged frame by frame: the usual way to ask what more seeds of a recipe
would buy (docs/results.md). For xyz this is the mean of the positions; for expmap it
is the mean of the rotation vectors, which approximates the mean rotation only while the
members' forecasts are close to each other (not measured against it).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.evaluation.baselines import Predictor


class MeanForecast:
    """Several predictors of one feature layout as one: their forecasts averaged.

    Args:
        members: at least two predictors with the same ``representation`` and ``layout``
            attributes (where they have them).

    Raises:
        ForecasterError: fewer than two members, or members fed different features.
    """

    def __init__(self, members: Sequence[Predictor]) -> None:
        if len(members) < 2:
            raise ForecasterError("a mean forecast needs at least two predictors")
        features = [
            (getattr(m, "representation", None), getattr(m, "layout", None)) for m in members
        ]
        if len(set(features)) > 1:
            described = ", ".join(
                f"{m.name} ({rep} {layout})"
                for m, (rep, layout) in zip(members, features, strict=True)
            )
            raise ForecasterError(f"the predictors to average read different features: {described}")
        self.members = list(members)
        self.representation, self.layout = features[0]
        self.name = "mean of " + ", ".join(m.name for m in members)

    def predict(self, observed: np.ndarray, horizon: int, **controls: Any) -> np.ndarray:
        """The members' forecasts of ``observed`` (B, T, D), averaged: (B, horizon, D);
        ``controls`` (e.g. ``actions``) go to every member."""
        forecasts = [
            np.asarray(m.predict(observed, horizon, **controls), np.float64) for m in self.members
        ]
        return np.mean(forecasts, axis=0)
