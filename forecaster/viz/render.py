"""Drawing skeletons with OpenCV: projection, poses, stream frames, videos and figure strips.

The one drawing module behind the demo, ``forecaster render``, ``forecaster listen --render``
and the README figures. Headless: it only draws into numpy images and writes files.

Poses are root-relative joint positions in mm in the convention of
:func:`forecaster.data.skeleton.forward_kinematics`: y up, the subject's left along +x, facing +z.
A :class:`Camera` is orthographic and fixed; fit it once to a whole sequence (or to the
space a body can reach, for live streams) so the figure fills the frame without jitter.
Colours are OpenCV BGR tuples.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from forecaster.data import skeleton
from forecaster.errors import ForecasterError
from forecaster.viz.video import VideoWriter

Color = tuple[int, int, int]

OBSERVED: Color = (190, 120, 30)  # blue
PREDICTED: Color = (170, 60, 150)  # purple
NEAR_GHOST: Color = (60, 200, 250)  # amber: the forecast's first ghost; later ones turn PREDICTED
TRANSITION: Color = (40, 40, 220)  # red
HIGHLIGHT: Color = (40, 165, 30)  # green: the controlled chain
PAPER: Color = (255, 255, 255)
DARK: Color = (28, 28, 28)
GHOSTS = ("fade", "last", "none")

_SHIFT = 4  # sub-pixel bits for cv2 drawing, so slow motion does not step pixel by pixel
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Camera:
    """A fixed orthographic view onto an image of ``width`` x ``height`` pixels.

    The figure is turned by ``azimuth_deg`` about the vertical axis (positive turns its right
    side towards the camera) and then tilted by ``elevation_deg`` (positive: seen from above).
    View coordinates ``center`` (mm) land on the image centre, ``scale`` px per mm.
    """

    width: int = 640
    height: int = 480
    azimuth_deg: float = 35.0
    elevation_deg: float = 10.0
    scale: float = 0.25
    center: tuple[float, float] = (0.0, 0.0)

    def rotation(self) -> np.ndarray:
        """(3, 3) world -> view rotation (row ``k`` is view axis ``k``: right, up, out)."""
        a, e = np.radians(self.azimuth_deg), np.radians(self.elevation_deg)
        turn = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        tilt = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
        return tilt @ turn

    def project(self, joints: np.ndarray) -> np.ndarray:
        """(..., 3) mm -> (..., 2) float64 image coordinates (x right, y down)."""
        view = np.asarray(joints, dtype=np.float64) @ self.rotation().T
        x = self.width / 2 + self.scale * (view[..., 0] - self.center[0])
        y = self.height / 2 - self.scale * (view[..., 1] - self.center[1])
        return np.stack([x, y], -1)

    def fit(self, points: np.ndarray, margin: float = 0.08) -> Camera:
        """This view with the scale and centre that hold every point, ``margin`` to spare.

        Args:
            points: (..., 3) mm, e.g. a whole (T, J, 3) sequence, so the fit is fixed over it.
            margin: the fraction of the width and height kept free on each side.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
            raise ForecasterError("cannot fit a camera to an empty or non-finite pose set")
        view = pts @ self.rotation()[:2].T  # (N, 2) right, up
        low, high = view.min(0), view.max(0)
        extent = np.maximum(high - low, 1.0)
        room = np.array([self.width, self.height]) * (1 - 2 * margin)
        center = (float(low[0] + high[0]) / 2, float(low[1] + high[1]) / 2)
        return dataclasses.replace(self, scale=float(np.min(room / extent)), center=center)

    def fit_body(self) -> Camera:
        """This view fitted to the space a root-relative body can reach (for live streams)."""
        angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        ring = np.stack([700 * np.cos(angle), np.zeros_like(angle), 700 * np.sin(angle)], -1)
        return self.fit(np.concatenate([ring + (0, -950, 0), ring + (0, 750, 0)]), margin=0.04)


@cache
def joint_chains(layout: str) -> tuple[str, ...]:
    """The chain name of each of a layout's joints, in layout order."""
    owner = {pos: name for name, members in skeleton.chains(layout).items() for pos in members}
    return tuple(owner[pos] for pos in range(skeleton.layout_size(layout)))


def _check_poses(poses: np.ndarray, layout: str, what: str, ndim: int) -> np.ndarray:
    arr = np.asarray(poses, dtype=np.float64)
    size = skeleton.layout_size(layout)
    if arr.ndim != ndim or arr.shape[-2:] != (size, 3):
        shape = "(" + "N, " * (ndim - 2) + f"{size}, 3)"
        raise ForecasterError(f"{what} must be {shape} for layout {layout}, got {arr.shape}")
    return arr


