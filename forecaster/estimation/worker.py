"""The estimator worker: frames from a camera, video or image folder -> MediaPipe landmarks.

Runs in the estimator's environment (``.venv-estimator``, ``make estimator``), started by
``forecaster estimate`` (``session``) as ``python .../forecaster/estimation/worker.py``:
the project is not installed there, so this file imports only the standard library,
numpy, OpenCV, MediaPipe and its sibling ``channel``. It writes ``channel`` messages to
its stdout and its diagnostics (MediaPipe's logging too) to stderr.

Pace: a camera delivers at its own rate; a video plays at its frame rate and an image
folder at ``--fps``, frame ``i`` due ``i / fps`` after the start (its capture time). A
frame that is more than one period late when its turn comes (the estimator or the reader
fell behind) is left out and counted, so the stream stays live instead of lagging.

MediaPipe: the legacy Pose solution with ``model_complexity=1``, the one whose models ship
inside the 0.10.21 wheel (the others download theirs at run time), in tracking mode.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np

try:
    from forecaster.estimation import channel
except ImportError:  # run by path in .venv-estimator, where the project is not installed
    import channel  # type: ignore[no-redef]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
DEFAULT_FPS = 25.0
MAX_SENT_WIDTH = 640  # frames sent for rendering are scaled down to this width
MODEL_COMPLEXITY = 1  # the only Pose model inside the wheel


class WorkerError(Exception):
    """A problem with the source, told to the user in one line."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="forecaster estimate worker")
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--camera", type=int, metavar="N")
    source.add_argument("--video", metavar="FILE")
    source.add_argument("--images", metavar="DIR")
    parser.add_argument("--fps", type=float, help="pace of --images (default 25) or --video")
    parser.add_argument("--loop", action="store_true", help="restart a video or folder at its end")
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--send-frames", action="store_true", help="send the images too")
    return parser


class _Source:
    """Frames of one source, read one at a time."""

    description = ""
    fps = DEFAULT_FPS
    live = False  # a camera paces itself

    def read(self) -> np.ndarray | None:
        """The next BGR frame, or None at the end."""
        raise NotImplementedError

    def skip(self) -> bool:
        """Pass over the next frame; False at the end."""
        return self.read() is not None

    def rewind(self) -> bool:
        """Start again from the first frame; False where a source cannot."""
        return False

    def close(self) -> None:
        pass


class _Capture(_Source):
    def __init__(self, cv2: Any, target: int | str, description: str, fps: float | None) -> None:
        self._cv2 = cv2
        self.description = description
        self._capture = cv2.VideoCapture(target)
        if not self._capture.isOpened():
            self._capture.release()
            raise WorkerError(f"cannot open {description}")
        reported = self._capture.get(cv2.CAP_PROP_FPS)
        self.fps = fps or (reported if math.isfinite(reported) and reported > 0 else DEFAULT_FPS)

    def read(self) -> np.ndarray | None:
        ok, frame = self._capture.read()
        return frame if ok else None

    def skip(self) -> bool:
        return bool(self._capture.grab())

    def rewind(self) -> bool:
        return bool(self._capture.set(self._cv2.CAP_PROP_POS_FRAMES, 0))

    def close(self) -> None:
        self._capture.release()


class _Camera(_Capture):
    live = True

    def __init__(self, cv2: Any, index: int) -> None:
        super().__init__(cv2, index, f"camera {index} (no such camera, or it is busy)", None)
        self.description = f"camera {index}"


class _Video(_Capture):
    def __init__(self, cv2: Any, path: str, fps: float | None) -> None:
        if not Path(path).is_file():
            raise WorkerError(f"no such video file: {path}")
        super().__init__(cv2, path, f"video {path} (not a video OpenCV can decode)", fps)
        first = self.read()
        if first is None or not self.rewind():
            raise WorkerError(f"cannot read video {path}: no decodable frame")
        self.description = f"video {path} at {self.fps:g} fps"


