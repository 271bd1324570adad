"""One stream's input history, resampled to the model's rate; pure, no sockets.

Frames may arrive at any rate and with jitter. The buffer keeps the raw frames of the
last ``buffer_frames`` model periods and, for each new frame, resamples them by capture
time to the ``buffer_frames`` instants at ``rate_hz`` ending at that frame:

    s_k = t_newest - (buffer_frames - 1 - k) / rate_hz,    k = 0 .. buffer_frames - 1

by linear interpolation between the raw frames around each instant. A raw frame within
``time_tolerance_s`` of an instant is used exactly, so input at the model's rate passes
through unchanged. Each prediction therefore starts from the newest observation.

Gaps (capture time since the previous frame): up to ``interpolate_gap_s`` they are
bridged by that interpolation; up to ``reset_gap_s`` the last pose is held until one
period before the new frame (interpolating that long would invent motion); longer gaps
restart the buffer from the new frame.

With ``StreamConfig.input_filter_enabled`` every pushed frame first goes through the
stream's 1€ filter (``forecaster.serving.input_filter``), which restarts with the buffer.
"""

from __future__ import annotations

from enum import Enum

import numpy as np

from forecaster.net.wire import WireError
from forecaster.serving.input_filter import OneEuroFilter
from forecaster.serving.settings import StreamConfig


class Gap(Enum):
    """What a pushed frame did to the buffer."""

    NONE = "none"  # the previous frame was at most 1.5 model periods ago
    INTERPOLATED = "interpolated"
    HELD = "held"
    RESET = "reset"  # gap above reset_gap_s, or the publisher restarted its sequence


class _History:
    """Capture times and frames, oldest first, in arrays that grow at the back and drop at
    the front without rebuilding: :meth:`StreamBuffer.window` reads them as slices, where a
    deque of frames had to be re-stacked for every prediction. Not thread-safe."""

    def __init__(self, capacity: int) -> None:
        self._times = np.empty(2 * capacity, np.float64)
        self._frames: np.ndarray | None = None  # (2 * capacity, J, 3), shaped by the first
        self._start = self._end = 0

    def __len__(self) -> int:
        return self._end - self._start

    @property
    def times(self) -> np.ndarray:
        """(N,) capture times, a view."""
        return self._times[self._start : self._end]

    @property
    def frames(self) -> np.ndarray:
        """(N, J, 3) frames, a view (copy before keeping it)."""
        assert self._frames is not None
        return self._frames[self._start : self._end]

    def time(self, index: int) -> float:
        """Capture time of frame ``index`` (negative: from the newest)."""
        return float(self._times[(self._end if index < 0 else self._start) + index])

    def append(self, t: float, frame: np.ndarray) -> None:
        """Add a frame at the back (its values are copied)."""
        if self._frames is None or self._frames.shape[1:] != frame.shape:
            self._frames = np.empty((len(self._times), *frame.shape), np.float32)
            self._start = self._end = 0  # a new shape starts afresh
        if self._end == len(self._times):  # full at the back: move the live part forward
            count = len(self)
            if 2 * count > len(self._times):  # more than half live: grow as well
                self._times = np.concatenate([self._times, np.empty_like(self._times)])
                self._frames = np.concatenate([self._frames, np.empty_like(self._frames)])
            self._times[:count] = self._times[self._start : self._end]
            self._frames[:count] = self._frames[self._start : self._end]
            self._start, self._end = 0, count
        self._times[self._end] = t
        self._frames[self._end] = frame
        self._end += 1

    def popleft(self) -> None:
        """Drop the oldest frame."""
        self._start += 1

    def clear(self) -> None:
        """Drop every frame."""
        self._start = self._end = 0