def draw_pose(
    image: np.ndarray,
    joints: np.ndarray,
    layout: str,
    camera: Camera,
    color: Color = OBSERVED,
    thickness: int = 2,
    highlight: Mapping[str, Color] | None = None,
    alpha: float = 1.0,
) -> np.ndarray:
    """Draw one skeleton's bones and joints into ``image`` in place, and return ``image``.

    Args:
        image: (H, W, 3) uint8 BGR, the size of ``camera``.
        joints: (J, 3) mm in the order of ``layout`` (``h36m17``, ``h36m22`` or ``h36m32``).
        color: BGR of the bones and joints not highlighted.
        thickness: line thickness in px; joints are dots of that radius.
        highlight: chain name -> BGR for chains drawn in their own colour (on top).
        alpha: opacity in (0, 1]; below 1 the pose is blended in, as a ghost.
    """
    joints = _check_poses(joints, layout, "joints", 2)
    highlight = dict(highlight or {})
    for name in highlight:
        skeleton.check_chain(name)
    canvas = image if alpha >= 1.0 else image.copy()
    pixels = np.round(camera.project(joints) * (1 << _SHIFT)).astype(np.int32)
    per_joint = joint_chains(layout)
    paint = [highlight.get(name, color) for name in per_joint]
    # highlighted chains last, so crossing bones never hide them
    for parent, child in sorted(
        skeleton.layout_edges(layout), key=lambda e: per_joint[e[1]] in highlight
    ):
        a, b = tuple(pixels[parent]), tuple(pixels[child])
        cv2.line(canvas, a, b, paint[child], thickness, cv2.LINE_AA, _SHIFT)
    for j in sorted(range(len(joints)), key=lambda j: per_joint[j] in highlight):
        cv2.circle(canvas, tuple(pixels[j]), thickness << _SHIFT, paint[j], -1, cv2.LINE_AA, _SHIFT)
    if canvas is not image:
        cv2.addWeighted(canvas, alpha, image, 1.0 - alpha, 0.0, dst=image)
    return image


def _put_text(image: np.ndarray, text: str, at: tuple[int, int], color: Color, scale=0.5) -> None:
    """One line of text, its baseline starting at ``at``, with a contrasting shadow."""
    back = (0, 0, 0) if sum(color) > 300 else (255, 255, 255)
    # the shadow is the same text shifted: a thicker stroke would also be wider (OpenCV 5)
    for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        cv2.putText(image, text, (at[0] + dx, at[1] + dy), _FONT, scale, back, 1, cv2.LINE_AA)
    cv2.putText(image, text, at, _FONT, scale, color, 1, cv2.LINE_AA)


@dataclass(frozen=True)
class Overlay:
    """Text drawn over a stream frame; ``None`` or empty fields are left out."""

    stream_id: str = ""
    controls: Mapping[str, object] = field(default_factory=dict)
    latency_ms: float | None = None
    frame_index: int | None = None
    time_s: float | None = None  # seconds since the stream's first frame

    def lines(self) -> list[str]:
        out = [f"stream {self.stream_id}"] if self.stream_id else []
        if self.frame_index is not None:
            out.append(f"frame {self.frame_index}")
        if self.time_s is not None:
            out.append(f"t = {self.time_s:.1f} s")
        if self.latency_ms is not None:
            out.append(f"latency {self.latency_ms:.1f} ms")
        out += [f"{key}: {value}" for key, value in self.controls.items()]
        return out


def ghost_indices(horizon: int, ghost: str, count: int) -> list[int]:
    """Which predicted frames a frame shows as ghosts, farthest first.

    Args:
        horizon: H, the number of predicted frames.
        ghost: ``fade`` (``count`` frames evenly up to the last), ``last`` or ``none``.
    """
    if ghost not in GHOSTS:
        raise ForecasterError(f"unknown ghost style {ghost!r}; choose one of: {', '.join(GHOSTS)}")
    if horizon == 0 or ghost == "none":
        return []
    if ghost == "last":
        return [horizon - 1]
    steps = np.linspace(horizon / max(count, 1), horizon, max(min(count, horizon), 1))
    return sorted({int(np.ceil(s)) - 1 for s in steps}, reverse=True)


def ghost_color(rank: int, count: int) -> Color:
    """The colour of ghost ``rank`` of ``count`` (farthest first, as :func:`ghost_indices`):
    the nearest is :data:`NEAR_GHOST`, the farthest :data:`PREDICTED`, so lead times differ."""
    share = 0.0 if count <= 1 else rank / (count - 1)  # 0 farthest .. 1 nearest
    mixed = (p + share * (n - p) for p, n in zip(PREDICTED, NEAR_GHOST, strict=True))
    return tuple(int(round(v)) for v in mixed)


