"""Recorded streams on disk: what ``forecaster replay`` reads and ``forecaster record`` writes.

Frame recordings (replayable), one stream a file, positions in mm:

- ``.npz`` (numpy, no pickle): ``kind`` = ``"frames"``, ``layout`` (e.g. ``"h36m17"``),
  ``units`` = ``"mm"``, ``t`` (T,) float64 capture times in seconds, ``joints``
  (T, J, 3) float32 in the layout's joint order.
- ``.csv``: a header line ``t,<joint>_x,<joint>_y,<joint>_z,...`` naming the layout's
  joints in order (``forecaster.data.skeleton.layout_joint_names``; the names identify the
  layout), then one line a frame: capture time in seconds, then J x 3 positions.
- Human3.6M expmap text (``.txt``, ``.txt.gz``; 99 values a line at 50 Hz): every second
  frame, converted by forward kinematics to root-relative positions of the layout.

Prediction recordings (``record --kind pred``) are for analysis, not replay:
``.npz`` with ``kind`` = ``"predictions"``, ``seq``, ``input_seq``, ``t_capture``,
``t_receive``, ``t_publish`` (N,), ``rate_hz``, ``controls`` (N,) JSON strings and
``joints`` (N, horizon, J, 3); or ``.csv`` with ``seq,input_seq,t_capture,step`` and the
joint columns, one line per predicted frame. :func:`load_predictions` reads either back.
"""

from __future__ import annotations

import csv
import json
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from forecaster.data.skeleton import POSITION_UNITS as UNITS
from forecaster.errors import ForecasterError

H36M_RATE_HZ = 50.0  # the expmap release's recording rate; replay keeps every second frame
FRAMES, PREDICTIONS = "frames", "predictions"
_PREDICTION_COLUMNS = ("seq", "input_seq", "t_capture", "step")
SUFFIXES = (".npz", ".csv", ".txt", ".txt.gz")


class ReceivedPrediction(Protocol):
    """What a prediction recording keeps of each message (``forecaster.net.wire.Prediction``)."""

    seq: int
    input_seq: int
    t_capture: float
    t_receive: float
    t_publish: float
    layout: str
    rate_hz: float
    horizon: int
    controls: dict
    joints: np.ndarray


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


@dataclass(frozen=True)
class PredictionRecording:
    """The predictions of one stream, as ``forecaster record --kind pred`` wrote them.

    Attributes:
        seq, input_seq: (N,) int64 prediction and answered-frame sequence numbers.
        t_capture: (N,) float64 capture times of the answered frames, s.
        joints: (N, H, J, 3) float32 forecasts in mm; frame ``i`` of prediction ``n`` is
            at ``t_capture[n] + (i + 1) / rate_hz``.
        layout: skeleton layout of ``joints``.
        rate_hz: the forecast's frame rate (CSV files do not carry it: 25).
        controls: N dicts, the controls of each prediction (empty for CSV files).
        t_publish: (N,) float64 times the service published each prediction, s (None for
            CSV files and recordings without them).
    """

    seq: np.ndarray
    input_seq: np.ndarray
    t_capture: np.ndarray
    joints: np.ndarray
    layout: str
    rate_hz: float = 25.0
    controls: tuple[dict, ...] = ()
    t_publish: np.ndarray | None = None


def _columns(layout: str) -> list[str]:
    from forecaster.data.skeleton import layout_joint_names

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
    from forecaster.data.features import to_features
    from forecaster.data.h36m import downsample, read_sequence

    expmap = downsample(read_sequence(path))
    joints = to_features(expmap, "xyz", layout).reshape(len(expmap), -1, 3).astype(np.float32)
    t = np.arange(len(expmap), dtype=np.float64) * (2.0 / H36M_RATE_HZ)
    return Recording(t, joints, layout)


def _npz_problem(error: Exception) -> str:
    """What is wrong with an ``.npz``, in our words (numpy's would suggest allow_pickle)."""
    if isinstance(error, KeyError):
        return f"it has no {str(error.args[0]).split()[0]!r} array"
    if "allow_pickle" in str(error):  # numpy's hint to load it unsafely: never taken
        return "it holds pickled Python objects, which are never loaded (they could run code)"
    if isinstance(error, zipfile.BadZipFile):
        return "not a readable .npz (truncated or not a zip archive)"
    return str(error)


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
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
        raise ForecasterError(f"{path}: not a frame recording: {_npz_problem(error)}") from None
    if joints.ndim != 3 or joints.shape[2] != 3 or t.shape != joints.shape[:1]:
        raise ForecasterError(f"{path}: joints must be (T, J, 3) with t (T,)")
    return Recording(t, joints, layout)


