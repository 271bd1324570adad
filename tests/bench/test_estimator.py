"""The estimator's smoothness and latency measures, on recordings with known answers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from forecaster.bench.estimator import smoothness
from forecaster.data.recordings import Recording, save_frames, save_predictions
from forecaster.net.wire import Prediction

RATE = 25.0


def _track(t: np.ndarray, wobble: float) -> np.ndarray:
    """(T, 17, 3) a body moving at constant velocity (+ an alternating offset)."""
    out = np.zeros((len(t), 17, 3))
    out[..., 0] = (100.0 * t + wobble * (-1.0) ** np.round(t * RATE))[:, None]
    return out


def test_constant_velocity_is_smooth_and_wobble_is_not(tmp_path: Path) -> None:
    t = np.arange(30) / RATE
    for wobble, expected in ((0.0, 0.0), (5.0, 20.0)):  # |+5 - 2(-5) + 5| = 20
        path = tmp_path / f"frames{wobble}.npz"
        save_frames(path, Recording(t, _track(t, wobble).astype(np.float32), "h36m17"))
        assert smoothness(path)["input_accel_mm"] == np.float32(expected)


def test_consistent_forecasts_revise_nothing_and_latency_is_read(tmp_path: Path) -> None:
    t = np.arange(10) / RATE + 100.0
    predictions = []
    for n, capture in enumerate(t):
        future = capture + np.arange(1, 26) / RATE
        joints = _track(future, 0.0).astype(np.float32)
        if n == 5:
            joints[:, 3, 0] += 10.0  # one forecast revised by 10 mm at one of 17 joints
        predictions.append(
            Prediction("s", n, n, capture, capture, capture + 0.004, RATE, "m", {}, 0, joints)
        )
    path = tmp_path / "pred.npz"
    save_predictions(path, predictions)
    out = smoothness(path)
    np.testing.assert_allclose(out["latency_p50_ms"], 4.0, atol=1e-3)
    # pairs (4, 5) and (5, 6) differ by 10 mm at 1 of 17 joints; 9 pairs in all
    np.testing.assert_allclose(out["forecast_revision_mm"], 2 * 10.0 / 17 / 9, rtol=1e-4)
    np.testing.assert_allclose(out["forecast_accel_mm"], 0.0, atol=1e-3)


def test_a_missing_or_foreign_file_is_one_line(tmp_path: Path, capsys) -> None:
    from forecaster.bench.estimator import main

    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    for path, message in ((tmp_path / "gone.npz", "not a recording"),
                          (other, "it has no 'kind' array")):  # fmt: skip
        assert main(["smoothness", str(path)]) != 0
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