class _Images(_Source):
    def __init__(self, cv2: Any, folder: str, fps: float | None) -> None:
        root = Path(folder)
        if not root.is_dir():
            raise WorkerError(f"no such image folder: {folder}")
        self._files = sorted(p for p in root.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self._files:
            raise WorkerError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in folder {folder}")
        self._cv2, self._next = cv2, 0
        self.fps = fps or DEFAULT_FPS
        self.description = f"{len(self._files)} images in {folder} at {self.fps:g} fps"

    def read(self) -> np.ndarray | None:
        if self._next >= len(self._files):
            return None
        path = self._files[self._next]
        self._next += 1
        image = self._cv2.imread(str(path), self._cv2.IMREAD_COLOR)
        if image is None:
            raise WorkerError(f"cannot read image {path}")
        return image

    def skip(self) -> bool:
        self._next += 1
        return self._next <= len(self._files)

    def rewind(self) -> bool:
        self._next = 0
        return True


def open_source(args: argparse.Namespace, cv2: Any) -> _Source:
    if args.fps is not None and not args.fps > 0:
        raise WorkerError("--fps must be > 0")
    if args.camera is not None:
        return _Camera(cv2, args.camera)
    if args.video is not None:
        return _Video(cv2, args.video, args.fps)
    return _Images(cv2, args.images, args.fps)


def paced(source: _Source, loop: bool, counts: dict[str, int]) -> Iterator[tuple[int, float, Any]]:
    """Yield ``(index, t_capture, frame)`` at the source's pace (see the module docstring)."""
    period = 1.0 / source.fps
    start_wall, start = time.time(), time.monotonic()
    index = 0
    while True:
        if source.live:
            frame = source.read()
            if frame is None:
                return
            yield index, time.time(), frame
            index += 1
            continue
        due = start + index * period
        late = time.monotonic() - due > period
        more = source.skip() if late else None
        if not late:
            time.sleep(max(0.0, due - time.monotonic()))
            frame = source.read()
            more = frame is not None
        if not more:
            if not (loop and source.rewind()):
                return
            start += index * period  # the next lap's first frame is due one period on
            start_wall += index * period
            index = 0
            continue
        if late:
            counts["skipped"] += 1
        else:
            yield index, start_wall + index * period, frame
        index += 1


def _channel_stdout() -> IO[bytes]:
    """The channel on the process's real stdout; fd 1 itself then points at stderr, so
    stray output of native libraries cannot corrupt the channel."""
    sink = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    return sink


def _estimate(args: argparse.Namespace, sink: IO[bytes]) -> None:
    import cv2
    import mediapipe as mp

    source = open_source(args, cv2)
    pose = mp.solutions.pose.Pose(
        static_image_mode=False, model_complexity=MODEL_COMPLEXITY, enable_segmentation=False
    )
    counts = {"frames": 0, "skipped": 0}
    channel.write_message(sink, {"kind": "ready", "source": source.description, "fps": source.fps})
    try:
        for index, t_capture, frame in paced(source, args.loop, counts):
            rgb = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            began = time.perf_counter()
            result = pose.process(rgb)
            spent = time.perf_counter() - began
            counts["frames"] += 1
            arrays: dict[str, np.ndarray] = {}
            sent = frame
            if args.send_frames and frame.shape[1] > MAX_SENT_WIDTH:
                scale = MAX_SENT_WIDTH / frame.shape[1]
                size = (MAX_SENT_WIDTH, round(frame.shape[0] * scale))
                sent = cv2.resize(frame, size, interpolation=cv2.INTER_AREA)
            header = {"index": index, "t_capture": t_capture, "estimate_s": spent}
            if result.pose_world_landmarks is None or result.pose_landmarks is None:
                header["kind"] = "nopose"
            else:
                header["kind"] = "pose"
                world = result.pose_world_landmarks.landmark
                image = result.pose_landmarks.landmark
                arrays["world"] = np.array(
                    [[p.x, p.y, p.z, p.visibility] for p in world], np.float32
                )
                arrays["pixels"] = np.array(
                    [[p.x * sent.shape[1], p.y * sent.shape[0]] for p in image], np.float32
                )
            if args.send_frames:
                arrays["image"] = sent
            channel.write_message(sink, header, **arrays)
            if args.max_frames is not None and counts["frames"] >= args.max_frames:
                break
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: end as at the end
        pass
    finally:
        pose.close()
        source.close()
    channel.write_message(sink, {"kind": "end", **counts})


def main(argv: list[str] | None = None) -> int:
    """Run the worker; returns the exit code (1 after an ``error`` message)."""
    os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ logging: errors only
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
    args = build_parser().parse_args(argv)
    sink = _channel_stdout()
    try:
        _estimate(args, sink)
    except WorkerError as error:
        channel.write_message(sink, {"kind": "error", "message": str(error)})
        return 1
    except (BrokenPipeError, KeyboardInterrupt):
        return 0  # the launcher went away or stopped us
    except Exception as error:  # any other failure still reaches the user as one line
        import traceback

        traceback.print_exc()  # to stderr, which the launcher keeps for diagnosis
        message = f"the estimator failed: {type(error).__name__}: {error}"
        channel.write_message(sink, {"kind": "error", "message": message})
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
