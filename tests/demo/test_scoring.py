"""Scoring a live stream against the clip it was fed."""

from __future__ import annotations

import numpy as np

from forecaster.demo.scoring import no_control, percentiles, score_against_clip
from forecaster.net.wire import Prediction

NONE = {"action": None, "transition_frames": 0, "overrides": {}, "revision": 0}


def prediction(input_seq: int, joints: np.ndarray, controls=NONE) -> Prediction:
    return Prediction("s", input_seq, input_seq, 0.0, 0.0, 0.0, 25.0, "m", controls, 0, joints)


def test_a_perfect_forecast_scores_zero_and_zero_velocity_does_not():
    clip = np.cumsum(np.ones((100, 17, 3)), 0)  # moves 1 mm a frame on every axis
    preds = [prediction(i, clip[i + 1 : i + 26]) for i in range(10, 20)]
    score = score_against_clip(preds, clip)
    assert score["windows"] == 10
    assert score["mpjpe_mm"] == {"80": 0.0, "400": 0.0, "1000": 0.0}
    np.testing.assert_allclose(
        list(score["zero_velocity_mm"].values()), np.sqrt(3) * np.array([2, 10, 25])
    )


def test_controlled_and_wrapping_forecasts_are_not_scored():
    clip = np.zeros((100, 17, 3))
    steered = {**NONE, "action": "walking", "revision": 1}
    overridden = {**NONE, "overrides": {"right_arm": "phoning"}, "revision": 2}
    preds = [
        prediction(5, clip[6:31], steered),
        prediction(6, clip[7:32], overridden),
        prediction(80, clip[:25]),  # its future wraps past the end of the clip
        prediction(107, clip[8:33]),  # a second lap: frame 7 again
    ]
    assert not no_control(steered) and not no_control(overridden) and no_control(NONE)
    assert score_against_clip(preds, clip)["windows"] == 1
    assert score_against_clip(preds[:3], clip) == {
        "windows": 0,
        "mpjpe_mm": {},
        "zero_velocity_mm": {},
    }


def test_percentiles():
    assert percentiles(range(101)) == {"p50": 50.0, "p99": 99.0}
    assert percentiles([]) == {"p50": None, "p99": None}
