"""MP4 writing for the renderer: one small class around ``cv2.VideoWriter``."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np

from forecaster.errors import ForecasterError


class VideoWriter:
    """Writes BGR frames to an MP4 (``mp4v``), or to an MJPG ``.avi`` where mp4v cannot open.

    The size is taken from the first frame; later frames must match it. Use it with
    ``with`` or call :meth:`close`. Not thread-safe: one writer, one thread.

    Attributes:
        path: the file actually written (``.avi`` after a fallback; known after the first frame).
        frames_written: how many frames were written so far.
    """

    def __init__(self, path: str | Path, fps: float = 25.0) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self.frames_written = 0
        self._writer: cv2.VideoWriter | None = None
        self._size: tuple[int, int] | None = None

    def _open(self, size: tuple[int, int]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, size)
        if not writer.isOpened():
            fallback = self.path.with_suffix(".avi")
            message = f"mp4v cannot open {self.path}; writing MJPG to {fallback} instead"
            warnings.warn(message, RuntimeWarning, stacklevel=3)
            writer = cv2.VideoWriter(str(fallback), cv2.VideoWriter_fourcc(*"MJPG"), self.fps, size)
            if not writer.isOpened():
                raise ForecasterError(f"cannot open a video writer for {self.path} or {fallback}")
            self.path = fallback
        self._writer, self._size = writer, size

    def write(self, frame: np.ndarray) -> None:
        """Append one (H, W, 3) uint8 BGR frame."""
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise ForecasterError(f"video frames must be (H, W, 3) uint8, got {frame.shape}")
        size = (frame.shape[1], frame.shape[0])
        if self._writer is None:
            self._open(size)
        elif size != self._size:
            raise ForecasterError(f"frame size {size} differs from the video's {self._size}")
        assert self._writer is not None
        self._writer.write(np.ascontiguousarray(frame))
        self.frames_written += 1

    def close(self) -> None:
        """Finish the file; safe to call twice."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
