"""Bringing windows to the model's proportions: the inverse of the bone-scale perturbation,
a no-op on mocap, rigid-motion invariant, jitter's length bias corrected, bad input kept finite."""

from __future__ import annotations

import numpy as np
import pytest

from forecaster.data.augmentation import add_noise, rotate_vertical, scale_bones, scale_chains
from forecaster.data.features import to_features
from forecaster.data.proportions import (
    MAX_SCALE,
    chain_scales,
    forecast_in_proportions,
    measured_bones,
    normalize_proportions,
    rest_pose,
    template_lengths,
)
from forecaster.data.skeleton import layout_edges
from forecaster.errors import ForecasterError

LAYOUT = "h36m17"


def _mocap(n: int = 6, t: int = 25) -> np.ndarray:
    """Forward kinematics of random joint angles: the model's proportions, (n, t, 17, 3)."""
    rng = np.random.default_rng(0)
    angles = np.cumsum(rng.normal(0, 0.05, (n, t, 99)), axis=1) + rng.normal(0, 0.3, (n, 1, 99))
    return to_features(angles, "xyz", LAYOUT).reshape(n, t, -1, 3)


def test_mocap_has_the_models_proportions_and_passes_unchanged() -> None:
    windows = _mocap()  # hip-spine spans a joint of the 32-joint tree: rigid to 0.01 mm
    np.testing.assert_allclose(chain_scales(windows, LAYOUT), 1.0, atol=1e-4)
    np.testing.assert_allclose(normalize_proportions(windows, LAYOUT)[0], windows, atol=0.05)
    rest = rest_pose(LAYOUT)
    lengths = [np.linalg.norm(rest[c] - rest[p]) for p, c in layout_edges(LAYOUT)]
    np.testing.assert_allclose(sorted(lengths), sorted(template_lengths(LAYOUT)[1:]))


def test_it_undoes_the_bone_scale_perturbation_exactly() -> None:
    windows = _mocap()
    scaled = scale_bones(windows, LAYOUT, 0.2, np.random.default_rng(3))
    scales = chain_scales(scaled, LAYOUT)
    assert np.abs(scales - 1).max() > 0.02  # the perturbation did change the proportions
    normal, scales_back = normalize_proportions(scaled, LAYOUT)
    np.testing.assert_allclose(normal, windows, atol=0.05)
    np.testing.assert_allclose(scales_back, scales)
    np.testing.assert_allclose(scale_chains(normal, LAYOUT, scales), scaled, atol=1e-9)


def test_rigid_motion_of_the_window_changes_nothing_but_the_pose() -> None:
    scaled = scale_bones(_mocap(), LAYOUT, 0.2, np.random.default_rng(4))
    moved = rotate_vertical(scaled, np.linspace(-2, 2, len(scaled))) + np.array([300.0, -50, 90])
    np.testing.assert_allclose(chain_scales(moved, LAYOUT), chain_scales(scaled, LAYOUT))
    expected = rotate_vertical(normalize_proportions(scaled, LAYOUT)[0], np.linspace(-2, 2, 6))
    np.testing.assert_allclose(
        normalize_proportions(moved, LAYOUT)[0], expected + np.array([300.0, -50, 90]), atol=1e-6
    )


def test_jitter_does_not_lengthen_the_estimate() -> None:
    windows = _mocap(n=200, t=25)
    noisy = add_noise(windows, 20.0, np.random.default_rng(5))
    corrected = chain_scales(noisy, LAYOUT).mean(axis=0)
    naive = []  # the plain mean length, which jitter biases upwards
    for parent, child in layout_edges(LAYOUT):
        length = np.linalg.norm(noisy[:, :, child] - noisy[:, :, parent], axis=-1).mean()
        naive.append(length / template_lengths(LAYOUT)[child])
    assert np.mean(naive) > 1.02 and max(naive) > 1.05  # short torso bones: most
    np.testing.assert_allclose(corrected, 1.0, atol=0.015)


def test_degenerate_and_huge_input_stays_finite_and_bad_shapes_are_errors() -> None:
    collapsed = np.zeros((2, 25, 17, 3))
    huge = np.full((1, 25, 17, 3), 1e30)  # beyond what float32 frames can carry: 3.4e38
    huge[..., 0] *= np.arange(17)[None, None, :] % 3 - 1
    with np.errstate(all="raise"):  # no floating-point warning escapes
        for windows in (collapsed, huge):
            scales = chain_scales(windows, LAYOUT)
            assert np.isfinite(scales).all() and (scales <= MAX_SCALE).all()
            assert np.isfinite(normalize_proportions(windows, LAYOUT)[0]).all()
    with pytest.raises(ForecasterError, match=r"\(N, T, 17, 3\)"):
        chain_scales(np.zeros((25, 17, 3)), LAYOUT)


def test_a_forecast_sees_the_normalised_window_and_comes_back_as_asked() -> None:
    windows = _mocap(n=3)
    scaled = scale_bones(windows, LAYOUT, 0.2, np.random.default_rng(6))
    flat = scaled.reshape(3, 25, -1).astype(np.float32)
    seen = []

    def last_frame(observed: np.ndarray) -> np.ndarray:  # a zero-velocity forecast
        seen.append(observed)
        return np.repeat(observed[:, -1:], 10, axis=1)

    off = forecast_in_proportions(last_frame, flat, LAYOUT, "off")
    np.testing.assert_array_equal(seen[-1], flat)
    np.testing.assert_array_equal(off, flat[:, -1:].repeat(10, axis=1))
    model = forecast_in_proportions(last_frame, flat, LAYOUT, "model")
    np.testing.assert_allclose(seen[-1].reshape(3, 25, 17, 3), windows, atol=0.05)
    stream = forecast_in_proportions(last_frame, flat, LAYOUT, "stream")
    assert model.dtype == stream.dtype == np.float32
    last = flat[:, -1:].repeat(10, axis=1)
    np.testing.assert_allclose(stream, last, atol=0.05)  # the window's own proportions
    assert np.abs(model - last).max() > 5.0
    with pytest.raises(ForecasterError, match="off, model, stream"):
        forecast_in_proportions(last_frame, flat, LAYOUT, "sometimes")


@pytest.mark.parametrize("layout", ["h36m22", "h36m32"])
def test_other_layouts_measure_only_rigid_bones_so_mocap_passes_unchanged(layout: str) -> None:
    rng = np.random.default_rng(8)
    angles = np.cumsum(rng.normal(0, 0.05, (4, 25, 99)), axis=1) + rng.normal(0, 0.4, (4, 1, 99))
    windows = to_features(angles, "xyz", layout).reshape(4, 25, -1, 3)
    np.testing.assert_allclose(chain_scales(windows, layout), 1.0, atol=1e-3)
    scaled = scale_bones(windows, layout, 0.2, np.random.default_rng(9))
    np.testing.assert_allclose(normalize_proportions(scaled, layout)[0], windows, atol=0.5)
    measured = measured_bones(layout)
    assert len(measured) < len(layout_edges(layout))  # spanning and zero-length edges left out