def compose_frame(
    camera: Camera,
    layout: str,
    observed: np.ndarray | None,
    prediction: np.ndarray | None = None,
    overlay: Overlay | None = None,
    ghost: str = "fade",
    ghost_count: int = 4,
    highlight: Mapping[str, Color] | None = None,
    background: Color = DARK,
    canvas: np.ndarray | None = None,
) -> np.ndarray:
    """One frame of a live or recorded stream.

    Args:
        camera: the fixed view; its size is the frame's.
        observed: (J, 3) the latest observed pose, drawn solid (None: none).
        prediction: (H, J, 3) the rolling forecast, drawn as ghosts that fade and change
            colour with lead time (:func:`ghost_color`).
        overlay: stream id, controls, latency and frame counter to print top-left.
        ghost: ``fade`` (``ghost_count`` frames), ``last`` (the last predicted frame) or ``none``.
        highlight: chain -> BGR for controlled chains in the ghosts.
        canvas: (camera.height, camera.width, 3) uint8 BGR image to draw over (a camera's
            frame; it is copied), instead of ``background``.

    Returns:
        (camera.height, camera.width, 3) uint8 BGR.
    """
    if canvas is None:
        image = np.full((camera.height, camera.width, 3), background, dtype=np.uint8)
    else:
        image = np.array(canvas, dtype=np.uint8)
        background = DARK  # overlay text as over a dark background
    if prediction is not None:
        prediction = _check_poses(prediction, layout, "prediction", 3)
        shown = ghost_indices(prediction.shape[0], ghost, ghost_count)
        for rank, step in enumerate(shown):  # farthest first, so the nearest lies on top
            opacity = 0.25 + 0.45 * (rank + 1) / len(shown)
            color = ghost_color(rank, len(shown))
            draw_pose(image, prediction[step], layout, camera, color, 2, highlight, opacity)
    if observed is not None:
        draw_pose(image, observed, layout, camera, OBSERVED, 3)
    text = (235, 235, 235) if sum(background) < 384 else (40, 40, 40)
    for row, line in enumerate((overlay or Overlay()).lines()):
        _put_text(image, line, (10, 22 + 20 * row), text)
    return image


def render_sequence(
    frames: np.ndarray,
    layout: str,
    out_path: str | Path,
    fps: float = 25.0,
    predictions: np.ndarray | None = None,
    camera: Camera | None = None,
    overlay: Overlay | None = None,
    ghost: str = "fade",
    highlight: Mapping[str, Color] | None = None,
) -> Path:
    """Write a recorded sequence (and the forecast made at each frame) as a video.

    Args:
        frames: (T, J, 3) observed poses in mm, in ``layout``'s order.
        out_path: the ``.mp4`` to write; ``fps``: 25 for the down-sampled Human3.6M.
        predictions: (T, H, J, 3) the forecast issued at each frame, or None.
        camera: the view; by default fitted to all frames and predictions (no jitter).
        overlay: text for every frame; its ``frame_index`` is replaced by the frame number.
        ghost: how predictions are shown (see :func:`compose_frame`).
        highlight: chain -> BGR for controlled chains.

    Returns:
        The path written (``.avi`` if MP4 could not be opened).
    """
    frames = _check_poses(frames, layout, "frames", 3)
    everything = frames
    if predictions is not None:
        predictions = _check_poses(predictions, layout, "predictions", 4)
        if predictions.shape[0] != frames.shape[0]:
            raise ForecasterError(f"{predictions.shape[0]} predictions for {len(frames)} frames")
        everything = np.concatenate([frames[:, None], predictions], 1)
    camera = camera or Camera().fit(everything)
    with VideoWriter(out_path, fps) as video:
        for t, pose in enumerate(frames):
            ahead = None if predictions is None else predictions[t]
            text = dataclasses.replace(overlay or Overlay(), frame_index=t)
            video.write(compose_frame(camera, layout, pose, ahead, text, ghost, 4, highlight))
    return video.path