class StreamBuffer:
    """Raw capture history of one stream with on-demand resampling. Not thread-safe."""

    def __init__(self, config: StreamConfig) -> None:
        self._config = config
        self._span = (config.buffer_frames - 1) * config.frame_period_s
        self._history = _History(4 * config.buffer_frames)
        # model frames before the newest, oldest first: buffer_frames - 1 .. 0
        self._steps = np.arange(config.buffer_frames - 1, -1, -1, dtype=np.float64)
        self.last_seq: int | None = None
        self._filter = OneEuroFilter(config.input_filter) if config.input_filter.enabled else None

    @property
    def last_time(self) -> float | None:
        """Capture time of the newest frame, or None when empty."""
        return self._history.time(-1) if len(self._history) else None

    def clear(self) -> None:
        """Forget all frames (the next frame starts a new buffer)."""
        self._history.clear()
        self.last_seq = None
        if self._filter is not None:
            self._filter.reset()

    def check(self, seq: int, t_capture: float) -> None:
        """Reject a frame that would break the stream, changing nothing.

        Raises:
            WireError: ``duplicate_seq``, ``duplicate_time`` or ``non_monotonic_time``.
        """
        if self.last_seq is not None and seq == self.last_seq:
            raise WireError("duplicate_seq", f"sequence number {seq} repeats the previous frame's")
        last = self.last_time
        if last is None or t_capture > last:
            return
        if t_capture == last:
            raise WireError("duplicate_time", f"capture time {t_capture!r} repeats the previous")
        raise WireError(
            "non_monotonic_time",
            f"capture time {t_capture!r} is {last - t_capture:.6g} s before the previous frame",
        )

    def push(self, seq: int, t_capture: float, joints: np.ndarray) -> Gap:
        """Append a frame that passed :meth:`check`.

        Args:
            seq: the publisher's sequence number; one below the last with a later capture
                time means the publisher restarted, which restarts the buffer.
            t_capture: capture time in seconds.
            joints: (J, 3) float32 positions.

        Returns:
            How the gap since the previous frame was handled.
        """
        config = self._config
        gap = Gap.NONE
        last = self.last_time
        if last is not None:
            elapsed = t_capture - last
            restarted = self.last_seq is not None and seq < self.last_seq
            if restarted or elapsed > config.reset_gap_s:
                self._history.clear()
                gap = Gap.RESET
            elif elapsed > config.interpolate_gap_s:
                held_until = t_capture - config.frame_period_s
                if last < held_until < t_capture:  # not so where times are too large to resolve
                    self._history.append(held_until, self._history.frames[-1].copy())
                gap = Gap.HELD
            elif elapsed > 1.5 * config.frame_period_s:
                gap = Gap.INTERPOLATED
        if self._filter is not None:
            if gap is Gap.RESET:
                self._filter.reset()
            joints = self._filter(t_capture, joints)
        self._history.append(t_capture, joints)
        self.last_seq = seq
        start = t_capture - self._span
        # keep one frame at or before the window's start, for interpolation
        while len(self._history) >= 2 and self._history.time(1) <= start:
            self._history.popleft()
        return gap

    @property
    def fill(self) -> int:
        """Model frames available, 0 .. ``buffer_frames``."""
        if not len(self._history):
            return 0
        covered = self._history.time(-1) - self._history.time(0) + self._config.time_tolerance_s
        return min(self._config.buffer_frames, int(covered * self._config.rate_hz) + 1)

    @property
    def full(self) -> bool:
        """Whether the buffer holds ``buffer_frames`` model frames."""
        return self.fill == self._config.buffer_frames

    @property
    def input_rate_hz(self) -> float:
        """Mean input frame rate over the history (0.0 with fewer than two frames)."""
        if len(self._history) < 2:
            return 0.0
        span = self._history.time(-1) - self._history.time(0)
        return (len(self._history) - 1) / span

    def window(self) -> np.ndarray:
        """The resampled observation ending at the newest frame.

        Returns:
            (buffer_frames, J, 3) float32, oldest first.

        Raises:
            ValueError: if the buffer is not :attr:`full`.
        """
        if not self.full:
            raise ValueError("window() needs a full buffer")
        config = self._config
        times = self._history.times
        frames = self._history.frames  # (N, J, 3) float32, a view: copied before returning
        if len(times) == 1:  # buffer_frames == 1
            return frames.copy()
        instants = times[-1] - self._steps * config.frame_period_s
        tol = config.time_tolerance_s
        # input at the model's rate: the frames are the window (no float64 round trip)
        if len(times) == config.buffer_frames and np.abs(times - instants).max() <= tol:
            return frames.copy()
        frames = frames.astype(np.float64)
        lower = np.searchsorted(times, instants, side="right") - 1
        np.maximum(lower, 0, out=lower)  # np.clip costs several times more on 25 values
        np.minimum(lower, len(times) - 2, out=lower)
        t_lo, t_hi = times[lower], times[lower + 1]
        weight = (instants - t_lo) / (t_hi - t_lo)
        weight = np.where(np.abs(instants - t_lo) <= tol, 0.0, weight)
        weight = np.where(np.abs(t_hi - instants) <= tol, 1.0, weight)
        weight = weight[:, None, None]
        out = frames[lower] * (1.0 - weight) + frames[lower + 1] * weight
        return out.astype(np.float32)


def replay(frames: np.ndarray, times: np.ndarray, config: StreamConfig) -> np.ndarray:
    """The window the service observes after receiving ``frames`` at capture ``times``.

    The frames go through a fresh :class:`StreamBuffer` exactly as the service pushes
    them, so gaps are filled (and, where enabled, the input filtered) as in live use.

    Args:
        frames: (T, J, 3) the frames that arrived, oldest first.
        times: (T,) their capture times in seconds, increasing.

    Returns:
        (buffer_frames, J, 3) float32, the resampled window ending at the last frame.

    Raises:
        ValueError: if the frames do not span ``buffer_frames`` model periods.
    """
    buffer = StreamBuffer(config)
    for seq, (t_capture, frame) in enumerate(zip(times, frames, strict=True)):
        buffer.push(seq, float(t_capture), np.asarray(frame, np.float32))
    return buffer.window()
