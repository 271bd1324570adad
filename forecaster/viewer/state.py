"""What the viewer knows of each stream: its latest frame and prediction, rate and latency.

Latest only: a new message replaces the one before it, and the statistics keep fixed-size
windows, so memory is bounded by :attr:`ViewerConfig.max_streams` whatever the rates.
Each change bumps the stream's ``version``, so a sender can tell whether there is anything
new to show without keeping a queue.

:class:`StreamTable` is thread-safe: the feed thread writes, the web server's event loop
reads; one lock guards everything, held only to copy or replace references.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from forecaster.net.wire import ErrorReport, Frame, Message, Prediction
from forecaster.percentiles import summarize

JOINT_DECIMALS = 1  # mm: a tenth of a millimetre is well below what a screen shows


@dataclass(frozen=True)
class ViewerConfig:
    """Settings of ``forecaster view``.

    Attributes:
        fps: the most updates per second each browser tab gets for its selected stream.
        list_interval_s: period of the stream list sent to each tab.
        stats_window: predictions per stream kept for latency percentiles and the rate.
        rate_window_s: the rate counts the predictions that arrived within this window.
        stale_after_s: the page shows "no data for N s" once a stream is silent this long.
        forget_after_s: a stream silent this long leaves the list.
        max_streams: the most streams tracked; messages of further streams are counted
            in ``ignored`` and otherwise dropped.
        max_clients: the most browser tabs connected at once (more get HTTP 503).
        max_request_bytes: the largest WebSocket text message answered; larger ones (up to
            ``max_ws_message_bytes``) get an error message back.
        max_ws_message_bytes: WebSocket messages beyond this close the connection (code
            1009, "message too big") before they are read into memory.
        control_timeout_s: how long the viewer waits for each control reply.
        max_pending_controls: control requests waiting for the service at once, over all
            tabs; more are refused at once rather than queued.
    """

    fps: float = 30.0
    list_interval_s: float = 0.5
    stats_window: int = 250
    rate_window_s: float = 2.0
    stale_after_s: float = 1.0
    forget_after_s: float = 600.0
    max_streams: int = 256
    max_clients: int = 16
    max_request_bytes: int = 4_096
    max_ws_message_bytes: int = 65_536
    control_timeout_s: float = 1.0
    max_pending_controls: int = 8


def _flat(joints: np.ndarray) -> list[float]:
    """Joint positions as one flat list of mm rounded to :data:`JOINT_DECIMALS`."""
    return np.round(joints.astype(np.float64), JOINT_DECIMALS).ravel().tolist()


@dataclass
class StreamState:
    """One stream's latest messages and statistic windows (guarded by the table's lock)."""

    stream: str
    window: int
    version: int = 0
    frame: Frame | None = None
    prediction: Prediction | None = None
    error: ErrorReport | None = None
    last_seen: float = 0.0  # monotonic
    predictions: int = 0
    skipped: int = 0  # frames the service skipped, summed over the predictions seen here
    missed: int = 0  # predictions lost on the way here (gaps in the prediction seq)
    arrivals: deque[float] = field(default_factory=deque)  # monotonic
    service_ms: deque[float] = field(default_factory=deque)
    end_to_end_ms: deque[float] = field(default_factory=deque)

    def __post_init__(self) -> None:
        for name in ("arrivals", "service_ms", "end_to_end_ms"):
            setattr(self, name, deque(getattr(self, name), maxlen=self.window))

    def observe(self, message: Message, wall: float, now: float) -> None:
        """Take one message that arrived at ``wall`` (``time.time()``) and ``now`` (monotonic)."""
        self.version += 1
        self.last_seen = now
        if isinstance(message, Frame):
            self.frame = message
        elif isinstance(message, ErrorReport):
            self.error = message
        else:
            self._observe_prediction(message, wall, now)

    def _observe_prediction(self, prediction: Prediction, wall: float, now: float) -> None:
        previous = self.prediction
        # a lower seq is a restarted service or a restarted stream: no loss to count
        if previous is not None and prediction.seq > previous.seq + 1:
            self.missed += prediction.seq - previous.seq - 1
        self.prediction = prediction
        self.predictions += 1
        self.skipped += prediction.skipped
        self.arrivals.append(now)
        self.service_ms.append((prediction.t_publish - prediction.t_receive) * 1000.0)
        self.end_to_end_ms.append((wall - prediction.t_capture) * 1000.0)

    def summary(self, now: float, rate_window_s: float) -> dict[str, Any]:
        """The stream's line in the page's list (JSON-ready)."""
        recent = sum(1 for t in self.arrivals if now - t <= rate_window_s)
        prediction = self.prediction
        controls = dict(prediction.controls) if prediction is not None else None
        return {
            "stream": self.stream,
            "version": self.version,
            "age_s": round(now - self.last_seen, 3),
            "rate_hz": round(recent / rate_window_s, 2),
            "predictions": self.predictions,
            "skipped": self.skipped,
            "missed": self.missed,
            "service_ms": _stats(self.service_ms),
            "end_to_end_ms": _stats(self.end_to_end_ms),
            "layout": (prediction or self.frame).layout if (prediction or self.frame) else None,
            "model": prediction.model if prediction is not None else None,
            "controls": controls,
            "revision": controls.get("revision") if controls else None,
            "error": None if self.error is None else f"{self.error.code}: {self.error.message}",
        }

    def detail(self, now: float) -> dict[str, Any]:
        """The selected stream's skeletons: the observed pose and the forecast (JSON-ready)."""
        frame, prediction = self.frame, self.prediction
        out: dict[str, Any] = {"stream": self.stream, "version": self.version}
        out["age_s"] = round(now - self.last_seen, 3)
        out["frame"] = None
        if frame is not None:
            out["frame"] = {
                "seq": frame.seq,
                "t_capture": frame.t_capture,
                "layout": frame.layout,
                "joints": _flat(frame.joints),
            }
        out["prediction"] = None
        if prediction is not None:
            out["prediction"] = {
                "seq": prediction.seq,
                "input_seq": prediction.input_seq,
                "layout": prediction.layout,
                "horizon": prediction.horizon,
                "rate_hz": prediction.rate_hz,
                "controls": dict(prediction.controls),
                "service_ms": self.service_ms[-1],
                "end_to_end_ms": self.end_to_end_ms[-1],
                "joints": _flat(prediction.joints),
            }
        return out