def strip(
    observed: np.ndarray,
    predicted: np.ndarray,
    layout: str,
    out_path: str | Path | None = None,
    n_transition: int = 0,
    highlight: str | None = None,
    step: int = 1,
    height: int = 240,
    cell_width: int | None = None,
    camera: Camera | None = None,
    title: str = "",
) -> np.ndarray:
    """A row of poses over time in the style of the AM-GAN paper's Figs. 5 and 6.

    Every ``step``-th frame is shown, counted from the last observed one so the boundary
    always appears: observed frames in blue, the first ``n_transition`` predicted frames in
    red, the rest in purple, and the ``highlight`` (controlled) chain of those generated
    frames in green, with a legend underneath.

    Args:
        observed: (T_obs, J, 3) mm.
        predicted: (T_pred, J, 3) mm, following ``observed``; both in ``layout``'s order.
        out_path: a ``.png`` to write, or None.
        n_transition: how many leading predicted frames are transition frames.
        highlight: a chain name, or None.
        step: show every ``step``-th frame.
        height: px of the poses' row (the title and legend bands add to it).
        cell_width: horizontal px per pose; by default the widest pose's width.
        camera: the view angles to use (it is refitted to the poses); the default if None.
        title: an optional caption drawn top-left.

    Returns:
        (H, W, 3) uint8 BGR, the image written.
    """
    observed = _check_poses(observed, layout, "observed", 3)
    predicted = _check_poses(predicted, layout, "predicted", 3)
    if not 0 <= n_transition <= predicted.shape[0] or step < 1:
        raise ForecasterError(f"bad strip arguments: n_transition={n_transition}, step={step}")
    poses = np.concatenate([observed, predicted])
    n_obs = observed.shape[0]
    shown = [t for t in range(poses.shape[0]) if (t - (n_obs - 1)) % step == 0]
    # fit the height only (a huge width), then size cells to the fitted figure
    camera = dataclasses.replace(camera or Camera(), width=1 << 20, height=height)
    camera = camera.fit(poses[shown])
    if cell_width is None:
        xs = camera.project(poses[shown])[..., 0]
        cell_width = int(np.ceil(xs.max() - xs.min() + 8))
    camera = dataclasses.replace(camera, width=cell_width)
    top = 26 if title else 0
    image = np.full((top + height + 30, cell_width * len(shown), 3), PAPER, dtype=np.uint8)
    chain_color = {skeleton.check_chain(highlight): HIGHLIGHT} if highlight else None
    for cell, t in enumerate(shown):
        generated = t >= n_obs
        color = OBSERVED if not generated else TRANSITION if t < n_obs + n_transition else PREDICTED
        view = image[top : top + height, cell * cell_width : (cell + 1) * cell_width]
        draw_pose(view, poses[t], layout, camera, color, 2, chain_color if generated else None)
    items = [("observed", OBSERVED)]
    items += [("transition", TRANSITION)] if n_transition else []
    items += [("predicted", PREDICTED)] if predicted.shape[0] > n_transition else []
    items += [(f"controlled: {highlight}", HIGHLIGHT)] if highlight else []
    x = 10
    for label, swatch in items:  # the legend, under the poses
        cv2.line(image, (x, top + height + 12), (x + 22, top + height + 12), swatch, 3, cv2.LINE_AA)
        _put_text(image, label, (x + 28, top + height + 17), (50, 50, 50), 0.45)
        x += 28 + cv2.getTextSize(label, _FONT, 0.45, 1)[0][0] + 24
    if title:
        _put_text(image, title, (10, 18), (40, 40, 40), 0.5)
    if out_path is not None:
        write_png(image, out_path)
    return image


def contact_sheet(
    images: Sequence[np.ndarray], columns: int, pad: int = 6, background: Color = PAPER
) -> np.ndarray:
    """Images in a grid, row by row, each centred in a cell the size of the largest.

    Args:
        images: (H_i, W_i, 3) uint8 BGR images.
        columns: cells a row.

    Returns:
        (rows * (H + pad) + pad, columns * (W + pad) + pad, 3) uint8 BGR.
    """
    if not images or columns < 1:
        raise ForecasterError("a contact sheet needs at least one image and one column")
    cell_h = max(img.shape[0] for img in images)
    cell_w = max(img.shape[1] for img in images)
    rows = -(-len(images) // columns)
    shape = (rows * (cell_h + pad) + pad, columns * (cell_w + pad) + pad, 3)
    sheet = np.full(shape, background, np.uint8)
    for k, img in enumerate(images):
        top = pad + (k // columns) * (cell_h + pad) + (cell_h - img.shape[0]) // 2
        left = pad + (k % columns) * (cell_w + pad) + (cell_w - img.shape[1]) // 2
        sheet[top : top + img.shape[0], left : left + img.shape[1]] = img
    return sheet


def write_png(image: np.ndarray, path: str | Path) -> Path:
    """Write a BGR image as PNG (creating the folder); raise if OpenCV cannot."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(target), image):
        raise ForecasterError(f"cannot write image {target}")
    return target
