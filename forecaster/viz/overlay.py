"""The skeleton and the forecast drawn over the camera's own frames: ``estimate --render``.

A pose estimator's 3D joints (mm, y up, x to the image's right: ``docs/estimator.md``)
are put onto the image by a weak-perspective fit per frame: the scale and shift that
best carry the joints' (x, y) onto the pixels where the estimator saw them (least squares
over the joints it saw). That view, a :class:`forecaster.viz.render.Camera` looking
straight on, then draws the published pose and the newest forecast with
:func:`forecaster.viz.render.compose_frame` over the frame, so the two share one view.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from forecaster.net.wire import Prediction
from forecaster.viz import render
from forecaster.viz.video import VideoWriter

MIN_FIT_JOINTS = 3


def fit_image_camera(
    joints: np.ndarray, pixels: np.ndarray, size: tuple[int, int], weights: np.ndarray | None = None
) -> render.Camera | None:
    """The straight-on view that puts ``joints`` (J, 3) mm nearest to ``pixels`` (J, 2).

    Args:
        size: the image's (width, height).
        weights: (J,) which joints count (e.g. 1 where visible, 0 elsewhere); all by default.

    Returns:
        The camera, or None where fewer than 3 joints count or the fit is degenerate.
    """
    width, height = size
    use = np.ones(len(joints), bool) if weights is None else np.asarray(weights) > 0
    if use.sum() < MIN_FIT_JOINTS:
        use = np.ones(len(joints), bool)
    xy, uv = np.asarray(joints, np.float64)[use, :2], np.asarray(pixels, np.float64)[use]
    # u = s x + a, v = -s y + b: one scale, two shifts
    ones, zeros = np.ones(len(xy)), np.zeros(len(xy))
    design = np.concatenate(
        [np.stack([xy[:, 0], ones, zeros], 1), np.stack([-xy[:, 1], zeros, ones], 1)]
    )
    (scale, a, b), *_ = np.linalg.lstsq(design, np.concatenate([uv[:, 0], uv[:, 1]]), rcond=None)
    if not np.isfinite(scale) or scale <= 0:
        return None
    center = ((width / 2 - a) / scale, (b - height / 2) / scale)
    return render.Camera(
        width, height, 0.0, 0.0, float(scale), (float(center[0]), float(center[1]))
    )


class OverlayRenderer:
    """Writes the frames of one stream, each with its pose and the newest forecast.

    Args:
        out_path: the ``.mp4`` to write.
        fps: the video's frame rate (the source's).
        layout: the skeleton layout of the poses.
        stream: the stream id printed top-left.
    """

    def __init__(self, out_path: str | Path, fps: float, layout: str, stream: str) -> None:
        self._video = VideoWriter(out_path, fps)
        self.layout, self.stream = layout, stream
        self._size: tuple[int, int] | None = None

    @property
    def path(self) -> Path:
        """The video written (``.avi`` after a codec fallback)."""
        return self._video.path

    @property
    def frames_written(self) -> int:
        return self._video.frames_written

    def add(
        self,
        image: np.ndarray,
        index: int,
        joints: np.ndarray | None = None,
        pixels: np.ndarray | None = None,
        weights: np.ndarray | None = None,
        prediction: Prediction | None = None,
        latency_ms: float | None = None,
    ) -> np.ndarray:
        """Draw and write one frame; returns the image written.

        Args:
            image: (H, W, 3) uint8 BGR camera frame.
            index: the frame's number, printed.
            joints: (J, 3) mm, the pose published for it (None: no person).
            pixels: (J, 2) where the estimator saw those joints in ``image``.
            weights: (J,) which joints to fit the view to (see :func:`fit_image_camera`).
            prediction: the newest forecast of the stream, drawn as fading ghosts.
            latency_ms: capture-to-arrival time of that forecast, printed.
        """
        if self._size is None:
            self._size = (image.shape[1], image.shape[0])
        if (image.shape[1], image.shape[0]) != self._size:  # an image folder of mixed sizes
            sx, sy = self._size[0] / image.shape[1], self._size[1] / image.shape[0]
            image = cv2.resize(image, self._size, interpolation=cv2.INTER_AREA)
            pixels = None if pixels is None else np.asarray(pixels) * (sx, sy)
        controls = {} if prediction is None else {"model": prediction.model}
        overlay = render.Overlay(self.stream, controls, latency_ms, index)
        camera = None
        if joints is not None and pixels is not None:
            camera = fit_image_camera(joints, pixels, self._size, weights)
        if camera is None:
            camera = render.Camera(*self._size)
            frame = render.compose_frame(camera, self.layout, None, None, overlay, canvas=image)
        else:
            forecast = None if prediction is None else prediction.joints
            frame = render.compose_frame(
                camera, self.layout, joints, forecast, overlay, canvas=image
            )
        self._video.write(frame)
        return frame

    def close(self) -> None:
        """Finish the video; safe to call twice."""
        self._video.close()

    def __enter__(self) -> OverlayRenderer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
