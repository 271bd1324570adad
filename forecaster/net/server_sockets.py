"""The service's bound sockets, one small class per role (Pupil Labs' one class per socket).

``forecaster serve`` binds all three; clients connect (``forecaster.net.client``):

* :class:`FrameInput`: SUB, receives every topic (bad ones get an error report too);
* :class:`PredictionOutput`: PUB for ``pred.``, ``frame.`` and ``error.`` messages;
* :class:`ControlServer`: ROUTER, answers REQ (or delimiter-sending DEALER) clients.

Each binds as a CURVE server when given keys, closes without lingering and is not
thread-safe: one serve loop owns them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import zmq

from forecaster.errors import ForecasterError
from forecaster.net.endpoints import DEFAULT_SOCKET_HWM
from forecaster.net.keys import ServerKeys
from forecaster.net.security import secure_server

DEFAULT_MAX_TRANSPORT_BYTES = 1 << 20


@dataclass(frozen=True)
class SocketLimits:
    """What a bound socket holds and accepts.

    Attributes:
        hwm: ZeroMQ high-water mark (frame input and prediction output).
        max_transport_bytes: ZeroMQ ``MAXMSGSIZE`` (frame input and control): a peer
            sending a larger part is disconnected by ZeroMQ with no error report.
    """

    hwm: int = DEFAULT_SOCKET_HWM
    max_transport_bytes: int = DEFAULT_MAX_TRANSPORT_BYTES


def _bind(socket: zmq.Socket, endpoint: str, role: str, keys: ServerKeys | None) -> str:
    if keys is not None:
        secure_server(socket, keys)
    try:
        socket.bind(endpoint)
    except zmq.ZMQError as error:
        socket.close(linger=0)
        raise ForecasterError(f"cannot bind {role} endpoint {endpoint}: {error}") from None
    return socket.getsockopt_string(zmq.LAST_ENDPOINT)


class _BoundSocket:
    """A socket the serve loop binds (a CURVE server when ``keys`` are given) and closes
    without lingering; subclasses name its ZeroMQ type, role and options. Not thread-safe:
    the serve loop alone uses it."""

    KIND: int
    ROLE: str

    def __init__(
        self,
        context: zmq.Context,
        endpoint: str,
        limits: SocketLimits | None = None,
        keys: ServerKeys | None = None,
    ) -> None:
        self.socket = context.socket(self.KIND)
        self.socket.setsockopt(zmq.LINGER, 0)
        for option, value in self.options(limits or SocketLimits()).items():
            self.socket.setsockopt(option, value)
        self.endpoint = _bind(self.socket, endpoint, self.ROLE, keys)

    @staticmethod
    def options(limits: SocketLimits) -> dict[int, int | bytes]:
        """Socket options beyond ``LINGER``, set before binding."""
        return {}

    def close(self) -> None:
        """Close the socket."""
        self.socket.close(linger=0)


class FrameInput(_BoundSocket):
    """The frame input: a bound SUB socket receiving every topic (bad ones get an error
    report too)."""

    KIND, ROLE = zmq.SUB, "frames"

    @staticmethod
    def options(limits: SocketLimits) -> dict[int, int | bytes]:
        return {
            zmq.RCVHWM: limits.hwm,
            zmq.MAXMSGSIZE: limits.max_transport_bytes,
            zmq.SUBSCRIBE: b"",
        }

    def drain(self, limit: int) -> list[tuple[list[bytes], float]]:
        """Up to ``limit`` waiting messages, each with its wall-clock receive time."""
        messages = []
        while len(messages) < limit:
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            messages.append((parts, time.time()))
        return messages


class PredictionOutput(_BoundSocket):
    """The output: a bound PUB socket for ``pred.``, ``frame.`` and ``error.`` messages.
    Slow subscribers lose messages beyond the high-water mark, never slow the service."""

    KIND, ROLE = zmq.PUB, "predictions"

    @staticmethod
    def options(limits: SocketLimits) -> dict[int, int | bytes]:
        return {zmq.SNDHWM: limits.hwm}

    def send(self, parts: list[bytes]) -> None:
        """Publish one multipart message (already fully encoded)."""
        if parts:
            self.socket.send_multipart(parts)


class ControlServer(_BoundSocket):
    """The control endpoint: a bound ROUTER socket; REQ clients (or DEALER clients that
    send the empty delimiter frame) connect. Every request is answered."""

    KIND, ROLE = zmq.ROUTER, "control"

    @staticmethod
    def options(limits: SocketLimits) -> dict[int, int | bytes]:
        return {zmq.MAXMSGSIZE: limits.max_transport_bytes}

    def serve_waiting(self, answer: Callable[[list[bytes], float], bytes]) -> None:
        """Answer every waiting request: ``answer(request parts, monotonic now)`` -> reply."""
        while True:
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            split = 2 if len(parts) >= 2 and parts[1] == b"" else 1
            reply = answer(parts[split:], time.monotonic())
            self.socket.send_multipart([*parts[:split], reply])
