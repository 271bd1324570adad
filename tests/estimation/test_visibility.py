"""The hold rule for joints the estimator cannot see."""

from __future__ import annotations

import numpy as np
import pytest

from forecaster.errors import ForecasterError
from forecaster.estimation.visibility import DirectionHold, VisibilityRule

UP, LEFT = np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0])


def _frame(direction: np.ndarray) -> np.ndarray:
    return np.tile(direction, (17, 1))


def test_hidden_joint_holds_its_last_good_direction_for_max_hold_frames() -> None:
    hold = DirectionHold(VisibilityRule(threshold=0.5, max_hold_frames=2))
    seen, hidden = np.ones(17), np.ones(17)
    hidden[5] = 0.1
    np.testing.assert_allclose(hold.apply(_frame(UP), seen), _frame(UP))
    for _ in range(2):
        out = hold.apply(_frame(LEFT), hidden)
        np.testing.assert_allclose(out[5], UP)  # held
        np.testing.assert_allclose(np.delete(out, 5, 0), np.delete(_frame(LEFT), 5, 0))
    np.testing.assert_allclose(hold.apply(_frame(LEFT), hidden)[5], LEFT)  # hold expired
    assert hold.held == 2
    hold.apply(_frame(LEFT), seen)  # seen again: the next hold starts from here
    np.testing.assert_allclose(hold.apply(_frame(UP), hidden)[5], LEFT)


def test_never_seen_joint_takes_the_estimate() -> None:
    hold = DirectionHold()
    hidden = np.ones(17)
    hidden[3] = 0.0
    np.testing.assert_allclose(hold.apply(_frame(LEFT), hidden), _frame(LEFT))
    np.testing.assert_allclose(hold.apply(_frame(UP), hidden), _frame(UP))
    assert hold.held == 0


@pytest.mark.parametrize("bad", [{"threshold": 1.5}, {"max_hold_frames": -1}])
def test_rule_rejects_bad_settings(bad: dict) -> None:
    with pytest.raises(ForecasterError):
        VisibilityRule(**bad)
