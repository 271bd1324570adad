"""Retargeting: the template's bone lengths, the estimate's bone directions."""

from __future__ import annotations

import numpy as np
import pytest

from forecaster.data.skeleton import layout_edges, load_skeleton
from forecaster.estimation.mapping import world_to_project
from forecaster.estimation.pose import PoseMapper
from forecaster.estimation.retarget import (
    bone_directions,
    from_directions,
    rest_pose,
    retarget,
    template_lengths,
)
from forecaster.estimation.session import Estimate

EDGES = layout_edges("h36m17")


def _lengths(joints: np.ndarray) -> np.ndarray:
    return np.array([np.linalg.norm(joints[c] - joints[p]) for p, c in EDGES])


def test_template_lengths_are_the_skeleton_offsets() -> None:
    offsets = load_skeleton().offsets
    lengths = template_lengths()
    assert lengths[0] == 0.0
    # hip -> r_hip, r_hip -> r_knee, r_knee -> r_ankle: one offset each in the 32-joint tree
    np.testing.assert_allclose(lengths[1:4], np.linalg.norm(offsets[1:4], axis=1))
    # thorax -> l_shoulder: the clavicle (LeftShoulder) has no length of its own here
    np.testing.assert_allclose(lengths[11], np.linalg.norm(offsets[17]))


@pytest.mark.parametrize("seed", [0, 1])
def test_random_pose_gets_template_lengths_and_keeps_directions(seed: int) -> None:
    joints = np.random.default_rng(seed).normal(scale=300.0, size=(17, 3))
    out = retarget(joints)
    np.testing.assert_allclose(_lengths(out), _lengths(rest_pose()), rtol=1e-9)
    np.testing.assert_allclose(bone_directions(out), bone_directions(joints), atol=1e-9)
    np.testing.assert_allclose(out[0], joints[0])


def test_rest_pose_is_a_fixed_point() -> None:
    np.testing.assert_allclose(retarget(rest_pose() + 50.0), rest_pose() + 50.0, atol=1e-9)


def test_zero_length_bone_takes_the_rest_direction() -> None:
    joints = rest_pose().copy()
    joints[13] = joints[12]  # the left wrist on the elbow
    directions = bone_directions(joints)
    np.testing.assert_allclose(directions[13], (0.0, 1.0, 0.0))
    np.testing.assert_allclose(from_directions(directions), rest_pose(), atol=1e-9)


def test_photograph_retargets_to_the_template(astronaut_estimate: Estimate) -> None:
    mapped = world_to_project(astronaut_estimate.world[:, :3])
    out = PoseMapper()(astronaut_estimate.world)
    np.testing.assert_allclose(_lengths(out), _lengths(rest_pose()), rtol=1e-9)
    cosines = np.sum(bone_directions(out) * bone_directions(mapped), axis=1)[1:]
    np.testing.assert_allclose(cosines, 1.0, atol=1e-9)  # nothing held on a first frame
    assert out[10, 1] > out[0, 1]  # head above the hip, y up
