"""Rotation maths in numpy and torch: exponential map, rotation matrix, quaternion, Euler.

Conventions follow the Human3.6M exponential-map release as used by Martinez et al. 2017
("On human motion prediction using recurrent neural networks", CVPR; their
``data_utils.py``): an exponential map ``r`` is an axis times an angle, ``R`` is built by
Rodrigues' formula, and the benchmark's Euler angles are those of their ``rotmat2euler``
(including its gimbal-lock branch). Quaternions are ``(w, x, y, z)``.

All functions are vectorised over leading dimensions: ``(..., 3)`` <-> ``(..., 3, 3)``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import torch

# Martinez et al. divide by (theta + float32 eps) rather than branching on theta == 0.
_EPS = float(np.finfo(np.float32).eps)


def _skew(axis: np.ndarray) -> np.ndarray:
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    return np.stack(
        [
            np.stack([zero, -z, y], -1),
            np.stack([z, zero, -x], -1),
            np.stack([-y, x, zero], -1),
        ],
        -2,
    )


def expmap_to_rotmat(r: np.ndarray) -> np.ndarray:
    """Rodrigues' formula. (..., 3) -> (..., 3, 3)."""
    r = np.asarray(r, dtype=np.float64)
    theta = np.linalg.norm(r, axis=-1, keepdims=True)  # (..., 1)
    k = _skew(r / (theta + _EPS))
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def rotmat_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix to unit quaternion (w, x, y, z) with w >= 0. (..., 3, 3) -> (..., 4)."""
    rot = np.asarray(rot, dtype=np.float64)
    m = rot
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    # Shepperd's method: pick the numerically largest of the four candidates.
    cand = np.stack(
        [
            1.0 + trace,
            1.0 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1.0 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1.0 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        -1,
    )
    best = np.argmax(cand, axis=-1)
    q = np.empty(m.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(np.take_along_axis(cand, best[..., None], -1)[..., 0], 1e-12)) * 2
    w = np.stack(
        [
            s / 4,
            (m[..., 2, 1] - m[..., 1, 2]) / s,
            (m[..., 0, 2] - m[..., 2, 0]) / s,
            (m[..., 1, 0] - m[..., 0, 1]) / s,
        ],
        -1,
    )
    x = np.stack(
        [
            (m[..., 2, 1] - m[..., 1, 2]) / s,
            s / 4,
            (m[..., 0, 1] + m[..., 1, 0]) / s,
            (m[..., 0, 2] + m[..., 2, 0]) / s,
        ],
        -1,
    )
    y = np.stack(
        [
            (m[..., 0, 2] - m[..., 2, 0]) / s,
            (m[..., 0, 1] + m[..., 1, 0]) / s,
            s / 4,
            (m[..., 1, 2] + m[..., 2, 1]) / s,
        ],
        -1,
    )
    z = np.stack(
        [
            (m[..., 1, 0] - m[..., 0, 1]) / s,
            (m[..., 0, 2] + m[..., 2, 0]) / s,
            (m[..., 1, 2] + m[..., 2, 1]) / s,
            s / 4,
        ],
        -1,
    )
    for i, comp in enumerate((w, x, y, z)):
        q[..., i] = np.take_along_axis(comp, best[..., None], -1)[..., 0]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def quat_to_rotmat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) to rotation matrix. (..., 4) -> (..., 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_to_expmap(q: np.ndarray) -> np.ndarray:
    """Unit quaternion to exponential map with angle in [0, pi]. (..., 4) -> (..., 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = np.where(q[..., :1] < 0, -q, q)
    sin_half = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    theta = 2.0 * np.arctan2(sin_half, q[..., :1])
    return q[..., 1:] / np.maximum(sin_half, 1e-12) * theta


def rotmat_to_expmap(rot: np.ndarray) -> np.ndarray:
    """Rotation matrix to exponential map, angle in [0, pi]. (..., 3, 3) -> (..., 3)."""
    return quat_to_expmap(rotmat_to_quat(rot))


def rotmat_to_euler(rot: np.ndarray) -> np.ndarray:
    """Benchmark Euler angles (Martinez et al. 2017 ``rotmat2euler``). (..., 3, 3) -> (..., 3).

    The gimbal-lock branch (``R[0, 2] == +-1`` exactly) is kept as in the reference code.
    """
    rot = np.asarray(rot, dtype=np.float64)
    r02 = rot[..., 0, 2]
    locked = (r02 == 1.0) | (r02 == -1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        e2 = -np.arcsin(np.clip(r02, -1.0, 1.0))
        c = np.cos(e2)
        e1 = np.arctan2(rot[..., 1, 2] / c, rot[..., 2, 2] / c)
        e3 = np.arctan2(rot[..., 0, 1] / c, rot[..., 0, 0] / c)
    delta = np.arctan2(rot[..., 0, 1], rot[..., 0, 2])
    e1 = np.where(locked, delta, e1)
    e2 = np.where(locked, np.where(r02 == -1.0, np.pi / 2, -np.pi / 2), e2)
    e3 = np.where(locked, 0.0, e3)
    return np.stack([e1, e2, e3], -1)


def expmap_to_euler(r: np.ndarray) -> np.ndarray:
    """Exponential map to the benchmark's Euler angles. (..., 3) -> (..., 3)."""
    return rotmat_to_euler(expmap_to_rotmat(r))


def expmap_to_rotmat_torch(r: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula in torch, differentiable. (..., 3) -> (..., 3, 3)."""
    import torch

    theta = torch.linalg.norm(r, dim=-1, keepdim=True)  # (..., 1)
    axis = r / (theta + _EPS)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack(
        [
            torch.stack([zero, -z, y], -1),
            torch.stack([z, zero, -x], -1),
            torch.stack([-y, x, zero], -1),
        ],
        -2,
    )
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    s = torch.sin(theta)[..., None]
    c = torch.cos(theta)[..., None]
    return eye + s * k + (1.0 - c) * (k @ k)
