"""Joint trees, forward kinematics, skeleton layouts and AM-GAN's five kinematic chains.

The 32-joint tree (parents, bone offsets in mm, joint names) is that of the Human3.6M
exponential-map release, read from ``h36m_skeleton.json``; its forward-kinematics rule:

    R_root = expmap(v[3:6]);  R_i = expmap(v[3+3i:6+3i]) @ R_parent(i)
    xyz_i  = offset_i @ R_parent(i) + xyz_parent(i)   (row vectors)

Layouts: ``h36m32`` (all joints), ``h36m22`` (scored by position-error benchmarks) and
``h36m17`` (VideoPose3D order, what 3D pose estimators emit).

Chains (AM-GAN, "Architecture Overview"): torso including head, left arm, right arm,
left leg, right leg. A joint belongs to the chain of its nearest ancestor (itself included)
named in ``CHAIN_ROOTS``; every other joint is torso. Chains are defined by joint names on
the 32-joint tree, so every layout's chains derive from it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from forecaster.data.rotations import expmap_to_rotmat, expmap_to_rotmat_torch
from forecaster.errors import ForecasterError
from forecaster.resources import SKELETON_FILE

if TYPE_CHECKING:
    import torch

CHAIN_NAMES: tuple[str, ...] = ("torso", "left_arm", "right_arm", "left_leg", "right_leg")

# an expmap frame's leading values: the root's position (3) and orientation (3); the joint
# angles follow, three per joint (the module docstring's v[3+3i:6+3i] from joint 1 on)
EXPMAP_GLOBAL_VALUES = 6

# chain -> name of the joint that starts it on the 32-joint tree
CHAIN_ROOTS: dict[str, str] = {
    "left_arm": "LeftShoulder",
    "right_arm": "RightShoulder",
    "left_leg": "LeftUpLeg",
    "right_leg": "RightUpLeg",
}

LAYOUTS: tuple[str, ...] = ("h36m32", "h36m22", "h36m17")

_ASSET = SKELETON_FILE
POSITION_UNITS = "mm"  # every joint position in the project: frames, forecasts, recordings


@dataclass(frozen=True)
class Skeleton:
    """The 32-joint Human3.6M tree and its named subsets."""

    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray  # (32, 3) mm, in the parent's frame
    subsets: dict[str, tuple[int, ...]]  # layout -> indices into the 32 joints
    subset_names: dict[str, tuple[str, ...]]  # layout -> names shown to users

    @property
    def n_joints(self) -> int:
        return len(self.parents)


@lru_cache(maxsize=4)
def load_skeleton(path: str | None = None) -> Skeleton:
    """Read the skeleton file (the copy shipped in ``forecaster/assets`` by default)."""
    source = Path(path) if path else _ASSET
    try:
        raw = json.loads(source.read_text())
        names = tuple(raw["joint_names"])
        parents = tuple(int(p) for p in raw["parents"])
        offsets = np.asarray(raw["offsets_mm"], dtype=np.float64)
        h22 = tuple(int(i) for i in raw["subsets"]["h36m22"]["joints"])
        h17 = tuple(int(i) for i in raw["subsets"]["h36m17"]["joints"])
        h17_names = tuple(raw["subsets"]["h36m17"]["names"])
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise ForecasterError(f"cannot read skeleton file {source}: {error}") from None
    if offsets.shape != (len(parents), 3) or any(p >= i for i, p in enumerate(parents)):
        raise ForecasterError(f"skeleton file {source}: parents/offsets are inconsistent")
    all32 = tuple(range(len(parents)))
    return Skeleton(
        joint_names=names,
        parents=parents,
        offsets=offsets,
        subsets={"h36m32": all32, "h36m22": h22, "h36m17": h17},
        subset_names={
            "h36m32": names,
            "h36m22": tuple(names[i] for i in h22),
            "h36m17": h17_names,
        },
    )


def check_layout(layout: str) -> str:
    """Return ``layout`` if known, else raise an error listing the valid ones."""
    if layout not in LAYOUTS:
        raise ForecasterError(f"unknown layout {layout!r}; choose one of: {', '.join(LAYOUTS)}")
    return layout


def layout_joints(layout: str) -> tuple[int, ...]:
    """Indices of a layout's joints in the 32-joint tree."""
    return load_skeleton().subsets[check_layout(layout)]


def layout_joint_names(layout: str) -> tuple[str, ...]:
    """User-facing joint names of a layout, in its order."""
    return load_skeleton().subset_names[check_layout(layout)]


def layout_size(layout: str) -> int:
    """Number of joints in a layout."""
    return len(layout_joints(layout))


def joint_chain_32() -> tuple[str, ...]:
    """The chain name of each of the 32 joints."""
    skel = load_skeleton()
    root_of = {name: chain for chain, name in CHAIN_ROOTS.items()}
    out: list[str] = []
    for i, name in enumerate(skel.joint_names):
        parent = skel.parents[i]
        if name in root_of:
            out.append(root_of[name])
        elif parent < 0:
            out.append("torso")
        else:
            out.append(out[parent])
    return tuple(out)


def chains(layout: str) -> dict[str, tuple[int, ...]]:
    """Chain name -> indices of the layout's joints (positions within the layout).

    The chains partition ``range(layout_size(layout))``.
    """
    per_joint = joint_chain_32()
    joints = layout_joints(layout)
    return {
        chain: tuple(pos for pos, j in enumerate(joints) if per_joint[j] == chain)
        for chain in CHAIN_NAMES
    }


@cache
def chain_index(layout: str) -> np.ndarray:
    """(J,) each layout joint's chain, as its position in :data:`CHAIN_NAMES` (read-only)."""
    index = np.zeros(layout_size(layout), dtype=np.int64)
    for position, joints in enumerate(chains(layout).values()):
        index[list(joints)] = position
    index.setflags(write=False)
    return index


