"""The model's canonical body frame: streams in any global position and orientation.

The xyz models are trained on root-relative joint positions with the global rotation
removed (``forecaster.features.to_features``): in every training frame the hip sits at
the origin and the pelvis keeps one orientation. Frames on the wire may come from any
camera or world frame. :class:`CanonicalFrame` moves a window into the model's frame and
the prediction back:

* translation: each frame's hip position is subtracted (the training frames are
  root-relative frame by frame); the prediction is put back at the last observed hip;
* rotation: one rotation per window, from the last observed frame's pelvis (hip, both
  hip joints, lower spine) fitted onto the training-mean pelvis (the template) by
  Kabsch/Umeyama about the hip (Kabsch 1976; Umeyama 1991, without scale). The hips fix
  the left-right axis; the rotation about it comes from the spine joint, whose bend
  varies (11.7 degrees mean on canonical S11 input): the thorax and shoulders bend more
  and made the fit worse (S11 error +1.0% with the thorax, +1.3% with the shoulders too,
  against +0.4% without). One rotation for the whole window keeps the observed motion
  rigid; a per-frame fit would turn the torso's own bending into spurious rotation.

Both maps are exact rigid transforms, so the service is equivariant: a rigidly moved
input stream gets the same prediction, rigidly moved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.skeleton import layout_joints

# joints of the 32-joint tree fitted onto the template (hip first: the fixed point):
# Hips, RightUpLeg, LeftUpLeg, Spine1 (h36m17: hip, r_hip, l_hip, spine), with weights
TORSO_JOINTS_32: tuple[int, ...] = (0, 1, 6, 12)
TORSO_WEIGHTS: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
MIN_SPREAD_MM2 = 1e-6  # a torso with (nearly) no extent: keep the rotation at identity


def torso_positions(layout: str) -> tuple[int, ...]:
    """Positions of :data:`TORSO_JOINTS_32` within a layout (the hip first).

    Raises:
        ForecasterError: the layout lacks one of them (``h36m22`` has no hip joints).
    """
    joints = layout_joints(layout)
    missing = [j for j in TORSO_JOINTS_32 if j not in joints]
    if missing:
        raise ForecasterError(
            f"layout {layout!r} lacks the hip/torso joints the canonical frame needs "
            f"(32-joint indices {missing}); serve an h36m17 or h36m32 model"
        )
    return tuple(joints.index(j) for j in TORSO_JOINTS_32)


def torso_template(mean_pose: np.ndarray, layout: str) -> np.ndarray:
    """The template: the training-mean pose's torso joints, hip at the origin.

    Args:
        mean_pose: (J * 3,) or (J, 3) mean root-relative training pose, mm
            (an xyz model's ``Normalizer.mean``).

    Returns:
        (K, 3) float64, K = len(TORSO_JOINTS_32).
    """
    pose = np.asarray(mean_pose, dtype=np.float64).reshape(-1, 3)
    template = pose[list(torso_positions(layout))]
    return template - template[:1]


def model_template(stored: dict | None, mean_pose: np.ndarray, layout: str) -> np.ndarray:
    """A model's template: the one stored with it where it is of :data:`TORSO_JOINTS_32`,
    else :func:`torso_template` of its training-mean pose (the same numbers).

    Args:
        stored: the model's ``torso_template`` entry (``joints_32``, ``positions_mm``) or None.
        mean_pose: (J * 3,) the xyz model's ``Normalizer.mean``.
    """
    if stored is not None and tuple(stored.get("joints_32", ())) == TORSO_JOINTS_32:
        return np.asarray(stored["positions_mm"], dtype=np.float64)
    return torso_template(mean_pose, layout)


def fit_rotation(torso: np.ndarray, template: np.ndarray) -> np.ndarray:
    """Rotations taking hip-relative torsos onto the template (weighted Kabsch).

    Args:
        torso: (B, K, 3) hip-relative torso joints, row vectors.
        template: (K, 3) the canonical torso.

    Returns:
        (B, 3, 3) proper rotations A minimising ``sum_k w_k |torso_k A - template_k|^2``
        (row vectors: canonical = x @ A); identity where the torso is degenerate.
    """
    weights = np.asarray(TORSO_WEIGHTS)[:, None]
    cross = np.einsum("bki,kj->bij", torso * weights, template)  # (B, 3, 3)
    u, s, vt = np.linalg.svd(cross)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u[..., :, 2] *= d[:, None]  # no reflection
    rotation = u @ vt
    degenerate = s.sum(axis=-1) < MIN_SPREAD_MM2
    rotation[degenerate] = np.eye(3)
    return rotation


@dataclass(frozen=True)
class CanonicalFrame:
    """The rigid maps between a stream's frame and the model's, for one batch of windows.

    Attributes:
        rotation: (B, 3, 3) canonical = (x - hip) @ rotation.
        origin: (B, 3) the last observed hip, where the prediction is put back.
    """

    rotation: np.ndarray
    origin: np.ndarray

    @classmethod
    def fit(cls, window: np.ndarray, template: np.ndarray, layout: str) -> CanonicalFrame:
        """Estimate each window's frame from its last observed torso.

        Args:
            window: (B, T, J, 3) observed joints, mm, any global position/orientation.
            template: (K, 3) the canonical torso (:func:`torso_template`).
            layout: the joints' layout.
        """
        positions = list(torso_positions(layout))
        last = np.asarray(window[:, -1], dtype=np.float64)  # (B, J, 3)
        hip = last[:, positions[0]]
        torso = last[:, positions] - hip[:, None]
        return cls(fit_rotation(torso, template), hip)

    def to_model(self, window: np.ndarray, layout: str) -> np.ndarray:
        """(B, T, J, 3) stream frames -> hip-relative (per frame), rotated, float64."""
        hip = torso_positions(layout)[0]
        x = np.asarray(window, dtype=np.float64)
        return np.einsum("btji,bik->btjk", x - x[:, :, hip : hip + 1], self.rotation)

    def to_stream(self, future: np.ndarray) -> np.ndarray:
        """(B, H, J, 3) model-frame prediction -> the stream's frame, float64."""
        rotated = np.einsum("btjk,bik->btji", np.asarray(future, np.float64), self.rotation)
        return rotated + self.origin[:, None, None]
