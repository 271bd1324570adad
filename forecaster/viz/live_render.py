"""Render one prediction stream as it arrives: ``forecaster listen --render`` and the demo.

Every echoed input frame (``frame.<stream>``, see ``docs/protocol.md``) becomes one video
frame: that observed pose, solid, under the newest forecast received so far as ghosts
that fade and turn from amber (+0.2 s) to purple (+1.0 s) with lead time (its overridden
chains in green), with the stream, the seconds since its first frame, the model, the
active controls and the latency written top-left, an optional caption (the demo's control
steps) and a legend underneath giving each ghost's lead time. Predictions only update what
is shown. The drawing is :mod:`forecaster.viz.render`'s.

Live (``keep_up=True``) a renderer slower than the stream would fall ever further behind;
instead it leaves out the frames that arrive while it is still busy (they come in a burst,
less than half a frame period after the last one written) and counts them.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from forecaster.data import skeleton
from forecaster.net.wire import Frame, Message, Prediction
from forecaster.viz import render
from forecaster.viz.video import VideoWriter

LEGEND_SCALE = 0.45
GHOST_COUNT = 4  # forecast frames drawn as ghosts
CAPTION_COLOR: render.Color = (80, 220, 255)  # yellow, apart from every pose colour


def describe_controls(controls: Mapping[str, Any]) -> dict[str, str]:
    """The controls of a prediction header as overlay lines (``key: value``)."""
    action = controls.get("action")
    overrides = dict(controls.get("overrides") or {})
    if action is None and not overrides:
        return {"controls": "none (follows the observed motion)"}
    lines: dict[str, str] = {}
    if action is not None:
        lines["action"] = f"{action} ({controls.get('transition_frames', 0)}-frame transition)"
    for chain, chain_action in sorted(overrides.items()):
        lines[f"override {chain}"] = str(chain_action)
    return lines


def _legend(image: np.ndarray, prediction: Prediction | None) -> None:
    items = [("observed", render.OBSERVED)]
    if prediction is not None:
        shown = render.ghost_indices(prediction.horizon, "fade", GHOST_COUNT)
        ghosts = [  # nearest first, as one reads the lead times
            (f"+{(step + 1) / prediction.rate_hz:.1f} s", render.ghost_color(rank, len(shown)))
            for rank, step in reversed(list(enumerate(shown)))
        ]
        items += [(f"forecast {ghosts[0][0]}", ghosts[0][1]), *ghosts[1:]]
        items.append(("overridden chain", render.HIGHLIGHT))
    x, y = 10, image.shape[0] - 12
    for label, color in items:
        cv2.line(image, (x, y - 4), (x + 20, y - 4), color, 3, cv2.LINE_AA)
        cv2.putText(image, label, (x + 26, y), cv2.FONT_HERSHEY_SIMPLEX, LEGEND_SCALE,
                    (225, 225, 225), 1, cv2.LINE_AA)  # fmt: skip
        x += 26 + cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, LEGEND_SCALE, 1)[0][0] + 18


def _draw_chain(
    image: np.ndarray, joints: np.ndarray, layout: str, camera: render.Camera, chain: str
) -> None:
    """The bones of one chain of (J, 3) ``joints``, in the highlight colour."""
    owner = render.joint_chains(layout)
    pixels = np.round(camera.project(joints)).astype(np.int32)
    for parent, child in skeleton.layout_edges(layout):
        if owner[child] == chain:
            a, b = tuple(int(v) for v in pixels[parent]), tuple(int(v) for v in pixels[child])
            cv2.line(image, a, b, render.HIGHLIGHT, 2, cv2.LINE_AA)


class StreamRenderer:
    """Turns one stream's messages into video frames, as they arrive. Not thread-safe.

    Args:
        out_path: the ``.mp4`` to write, or None to only compose images.
        layout: the stream's skeleton layout.
        stream: the stream to show; by default the first one heard.
        camera: the view; by default one fitted to the space a body can reach.
        fps: the video's frame rate (the stream's input rate, 25 Hz for Human3.6M).
        keep_up: leave out frames rather than fall behind a live stream (see above).
    """

    def __init__(
        self,
        out_path: str | Path | None,
        layout: str = "h36m17",
        stream: str | None = None,
        camera: render.Camera | None = None,
        fps: float = 25.0,
        keep_up: bool = False,
    ) -> None:
        self.layout = layout
        self.stream = stream
        self.camera = camera or render.Camera(640, 480).fit_body()
        self._video = None if out_path is None else VideoWriter(out_path, fps)
        self._prediction: Prediction | None = None
        self._latency_ms: float | None = None
        self.last_image: np.ndarray | None = None
        self.left_out = 0  # frames not drawn to keep up
        self._min_gap_s = 0.5 / fps if keep_up else 0.0
        self._last_written = -float("inf")
        self._t0: float | None = None  # arrival of the first frame shown

    @property
    def path(self) -> Path | None:
        """The video written (``.avi`` after a codec fallback), or None."""
        return None if self._video is None else self._video.path

    @property
    def frames_written(self) -> int:
        """Video frames written so far."""
        return 0 if self._video is None else self._video.frames_written

    def feed(self, message: Message, arrival: float, caption: str = "") -> np.ndarray | None:
        """Take one message (with its arrival time, ``time.time()``).

        Args:
            caption: a line to print above the legend of this frame (e.g. the last control
                step and when it was sent); none when empty.

        Returns:
            The (H, W, 3) uint8 BGR image of a new video frame when ``message`` is an
            observed frame of the stream shown; None otherwise.
        """
        if not isinstance(message, Frame | Prediction) or message.layout != self.layout:
            return None
        if self.stream is None:
            self.stream = message.stream
        if message.stream != self.stream:
            return None
        if isinstance(message, Prediction):
            self._prediction = message
            self._latency_ms = (arrival - message.t_capture) * 1e3
            return None
        if time.monotonic() - self._last_written < self._min_gap_s:
            self.left_out += 1
            return None
        if self._t0 is None:
            self._t0 = arrival
        image = self.compose(message, arrival - self._t0, caption)
        if self._video is not None:
            self._video.write(image)
        self.last_image = image
        self._last_written = time.monotonic()
        return image

    def compose(self, frame: Frame, time_s: float | None = None, caption: str = "") -> np.ndarray:
        """The image for one observed frame, with the newest forecast.

        Args:
            time_s: seconds since the stream's first frame, printed top-left.
            caption: a line printed above the legend; none when empty.
        """
        pred = self._prediction
        controls: dict[str, str] = {}
        highlight: dict[str, render.Color] = {}
        if pred is not None:
            controls = {"model": pred.model, **describe_controls(pred.controls)}
            highlight = {chain: render.HIGHLIGHT for chain in pred.controls.get("overrides", {})}
        overlay = render.Overlay(frame.stream, controls, self._latency_ms, time_s=time_s)
        joints = None if pred is None else pred.joints
        image = render.compose_frame(
            self.camera,
            self.layout,
            frame.joints,
            joints,
            overlay,
            ghost_count=GHOST_COUNT,
            highlight=highlight,
        )
        if pred is not None:
            for chain in highlight:  # on top: the observed pose would hide it
                _draw_chain(image, pred.joints[-1], self.layout, self.camera, chain)
        if caption:
            at = (10, image.shape[0] - 40)
            cv2.putText(image, caption, at, cv2.FONT_HERSHEY_SIMPLEX, 0.65, CAPTION_COLOR, 2,
                        cv2.LINE_AA)  # fmt: skip
        _legend(image, pred)
        return image

    def close(self) -> None:
        """Finish the video; safe to call twice."""
        if self._video is not None:
            self._video.close()

    def __enter__(self) -> StreamRenderer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