def _stats(values: deque[float]) -> dict[str, float | None]:
    return summarize(values, (50, 99), with_max=False)


class StreamTable:
    """Every stream the viewer has heard of, by id. Thread-safe.

    Args:
        config: the viewer's settings (``max_streams``, ``stats_window``, ...).
    """

    def __init__(self, config: ViewerConfig) -> None:
        self.config = config
        self._lock = threading.Lock()
        self._streams: dict[str, StreamState] = {}
        self.ignored = 0  # messages of streams beyond max_streams
        self.last_message: float | None = None  # monotonic

    def observe(self, message: Message, wall: float, now: float) -> None:
        """Record one received message."""
        with self._lock:
            self.last_message = now
            state = self._streams.get(message.stream)
            if state is None:
                if len(self._streams) >= self.config.max_streams:
                    self.ignored += 1
                    return
                state = self._streams[message.stream] = StreamState(
                    message.stream, self.config.stats_window
                )
            state.observe(message, wall, now)

    def forget_silent(self, now: float) -> list[str]:
        """Drop the streams silent for ``forget_after_s``; returns their ids."""
        with self._lock:
            gone = [
                name
                for name, state in self._streams.items()
                if now - state.last_seen > self.config.forget_after_s
            ]
            for name in gone:
                del self._streams[name]
        return gone

    def summaries(self, now: float) -> list[dict[str, Any]]:
        """Every stream's list entry, sorted by id."""
        with self._lock:
            states = sorted(self._streams.values(), key=lambda s: s.stream)
            return [s.summary(now, self.config.rate_window_s) for s in states]

    def version(self, stream: str) -> int | None:
        """The stream's change counter, or None for an unknown stream."""
        with self._lock:
            state = self._streams.get(stream)
            return None if state is None else state.version

    def detail(self, stream: str, now: float) -> dict[str, Any] | None:
        """The stream's skeletons (see :meth:`StreamState.detail`), or None if unknown."""
        with self._lock:
            state = self._streams.get(stream)
            return None if state is None else state.detail(now)

    def horizon(self, stream: str | None) -> int | None:
        """The horizon the stream's predictions have (any stream's for None), if known."""
        with self._lock:
            states = [self._streams[stream]] if stream in self._streams else []
            if stream is None:
                states = list(self._streams.values())
            horizons = [s.prediction.horizon for s in states if s.prediction is not None]
        return max(horizons) if horizons else None

    def feed_summary(self, now: float) -> dict[str, Any]:
        """How the feed as a whole is doing: silence, ignored messages."""
        with self._lock:
            age = None if self.last_message is None else now - self.last_message
            return {
                "streams": len(self._streams),
                "ignored": self.ignored,
                "silent_s": None if age is None or not math.isfinite(age) else round(age, 3),
            }