def check_chain(name: str) -> str:
    """Return ``name`` if it is a chain name, else raise an error listing them."""
    if name not in CHAIN_NAMES:
        raise ForecasterError(f"unknown chain {name!r}; choose one of: {', '.join(CHAIN_NAMES)}")
    return name


def forward_kinematics(expmap: np.ndarray, remove_global: bool = True) -> np.ndarray:
    """Joint positions of the 32-joint tree from 99-value expmap frames.

    Args:
        expmap: (..., 99) root translation (3), then 32 joints x 3 expmap (root first).
        remove_global: zero the root translation and rotation first (the dense256
            protocol's "global rotation and translation removed").

    Returns:
        (..., 32, 3) positions in mm.
    """
    skel = load_skeleton()
    v = np.array(expmap, dtype=np.float64)
    if v.shape[-1] != 99:
        raise ForecasterError(f"expmap frames must have 99 values, got {v.shape[-1]}")
    if remove_global:
        v[..., :6] = 0.0
    rot_local = expmap_to_rotmat(v[..., 3:].reshape(v.shape[:-1] + (32, 3)))  # (..., 32, 3, 3)
    rot = [rot_local[..., 0, :, :]]
    xyz = [v[..., :3]]
    for i in range(1, skel.n_joints):
        p = skel.parents[i]
        xyz.append(np.einsum("k,...kl->...l", skel.offsets[i], rot[p]) + xyz[p])
        rot.append(rot_local[..., i, :, :] @ rot[p])
    return np.stack(xyz, -2)


def forward_kinematics_torch(expmap: torch.Tensor, remove_global: bool = True) -> torch.Tensor:
    """Differentiable torch version of :func:`forward_kinematics`. (..., 99) -> (..., 32, 3)."""
    import torch

    skel = load_skeleton()
    offsets = torch.as_tensor(skel.offsets, dtype=expmap.dtype, device=expmap.device)
    v = expmap
    if remove_global:
        v = torch.cat([torch.zeros_like(v[..., :6]), v[..., 6:]], -1)
    rot_local = expmap_to_rotmat_torch(v[..., 3:].reshape(v.shape[:-1] + (32, 3)))
    rot = [rot_local[..., 0, :, :]]
    xyz = [v[..., :3]]
    for i in range(1, skel.n_joints):
        p = skel.parents[i]
        xyz.append(torch.einsum("k,...kl->...l", offsets[i], rot[p]) + xyz[p])
        rot.append(rot_local[..., i, :, :] @ rot[p])
    return torch.stack(xyz, -2)


def bone_lengths(xyz: np.ndarray, layout: str = "h36m32") -> np.ndarray:
    """Distances from each joint to its parent (root: 0) on the 32-joint tree. (..., 32, 3)
    -> (..., 32), one per joint; for the bones of any layout, :func:`layout_bone_lengths`."""
    if check_layout(layout) != "h36m32":
        raise ForecasterError("bone lengths are defined on the full h36m32 tree")
    parents = np.array([max(p, 0) for p in load_skeleton().parents])
    return np.linalg.norm(xyz - xyz[..., parents, :], axis=-1)


@cache
def layout_edges(layout: str) -> tuple[tuple[int, int], ...]:
    """Bones of a layout as (parent, child) positions within the layout, sorted by child.

    A joint's parent is its nearest ancestor on the 32-joint tree that is in the layout,
    or that always lies where a layout joint does (a sibling with the same bone offset, or
    a zero-length bone), so shoulders hang from the thorax when the clavicles are dropped.
    Joints left without one (``h36m22`` drops the hips) hang from the one of them closest
    to the tree's root (torso first), so every layout's edges form one tree.

    Returns:
        ``layout_size(layout) - 1`` edges.
    """
    skel = load_skeleton()
    joints = layout_joints(layout)

    def depth(joint: int) -> int:
        return 0 if skel.parents[joint] < 0 else 1 + depth(skel.parents[joint])

    def place(joint: int) -> tuple:  # equal for joints at the same spot in every pose
        parent, offset = skel.parents[joint], tuple(skel.offsets[joint])
        return (joint,) if parent < 0 else place(parent) if not any(offset) else (parent, offset)

    def below(joint: int, top: int) -> bool:
        return joint == top or (joint >= 0 and below(skel.parents[joint], top))

    edges: list[tuple[int, int]] = []
    orphans: list[int] = []
    for pos, joint in enumerate(joints):
        ancestor, parent = skel.parents[joint], None
        while ancestor >= 0 and parent is None:
            same = [p for p, j in enumerate(joints) if j == ancestor]  # the ancestor first
            same += [p for p, j in enumerate(joints) if place(j) == place(ancestor)]
            parent = next((p for p in same if not below(joints[p], joint)), None)
            ancestor = skel.parents[ancestor]
        if parent is None:
            orphans.append(pos)
        else:
            edges.append((parent, pos))
    chain_32 = joint_chain_32()
    root = min(orphans, key=lambda p: (depth(joints[p]), chain_32[joints[p]] != "torso", p))
    edges += [(root, pos) for pos in orphans if pos != root]
    return tuple(sorted(edges, key=lambda edge: edge[1]))


def layout_bone_lengths(xyz: np.ndarray, layout: str) -> np.ndarray:
    """(..., J, 3) positions of a layout's joints -> (..., J - 1) lengths of its bones
    (:func:`layout_edges`)."""
    edges = np.asarray(layout_edges(layout))
    return np.linalg.norm(xyz[..., edges[:, 1], :] - xyz[..., edges[:, 0], :], axis=-1)
