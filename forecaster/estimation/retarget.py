"""Retargeting an estimated pose onto the model's skeleton.

A pose estimator's skeleton has the person's proportions (and its own idea of where a hip
or a shoulder is); the model was trained on the Human3.6M skeleton of
``forecaster/assets/h36m_skeleton.json``. Retargeting keeps the estimator's bone
directions and takes the bone lengths from that template: walking the tree of
:func:`forecaster.data.skeleton.layout_edges` from the hip,
``joint = parent + length_template * unit(estimated joint - estimated parent)``.
The hip stays where it was estimated, so the retargeted pose differs only in proportions.
The template (``rest_pose``, ``template_lengths``) lives in ``forecaster.data.proportions``.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from forecaster.data.proportions import rest_pose, template_lengths
from forecaster.data.skeleton import layout_edges
from forecaster.errors import ForecasterError

MIN_BONE_MM = 1e-6  # shorter: the direction is undefined


@cache
def _tree(layout: str) -> tuple[tuple[int, int], ...]:
    edges = layout_edges(layout)
    if any(parent >= child for parent, child in edges):  # walked in order below
        raise AssertionError(f"layout {layout}: a bone's parent comes after its child")
    return edges


def bone_directions(joints: np.ndarray, layout: str = "h36m17") -> np.ndarray:
    """Unit vectors from each joint's parent to the joint, (J, 3); the root's row is zero.

    A bone of (nearly) zero length takes the template's rest direction.
    """
    joints = np.asarray(joints, dtype=np.float64)
    rest = rest_pose(layout)
    if joints.shape != rest.shape:
        raise ForecasterError(
            f"joints must be {rest.shape} for layout {layout}, got {joints.shape}"
        )
    out = np.zeros_like(joints)
    for parent, child in _tree(layout):
        bone = joints[child] - joints[parent]
        norm = np.linalg.norm(bone)
        if norm < MIN_BONE_MM:
            bone = rest[child] - rest[parent]
            norm = np.linalg.norm(bone)
        out[child] = bone / norm
    return out


def from_directions(
    directions: np.ndarray, root: np.ndarray | None = None, layout: str = "h36m17"
) -> np.ndarray:
    """The template skeleton posed by unit bone ``directions`` (J, 3), root at ``root``."""
    lengths = template_lengths(layout)
    joints = np.zeros((len(lengths), 3))
    if root is not None:
        joints[0] = root
    for parent, child in _tree(layout):
        joints[child] = joints[parent] + lengths[child] * directions[child]
    return joints


def retarget(joints: np.ndarray, layout: str = "h36m17") -> np.ndarray:
    """``joints`` (J, 3) mm with the template's bone lengths and their own directions."""
    joints = np.asarray(joints, dtype=np.float64)
    return from_directions(bone_directions(joints, layout), joints[0], layout)
