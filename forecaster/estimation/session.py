"""Starting the estimator worker in its environment and reading what it sends.

The worker's Python is ``$FORECASTER_ESTIMATOR_PYTHON`` if set, else
``.venv-estimator/bin/python`` in the project's checkout (``make estimator`` builds it).
The worker's stderr (MediaPipe's and OpenCV's logging) goes to a temporary file; only the
worker's own ``error`` message, or that log's last line if it died without one, reaches
the user.
"""

from __future__ import annotations

import os
import subprocess
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.estimation import channel

CHECKOUT = Path(__file__).resolve().parents[2]
WORKER = Path(__file__).resolve().with_name("worker.py")
ENV_VARIABLE = "FORECASTER_ESTIMATOR_PYTHON"
STOP_TIMEOUT_S = 5.0


def estimator_python() -> Path:
    """The estimator environment's Python.

    Raises:
        ForecasterError: it does not exist (with how to build it).
    """
    given = os.environ.get(ENV_VARIABLE)
    path = Path(given) if given else CHECKOUT / ".venv-estimator" / "bin" / "python"
    if not path.exists():
        how = f"${ENV_VARIABLE} points at {path}" if given else "run 'make estimator'"
        raise ForecasterError(f"the pose estimator's environment is missing ({how}): {path}")
    return path


@dataclass(frozen=True)
class Estimate:
    """One frame from the worker.

    Attributes:
        index: the frame's number in its source.
        t_capture: its capture time, ``time.time()`` clock (s).
        estimate_s: the estimator's time for it (s).
        world: (33, 4) MediaPipe world landmarks (m) and visibility; None: no person.
        pixels: (33, 2) the landmarks in ``image``'s pixels; None: no person.
        image: (H, W, 3) uint8 BGR frame, where the worker sends frames.
    """

    index: int
    t_capture: float
    estimate_s: float
    world: np.ndarray | None
    pixels: np.ndarray | None
    image: np.ndarray | None


class EstimatorProcess:
    """The worker, started on a source; iterate it for :class:`Estimate` s.

    Args:
        source_args: the worker's source options, e.g. ``["--images", DIR, "--fps", "25"]``.
        send_frames: whether the worker sends each frame's image too (for rendering).
        python: the estimator environment's Python (default :func:`estimator_python`).
    """

    def __init__(
        self, source_args: Sequence[str], send_frames: bool = False, python: Path | None = None
    ) -> None:
        command = [str(python or estimator_python()), str(WORKER), *source_args]
        if send_frames:
            command.append("--send-frames")
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # not the core's
        self._log = tempfile.TemporaryFile()
        self._process = subprocess.Popen(
            command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._log, env=env
        )
        self.source = ""
        self.fps = 0.0
        self.frames = 0  # estimated, per the worker's end message
        self.skipped = 0  # left out to keep the source's pace
        header, _ = self._read()
        if header.get("kind") != "ready":
            self.close()
            raise ForecasterError(f"the estimator sent {header.get('kind')!r} before 'ready'")
        self.source, self.fps = str(header["source"]), float(header["fps"])

    def _last_log_line(self) -> str:
        self._log.seek(0)
        lines = [line.strip() for line in self._log.read().decode(errors="replace").splitlines()]
        return next((line for line in reversed(lines) if line), "no output")

    def _read(self) -> tuple[dict, dict[str, np.ndarray]]:
        stdout = self._process.stdout
        assert stdout is not None
        try:
            header, arrays = channel.read_message(stdout)
        except (channel.ChannelClosed, ValueError):
            code, last = self._process.wait(), self._last_log_line()
            self.close()
            raise ForecasterError(f"the estimator exited (code {code}): {last}") from None
        if header.get("kind") == "error":
            self._process.wait()
            self.close()
            raise ForecasterError(str(header.get("message")))
        return header, arrays

    def __iter__(self) -> Iterator[Estimate]:
        while True:
            header, arrays = self._read()
            kind = header.get("kind")
            if kind == "end":
                self.frames, self.skipped = int(header["frames"]), int(header["skipped"])
                return
            if kind not in ("pose", "nopose"):
                raise ForecasterError(f"the estimator sent an unknown message kind {kind!r}")
            yield Estimate(
                index=int(header["index"]),
                t_capture=float(header["t_capture"]),
                estimate_s=float(header["estimate_s"]),
                world=arrays.get("world"),
                pixels=arrays.get("pixels"),
                image=arrays.get("image"),
            )

    def close(self) -> None:
        """Stop the worker (if still running) and release its pipe and log; safe twice."""
        if self._process.poll() is None:
            self._process.terminate()
            try:
                self._process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        if self._process.stdout is not None:
            self._process.stdout.close()
        self._log.close()

    def __enter__(self) -> EstimatorProcess:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
