"""Recorded streams on disk: what ``forecaster replay`` reads and ``forecaster record`` writes.

Frame recordings (replayable), one stream a file, positions in mm:

- ``.npz`` (numpy, no pickle): ``kind`` = ``"frames"``, ``layout`` (e.g. ``"h36m17"``),
  ``units`` = ``"mm"``, ``t`` (T,) float64 capture times in seconds, ``joints``
  (T, J, 3) float32 in the layout's joint order.
- ``.csv``: a header line ``t,<joint>_x,<joint>_y,<joint>_z,...`` naming the layout's
  joints in order (``forecaster.skeleton.layout_joint_names``; the names identify the
  layout), then one line a frame: capture time in seconds, then J x 3 positions.
- Human3.6M expmap text (``.txt``, ``.txt.gz``; 99 values a line at 50 Hz): every second
  frame, converted by forward kinematics to root-relative positions of the layout.

Prediction recordings (``record --kind pred``) are for analysis, not replay:
``.npz`` with ``kind`` = ``"predictions"``, ``seq``, ``input_seq``, ``t_capture``,
``t_receive``, ``t_publish`` (N,), ``rate_hz``, ``controls`` (N,) JSON strings and
``joints`` (N, horizon, J, 3); or ``.csv`` with ``seq,input_seq,t_capture,step`` and the
joint columns, one line per predicted frame.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.wire import UNITS, Prediction

H36M_RATE_HZ = 50.0  # the expmap release's recording rate; replay keeps every second frame
FRAMES, PREDICTIONS = "frames", "predictions"
_PREDICTION_COLUMNS = ("seq", "input_seq", "t_capture", "step")
SUFFIXES = (".npz", ".csv", ".txt", ".txt.gz")


@dataclass(frozen=True)
class Recording:
    """The frames of one stream.

    Attributes:
        t: (T,) float64 capture times in seconds, strictly increasing.
        joints: (T, J, 3) float32 positions in mm.
        layout: skeleton layout of ``joints``.
    """

    t: np.ndarray
    joints: np.ndarray
    layout: str


def _columns(layout: str) -> list[str]:
    from forecaster.skeleton import layout_joint_names

    return [f"{name}_{axis}" for name in layout_joint_names(layout) for axis in "xyz"]


def _suffix(path: Path) -> str:
    name = path.name.lower()
    for suffix in SUFFIXES:
        if name.endswith(suffix):
            return suffix
    raise ForecasterError(f"{path}: unsupported file type; use one of: {', '.join(SUFFIXES)}")


def load_frames(path: str | Path, layout: str) -> Recording:
    """Read a frame recording or a Human3.6M sequence.

    Args:
        path: ``.npz``, ``.csv``, ``.txt`` or ``.txt.gz``.
        layout: the layout to convert Human3.6M sequences to; recordings must match it.

    Raises:
        ForecasterError: naming the file and what is wrong with it.
    """
    path = Path(path)
    suffix = _suffix(path)
    if suffix in (".txt", ".txt.gz"):
        recording = _load_h36m(path, layout)
    elif suffix == ".npz":
        recording = _load_npz(path)
    else:
        recording = _load_csv(path)
    if recording.layout != layout:
        raise ForecasterError(f"{path}: layout {recording.layout!r}, expected {layout!r}")
    if len(recording.t) < 1 or np.any(np.diff(recording.t) <= 0):
        raise ForecasterError(f"{path}: needs frames with strictly increasing times")
    if not np.isfinite(recording.joints).all():
        raise ForecasterError(f"{path}: NaN or infinite positions")
    return recording


def _load_h36m(path: Path, layout: str) -> Recording:
    from forecaster.features import to_features
    from forecaster.h36m import downsample, read_sequence

    expmap = downsample(read_sequence(path))
    joints = to_features(expmap, "xyz", layout).reshape(len(expmap), -1, 3).astype(np.float32)
    t = np.arange(len(expmap), dtype=np.float64) * (2.0 / H36M_RATE_HZ)
    return Recording(t, joints, layout)


def _load_npz(path: Path) -> Recording:
    try:
        with np.load(path, allow_pickle=False) as data:
            kind = str(data["kind"])
            if kind != FRAMES:
                raise ForecasterError(f"{path}: a {kind} recording; replay needs frames")
            if str(data["units"]) != UNITS:
                raise ForecasterError(f"{path}: units must be {UNITS!r}")
            t = np.asarray(data["t"], dtype=np.float64)
            joints = np.asarray(data["joints"], dtype=np.float32)
            layout = str(data["layout"])
    except (OSError, ValueError, KeyError) as error:
        raise ForecasterError(f"{path}: not a frame recording: {error}") from None
    if joints.ndim != 3 or joints.shape[2] != 3 or t.shape != joints.shape[:1]:
        raise ForecasterError(f"{path}: joints must be (T, J, 3) with t (T,)")
    return Recording(t, joints, layout)


def _layout_of(path: Path, header: list[str]) -> str:
    from forecaster.skeleton import LAYOUTS

    if header[: len(_PREDICTION_COLUMNS)] == list(_PREDICTION_COLUMNS):
        raise ForecasterError(f"{path}: a predictions recording; replay needs frames")
    for layout in LAYOUTS:
        if header == ["t", *_columns(layout)]:
            return layout
    raise ForecasterError(
        f"{path}: header must be 't' then <joint>_x,_y,_z of a layout ({', '.join(LAYOUTS)})"
    )


def _load_csv(path: Path) -> Recording:
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as error:
        raise ForecasterError(f"{path}: cannot read: {error}") from None
    if not rows:
        raise ForecasterError(f"{path}: empty file")
    layout = _layout_of(path, rows[0])
    try:
        values = np.array(rows[1:], dtype=np.float64)
    except ValueError:
        raise ForecasterError(f"{path}: every line needs {len(rows[0])} numbers") from None
    if values.ndim != 2 or values.shape[1] != len(rows[0]):
        raise ForecasterError(f"{path}: every line needs {len(rows[0])} numbers")
    joints = values[:, 1:].reshape(len(values), -1, 3).astype(np.float32)
    return Recording(values[:, 0].copy(), joints, layout)


def save_frames(path: str | Path, recording: Recording) -> None:
    """Write a frame recording as ``.npz`` or ``.csv`` (see the module docstring)."""
    path = Path(path)
    suffix = _suffix(path)
    if suffix == ".npz":
        np.savez(
            path,
            kind=FRAMES,
            layout=recording.layout,
            units=UNITS,
            t=recording.t,
            joints=recording.joints.astype(np.float32),
        )
    elif suffix == ".csv":
        flat = recording.joints.reshape(len(recording.t), -1)
        rows = (
            [repr(float(t)), *(f"{v:.9g}" for v in row)]
            for t, row in zip(recording.t, flat, strict=True)
        )
        _write_csv(path, ["t", *_columns(recording.layout)], rows)
    else:
        raise ForecasterError(f"{path}: frame recordings are .npz or .csv")


def save_predictions(path: str | Path, predictions: Sequence[Prediction]) -> None:
    """Write received predictions of one stream as ``.npz`` or ``.csv``."""
    path = Path(path)
    suffix = _suffix(path)
    first = predictions[0]
    if suffix == ".npz":
        keys = ("seq", "input_seq", "t_capture", "t_receive", "t_publish")
        columns = {key: np.array([getattr(p, key) for p in predictions]) for key in keys}
        np.savez(
            path,
            kind=PREDICTIONS,
            layout=first.layout,
            units=UNITS,
            rate_hz=first.rate_hz,
            controls=np.array([json.dumps(p.controls, sort_keys=True) for p in predictions]),
            joints=np.stack([p.joints for p in predictions]),
            **columns,
        )
    elif suffix == ".csv":
        rows = (
            [str(p.seq), str(p.input_seq), repr(p.t_capture), str(step), *(f"{v:.9g}" for v in row)]
            for p in predictions
            for step, row in enumerate(p.joints.reshape(p.horizon, -1))
        )
        _write_csv(path, [*_PREDICTION_COLUMNS, *_columns(first.layout)], rows)
    else:
        raise ForecasterError(f"{path}: prediction recordings are .npz or .csv")


def _write_csv(path: Path, header: list[str], rows: Iterable[list[str]]) -> None:
    try:
        with path.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow(header)
            writer.writerows(rows)
    except OSError as error:
        raise ForecasterError(f"cannot write {path}: {error}") from None
