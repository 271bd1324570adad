"""The forecasting service's state and logic, without sockets (``pipelines/serve.py`` owns those).

Per tick the serve loop hands every waiting frame message to :meth:`ForecastService.ingest`,
then every control request to :meth:`ForecastService.control`, then calls
:meth:`ForecastService.predict` once: one batched inference for all streams that received
a frame since their last prediction, each from its newest state. Frames that arrived
while a stream waited for inference are counted as ``skipped``, never worked through.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from forecaster.control.requests import (
    CHANGES_CONTROLS,
    Command,
    error_reply,
    ok_reply,
    parse_command,
)
from forecaster.control.stream_controls import Controls
from forecaster.data.proportions import forecast_in_proportions
from forecaster.net.spin import ArrivalClock
from forecaster.net.wire import (
    STREAM_ID,
    UNATTRIBUTED,
    ErrorReport,
    Frame,
    Prediction,
    WireError,
    decode_control,
    decode_frame,
    encode_control,
    encode_error,
    encode_prediction,
)
from forecaster.percentiles import summarize
from forecaster.serving.notices import Notices
from forecaster.serving.predictors import StreamPredictor
from forecaster.serving.settings import StreamConfig
from forecaster.serving.sharding import Shard
from forecaster.serving.stream_buffer import Gap, StreamBuffer

RATE_WINDOW_S = 2.0  # prediction rates in ``status`` are measured over this window
MAX_REPORT_CHARS = 200  # error report messages stay within every client's string limit


class Percentiles:
    """The most recent values of a quantity and their percentiles. Not thread-safe."""

    def __init__(self, size: int) -> None:
        self._values: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        """Record one value."""
        self._values.append(value)

    def summary(self) -> dict[str, float | int]:
        """``count``, ``p50``, ``p90``, ``p99``, ``max`` (only ``count`` when empty)."""
        if not self._values:
            return {"count": 0}
        values = np.fromiter(self._values, np.float64, len(self._values))
        return {"count": len(values), **summarize(values, digits=4)}


@dataclass
class StreamState:
    """Everything the service knows about one stream."""

    buffer: StreamBuffer
    controls: Controls
    last_seen: float  # monotonic time of the last accepted frame
    latency_ms: Percentiles  # receive-to-publish of this stream's predictions
    frames: int = 0
    predictions: int = 0
    skipped: int = 0
    pending: int = 0  # frames accepted with a full buffer since the last prediction
    newest_t_capture: float = 0.0
    newest_t_receive: float = 0.0
    gaps: Counter = field(default_factory=Counter)
    errors: Counter = field(default_factory=Counter)
    newest_seq: int = 0
    published: deque = field(default_factory=deque)  # monotonic times of recent predictions


class ForecastService:
    """Streams, controls, batched inference and statistics. Not thread-safe: the serve
    loop's single thread calls every method.

    Args:
        config: streaming settings.
        predictor: the batched, controllable predictor.
        layout_sizes: joints per known layout, for validating frames.
        shard: the streams this instance serves (``forecaster.serving.sharding``); all by default.
    """

    def __init__(
        self,
        config: StreamConfig,
        predictor: StreamPredictor,
        layout_sizes: Mapping[str, int],
        shard: Shard | None = None,
    ) -> None:
        if config.layout not in layout_sizes:
            raise WireError(
                "unknown_layout", f"unknown layout {config.layout!r}", list(layout_sizes)
            )
        self.config = config
        self.predictor = predictor
        self.shard = Shard() if shard is None else shard
        self.other_shards = 0  # frames dropped as other instances' streams
        self._layout_sizes = dict(layout_sizes)
        self.streams: dict[str, StreamState] = {}
        # no action yet; a later set_action without transition_frames gets the same
        self._initial_controls = Controls(transition_frames=config.default_transition_frames)
        self.default_controls = self._initial_controls
        self.errors: Counter = Counter()
        self.control_errors: Counter = Counter()
        self.dropped_streams = 0
        self.batches = 0
        # when each stream's next frame is due; kept only for a serve loop that spins
        self.arrivals = ArrivalClock() if config.spin.enabled else None
        self.totals: Counter = Counter()  # frames, predictions, skipped over all streams ever
        # lost input (silent streams, streams beyond max_streams, skipped frames) for the log
        self.notices = Notices(
            {"timeout": config.silence_timeout_s, "max_streams": config.max_streams}
        )
        self._started = time.monotonic()
        self._latency_ms = Percentiles(config.stats_window)
        self._inference_ms = Percentiles(config.stats_window)
        self._batch_size = Percentiles(config.stats_window)

    # -- frames -------------------------------------------------------------------------

    def ingest(self, parts: Sequence[bytes], t_receive: float, now: float) -> list[bytes]:
        """Take one frame message.

        Args:
            parts: the multipart message as received.
            t_receive: wall-clock receive time (``time.time()``), reported in predictions.
            now: monotonic time, for the silence timeout.

        Returns:
            The message to publish: the frame itself (echoed on the output for recorders
            and viewers), or an ``error.<stream>`` report. Nothing else changes on error.
            Nothing (``[]``) for a frame of another shard's stream.
        """
        if not self.shard.owns_topic(parts[0] if parts else b""):
            self.other_shards += 1
            return []
        try:
            frame = decode_frame(parts, self.config.limits, self._layout_sizes)
        except WireError as error:
            return self._reject(_topic_stream(parts), error.seq, error)
        try:
            self._accept(frame, t_receive, now)
        except WireError as error:
            return self._reject(frame.stream, frame.seq, error)
        return list(parts)

    def _accept(self, frame: Frame, t_receive: float, now: float) -> None:
        config = self.config
        if frame.layout != config.layout:
            raise WireError(
                "wrong_layout",
                f"this service predicts {config.layout!r}, got {frame.layout!r}",
                [config.layout],
            )
        state = self.streams.get(frame.stream)
        if state is None:
            if len(self.streams) >= config.max_streams:
                self.notices.note("too_many_streams", frame.stream)
                raise WireError("too_many_streams", f"already serving {config.max_streams} streams")
            state = StreamState(
                StreamBuffer(config), self.default_controls, now, Percentiles(config.stats_window)
            )
        state.buffer.check(frame.seq, frame.t_capture)
        self.streams[frame.stream] = state
        gap = state.buffer.push(frame.seq, frame.t_capture, frame.joints)
        if gap is not Gap.NONE:
            state.gaps[gap.value] += 1
        if gap is Gap.RESET:
            state.pending = 0
        if self.arrivals is not None:
            self.arrivals.observe(frame.stream, frame.t_capture, t_receive, now)
        state.frames += 1
        self.totals["frames"] += 1
        state.last_seen = now
        state.newest_seq = frame.seq
        state.newest_t_capture = frame.t_capture
        state.newest_t_receive = t_receive
        if state.buffer.full:
            state.pending += 1

    def _reject(self, stream: str, seq: int | None, error: WireError) -> list[bytes]:
        self.errors[error.code] += 1
        if stream in self.streams:
            self.streams[stream].errors[error.code] += 1
        message = str(error)[:MAX_REPORT_CHARS]
        report = ErrorReport(stream, error.code, message, time.time(), seq, error.choices)
        return encode_error(report)

    # -- inference ----------------------------------------------------------------------

    def waiting_for_frames(self) -> bool:
        """Whether some stream ready to predict has no new frame yet this tick.

        The serve loop keeps gathering a tick's burst of frames into one batch while this
        holds (and frames keep coming); with every ready stream pending, or one stream,
        there is nothing to wait for.
        """
        ready = [state.pending for state in self.streams.values() if state.buffer.full]
        return any(ready) and not all(ready)

    def predict(self, now: float) -> list[list[bytes]]:
        """One batched inference for every stream with a new frame since its last prediction.

        Args:
            now: monotonic time, for prediction rates.

        Returns:
            The prediction messages (or ``inference_failed`` errors) to publish.
        """
        due = [(name, state) for name, state in self.streams.items() if state.pending > 0]
        if not due:
            return []
        config = self.config
        observed = np.stack(
            [state.buffer.window().reshape(config.buffer_frames, -1) for _, state in due]
        )
        controls = [state.controls for _, state in due]
        start = time.perf_counter()
        try:
            future = self._forecast(observed, controls)
            if future.shape != (len(due), config.horizon, observed.shape[2]):
                raise ValueError(f"predictor returned shape {future.shape}")
        except Exception as error:  # a failing model must not stop the service
            return [self._inference_failed(name, state, error) for name, state in due]
        inference_ms = (time.perf_counter() - start) * 1e3
        t_publish = time.time()
        self.batches += 1
        self._inference_ms.add(inference_ms)
        self._batch_size.add(len(due))
        # hostile but finite input (say 1e38 mm) can overflow to Inf, which no client accepts
        finite = np.isfinite(future).reshape(len(due), -1).all(axis=1)
        return [
            self._publish(name, state, future[row], t_publish, now)
            if finite[row]
            else self._inference_failed(name, state, ValueError("non-finite prediction"))
            for row, (name, state) in enumerate(due)
        ]

    def _publish(
        self, name: str, state: StreamState, future: np.ndarray, t_publish: float, now: float
    ) -> list[bytes]:
        if state.pending > 1:
            self.notices.note("skipped", name, state.pending - 1)
        state.skipped += state.pending - 1
        self.totals["skipped"] += state.pending - 1
        self.totals["predictions"] += 1
        prediction = Prediction(
            stream=name,
            seq=state.predictions,
            input_seq=state.newest_seq,
            t_capture=state.newest_t_capture,
            t_receive=state.newest_t_receive,
            t_publish=t_publish,
            rate_hz=self.config.rate_hz,
            model=self.predictor.name,
            controls=state.controls.to_wire(),
            skipped=state.pending - 1,
            joints=future.reshape(self.config.horizon, -1, 3),
            layout=self.config.layout,
        )
        state.pending = 0
        state.predictions += 1
        state.published.append(now)
        while state.published[0] < now - RATE_WINDOW_S:
            state.published.popleft()
        latency = (t_publish - state.newest_t_receive) * 1e3
        state.latency_ms.add(latency)
        self._latency_ms.add(latency)
        return encode_prediction(prediction)

    def _forecast(self, observed: np.ndarray, controls: list[Controls]) -> np.ndarray:
        """The predictor's forecast of (B, T, J * 3) windows, through the proportion
        normalisation that ``StreamConfig.normalize_proportions`` asks for."""
        config = self.config
        return forecast_in_proportions(
            lambda windows: self.predictor.predict(windows, config.horizon, controls),
            observed, config.layout, config.normalize_proportions,
        )  # fmt: skip

    def _inference_failed(self, name: str, state: StreamState, error: Exception) -> list[bytes]:
        state.pending = 0
        state.errors["inference_failed"] += 1
        self.errors["inference_failed"] += 1
        message = f"inference failed: {type(error).__name__}: {error}"[:MAX_REPORT_CHARS]
        report = ErrorReport(name, "inference_failed", message, time.time(), state.newest_seq)
        return encode_error(report)

    def expire(self, now: float) -> list[str]:
        """Drop streams without an accepted frame for ``silence_timeout_s``; return their ids."""
        limit = now - self.config.silence_timeout_s
        silent = [name for name, state in self.streams.items() if state.last_seen < limit]
        for name in silent:
            del self.streams[name]
            self.notices.note("silent", name)
            if self.arrivals is not None:
                self.arrivals.forget(name)
        self.dropped_streams += len(silent)
        return silent

    # -- control ------------------------------------------------------------------------

    def control(self, body: Sequence[bytes], now: float) -> bytes:
        """Answer one control request (every request gets a reply).

        Args:
            body: the request's message parts after the routing envelope: one msgpack map.
            now: monotonic time, for status ages and rates.

        Returns:
            The msgpack reply.
        """
        name: Any = None
        try:
            if len(body) != 1:
                raise WireError(
                    "bad_parts", f"a control request is 1 msgpack part, not {len(body)}"
                )
            request = decode_control(body[0], self.config.limits)
            name = request.get("cmd")
            command = parse_command(request, self.config.horizon)
            reply = ok_reply(command.name, command.stream, self._execute(command, now))
        except WireError as error:
            self.control_errors[error.code] += 1
            reply = error_reply(name, error)
        return encode_control(reply)

    def _execute(self, command: Command, now: float) -> dict[str, Any]:
        if command.stream is not None and command.stream not in self.streams:
            raise WireError(
                "unknown_stream",
                f"{command.name}: no stream {command.stream!r}",
                sorted(self.streams),
            )
        if command.name == "status":
            return self.status(now, command.stream)
        if command.name == "stats":
            return self.stats(command.stream)
        targets = [command.stream] if command.stream else list(self.streams)
        if command.name in CHANGES_CONTROLS:
            transition = self.config.default_transition_frames
            if command.stream is None:
                self.default_controls = command.apply(self.default_controls, transition)
            for name in targets:
                state = self.streams[name]
                state.controls = command.apply(state.controls, transition)
        else:  # reset: empty buffers, controls back to the defaults
            if command.stream is None:
                self.default_controls = _reset(self.default_controls, self._initial_controls)
            for name in targets:
                state = self.streams[name]
                state.buffer.clear()
                state.pending = 0
                state.controls = _reset(state.controls, self.default_controls)
        return self._controls_state(command.stream)

    def _controls_state(self, stream: str | None) -> dict[str, Any]:
        names = [stream] if stream else sorted(self.streams)
        state: dict[str, Any] = {
            "controls": {name: self.streams[name].controls.to_wire() for name in names}
        }
        if stream is None:
            state["default"] = self.default_controls.to_wire()
        return state

    def status(self, now: float, stream: str | None = None) -> dict[str, Any]:
        """Service and per-stream state: buffer fill, rates, counts, model, runtime,
        whether its forecasts are mirror-averaged, and how bone proportions are handled."""
        config = self.config
        names = [stream] if stream else sorted(self.streams)
        return {
            "model": self.predictor.name,
            "runtime": self.predictor.runtime,
            "mirror_average": self.predictor.mirror_average,
            "normalize_proportions": config.normalize_proportions,
            "model_proportions": self.predictor.normalize_proportions,
            "shard": str(self.shard),
            "other_shard_frames": self.other_shards,
            "layout": config.layout,
            "rate_hz": config.rate_hz,
            "buffer_frames": config.buffer_frames,
            "horizon": config.horizon,
            "uptime_s": now - self._started,
            "batches": self.batches,
            "totals": {key: self.totals[key] for key in ("frames", "predictions", "skipped")},
            "dropped_streams": self.dropped_streams,
            "errors": dict(self.errors),
            "control_errors": dict(self.control_errors),
            "default_controls": self.default_controls.to_wire(),
            "streams": {name: self._stream_status(self.streams[name], now) for name in names},
        }

    def _stream_status(self, state: StreamState, now: float) -> dict[str, Any]:
        return {
            "buffer_fill": state.buffer.fill,
            "input_rate_hz": round(state.buffer.input_rate_hz, 3),
            "prediction_rate_hz": round(_rate(state.published, now), 3),
            "frames": state.frames,
            "predictions": state.predictions,
            "skipped": state.skipped,
            "gaps": dict(state.gaps),
            "errors": dict(state.errors),
            "last_seq": state.buffer.last_seq,
            "silent_s": now - state.last_seen,
            "controls": state.controls.to_wire(),
        }

    def stats(self, stream: str | None = None) -> dict[str, Any]:
        """Latency percentiles: receive-to-publish per prediction, inference per batch."""
        names = [stream] if stream else sorted(self.streams)
        return {
            "latency_ms": self._latency_ms.summary(),
            "inference_ms": self._inference_ms.summary(),
            "batch_size": self._batch_size.summary(),
            "streams": {name: self.streams[name].latency_ms.summary() for name in names},
        }


def _reset(controls: Controls, target: Controls) -> Controls:
    """``controls`` set to ``target``'s fields, its revision incremented only if they change."""
    wanted = {f.name: getattr(target, f.name) for f in fields(target) if f.name != "revision"}
    return controls.changed(**wanted)


def _rate(times: deque, now: float) -> float:
    """Events per second over the last ``RATE_WINDOW_S`` of ``times`` (oldest first)."""
    recent = sum(1 for t in times if t >= now - RATE_WINDOW_S)
    if not recent:
        return 0.0
    return recent / max(now - times[-recent], RATE_WINDOW_S / recent)


def _topic_stream(parts: Sequence[bytes]) -> str:
    """The stream id named by a message's topic, or ``*`` where there is none."""
    if not parts:
        return UNATTRIBUTED
    _, _, named = bytes(parts[0]).decode("utf-8", "replace").partition(".")
    return named if STREAM_ID.fullmatch(named) else UNATTRIBUTED
