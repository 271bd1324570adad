"""The mean forecast averages its members frame by frame and refuses mixed features."""

import numpy as np
import pytest

from forecaster.errors import ForecasterError
from forecaster.evaluation.baselines import make_baseline
from forecaster.evaluation.ensemble import MeanForecast


class _Fixed:
    def __init__(self, name, value, representation="xyz", layout="h36m17"):
        self.name, self.value = name, value
        self.representation, self.layout = representation, layout

    def predict(self, observed, horizon):
        return np.full((observed.shape[0], horizon, observed.shape[2]), self.value)


def test_the_mean_of_two_baselines_is_their_frame_by_frame_average():
    rng = np.random.default_rng(0)
    observed = rng.normal(size=(3, 10, 6))
    zero, constant = make_baseline("zero-velocity"), make_baseline("constant-velocity")
    mean = MeanForecast([zero, constant])
    expected = (zero.predict(observed, 5) + constant.predict(observed, 5)) / 2
    np.testing.assert_allclose(mean.predict(observed, 5), expected)
    assert mean.name == "mean of zero-velocity, constant-velocity"


def test_members_keep_their_layout_and_must_agree_on_it():
    mean = MeanForecast([_Fixed("a", 1.0), _Fixed("b", 4.0), _Fixed("c", 7.0)])
    assert (mean.representation, mean.layout) == ("xyz", "h36m17")
    assert np.all(mean.predict(np.zeros((2, 4, 3)), 2) == 4.0)
    with pytest.raises(ForecasterError, match="different features"):
        MeanForecast([_Fixed("a", 1.0), _Fixed("b", 1.0, "expmap", None)])
    with pytest.raises(ForecasterError, match="at least two"):
        MeanForecast([_Fixed("a", 1.0)])
