"""What ``forecaster render`` draws beyond :mod:`forecaster.viz.render`: forecasts on their own
and the windows of ``forecaster evaluate --save-predictions`` files.

Saved srnn8 predictions are expmap (``<action>``: (8, 25, 99), with ``<action>__index``,
the first predicted frame at 25 Hz, and ``<action>__subaction``); forward kinematics (global
rotation and translation removed) turns them into positions of any layout.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from forecaster.data.features import to_features
from forecaster.data.h36m import check_action, downsample, read_sequence, sequence_path
from forecaster.data.skeleton import LAYOUTS, layout_size
from forecaster.errors import ForecasterError
from forecaster.viz import render
from forecaster.viz.live_render import describe_controls

FRAME_MS = 40
TRUTH: render.Color = (150, 150, 150)  # grey: the real future, under the forecast


def infer_layout(n_joints: int) -> str:
    """The layout with ``n_joints`` joints."""
    for name in LAYOUTS:
        if layout_size(name) == n_joints:
            return name
    raise ForecasterError(f"no layout has {n_joints} joints ({', '.join(LAYOUTS)})")


def _text(image: np.ndarray, lines: Sequence[str]) -> None:
    for row, line in enumerate(lines):
        at = (10, 22 + 20 * row)
        for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            cv2.putText(image, line, (at[0] + dx, at[1] + dy), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                        (0, 0, 0), 1, cv2.LINE_AA)  # fmt: skip
        cv2.putText(image, line, at, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (235, 235, 235), 1,
                    cv2.LINE_AA)  # fmt: skip


def forecast_frame(
    camera: render.Camera,
    layout: str,
    forecast: np.ndarray,
    observed: np.ndarray | None,
    controls: Mapping[str, Any],
    label: str,
) -> np.ndarray:
    """One video frame of a recorded prediction.

    Args:
        forecast: (H, J, 3) mm, drawn as fading ghosts.
        observed: (J, 3) the pose it answered, drawn solid; None draws the forecast's first
            frame solid (in the forecast's colour) instead.
        controls: the prediction's controls (wire form; may be empty).
        label: the first overlay line, after ``prediction:``.

    Returns:
        (camera.height, camera.width, 3) uint8 BGR.
    """
    highlight = {chain: render.HIGHLIGHT for chain in controls.get("overrides", {})}
    lines = {"prediction": label, **(describe_controls(controls) if controls else {})}
    if observed is not None:
        overlay = render.Overlay(controls=lines)
        return render.compose_frame(camera, layout, observed, forecast, overlay,
                                    highlight=highlight)  # fmt: skip
    image = np.full((camera.height, camera.width, 3), render.DARK, np.uint8)
    shown = render.ghost_indices(len(forecast), "fade", 4)
    for rank, step in enumerate(shown):
        opacity = 0.25 + 0.45 * (rank + 1) / len(shown)
        render.draw_pose(image, forecast[step], layout, camera, render.PREDICTED, 2, highlight,
                         opacity)  # fmt: skip
    render.draw_pose(image, forecast[0], layout, camera, render.PREDICTED, 3, highlight)
    lines["solid"] = "the forecast's first frame (no --frames given)"
    _text(image, [f"{key}: {value}" for key, value in lines.items()])
    return image


@dataclass(frozen=True)
class Window:
    """One evaluation window: what was observed, what was predicted, what really came.

    Attributes:
        observed: (T_obs, J, 3) mm; empty without the data.
        predicted: (H, J, 3) mm.
        truth: (H, J, 3) mm, or None without the data.
    """

    title: str
    observed: np.ndarray
    predicted: np.ndarray
    truth: np.ndarray | None

    def frames(self, camera: render.Camera, layout: str) -> Iterator[np.ndarray]:
        """Video frames: the observed frames in blue, then the forecast over the truth."""
        n_obs = len(self.observed)
        for k, pose in enumerate(self.observed):
            image = np.full((camera.height, camera.width, 3), render.DARK, np.uint8)
            render.draw_pose(image, pose, layout, camera, render.OBSERVED, 3)
            _text(image, [self.title, f"observed {(k + 1 - n_obs) * FRAME_MS:+d} ms"])
            yield image
        for k, pose in enumerate(self.predicted):
            image = np.full((camera.height, camera.width, 3), render.DARK, np.uint8)
            if self.truth is not None:
                render.draw_pose(image, self.truth[k], layout, camera, TRUTH, 2, alpha=0.7)
            render.draw_pose(image, pose, layout, camera, render.PREDICTED, 3)
            note = ["grey: the real future"] if self.truth is not None else []
            _text(image, [self.title, f"predicted {(k + 1) * FRAME_MS:+d} ms", *note])
            yield image


def _positions(expmap: np.ndarray, layout: str) -> np.ndarray:
    """(T, 99) -> (T, J, 3) mm."""
    if expmap.shape[-1] != 99:
        raise ForecasterError(f"saved predictions must be expmap (99 values), got {expmap.shape}")
    return to_features(expmap, "xyz", layout).reshape(len(expmap), -1, 3)


def evaluation_windows(
    path: str | Path,
    layout: str,
    actions: Sequence[str] | None,
    window: int,
    data_dir: str | Path | None,
    subject: str,
    n_observed: int,
) -> list[Window]:
    """Window ``window`` of each action in a ``--save-predictions`` file.

    Args:
        actions: the actions to show (default: every one in the file).
        data_dir, subject: the Human3.6M release and the subject evaluated, for the
            observed frames and the real future; None for the predictions alone.
        n_observed: observed frames to show before each forecast.
    """
    with np.load(path, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    present = [key for key in arrays if f"{key}__index" in arrays]
    for action in actions or []:
        if action not in present:
            check_action(action)
            raise ForecasterError(f"{path}: no predictions for {action}; it has {present}")
    out = []
    for action in actions or present:
        predictions = arrays[action]
        if not 0 <= window < len(predictions):
            raise ForecasterError(f"--window {window}: {action} has {len(predictions)} windows")
        first = int(arrays[f"{action}__index"][window])
        sub = int(arrays[f"{action}__subaction"][window])
        predicted = _positions(predictions[window], layout)
        observed = np.zeros((0, *predicted.shape[1:]))
        truth = None
        where = f"{subject} " if data_dir else ""
        title = f"{where}{action}_{sub}, window {window}, first predicted frame {first}"
        if data_dir:
            source = sequence_path(Path(data_dir), subject, action, sub)
            if source is None:
                raise ForecasterError(f"no {subject}/{action}_{sub} under {data_dir}")
            frames = downsample(read_sequence(source))
            observed = _positions(frames[max(0, first - n_observed) : first], layout)
            truth = _positions(frames[first : first + len(predicted)], layout)
        out.append(Window(title, observed, predicted, truth))
    return out
