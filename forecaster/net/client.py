"""Client library for ``forecaster serve``: publish frames, receive predictions, send controls.

The service binds all three endpoints; clients connect, so any number of them can come
and go, and they carry on by themselves when the service restarts (ZeroMQ reconnects).
A 3D pose estimator integrates in five lines::

    from forecaster.net.client import FramePublisher

    with FramePublisher() as publisher:           # tcp://127.0.0.1:5570 by default
        for joints, t_capture in estimator:       # (17, 3) mm, h36m17 order; seconds
            publisher.publish("cam0", joints, t_capture)

Each class owns one ZeroMQ socket. ZeroMQ sockets must not be shared between threads,
so none of these classes is thread-safe: use one instance per thread. Against a service
run with CurveZMQ (``serve --curve-dir``), pass ``curve=load_client_keys(DIR)``
(``forecaster.net.keys``) to each.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Self

import numpy as np
import zmq

from forecaster.errors import ForecasterError
from forecaster.net.endpoints import DEFAULT_ENDPOINTS, DEFAULT_SOCKET_HWM
from forecaster.net.keys import ClientKeys
from forecaster.net.security import secure_client
from forecaster.net.spin import ArrivalClock, SpinConfig, SpinPlanner
from forecaster.net.wire import (
    DEFAULT_LAYOUT,
    ERROR,
    FRAME,
    PRED,
    REPLY_LIMITS,
    Frame,
    Message,
    Prediction,
    WireError,
    WireLimits,
    check_stream_id,
    decode_control,
    decode_message,
    encode_control,
    encode_frame,
    topic,
)

DEFAULT_LIMITS = WireLimits()  # what the service's own decoder accepts by default

SEND_HWM = 100  # frames queued per connection before a publisher drops the newest
SPIN_HOUSEKEEPING_S = 0.05  # longest block of a spinning subscriber between re-plans


class _Socket:
    """Owns a socket and, unless one is given, its context; closes both."""

    def __init__(self, kind: int, context: zmq.Context | None, curve: ClientKeys | None) -> None:
        self._own_context = context is None
        self._context = zmq.Context() if context is None else context
        self._kind = kind
        self._curve = curve
        self._socket = self._new_socket()

    def _new_socket(self) -> zmq.Socket:
        socket = self._context.socket(self._kind)
        socket.setsockopt(zmq.LINGER, 0)
        if self._curve is not None:
            secure_client(socket, self._curve)
        return socket

    def _connect_all(self, endpoints: str | Sequence[str]) -> None:
        """Connect to one endpoint or to each of several (scale-out: every instance)."""
        for endpoint in [endpoints] if isinstance(endpoints, str) else endpoints:
            self._socket.connect(endpoint)

    def close(self) -> None:
        """Close the socket (and the context if this object created it)."""
        self._socket.close(linger=0)
        if self._own_context:
            self._context.term()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class FramePublisher(_Socket):
    """Publishes captured poses to the service's frame input (PUB, connects).

    Frames are never queued for a service that is not there (``ZMQ_IMMEDIATE``), and at
    most ``hwm`` are queued for a slow one, so a late frame is dropped rather than stale.
    Not thread-safe.

    Args:
        endpoint: the service's frame endpoint, or several: the frame endpoints of every
            instance of a sharded service (each keeps its own streams, see
            ``forecaster/serving/sharding.py``).
        layout: skeleton layout of the published joints.
        context: a ZeroMQ context to share; by default the publisher makes its own.
        hwm: send high-water mark.
        curve: CurveZMQ client keys, for a service run with ``--curve-dir``.
    """

    def __init__(
        self,
        endpoint: str | Sequence[str] = DEFAULT_ENDPOINTS.frames,
        *,
        layout: str = DEFAULT_LAYOUT,
        context: zmq.Context | None = None,
        hwm: int = SEND_HWM,
        curve: ClientKeys | None = None,
    ) -> None:
        super().__init__(zmq.PUB, context, curve)
        self._socket.setsockopt(zmq.IMMEDIATE, 1)
        self._socket.setsockopt(zmq.SNDHWM, hwm)
        self._connect_all(endpoint)
        self.layout = layout
        self._next_seq: dict[str, int] = {}

    def publish(
        self,
        stream: str,
        joints: np.ndarray,
        t_capture: float | None = None,
        seq: int | None = None,
    ) -> int:
        """Publish one pose.

        Args:
            stream: stream id (1-64 characters of A-Z a-z 0-9 _ -), e.g. the camera.
            joints: (J, 3) joint positions in mm, in the publisher's layout order.
            t_capture: capture time in seconds (default: now, ``time.time()``); it must
                increase from frame to frame of a stream.
            seq: sequence number (default: one more than the last for this stream).

        Returns:
            The sequence number sent.
        """
        check_stream_id(stream)
        joints = np.asarray(joints, dtype=np.float32)
        if joints.ndim != 2 or joints.shape[1] != 3:
            raise ForecasterError(f"joints must be (J, 3), got shape {joints.shape}")
        seq = self._next_seq.get(stream, 0) if seq is None else seq
        t_capture = time.time() if t_capture is None else t_capture
        self._socket.send_multipart(
            encode_frame(Frame(stream, seq, t_capture, joints, self.layout))
        )
        self._next_seq[stream] = seq + 1
        return seq


class PredictionSubscriber(_Socket):
    """Receives the service's output (SUB, connects): predictions, and optionally the
    echoed input frames and error reports. Not thread-safe.

    A subscriber that reads too slowly loses messages (the service never waits for it):
    beyond ``hwm`` queued here and the service's own high-water mark, ZeroMQ drops them.
    Lost predictions are counted in :attr:`missed` from gaps in each stream's
    prediction ``seq``; messages that fail to decode in :attr:`rejected`.

    Args:
        endpoint: the service's prediction endpoint, or those of every instance of a
            sharded service (each stream's predictions come from exactly one of them).
        streams: stream ids to receive (default: all).
        kinds: message kinds: any of ``"pred"``, ``"frame"``, ``"error"``.
        context: a ZeroMQ context to share; by default the subscriber makes its own.
        limits: decoder limits.
        hwm: receive high-water mark (messages queued here before ZeroMQ drops).
        curve: CurveZMQ client keys, for a service run with ``--curve-dir``.
        spin: busy-poll for each stream's next message (``forecaster.net.spin``): block
            until ``spin.lead_s`` before it is due, then poll without sleeping until it
            comes. Saves the kernel wake-up, for subscribers on a machine with a core
            to spare that need every fraction of a millisecond, at a few % of a core;
            None (the default) always blocks.
    """

    def __init__(
        self,
        endpoint: str | Sequence[str] = DEFAULT_ENDPOINTS.predictions,
        *,
        streams: Sequence[str] | None = None,
        kinds: Sequence[str] = (PRED,),
        context: zmq.Context | None = None,
        limits: WireLimits = DEFAULT_LIMITS,
        hwm: int = DEFAULT_SOCKET_HWM,
        curve: ClientKeys | None = None,
        spin: SpinConfig | None = None,
    ) -> None:
        super().__init__(zmq.SUB, context, curve)
        self._socket.setsockopt(zmq.RCVHWM, hwm)
        self._spin = SpinPlanner(spin) if spin is not None and spin.enabled else None
        self._arrivals = ArrivalClock()
        for kind in kinds:
            if kind not in (PRED, FRAME, ERROR):
                self.close()
                raise ForecasterError(
                    f"unknown message kind {kind!r}; choose from pred, frame, error"
                )
        self._topics = None if streams is None else {topic(k, s) for k in kinds for s in streams}
        prefixes = [f"{k}.".encode() for k in kinds] if self._topics is None else self._topics
        for prefix in prefixes:
            self._socket.setsockopt(zmq.SUBSCRIBE, prefix)
        self._connect_all(endpoint)
        self._limits = limits
        self.rejected = 0  # messages that failed to decode
        self.missed = 0  # predictions lost on the way (gaps in a stream's prediction seq)
        self._next_seq: dict[str, int] = {}

    def receive(self, timeout_s: float | None = None) -> Message | None:
        """The next message, or None after ``timeout_s`` (None waits forever)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while True:
            if not self._wait(deadline):
                return None
            parts = self._socket.recv_multipart()
            # topics are matched by prefix: "pred.cam1" also matches "pred.cam10"
            if self._topics is not None and parts[0] not in self._topics:
                continue
            try:
                message = decode_message(parts, self._limits)
            except WireError:
                self.rejected += 1
                continue
            if self._spin is not None and isinstance(message, Prediction | Frame):
                self._arrivals.observe(parts[0].decode(), message.t_capture, time.time(),
                                       time.monotonic())  # fmt: skip
            if isinstance(message, Prediction):
                self._count_missed(message)
            return message

    def _wait(self, deadline: float | None) -> bool:
        """Whether a message is ready before ``deadline`` (monotonic; None: forever)."""
        if self._spin is None:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            return bool(self._socket.poll(None if wait is None else int(wait * 1000)))
        late = self._spin.config.late_s
        while True:
            now = time.monotonic()
            left = SPIN_HOUSEKEEPING_S if deadline is None else deadline - now
            if left <= 0:
                return bool(self._socket.poll(0))
            due = self._arrivals.next_due(now - late)
            if self._spin.wait(self._socket.poll, due, min(left, SPIN_HOUSEKEEPING_S), deadline):
                return True

    def _count_missed(self, prediction: Prediction) -> None:
        expected = self._next_seq.get(prediction.stream)
        # a lower seq means a restarted service or a dropped and restarted stream
        if expected is not None and prediction.seq > expected:
            self.missed += prediction.seq - expected
        self._next_seq[prediction.stream] = prediction.seq + 1

    def latest(self, timeout_s: float = 0.0) -> dict[str, Prediction]:
        """Drain waiting messages; the newest prediction of each stream that had one.

        Args:
            timeout_s: how long to wait for the first message.
        """
        newest: dict[str, Prediction] = {}
        message = self.receive(timeout_s)
        while message is not None:
            if isinstance(message, Prediction):
                newest[message.stream] = message
            message = self.receive(0.0)
        return newest


class ControlClient(_Socket):
    """Sends control requests to the service (REQ, connects) and returns the replies.

    A request that gets no reply within ``timeout_s`` is sent again on a fresh REQ socket
    (a REQ socket that lost its reply can never send again), up to ``retries`` times.
    A send that cannot start within ``timeout_s`` (no connection: the service refused
    this client's key) counts as a timeout too, so no call blocks for longer than
    ``(retries + 1) * 2 * timeout_s``. Every command is safe to repeat. Not thread-safe.

    Args:
        endpoint: the service's control endpoint.
        timeout_s: how long to wait for each reply.
        retries: further attempts after a timeout.
        context: a ZeroMQ context to share; by default the client makes its own.
        curve: CurveZMQ client keys, for a service run with ``--curve-dir``.
    """

    def __init__(
        self,
        endpoint: str = DEFAULT_ENDPOINTS.control,
        *,
        timeout_s: float = 1.0,
        retries: int = 2,
        context: zmq.Context | None = None,
        curve: ClientKeys | None = None,
    ) -> None:
        self.endpoint = endpoint
        self._timeout_ms = max(1, int(timeout_s * 1000))
        self._retries = retries
        super().__init__(zmq.REQ, context, curve)
        self._socket.connect(endpoint)

    def _new_socket(self) -> zmq.Socket:
        socket = super()._new_socket()
        socket.setsockopt(zmq.SNDTIMEO, self._timeout_ms)  # REQ blocks without a peer
        return socket

    def _reconnect(self) -> None:
        self._socket.close(linger=0)
        self._socket = self._new_socket()
        self._socket.connect(self.endpoint)

    def request(self, cmd: str, stream: str | None = None, **params: Any) -> dict[str, Any]:
        """Send one command and return the service's reply.

        Args:
            cmd: ``set_action``, ``override_chain``, ``clear_overrides``, ``reset``,
                ``status`` or ``stats``.
            stream: the stream addressed; None for all streams.
            **params: the command's parameters, e.g. ``action="walking"``.

        Returns:
            The reply map: ``{"ok": True, "state": ...}`` or ``{"ok": False, "error": ...,
            "choices": [...]}``.

        Raises:
            ForecasterError: when no reply came after all attempts.
        """
        message: dict[str, Any] = {"cmd": cmd, **params}
        if stream is not None:
            message["stream"] = stream
        payload = encode_control(message)
        attempts = self._retries + 1
        for _ in range(attempts):
            try:
                self._socket.send(payload)
            except zmq.Again:
                self._reconnect()
                continue
            if self._socket.poll(self._timeout_ms):
                return decode_control(self._socket.recv(), REPLY_LIMITS)
            self._reconnect()
        hint = " with --curve-dir, and is this client's key authorized" if self._curve else ""
        raise ForecasterError(
            f"no reply from {self.endpoint} after {attempts} attempts of "
            f"{self._timeout_ms / 1000:g} s; is 'forecaster serve' running{hint}?"
        )
