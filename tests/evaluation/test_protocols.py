"""Both protocols against the independent golden file (zero-velocity on S11)."""

import numpy as np
import pytest

from forecaster.data.h36m import load_subjects
from forecaster.evaluation import protocols
from forecaster.evaluation.baselines import ConstantVelocity, ZeroVelocity
from forecaster.evaluation.scoring import evaluate_predictor


@pytest.fixture(scope="module")
def s11(data_dir):
    return load_subjects(data_dir, ["S11"])


def _close(ours, theirs, tol):
    assert set(ours) == set(theirs)
    for action, row in theirs.items():
        for ms, value in row.items():
            assert abs(ours[action][ms] - value) <= tol, (action, ms)


def test_srnn8_matches_golden(s11, golden):
    ev = evaluate_predictor(ZeroVelocity(), "srnn8", sequences=s11)
    _close(ev.results, golden["srnn8_euler"]["zero_velocity"], 1e-3)
    assert ev.indices == golden["srnn8_euler"]["indices"]
    assert ev.skipped == ["sittingdown"]


def test_dense256_matches_golden(s11, golden):
    ev = evaluate_predictor(ZeroVelocity(), "dense256", sequences=s11)
    _close(ev.results, golden["dense256_mpjpe"]["zero_velocity"], 0.1)
    assert ev.indices == golden["dense256_mpjpe"]["indices"]
    assert ev.scored_joints == 22
    lit = evaluate_predictor(ZeroVelocity(), "dense256", sequences=s11, metric="mpjpe-literature")
    _close(lit.results, golden["dense256_mpjpe_literature"]["zero_velocity"], 0.1)


def test_draws_alternate_subactions_and_fit():
    windows = protocols.draw_windows("dense256", 400, 300)
    assert len(windows) == 256
    assert [s for s, _ in windows[:4]] == [1, 2, 1, 2]
    assert all(66 <= f < (400 if s == 1 else 300) - 100 for s, f in windows)


def test_euler_error_is_zero_for_perfect_prediction():
    truth = np.random.RandomState(0).uniform(-1, 1, size=(2, 25, 99))
    assert all(v == 0.0 for v in protocols.euler_error(truth, truth).values())


def test_constant_velocity_extrapolates():
    obs = np.stack([np.arange(5.0)[:, None] * np.ones((5, 2))])
    pred = ConstantVelocity().predict(obs, 3)
    assert np.allclose(pred[0, :, 0], [5.0, 6.0, 7.0])
