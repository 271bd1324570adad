"""The landmark -> h36m17 map: its recipe, frame, visibility, and on a real photograph."""

from __future__ import annotations

import numpy as np

from forecaster.data.skeleton import layout_edges, layout_joint_names
from forecaster.estimation.mapping import (
    LANDMARKS,
    MAPPING,
    N_LANDMARKS,
    joint_visibility,
    to_h36m17,
    world_to_project,
)
from forecaster.estimation.session import Estimate

NAMES = layout_joint_names("h36m17")
J = {name: i for i, name in enumerate(NAMES)}
L = {name: i for i, name in enumerate(LANDMARKS)}


def test_every_joint_is_an_average_of_landmarks() -> None:
    assert MAPPING.shape == (17, N_LANDMARKS) == (17, len(LANDMARKS))
    np.testing.assert_allclose(MAPPING.sum(axis=1), 1.0)  # commutes with translation
    landmarks = np.random.default_rng(0).normal(size=(33, 3))
    mapped = to_h36m17(landmarks)
    np.testing.assert_allclose(mapped[J["l_elbow"]], landmarks[L["left_elbow"]])
    np.testing.assert_allclose(mapped[J["r_knee"]], landmarks[L["right_knee"]])
    hips = (landmarks[L["left_hip"]] + landmarks[L["right_hip"]]) / 2
    thorax = (landmarks[L["left_shoulder"]] + landmarks[L["right_shoulder"]]) / 2
    np.testing.assert_allclose(mapped[J["hip"]], hips)
    np.testing.assert_allclose(mapped[J["thorax"]], thorax)
    np.testing.assert_allclose(mapped[J["spine"]], (hips + thorax) / 2)


def test_mediapipe_axes_become_y_up_mm() -> None:
    world = np.zeros((33, 3))
    world[L["nose"]] = (0.0, -0.6, -0.1)  # above the hips (MediaPipe's y is down), nearer
    world[L["left_shoulder"]] = (0.2, -0.5, 0.0)  # the person's left: the image's right
    mapped = world_to_project(world)
    np.testing.assert_allclose(mapped[J["neck_nose"]], (0.0, 600.0, 100.0))
    np.testing.assert_allclose(mapped[J["l_shoulder"]], (200.0, 500.0, 0.0))


def test_joint_visibility_is_the_lowest_of_its_landmarks() -> None:
    visibility = np.ones(33)
    visibility[L["left_hip"]] = 0.2
    visibility[L["mouth_right"]] = 0.4
    out = joint_visibility(visibility)
    assert out.shape == (17,)
    for name in ("hip", "l_hip", "spine"):
        assert out[J[name]] == 0.2
    assert out[J["head"]] == 0.4
    assert out[J["r_hip"]] == out[J["neck_nose"]] == out[J["l_wrist"]] == 1.0


def test_photograph_landmarks_are_found(astronaut_estimate: Estimate) -> None:
    world, pixels = astronaut_estimate.world, astronaut_estimate.pixels
    assert world is not None and pixels is not None, "no person found in the photograph"
    assert world.shape == (33, 4) and pixels.shape == (33, 2)
    assert np.all(np.isfinite(world)) and np.all(np.isfinite(pixels))
    seen = ("nose", "left_eye", "right_eye", "left_shoulder", "right_shoulder")
    assert all(world[L[name], 3] > 0.9 for name in seen)
    height, width = astronaut_estimate.image.shape[:2]
    face = pixels[[L[name] for name in seen]]
    assert np.all((face >= 0) & (face < (width, height)))
    # facing the camera: the person's left shoulder is on the image's right
    assert pixels[L["left_shoulder"], 0] > pixels[L["right_shoulder"], 0]


def test_photograph_maps_to_an_upright_body_with_left_on_the_left(
    astronaut_estimate: Estimate,
) -> None:
    joints = world_to_project(astronaut_estimate.world[:, :3])
    assert joints.shape == (17, 3)
    up = np.array([0.0, 1.0, 0.0])
    assert joints[J["head"]] @ up > joints[J["neck_nose"]] @ up > joints[J["thorax"]] @ up
    assert joints[J["thorax"]] @ up > joints[J["spine"]] @ up > joints[J["hip"]] @ up
    assert joints[J["hip"]] @ up > joints[J["l_knee"]] @ up > joints[J["l_ankle"]] @ up
    # handedness: left x up = forward (the rest frame: left +x, up +y, facing +z), and the
    # nose is in front of the thorax; a mirrored map fails both
    across = joints[J["l_shoulder"]] - joints[J["r_shoulder"]]
    forward = np.cross(across, joints[J["thorax"]] - joints[J["hip"]])
    assert forward[2] > 0 and across[0] > 0
    assert (joints[J["neck_nose"]] - joints[J["thorax"]]) @ forward > 0
    assert (joints[J["l_hip"]] - joints[J["r_hip"]]) @ across > 0
    # one tree: every bone joins two joints of the map, shoulders at the thorax
    edges = dict((child, parent) for parent, child in layout_edges("h36m17"))
    assert len(edges) == 16 and edges[J["l_shoulder"]] == edges[J["r_shoulder"]] == J["thorax"]
    lengths = [np.linalg.norm(joints[c] - joints[p]) for c, p in edges.items()]
    assert 20 < min(lengths) and max(lengths) < 700  # mm: a human's bones, not metres
