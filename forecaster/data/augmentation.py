"""Pose augmentations that keep a motion physically plausible; pure numpy.

All of them work on xyz frames ``(..., T, J, 3)`` in mm of one layout (root-relative, as
:func:`forecaster.data.features.to_features` makes them), except :func:`resample_speed`,
which works on any per-frame features (linear in time, so it commutes with the
per-dimension normalisation), and :func:`mirror_expmap`, on 99-value expmap frames.

- :func:`mirror`: left/right mirroring. Joints named ``Left*`` and ``Right*`` on the
  32-joint tree swap places and the lateral coordinate changes sign; a reflection that
  maps every bone onto its mirror bone, so bone lengths are kept exactly.
- :func:`mirror_expmap`: the same mirror image in joint angles. Reflecting a pose by
  ``M = diag(-1, 1, 1)`` (lateral axis first) turns each joint's rotation ``R`` into
  ``M R M``. That is again a rotation; its axis-angle vector is ``-M w``: the lateral
  component is kept and the other two change sign. Swapping the left and right joints'
  rotations as well, forward kinematics gives the mirrored positions wherever the
  skeleton's rest offsets are themselves mirror images (every joint of Human3.6M's tree
  except the two wrist-end markers, 100 and 137.5 mm).
- :func:`mirror_features`: either of the two on a model's flat features, by representation.
- :func:`mirror_chain_order`: the chain order of a mirror image (left and right chains
  swap places).
- :func:`rotate_vertical`: rotation about the vertical axis through the root.
- :func:`resample_speed`: the same motion played 0.9-1.1x as fast.
- :func:`scale_chains`: every bone of a chain scaled by a given factor (what
  :func:`scale_bones` draws at random, and ``forecaster.data.proportions`` undoes).
- :func:`scale_bones` and :func:`add_noise`: what a pose estimator does to proportions
  and positions (its jitter drawn on the root-relative joints or in the camera's frame);
  ``forecaster evaluate``'s input perturbation (:mod:`forecaster.evaluation.perturbation`)
  uses these same functions.

The axes come from the skeleton's bone offsets: lateral is the direction of the hip
bone (``LeftUpLeg``), vertical that of the thigh (``LeftLeg``).
"""

from __future__ import annotations

from functools import cache

import numpy as np

from forecaster.data.skeleton import (
    chain_index,
    chains,
    layout_edges,
    layout_joints,
    layout_size,
    load_skeleton,
)
from forecaster.errors import ForecasterError

ROOT = 0  # the root joint's index in every layout (the hip; 0 in root-relative frames)


def _axis(joint_name: str) -> int:
    skel = load_skeleton()
    return int(np.argmax(np.abs(skel.offsets[skel.joint_names.index(joint_name)])))


@cache
def axes() -> tuple[int, int]:
    """(lateral, vertical) coordinate indices of xyz frames."""
    return _axis("LeftUpLeg"), _axis("LeftLeg")


@cache
def mirror_order(layout: str) -> tuple[int, ...]:
    """For each position of ``layout``, the position of its mirror joint (itself if central)."""
    names = load_skeleton().joint_names
    joints = layout_joints(layout)
    position = {names[j]: p for p, j in enumerate(joints)}
    order = []
    for j in joints:
        name = names[j]
        if name.startswith("Left"):
            name = "Right" + name[4:]
        elif name.startswith("Right"):
            name = "Left" + name[5:]
        if name not in position:
            raise ForecasterError(f"layout {layout} has no mirror joint for {names[j]}")
        order.append(position[name])
    return tuple(order)


def mirror(frames: np.ndarray, layout: str) -> np.ndarray:
    """Left/right mirror image of (..., J, 3) frames (a new array)."""
    out = np.array(frames, dtype=np.float64)[..., list(mirror_order(layout)), :]
    out[..., axes()[0]] *= -1.0
    return out


