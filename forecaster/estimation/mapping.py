"""MediaPipe Pose's 33 landmarks -> the ``h36m17`` layout, in the project's frame and units.

Every ``h36m17`` joint is a fixed linear combination of landmarks (one 17 x 33 matrix,
:data:`MAPPING`), so the same map serves the 3D world landmarks and the 2D image ones:

========== =====================================================================
h36m17     from MediaPipe landmarks
========== =====================================================================
hip        midpoint of left_hip and right_hip
r/l_hip    right_hip / left_hip
r/l_knee   right_knee / left_knee
r/l_ankle  right_ankle / left_ankle
spine      midpoint of hip and thorax
thorax     midpoint of left_shoulder and right_shoulder
neck_nose  nose
head       nose + (midpoint of the eyes - midpoint of the mouth corners): a point one
           eyes-to-mouth span above the nose, along the face's own up direction
l/r_*      left_/right_shoulder, _elbow, _wrist
========== =====================================================================

MediaPipe's left and right are the person's own (not the image's), as in Human3.6M.

Frames: MediaPipe's world landmarks are metres, hip-centred, x to the image's right,
y down, z away from the camera. The project's poses (``docs/protocol.md``; the convention
of :func:`forecaster.data.skeleton.forward_kinematics`) are mm with y up; a person facing
the camera then has their left along +x and faces +z, exactly the skeleton's rest frame.
So ``(x, y, z)_project = 1000 * (x, -y, -z)_mediapipe``: a half turn about x, a proper
rotation (no mirroring, left stays left).
"""

from __future__ import annotations

import numpy as np

from forecaster.data.skeleton import layout_joint_names

N_LANDMARKS = 33
LANDMARKS: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner", "right_eye",
    "right_eye_outer", "left_ear", "right_ear", "mouth_left", "mouth_right", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_pinky",
    "right_pinky", "left_index", "right_index", "left_thumb", "right_thumb", "left_hip",
    "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip
LAYOUT = "h36m17"

_HIPS = {"left_hip": 0.5, "right_hip": 0.5}
_SHOULDERS = {"left_shoulder": 0.5, "right_shoulder": 0.5}
# h36m17 joint name -> {landmark: weight}
RECIPE: dict[str, dict[str, float]] = {
    "hip": _HIPS,
    "r_hip": {"right_hip": 1.0},
    "r_knee": {"right_knee": 1.0},
    "r_ankle": {"right_ankle": 1.0},
    "l_hip": {"left_hip": 1.0},
    "l_knee": {"left_knee": 1.0},
    "l_ankle": {"left_ankle": 1.0},
    "spine": {name: w / 2 for name, w in (_HIPS | _SHOULDERS).items()},
    "thorax": _SHOULDERS,
    "neck_nose": {"nose": 1.0},
    "head": {
        "nose": 1.0,
        "left_eye": 0.5,
        "right_eye": 0.5,
        "mouth_left": -0.5,
        "mouth_right": -0.5,
    },
    "l_shoulder": {"left_shoulder": 1.0},
    "l_elbow": {"left_elbow": 1.0},
    "l_wrist": {"left_wrist": 1.0},
    "r_shoulder": {"right_shoulder": 1.0},
    "r_elbow": {"right_elbow": 1.0},
    "r_wrist": {"right_wrist": 1.0},
}

# MediaPipe world axes -> the project's: a half turn about x (y down -> up, z away -> toward)
TO_PROJECT_FRAME = np.diag([1.0, -1.0, -1.0])
MM_PER_M = 1000.0


def _matrix() -> np.ndarray:
    names = layout_joint_names(LAYOUT)
    if set(names) != set(RECIPE):
        raise AssertionError(f"mapping recipe does not name the {LAYOUT} joints: {names}")
    matrix = np.zeros((len(names), N_LANDMARKS))
    for row, name in enumerate(names):
        for landmark, weight in RECIPE[name].items():
            matrix[row, LANDMARKS.index(landmark)] = weight
    return matrix


MAPPING: np.ndarray = _matrix()  # (17, 33); rows sum to 1, so the map commutes with shifts


def to_h36m17(landmarks: np.ndarray) -> np.ndarray:
    """Map landmark coordinates (any number of axes) to the ``h36m17`` joints.

    Args:
        landmarks: (..., 33, D) coordinates, e.g. image pixels (D = 2) or world (D = 3).

    Returns:
        (..., 17, D) in the same frame and units.
    """
    return np.einsum("jl,...ld->...jd", MAPPING, np.asarray(landmarks, dtype=np.float64))


def world_to_project(world: np.ndarray) -> np.ndarray:
    """MediaPipe world landmarks (..., 33, 3) in m -> ``h36m17`` (..., 17, 3) in mm, y up."""
    return to_h36m17(world) @ TO_PROJECT_FRAME.T * MM_PER_M


def joint_visibility(visibility: np.ndarray) -> np.ndarray:
    """Each ``h36m17`` joint's visibility: the lowest of the landmarks it is built from.

    Args:
        visibility: (..., 33) MediaPipe's per-landmark visibility in [0, 1].

    Returns:
        (..., 17).
    """
    vis = np.asarray(visibility, dtype=np.float64)
    used = MAPPING != 0  # (17, 33)
    return np.where(used, vis[..., None, :], np.inf).min(axis=-1)
