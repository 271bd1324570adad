"""The two standard Human3.6M evaluation protocols: window draws and metrics.

``srnn8`` — Martinez et al. 2017 ("On human motion prediction using recurrent neural
networks", CVPR; ``find_indices_srnn`` and the Euler error of ``translate.py``): per action,
a fresh ``numpy.random.RandomState(1234567890)`` draws ``randint(16, T - 150)`` four times
for subaction 1 and subaction 2 alternately (T = 25 Hz length); the first predicted frame is
``draw + 50``. Error: per-frame Euclidean norm over Euler angles (from expmap), first 6
values zeroed, only dimensions whose ground-truth std over the target window > 1e-4,
averaged over the 8 windows.

``dense256`` — the same draw repeated 128 times per subaction, alternating (256 windows;
Mao et al. 2020 "History Repeats Itself", ``find_indices_256``). Error: mean per-joint
position error in mm on ``h36m22``, global rotation and translation removed. The
``mpjpe-literature`` variant aggregates as the HisRepItself / siMLPe test code does.
``bone-length`` (dense256, not a protocol of the literature: a plausibility check) is the
mean absolute difference (mm) between the forecast's bone lengths and the true pose's at
the same frame, over the bones of the predictor's layout: 0 for a forecast that keeps the
skeleton (zero-velocity; an expmap model through forward kinematics), what a position
model's forecast stretches or shrinks its limbs by otherwise.

Metrics are pure functions returning ``{horizon_ms: value}``.
"""

from __future__ import annotations

import numpy as np

from forecaster.data.rotations import expmap_to_euler
from forecaster.data.skeleton import layout_bone_lengths

SEED = 1234567890
PREFIX, SUFFIX = 50, 100
FRAME_MS = 40  # 25 Hz
HORIZONS_MS: tuple[int, ...] = (80, 160, 320, 400, 560, 1000)
PROTOCOLS: tuple[str, ...] = ("srnn8", "dense256")
DRAWS_PER_SUBACTION = {"srnn8": 4, "dense256": 128}

# HisRepItself / siMLPe test code: joints copied from other predicted joints, and joints
# taken from the ground truth, when averaging over all 32.
LITERATURE_COPIES: dict[int, int] = {16: 13, 20: 19, 23: 22, 24: 13, 28: 27, 31: 30}
LITERATURE_FROM_GT: tuple[int, ...] = (0, 1, 6, 11)


def draw_windows(protocol: str, length_1: int, length_2: int) -> list[tuple[int, int]]:
    """The protocol's windows for one action as ``(subaction, first predicted frame)``.

    Args:
        length_1, length_2: 25 Hz lengths of subactions 1 and 2.
    """
    rng = np.random.RandomState(SEED)
    out: list[tuple[int, int]] = []
    for _ in range(DRAWS_PER_SUBACTION[protocol]):
        out.append((1, int(rng.randint(16, length_1 - PREFIX - SUFFIX)) + PREFIX))
        out.append((2, int(rng.randint(16, length_2 - PREFIX - SUFFIX)) + PREFIX))
    return out