def mirror_expmap(frames: np.ndarray) -> np.ndarray:
    """Left/right mirror image of (..., 99) expmap frames (a new array).

    The layout is the release's: root translation (3), then 32 joints x 3 axis-angle values
    in :func:`~forecaster.data.skeleton.load_skeleton`'s order, the root's first.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.shape[-1] != 99:
        raise ForecasterError(f"expmap frames must have 99 values, got {frames.shape[-1]}")
    lateral = axes()[0]
    translation = frames[..., :3].copy()
    translation[..., lateral] *= -1.0
    rotations = frames[..., 3:].reshape(frames.shape[:-1] + (32, 3))
    rotations = rotations[..., list(mirror_order("h36m32")), :] * -1.0
    rotations[..., lateral] *= -1.0
    return np.concatenate([translation, rotations.reshape(frames.shape[:-1] + (96,))], -1)


def mirror_features(frames: np.ndarray, representation: str, layout: str) -> np.ndarray:
    """Left/right mirror image of (..., D) features: expmap (99 values) or xyz (J * 3 in mm)."""
    frames = np.asarray(frames, dtype=np.float64)
    if representation == "expmap":
        return mirror_expmap(frames)
    joints = frames.reshape(frames.shape[:-1] + (-1, 3))
    return mirror(joints, layout).reshape(frames.shape)


def mirror_chain_order(chain_names: tuple[str, ...] | list[str]) -> tuple[int, ...]:
    """Index of each chain's mirror chain (``left_*`` <-> ``right_*``; others map to themselves).

    Raises:
        ForecasterError: a left or right chain without its mirror chain.
    """
    names = list(chain_names)
    order = []
    for name in names:
        side, _, rest = name.partition("_")
        other = {"left": "right", "right": "left"}.get(side)
        twin = f"{other}_{rest}" if other else name
        if twin not in names:
            raise ForecasterError(f"chain {name!r} has no mirror chain {twin!r}")
        order.append(names.index(twin))
    return tuple(order)


def rotate_vertical(frames: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rotate (N, T, J, 3) frames about the vertical axis by ``angle`` (N,) radians."""
    frames = np.asarray(frames, dtype=np.float64)
    angle = np.broadcast_to(np.asarray(angle, dtype=np.float64), frames.shape[:1])
    vertical = axes()[1]
    a, b = [axis for axis in range(3) if axis != vertical]
    cos, sin = np.cos(angle)[:, None, None], np.sin(angle)[:, None, None]
    out = frames.copy()
    out[..., a] = cos * frames[..., a] - sin * frames[..., b]
    out[..., b] = sin * frames[..., a] + cos * frames[..., b]
    return out


def resample_speed(frames: np.ndarray, speed: np.ndarray, length: int) -> np.ndarray:
    """Play each window ``speed`` times as fast: frame k is the input at time ``k * speed``.

    Args:
        frames: (N, T_in, D) features, any unit.
        speed: (N,) factors; ``(length - 1) * speed`` must stay within ``T_in - 1``.
        length: output frames.

    Returns:
        (N, length, D) by linear interpolation between input frames.
    """
    frames = np.asarray(frames)
    n, t_in = frames.shape[:2]
    at = np.arange(length)[None, :] * np.asarray(speed, dtype=np.float64)[:, None]  # (N, L)
    if at.max() > t_in - 1 + 1e-9:
        raise ForecasterError(f"speed x{float(np.max(speed))} needs more than {t_in} frames")
    lower = np.minimum(np.floor(at).astype(np.int64), t_in - 2)
    weight = (at - lower)[..., None]
    rows = np.arange(n)[:, None]
    return frames[rows, lower] * (1.0 - weight) + frames[rows, lower + 1] * weight


def speed_frames(length: int, max_speed: float) -> int:
    """Input frames that :func:`resample_speed` needs for ``length`` output frames."""
    return int(np.ceil((length - 1) * max_speed)) + 1


@cache
def tree_order(layout: str) -> tuple[tuple[int, int], ...]:
    """:func:`~forecaster.data.skeleton.layout_edges` with every parent before its children."""
    edges = layout_edges(layout)
    placed = set(range(layout_size(layout))) - {child for _, child in edges}  # the root
    ordered: list[tuple[int, int]] = []
    while len(ordered) < len(edges):
        ready = [(p, c) for p, c in edges if p in placed and c not in placed]
        ordered += ready
        placed |= {c for _, c in ready}
    return tuple(ordered)


