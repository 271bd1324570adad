"""Training augmentations: mirroring and rotation keep bone lengths exactly, mirroring
twice is the identity, mirroring joint angles mirrors the positions, speed resampling is
linear in time."""

from __future__ import annotations

import numpy as np
import pytest

from forecaster.data.augmentation import (
    add_noise,
    axes,
    mirror,
    mirror_chain_order,
    mirror_expmap,
    mirror_features,
    mirror_order,
    resample_speed,
    rotate_vertical,
    scale_bones,
    speed_frames,
)
from forecaster.data.features import to_features
from forecaster.data.skeleton import (
    CHAIN_NAMES,
    chains,
    forward_kinematics,
    layout_edges,
    layout_joint_names,
    load_skeleton,
)
from forecaster.errors import ForecasterError


def _poses(layout: str, n: int = 4, t: int = 10) -> np.ndarray:
    """Random joint angles through forward kinematics: (n, t, J, 3) mm."""
    rng = np.random.default_rng(0)
    expmap = rng.normal(0, 0.4, (n, t, 99))
    return to_features(expmap, "xyz", layout).reshape(n, t, -1, 3)


def _bones(frames: np.ndarray, layout: str) -> np.ndarray:
    return np.stack(
        [np.linalg.norm(frames[..., c, :] - frames[..., p, :], axis=-1)
         for p, c in layout_edges(layout)], -1
    )  # fmt: skip


@pytest.mark.parametrize("layout", ["h36m17", "h36m22", "h36m32"])
def test_mirroring_keeps_bone_lengths_and_twice_is_identity(layout: str) -> None:
    poses = _poses(layout)
    mirrored = mirror(poses, layout)
    np.testing.assert_allclose(np.sort(_bones(mirrored, layout)), np.sort(_bones(poses, layout)),
                               atol=1e-9)  # fmt: skip
    np.testing.assert_array_equal(mirror(mirrored, layout), poses)
    assert not np.allclose(mirrored, poses)


def test_mirroring_swaps_the_left_and_right_chains() -> None:
    layout = "h36m17"
    order = mirror_order(layout)
    groups = chains(layout)
    for left, right in (("left_arm", "right_arm"), ("left_leg", "right_leg")):
        assert sorted(order[j] for j in groups[left]) == sorted(groups[right])
    names = layout_joint_names(layout)
    assert names[order[names.index("l_wrist")]] == "r_wrist"
    poses = _poses(layout)
    lateral = axes()[0]
    mirrored = mirror(poses, layout)
    np.testing.assert_array_equal(mirrored[..., lateral], -poses[..., list(order), lateral])


def test_mirrored_features_follow_the_representation_and_chains_swap_sides() -> None:
    poses = _poses("h36m17")
    flat = poses.reshape(poses.shape[:-2] + (-1,))
    np.testing.assert_array_equal(
        mirror_features(flat, "xyz", "h36m17"), mirror(poses, "h36m17").reshape(flat.shape)
    )
    angles = np.random.default_rng(3).normal(0, 0.5, (2, 4, 99))
    np.testing.assert_array_equal(mirror_features(angles, "expmap", "h36m32"),
                                  mirror_expmap(angles))  # fmt: skip
    assert mirror_chain_order(CHAIN_NAMES) == (0, 2, 1, 4, 3)
    assert mirror_chain_order(("body",)) == (0,)
    with pytest.raises(ForecasterError, match="left_arm"):
        mirror_chain_order(("torso", "left_arm"))


@pytest.mark.parametrize("remove_global", [True, False])
def test_mirroring_joint_angles_mirrors_the_positions(remove_global: bool) -> None:
    angles = np.random.default_rng(1).normal(0, 0.5, (3, 6, 99))
    angles[..., :3] *= 1000.0  # root translation in mm
    mirrored = forward_kinematics(mirror_expmap(angles), remove_global=remove_global)
    expected = mirror(forward_kinematics(angles, remove_global=remove_global), "h36m32")
    names = load_skeleton().joint_names
    markers = [names.index(n) for n in ("LeftWristEnd", "LeftWristSite", "RightWristEnd",
                                        "RightWristSite")]  # fmt: skip
    rest = [j for j in range(len(names)) if j not in markers]
    # the release's rest offsets are mirror images to 0.01 mm, except the wrist-end markers
    np.testing.assert_allclose(mirrored[..., rest, :], expected[..., rest, :], atol=0.02)
    assert np.abs(mirrored - forward_kinematics(angles, remove_global)).max() > 100.0
    np.testing.assert_array_equal(mirror_expmap(mirror_expmap(angles)), angles)
    with pytest.raises(ForecasterError, match="99 values"):
        mirror_expmap(angles[..., :98])


def test_rotation_about_the_vertical_keeps_bone_lengths_and_heights() -> None:
    poses = _poses("h36m17")
    rotated = rotate_vertical(poses, np.array([0.3, -1.0, 2.0, 3.1]))
    np.testing.assert_allclose(_bones(rotated, "h36m17"), _bones(poses, "h36m17"), atol=1e-9)
    vertical = axes()[1]
    np.testing.assert_array_equal(rotated[..., vertical], poses[..., vertical])
    assert not np.allclose(rotated, poses)
    np.testing.assert_allclose(rotate_vertical(poses, 0.0), poses)


def test_axes_are_lateral_x_and_vertical_y_for_h36m() -> None:
    assert axes() == (0, 1)


def test_speed_resampling_is_linear_in_time() -> None:
    ramp = np.arange(30.0)[None, :, None] * np.ones((2, 1, 3))
    out = resample_speed(ramp, np.array([1.0, 1.1]), 25)
    np.testing.assert_allclose(out[0], ramp[0, :25])
    np.testing.assert_allclose(out[1, :, 0], 1.1 * np.arange(25))
    assert speed_frames(25, 1.1) == 28
    with pytest.raises(ForecasterError, match="frames"):
        resample_speed(ramp[:, :20], np.array([1.0, 1.1]), 25)


def test_bone_scale_is_seeded() -> None:
    poses = _poses("h36m17")
    a = scale_bones(poses, "h36m17", 0.1, np.random.default_rng(1))
    b = scale_bones(poses, "h36m17", 0.1, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, poses)


def test_camera_frame_noise_is_the_joints_draw_less_the_roots_per_window() -> None:
    poses = _poses("h36m17", n=400, t=5)  # (400, 5, 17, 3)
    camera = np.arange(400) % 2 == 0  # every other window in the camera's frame
    relative = add_noise(poses, 10.0, np.random.default_rng(3)) - poses
    mixed = add_noise(poses, 10.0, np.random.default_rng(3), camera) - poses
    # the same draw; the camera-frame windows have the root's subtracted from every joint
    np.testing.assert_array_equal(mixed[~camera], relative[~camera])
    np.testing.assert_allclose(mixed[camera], relative[camera] - relative[camera][:, :, :1])
    np.testing.assert_array_equal(mixed[camera][:, :, 0], 0.0)  # the root stays
    assert np.std(mixed[camera][:, :, 1:]) == pytest.approx(10 * np.sqrt(2), rel=0.03)
    assert np.std(mixed[~camera]) == pytest.approx(10, rel=0.03)


def test_camera_frame_noise_refuses_frames_without_a_joint_axis() -> None:
    with pytest.raises(ForecasterError, match=r"needs \(N, T, J, 3\) frames"):
        add_noise(np.zeros((5, 17, 3)), 10.0, np.random.default_rng(0), True)
