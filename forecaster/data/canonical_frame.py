"""The model's canonical body frame: streams in any global position and orientation.

The xyz models are trained on root-relative joint positions with the global rotation
removed (``forecaster.data.features.to_features``): in every training frame the hip sits at
the origin and the pelvis keeps one orientation. Frames on the wire may come from any
camera or world frame. :class:`CanonicalFrame` moves a window into the model's frame and
the prediction back:

* translation: each frame's hip position is subtracted (the training frames are
  root-relative frame by frame); the prediction is put back at the last observed hip;
* rotation: one rotation per window, fitted from the last observed frame onto the
  training-mean pose (the template) by weighted Kabsch/Umeyama about the hip (Kabsch
  1976; Umeyama 1991, without scale). Joint j weighs ``1 / (var_j + (20 mm)^2)``, var_j
  its positional variance over the training frames (the maximum-likelihood rotation if
  each joint scatters isotropically around its mean): the hip joints, fixed in the
  training frame, pin the left-right axis, and the rotation about that axis, which no
  pelvis joint shows, comes from the whole body, steady joints counting most. One
  rotation for the whole window keeps the observed motion rigid; a per-frame fit would
  turn the body's own movement into spurious rotation.

Measured with the shipped ``default`` model on canonical S11 input (277 windows, all
actions), where the ideal rotation is the identity: mean error +1.8% against no
canonicalisation, where the pelvis and lower spine alone gave +4.3% and
hips+spine+thorax+shoulders +6.8%.

Both maps are exact rigid transforms, so the service is equivariant: a rigidly moved
input stream gets the same prediction, rigidly moved.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from forecaster.data.features import Normalizer
from forecaster.data.skeleton import layout_joints
from forecaster.errors import ForecasterError

HIP_32 = 0  # the root joint of the 32-joint tree: the fixed point of the fit
VARIANCE_FLOOR_MM2 = 400.0  # (20 mm)^2: keeps the weights of constant joints finite
MIN_SPREAD_MM2 = 1e-6  # a body with (nearly) no extent: keep the rotation at identity


def hip_position(layout: str) -> int:
    """Position of the hip joint within a layout.

    Raises:
        ForecasterError: the layout has no hip (``h36m22``).
    """
    joints = layout_joints(layout)
    if HIP_32 not in joints:
        raise ForecasterError(
            f"layout {layout!r} has no hip joint for the canonical frame; "
            "serve an h36m17 or h36m32 model"
        )
    return joints.index(HIP_32)


@dataclass(frozen=True)
class Template:
    """The canonical pose the rotation is fitted onto.

    Attributes:
        positions: (J, 3) training-mean pose, mm, hip at the origin.
        weights: (J,) weight of each joint in the fit.
    """

    positions: np.ndarray
    weights: np.ndarray

    @classmethod
    def from_normalizer(cls, normalizer: Normalizer, layout: str) -> Template:
        """From an xyz model's training statistics (its normaliser's mean and std)."""
        hip = hip_position(layout)
        pose = np.asarray(normalizer.mean, np.float64).reshape(-1, 3)
        std = np.where(normalizer.used, normalizer.std, 0.0).reshape(-1, 3)
        variance = (std**2).mean(axis=1)  # (J,)
        weights = 1.0 / (variance + VARIANCE_FLOOR_MM2)
        return cls(pose - pose[hip], weights / weights.max())

    def to_dict(self, layout: str) -> dict[str, Any]:
        """The form stored with a model (checkpoint entry ``torso_template``)."""
        return {
            "joints_32": list(layout_joints(layout)),
            "positions_mm": self.positions.tolist(),
            "weights": self.weights.tolist(),
        }

    @classmethod
    def for_model(cls, stored: dict | None, normalizer: Normalizer, layout: str) -> Template:
        """The template stored with a model where it is of this kind and layout, else the
        one of its normaliser (the same numbers)."""
        if (
            stored is not None
            and "weights" in stored
            and tuple(stored.get("joints_32", ())) == layout_joints(layout)
        ):
            return cls(
                np.asarray(stored["positions_mm"], np.float64),
                np.asarray(stored["weights"], np.float64),
            )
        return cls.from_normalizer(normalizer, layout)


def fit_rotation(body: np.ndarray, template: Template) -> np.ndarray:
    """Rotations taking hip-relative poses onto the template (weighted Kabsch).

    Args:
        body: (B, J, 3) hip-relative joints, row vectors.
        template: the canonical pose.

    Returns:
        (B, 3, 3) proper rotations A minimising ``sum_j w_j |body_j A - template_j|^2``
        (row vectors: canonical = x @ A); identity where the body is degenerate.
    """
    weighted = body * template.weights[:, None]
    cross = weighted.transpose(0, 2, 1) @ template.positions  # (B, 3, 3)
    u, s, vt = np.linalg.svd(cross)
    d = np.sign(np.linalg.det(u @ vt))
    d = np.where(d == 0, 1.0, d)
    u[..., :, 2] *= d[:, None]  # no reflection
    rotation = u @ vt
    rotation[s.sum(axis=-1) < MIN_SPREAD_MM2] = np.eye(3)
    return rotation


@dataclass(frozen=True)
class CanonicalFrame:
    """The rigid maps between a stream's frame and the model's, for one batch of windows.

    Attributes:
        rotation: (B, 3, 3) canonical = (x - hip) @ rotation.
        origin: (B, 3) the last observed hip, where the prediction is put back.
        hip: position of the hip joint in the layout.
    """

    rotation: np.ndarray
    origin: np.ndarray
    hip: int

    @classmethod
    def fit(cls, window: np.ndarray, template: Template, layout: str) -> CanonicalFrame:
        """Estimate each window's frame from its last observed pose.

        Args:
            window: (B, T, J, 3) observed joints, mm, any global position/orientation.
            template: the canonical pose (:class:`Template`).
            layout: the joints' layout.
        """
        hip = hip_position(layout)
        last = np.asarray(window[:, -1], dtype=np.float64)  # (B, J, 3)
        origin = last[:, hip]
        return cls(fit_rotation(last - origin[:, None], template), origin, hip)

    def to_model(self, window: np.ndarray) -> np.ndarray:
        """(B, T, J, 3) stream frames -> hip-relative (per frame), rotated, float64."""
        x = np.asarray(window, dtype=np.float64)
        relative = (x - x[:, :, self.hip : self.hip + 1]).reshape(len(x), -1, 3)
        # batched matmuls, not np.einsum: ~30x faster here (0.7 ms -> 25 us at B = 32)
        return (relative @ self.rotation).reshape(x.shape)

    def to_stream(self, future: np.ndarray) -> np.ndarray:
        """(B, H, J, 3) model-frame prediction -> the stream's frame, float64."""
        future = np.asarray(future, np.float64)
        rotated = future.reshape(len(future), -1, 3) @ self.rotation.transpose(0, 2, 1)
        return rotated.reshape(future.shape) + self.origin[:, None, None]
