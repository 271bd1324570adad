"""Both protocols against the independent golden file (zero-velocity on S11)."""

import numpy as np
import pytest

from forecaster.data.features import to_features
from forecaster.data.h36m import load_subjects
from forecaster.data.skeleton import layout_edges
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


def test_bone_length_error_is_zero_for_a_rigid_motion_and_the_length_change_otherwise():
    rng = np.random.default_rng(0)
    poses = to_features(rng.normal(0, 0.4, (3, 25, 99)), "xyz", "h36m17").reshape(3, 25, 17, 3)
    turn = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    moved = poses @ turn.T + [5.0, -7.0, 11.0]
    assert max(protocols.bone_length_difference(moved, poses, "h36m17").values()) < 1e-9
    parent, foot = 2, 3  # a leaf bone of h36m17 (knee -> foot): nothing hangs from the foot
    assert (parent, foot) in layout_edges("h36m17")
    assert all(p != foot for p, _ in layout_edges("h36m17"))
    shin = poses[:, :, foot] - poses[:, :, parent]
    longer = poses.copy()
    longer[:, :, foot] += 10 * shin / np.linalg.norm(shin, axis=-1, keepdims=True)  # +10 mm
    error = protocols.bone_length_difference(longer, poses, "h36m17")
    assert list(error) == [str(ms) for ms in protocols.HORIZONS_MS]
    np.testing.assert_allclose(list(error.values()), 10 / len(layout_edges("h36m17")))


def test_bone_length_metric_is_zero_for_the_last_pose_held_and_not_for_extrapolation(s11):
    for predictor in (ZeroVelocity(), ConstantVelocity()):
        ev = evaluate_predictor(
            predictor, "dense256", sequences=s11, actions=["walking"], metric="bone-length"
        )
        average = protocols.average(ev.results)
        if isinstance(predictor, ZeroVelocity):  # the last observed pose, repeated
            assert max(average.values()) < 1e-4
        else:  # extrapolating every joint alike stretches bones
            assert min(average.values()) > 0.1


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


def test_euler_wraps_count_the_windows_scored_across_plus_minus_pi():
    truth = np.zeros((3, 25, 99))
    truth[:, :, 6] = np.linspace(3.0, 3.12, 25)  # one joint turning about x, towards pi
    predicted = truth.copy()
    predicted[0, :, 6] += 0.05  # crosses pi from the frame where truth passes 3.0916
    predicted[1, :, 6] -= 0.05  # the same miss on the other side: never wraps
    wraps = protocols.euler_wraps(predicted, truth)
    crossing = np.linspace(3.0, 3.12, 25) + 0.05 > np.pi
    frames = protocols.horizon_frames()
    horizons = zip(protocols.HORIZONS_MS, frames, strict=True)
    assert wraps == {str(ms): int(crossing[f]) for ms, f in horizons}
    assert wraps["80"] == 0 and wraps["1000"] == 1
    error = protocols.euler_error(predicted, truth)
    # window 0 scores 2 pi - 0.05 across the wrap, window 1 scores 0.05, window 2 nothing
    assert error["1000"] == pytest.approx((2 * np.pi - 0.05 + 0.05) / 3, abs=1e-6)
    assert error["80"] == pytest.approx(0.1 / 3, abs=1e-6)
    assert all(n == 0 for n in protocols.euler_wraps(truth, truth).values())
    # the wrapped diagnostic scores the same miss alike on either side of the wrap
    wrapped = protocols.euler_error_wrapped(predicted, truth)
    assert wrapped["1000"] == pytest.approx(0.1 / 3, abs=1e-6)
    assert wrapped["80"] == pytest.approx(error["80"], abs=1e-9)
