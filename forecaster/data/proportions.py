"""The model's skeleton proportions, and bringing observed windows back to them.

All Human3.6M positions this project trains on come from one skeleton (the expmap
release's offsets, ``forecaster/assets/h36m_skeleton.json``, through forward kinematics), so
every training window has that skeleton's bone lengths. A pose estimator's do not: the
person's proportions and the estimator's errors scale whole limbs.
:func:`normalize_proportions` estimates, per window and per kinematic chain (torso, two
arms, two legs), how much longer the chain's bones are than the model's, and divides the
chain's bone vectors by that factor, rebuilding the skeleton from the root outwards. It is
the inverse of :func:`forecaster.data.augmentation.scale_bones` (the perturbation of
``forecaster evaluate --bone-scale``), exactly so on noise-free input, and it leaves input
that already has the model's proportions (mocap) unchanged. It also returns the factors,
so that a forecast made from the normalised window can be given the window's own
proportions back (the service's ``normalize_proportions="stream"``).

Unlike retargeting each frame bone by bone (``forecaster.estimation.retarget``), it keeps
every joint's own position up to one scale per chain: jitter is scaled, not accumulated
along the chain. Jitter lengthens bones on average (a bone of length ``L`` with noise of
radial variance ``v`` measures about ``L + v / L``), so each bone's mean length over the
window is corrected by its variance over the window (zero for a rigid bone without jitter)
before the ratio is taken.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

import numpy as np

from forecaster.data.augmentation import scale_chains, tree_order
from forecaster.data.skeleton import (
    chain_index,
    chains,
    forward_kinematics,
    layout_joints,
    layout_size,
)
from forecaster.errors import ForecasterError

# what a forecast does with proportions: "off" (windows as they are), "model" (windows
# normalised, the forecast in the model's proportions), "stream" (normalised, then the
# window's factors applied to the forecast: the stream's proportions)
PROPORTION_MODES = ("off", "model", "stream")
# a chain factor is kept within these bounds (degenerate or hostile input: bones of zero
# or absurd length must not blow the window up)
MIN_SCALE, MAX_SCALE = 0.5, 2.0


@cache
def rest_pose(layout: str = "h36m17") -> np.ndarray:
    """The model's skeleton at rest (all rotations zero), (J, 3) mm, hip at the origin."""
    return forward_kinematics(np.zeros(99))[list(layout_joints(layout))]


@cache
def template_lengths(layout: str = "h36m17") -> np.ndarray:
    """(J,) the model's length of the bone ending at each joint (0 at the root), mm."""
    rest = rest_pose(layout)
    lengths = np.zeros(len(rest))
    for parent, child in tree_order(layout):
        lengths[child] = np.linalg.norm(rest[child] - rest[parent])
    return lengths


# a bone is measured when the model's skeleton holds its length to within this (mm) over
# random poses and it is at least MIN_BONE_MM long: an edge of a sparse layout can span a
# joint (h36m22's spine to knee) and change length with the pose, and a zero-length edge
# (h36m32's hand sites) measures jitter only
RIGID_MM, MIN_BONE_MM = 0.5, 1.0


@cache
def measured_bones(layout: str) -> tuple[tuple[int, int], ...]:
    """The (parent, child) edges of ``layout`` whose lengths :func:`chain_scales` measures."""
    poses = forward_kinematics(np.random.default_rng(0).normal(0.0, 0.5, (64, 99)))
    joints = poses[:, list(layout_joints(layout))]
    template = template_lengths(layout)
    return tuple(
        (parent, child)
        for parent, child in tree_order(layout)
        if template[child] >= MIN_BONE_MM
        and np.linalg.norm(joints[:, child] - joints[:, parent], axis=-1).std() <= RIGID_MM
    )


@cache
def _measured(layout: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`measured_bones` as (E,) parent and child indices, the (E, C) matrix of each
    bone's chain, and (C,) the model's summed measured lengths per chain."""
    bones = measured_bones(layout)
    parents = np.array([p for p, _ in bones], dtype=np.int64)
    children = np.array([c for _, c in bones], dtype=np.int64)
    owner = np.zeros((len(children), len(chains(layout))))
    owner[np.arange(len(children)), chain_index(layout)[children]] = 1.0
    model = template_lengths(layout)[children] @ owner
    return parents, children, owner, model


def chain_scales(windows: np.ndarray, layout: str) -> np.ndarray:
    """Per window and chain, its measured bones' length over the model's (1 = the model's
    proportions; :func:`measured_bones` says which bones are measured).

    Args:
        windows: (N, T, J, 3) positions in mm of ``layout``'s joints.

    Returns:
        (N, C) factors in [MIN_SCALE, MAX_SCALE], chains in ``chains(layout)`` order; a
        chain without a measured bone, or with non-finite lengths, gets 1 (collapsed input,
        every joint in one place, gets MIN_SCALE).
    """
    windows = np.asarray(windows, dtype=np.float64)
    if windows.ndim != 4 or windows.shape[2:] != (layout_size(layout), 3):
        raise ForecasterError(
            f"windows must be (N, T, {layout_size(layout)}, 3) for layout {layout}, "
            f"got {windows.shape}"
        )
    parents, children, owner, model = _measured(layout)
    with np.errstate(all="ignore"):  # absurd input ends as a factor of 1, below
        bones = windows[:, :, children] - windows[:, :, parents]
        length = np.linalg.norm(bones, axis=-1)  # (N, T, E)
        mean = length.mean(axis=1)
        corrected = mean - length.var(axis=1) / np.maximum(mean, 1e-9)  # jitter's bias
        scales = (corrected @ owner) / np.where(model > 0, model, np.nan)
    scales = np.where(np.isfinite(scales), scales, 1.0)
    return np.clip(scales, MIN_SCALE, MAX_SCALE)


def normalize_proportions(windows: np.ndarray, layout: str) -> tuple[np.ndarray, np.ndarray]:
    """``windows`` (N, T, J, 3) with each chain's bone vectors divided by its
    :func:`chain_scales` factor, rebuilt from the root (a new array; the root is kept), and
    the (N, C) factors, which :func:`~forecaster.data.augmentation.scale_chains` applies
    again (to a forecast, say) to bring it back to the window's own proportions."""
    scales = chain_scales(windows, layout)
    return scale_chains(windows, layout, 1.0 / scales), scales


def forecast_in_proportions(
    predict: Callable[[np.ndarray], np.ndarray], observed: np.ndarray, layout: str, mode: str
) -> np.ndarray:
    """``predict`` (B, T, J * 3) -> (B, H, J * 3) applied as ``mode`` (one of
    :data:`PROPORTION_MODES`) says: on the windows as they are, on the normalised windows,
    or on the normalised windows with the forecast brought back to their proportions.
    The forecast keeps ``predict``'s dtype."""
    if mode not in PROPORTION_MODES:
        raise ForecasterError(f"proportions mode must be one of {', '.join(PROPORTION_MODES)}")
    if mode == "off":
        return predict(observed)
    n, t = observed.shape[:2]
    normal, scales = normalize_proportions(observed.reshape(n, t, -1, 3), layout)
    future = predict(normal.reshape(observed.shape).astype(observed.dtype, copy=False))
    if mode == "model":
        return future
    joints = np.asarray(future).reshape(future.shape[0], future.shape[1], -1, 3)
    restored = scale_chains(joints, layout, scales).reshape(future.shape)
    return restored.astype(future.dtype, copy=False)