def horizon_frames(horizons_ms: tuple[int, ...] = HORIZONS_MS) -> list[int]:
    """0-based predicted-frame index of each horizon (80 ms -> frame 2 -> index 1)."""
    return [ms // FRAME_MS - 1 for ms in horizons_ms]


def _at_horizons(per_frame: np.ndarray, horizons_ms: tuple[int, ...]) -> dict[str, float]:
    frames = horizon_frames(horizons_ms)
    return {str(ms): float(per_frame[f]) for ms, f in zip(horizons_ms, frames, strict=True)}


def _euler_differences(predicted: np.ndarray, truth: np.ndarray) -> list[np.ndarray]:
    """Per window, (T, K) true minus predicted Euler angles over the scored dimensions."""
    n, t = truth.shape[:2]
    out = []
    for i in range(n):
        pred_e = expmap_to_euler(predicted[i, :, 3:].reshape(t, 32, 3)).reshape(t, 96)
        true_e = expmap_to_euler(truth[i, :, 3:].reshape(t, 32, 3)).reshape(t, 96)
        pred_e = np.concatenate([np.zeros((t, 3)), pred_e], 1)
        true_e = np.concatenate([np.zeros((t, 3)), true_e], 1)
        pred_e[:, :6] = 0.0
        true_e[:, :6] = 0.0
        use = np.std(true_e, axis=0) > 1e-4
        out.append(true_e[:, use] - pred_e[:, use])
    return out


def euler_error(
    predicted: np.ndarray, truth: np.ndarray, horizons_ms: tuple[int, ...] = HORIZONS_MS
) -> dict[str, float]:
    """srnn8's mean Euler-angle error at each horizon.

    Args:
        predicted, truth: (N, T, 99) expmap frames (unnormalised).
    """
    return euler_error_and_wraps(predicted, truth, horizons_ms)[0]


def euler_error_wrapped(
    predicted: np.ndarray, truth: np.ndarray, horizons_ms: tuple[int, ...] = HORIZONS_MS
) -> dict[str, float]:
    """srnn8's Euler-angle error with each angle difference wrapped to [-pi, pi].

    Not the protocol (which compares the angles as they are, see :func:`euler_wraps`): a
    diagnostic for A/B comparisons, where one window on either side of +-pi moves an
    8-window cell by about 0.8 rad.
    """
    differences = _euler_differences(predicted, truth)
    wrapped = [np.angle(np.exp(1j * d)) for d in differences]
    per_window = np.stack([np.sqrt(np.sum(d**2, axis=1)) for d in wrapped])
    return _at_horizons(per_window.mean(0), horizons_ms)


def euler_wraps(
    predicted: np.ndarray, truth: np.ndarray, horizons_ms: tuple[int, ...] = HORIZONS_MS
) -> dict[str, int]:
    """Windows whose srnn8 error at each horizon includes an angle off by more than pi.

    The protocol compares Euler angles without unwrapping them, so a prediction a little
    to one side of +-pi, where the true angle is a little to the other, scores nearly
    2 pi; one such window lifts an 8-window cell by ~0.8 rad. These counts say which
    cells that happened to (the error itself stays the protocol's).

    Args:
        predicted, truth: (N, T, 99) expmap frames (unnormalised).
    """
    return euler_error_and_wraps(predicted, truth, horizons_ms)[1]


def euler_error_and_wraps(
    predicted: np.ndarray, truth: np.ndarray, horizons_ms: tuple[int, ...] = HORIZONS_MS
) -> tuple[dict[str, float], dict[str, int]]:
    """:func:`euler_error` and :func:`euler_wraps` from one conversion to Euler angles."""
    differences = _euler_differences(predicted, truth)
    per_window = np.stack([np.sqrt(np.sum(d**2, axis=1)) for d in differences])
    wrapped = np.stack([(np.abs(d) > np.pi).any(axis=1) for d in differences])
    frames = horizon_frames(horizons_ms)
    wraps = {str(ms): int(wrapped[:, f].sum()) for ms, f in zip(horizons_ms, frames, strict=True)}
    return _at_horizons(per_window.mean(0), horizons_ms), wraps


def mpjpe(
    predicted: np.ndarray,
    truth: np.ndarray,
    joints: list[int] | tuple[int, ...],
    horizons_ms: tuple[int, ...] = HORIZONS_MS,
) -> dict[str, float]:
    """Mean per-joint position error (mm) over ``joints`` at each horizon.

    Args:
        predicted, truth: (N, T, J, 3) positions in mm.
        joints: indices into J that are scored.
    """
    idx = list(joints)
    err = np.linalg.norm(predicted[:, :, idx] - truth[:, :, idx], axis=-1)  # (N, T, J')
    return _at_horizons(err.mean(axis=(0, 2)), horizons_ms)


def mpjpe_literature(
    predicted: np.ndarray, truth: np.ndarray, horizons_ms: tuple[int, ...] = HORIZONS_MS
) -> dict[str, float]:
    """dense256 aggregated as the HisRepItself / siMLPe public test code.

    Args:
        predicted, truth: (N, T, 32, 3) positions in mm.
    """
    pred = predicted.copy()
    for dst, src in LITERATURE_COPIES.items():
        pred[:, :, dst] = pred[:, :, src]
    pred[:, :, list(LITERATURE_FROM_GT)] = truth[:, :, list(LITERATURE_FROM_GT)]
    return mpjpe(pred, truth, range(32), horizons_ms)


def bone_length_difference(
    predicted: np.ndarray,
    truth: np.ndarray,
    layout: str,
    horizons_ms: tuple[int, ...] = HORIZONS_MS,
) -> dict[str, float]:
    """Mean absolute bone-length difference (mm) of the forecast from the truth at each horizon.

    Args:
        predicted, truth: (N, T, J, 3) positions in mm of ``layout``'s joints.
        layout: whose bones are measured (``forecaster.data.skeleton.layout_edges``).

    Returns:
        ``{horizon_ms: mm}``, the mean over windows and bones at that frame.
    """
    diff = np.abs(layout_bone_lengths(predicted, layout) - layout_bone_lengths(truth, layout))
    return _at_horizons(diff.mean(axis=(0, 2)), horizons_ms)


def average(results: dict[str, dict[str, float]]) -> dict[str, float]:
    """Mean over actions of each horizon."""
    if not results:
        return {}
    keys = next(iter(results.values())).keys()
    return {k: float(np.mean([r[k] for r in results.values()])) for k in keys}