def scale_bones(
    frames: np.ndarray, layout: str, half_width: float, rng: np.random.Generator
) -> np.ndarray:
    """Scale each window's bones by one random factor per kinematic chain.

    Every bone vector (child minus parent) is multiplied by its child's chain factor,
    drawn per window uniformly from ``[1 - half_width, 1 + half_width]``, and the skeleton
    is rebuilt from the root outwards, so children move with their parents.

    Args:
        frames: (N, T, J, 3) positions of ``layout``'s joints.

    Returns:
        A new (N, T, J, 3) array; the root joint is unchanged.
    """
    if half_width == 0:
        return np.array(frames, dtype=np.float64)
    factors = rng.uniform(1 - half_width, 1 + half_width, (len(frames), len(chains(layout))))
    return scale_chains(frames, layout, factors)


def scale_chains(frames: np.ndarray, layout: str, factors: np.ndarray) -> np.ndarray:
    """Multiply every bone vector of (N, T, J, 3) ``frames`` by its child's chain factor,
    ``factors`` (N, C) in ``chains(layout)`` order, rebuilding from the root outwards (a
    new array; the root joint is unchanged). Vectorised: each joint is the root plus the
    scaled bones on its path (:func:`tree_paths`), one product for the whole batch."""
    frames = np.asarray(frames, dtype=np.float64)
    root, parents, children, paths = tree_paths(layout)
    per_bone = np.asarray(factors, dtype=np.float64)[:, chain_index(layout)[children]]
    bones = (frames[:, :, children] - frames[:, :, parents]) * per_bone[:, None, :, None]
    return frames[:, :, root : root + 1] + np.einsum("je,nted->ntjd", paths, bones)


@cache
def tree_paths(layout: str) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``layout``'s root joint, its edges as (E,) parent and child indices in
    :func:`tree_order`, and the (J, E) matrix whose row j marks the edges on the path from
    the root to joint j (arrays read-only)."""
    edges = tree_order(layout)
    parents = np.array([p for p, _ in edges], dtype=np.int64)
    children = np.array([c for _, c in edges], dtype=np.int64)
    paths = np.zeros((layout_size(layout), len(edges)))
    for k, (parent, child) in enumerate(edges):  # parents come first: copy their path
        paths[child] = paths[parent]
        paths[child, k] = 1.0
    for array in (parents, children, paths):
        array.setflags(write=False)
    root = int(np.flatnonzero(~paths.any(axis=1))[0])
    return root, parents, children, paths


def add_noise(
    frames: np.ndarray,
    sigma_mm: float | np.ndarray,
    rng: np.random.Generator,
    camera_frame: bool | np.ndarray = False,
) -> np.ndarray:
    """``frames`` plus i.i.d. Gaussian noise of standard deviation ``sigma_mm`` (a new array).

    Args:
        frames: (N, T, J, 3) root-relative joint positions in mm (the root joint first), or
            joint angles in rad (expmap, three per joint; without ``camera_frame``).
        sigma_mm: one standard deviation, or an array broadcastable to ``frames`` (say one
            per window, shaped (N, 1, 1, 1)).
        camera_frame: where true (one flag, or one per window, (N,) bool), the noise is
            drawn as an estimator places joints in the camera's frame, the root included,
            and the root's draw is then subtracted from every joint, as the service makes
            each frame root-relative: each joint gets ``n_j - n_root`` (twice the variance,
            correlated across joints through the root; the root stays where it is).
    """
    frames = np.asarray(frames, dtype=np.float64)
    if np.all(np.asarray(sigma_mm) == 0):
        return frames.copy()
    if np.any(camera_frame) and frames.ndim != 4:
        raise ForecasterError(
            f"camera-frame jitter needs (N, T, J, 3) frames, got shape {frames.shape}"
        )
    noise = rng.normal(0.0, sigma_mm, frames.shape)
    camera = np.broadcast_to(np.asarray(camera_frame, dtype=bool), frames.shape[:1])
    if camera.any():
        noise[camera] -= noise[camera][:, :, ROOT : ROOT + 1]
    return frames + noise
