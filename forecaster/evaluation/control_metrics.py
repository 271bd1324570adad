"""Pure metrics for controlled predictions (there is no ground truth for transitions).

Measured the way action-conditioned motion generation is (Guo et al. 2020,
"Action2Motion"; Yuan & Kitani 2020, "DLow", for APD and best-of-K):

- speed and acceleration of joints against the 99th percentile of real motion;
- bone-length drift of xyz predictions;
- average pairwise distance (APD) of K samples and their best-of-K error.

All positions are (..., T, J, 3) in mm at 25 Hz; speeds are mm per frame.
"""

from __future__ import annotations

import numpy as np

from forecaster.data.skeleton import layout_bone_lengths


def joint_speed(xyz: np.ndarray) -> np.ndarray:
    """(..., T, J, 3) -> (..., T-1, J) distance each joint moves per frame."""
    return np.linalg.norm(np.diff(xyz, axis=-3), axis=-1)


def joint_accel(xyz: np.ndarray) -> np.ndarray:
    """(..., T, J, 3) -> (..., T-2, J) norm of the second difference per joint."""
    return np.linalg.norm(np.diff(xyz, n=2, axis=-3), axis=-1)


def real_motion_p99(sequences: list[np.ndarray]) -> tuple[float, float]:
    """99th percentiles of joint speed and acceleration over real (T, J, 3) sequences."""
    speeds = np.concatenate([joint_speed(s).ravel() for s in sequences])
    accels = np.concatenate([joint_accel(s).ravel() for s in sequences])
    return float(np.percentile(speeds, 99)), float(np.percentile(accels, 99))


def bone_length_error(predicted: np.ndarray, reference: np.ndarray, layout: str) -> float:
    """Mean absolute bone-length deviation (mm) of predictions from a reference pose.

    Args:
        predicted: (N, T, J, 3) predicted positions.
        reference: (N, J, 3) a real pose of the same person (the last observed frame).
    """
    pred = layout_bone_lengths(predicted, layout)  # (N, T, E)
    ref = layout_bone_lengths(reference, layout)[:, None]  # (N, 1, E)
    return float(np.mean(np.abs(pred - ref)))


def average_pairwise_distance(samples: np.ndarray) -> float:
    """APD of K samples: mean over sample pairs of the mean joint distance.

    Args:
        samples: (N, K, T, J, 3).
    """
    k = samples.shape[1]
    total, pairs = 0.0, 0
    for a in range(k):
        for b in range(a + 1, k):
            total += float(np.linalg.norm(samples[:, a] - samples[:, b], axis=-1).mean())
            pairs += 1
    return total / max(pairs, 1)


def best_of_k_error(samples: np.ndarray, truth: np.ndarray, frames: list[int]) -> np.ndarray:
    """Per-horizon MPJPE of the best of K samples (chosen per window over all frames).

    Args:
        samples: (N, K, T, J, 3); truth: (N, T, J, 3); frames: 0-based horizon frames.

    Returns:
        (len(frames),) mm.
    """
    err = np.linalg.norm(samples - truth[:, None], axis=-1).mean(-1)  # (N, K, T)
    best = err.mean(-1).argmin(1)  # (N,)
    chosen = err[np.arange(len(best)), best]  # (N, T)
    return chosen[:, frames].mean(0)