def _layout_of(path: Path, header: list[str]) -> str:
    from forecaster.data.skeleton import LAYOUTS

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


def recording_kind(path: str | Path) -> str:
    """What an ``.npz`` recording holds: ``frames`` or ``predictions`` (its ``kind``).

    Raises:
        ForecasterError: naming the file and what is wrong with it.
    """
    path = Path(path)
    if _suffix(path) != ".npz":
        raise ForecasterError(f"{path}: only .npz recordings say what they hold")
    try:
        with np.load(path, allow_pickle=False) as data:
            return str(data["kind"])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
        raise ForecasterError(f"{path}: not a recording: {_npz_problem(error)}") from None


def load_predictions(path: str | Path) -> PredictionRecording:
    """Read a prediction recording (``.npz`` or ``.csv``, see the module docstring).

    Raises:
        ForecasterError: naming the file and what is wrong with it.
    """
    path = Path(path)
    suffix = _suffix(path)
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data["kind"]) != PREDICTIONS:
                    raise ForecasterError(f"{path}: a {data['kind']} recording, not predictions")
                out = PredictionRecording(
                    seq=np.asarray(data["seq"], dtype=np.int64),
                    input_seq=np.asarray(data["input_seq"], dtype=np.int64),
                    t_capture=np.asarray(data["t_capture"], dtype=np.float64),
                    joints=np.asarray(data["joints"], dtype=np.float32),
                    layout=str(data["layout"]),
                    rate_hz=float(data["rate_hz"]),
                    controls=tuple(json.loads(str(c)) for c in data["controls"]),
                    t_publish=(
                        np.asarray(data["t_publish"], dtype=np.float64)
                        if "t_publish" in data.files
                        else None
                    ),
                )
        except (OSError, ValueError, KeyError, zipfile.BadZipFile) as error:
            problem = _npz_problem(error)
            raise ForecasterError(f"{path}: not a prediction recording: {problem}") from None
    elif suffix == ".csv":
        out = _load_prediction_csv(path)
    else:
        raise ForecasterError(f"{path}: prediction recordings are .npz or .csv")
    if out.joints.ndim != 4 or out.joints.shape[-1] != 3 or len(out.seq) != len(out.joints):
        raise ForecasterError(f"{path}: joints must be (N, horizon, J, 3), one row per seq")
    return out


def _load_prediction_csv(path: Path) -> PredictionRecording:
    from forecaster.data.skeleton import LAYOUTS

    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as error:
        raise ForecasterError(f"{path}: cannot read: {error}") from None
    head = len(_PREDICTION_COLUMNS)
    if not rows or rows[0][:head] != list(_PREDICTION_COLUMNS):
        raise ForecasterError(f"{path}: header must start with {','.join(_PREDICTION_COLUMNS)}")
    layout = next((name for name in LAYOUTS if rows[0][head:] == _columns(name)), None)
    if layout is None:
        raise ForecasterError(f"{path}: the joint columns name no layout ({', '.join(LAYOUTS)})")
    try:
        values = np.array(rows[1:], dtype=np.float64).reshape(len(rows) - 1, len(rows[0]))
    except ValueError:
        raise ForecasterError(f"{path}: every line needs {len(rows[0])} numbers") from None
    horizon = int(values[:, 3].max()) + 1 if len(values) else 0
    steps = np.tile(np.arange(horizon), len(values) // max(horizon, 1))
    if not len(values) or len(steps) != len(values) or np.any(values[:, 3] != steps):
        raise ForecasterError(
            f"{path}: each prediction needs its steps 0..H-1 on consecutive lines"
        )
    joints = values[:, head:].reshape(len(values) // horizon, horizon, -1, 3).astype(np.float32)
    first = values[::horizon]
    return PredictionRecording(
        seq=first[:, 0].astype(np.int64),
        input_seq=first[:, 1].astype(np.int64),
        t_capture=first[:, 2].copy(),
        joints=joints,
        layout=layout,
    )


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


def save_predictions(path: str | Path, predictions: Sequence[ReceivedPrediction]) -> None:
    """Write received predictions of one stream (``forecaster.net.wire.Prediction``) as
    ``.npz`` or ``.csv``."""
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
