"""Control requests from the page to the service, validated as ``forecaster control``'s are.

A request from a browser tab is checked with :func:`forecaster.control.requests.parse_command`
(what the service itself runs on every request) before it goes anywhere; a bad one gets the
same error reply the service would send, marked ``"source": "viewer"``. Good ones go to the
service through one ``ControlClient``, owned by one worker thread (ZeroMQ sockets are not
thread-safe), and its reply comes back marked ``"source": "service"``. At most
``max_pending`` requests wait at once; more are refused at once, never queued.
"""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zmq

from forecaster.control.requests import error_reply, parse_command
from forecaster.errors import ForecasterError
from forecaster.net.client import ControlClient
from forecaster.net.keys import ClientKeys
from forecaster.net.wire import WireError
from forecaster.serving.settings import StreamConfig

# the fields of a control request the page may send; anything else is the validator's to name
REQUEST_FIELDS = ("cmd", "stream", "action", "transition_frames", "overrides")


class ControlRelay:
    """Validates the page's control requests and forwards them to the service.

    Thread-safe for use from one event loop: :meth:`send` may be awaited by any number
    of tasks at once.

    Args:
        endpoint: the service's control endpoint.
        timeout_s: how long to wait for each reply (``ControlClient`` retries twice).
        max_pending: the most requests in flight at once.
        curve: CurveZMQ client keys, for a service run with ``--curve-dir``.
    """

    def __init__(
        self,
        endpoint: str,
        timeout_s: float,
        max_pending: int,
        curve: ClientKeys | None = None,
    ) -> None:
        self.endpoint = endpoint
        self._timeout_s = timeout_s
        self._curve = curve
        self._max_pending = max_pending
        self._pending = 0
        self._local = threading.local()
        self._clients: list[ControlClient] = []
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-control")

    def validate(self, request: dict[str, Any], horizon: int | None) -> dict[str, Any] | None:
        """The error reply for a request that fails validation, else None.

        Args:
            request: the page's request (its ``type`` and ``id`` already removed).
            horizon: the addressed stream's horizon, if known (else the default).
        """
        horizon = StreamConfig().horizon if horizon is None else horizon
        try:
            parse_command({"v": 1, **request}, horizon)
        except WireError as error:
            return {**error_reply(request.get("cmd"), error), "source": "viewer"}
        return None

    async def send(self, request: dict[str, Any], horizon: int | None) -> dict[str, Any]:
        """Validate ``request``, send it and return the reply (never raises for bad input)."""
        refused = self.validate(request, horizon)
        if refused is not None:
            return refused
        if self._pending >= self._max_pending:
            return _failure(request, "busy", f"{self._pending} control requests still waiting")
        self._pending += 1
        try:
            loop = asyncio.get_running_loop()
            return await loop.run_in_executor(self._executor, self._request, request)
        finally:
            self._pending -= 1

    def _request(self, request: dict[str, Any]) -> dict[str, Any]:
        """Send one request from the worker thread (its client is made there, on first use)."""
        params = {key: value for key, value in request.items() if key not in ("cmd", "stream")}
        try:
            reply = self._client().request(request["cmd"], request.get("stream"), **params)
        except WireError as error:  # an undecodable reply
            return _failure(request, "bad_reply", str(error))
        except ForecasterError as error:  # no reply after every attempt
            return _failure(request, "no_reply", str(error))
        except zmq.ZMQError as error:  # e.g. a control endpoint ZeroMQ cannot connect to
            return _failure(request, "no_reply", f"cannot reach {self.endpoint}: {error}")
        return {**reply, "source": "service"}

    def _client(self) -> ControlClient:
        client = getattr(self._local, "client", None)
        if client is None:
            client = ControlClient(self.endpoint, timeout_s=self._timeout_s, curve=self._curve)
            self._local.client = client
            self._clients.append(client)
        return client

    def close(self) -> None:
        """Wait for requests in flight, then close the client in its own thread."""
        self._executor.submit(self._close_clients).result()
        self._executor.shutdown(wait=True)

    def _close_clients(self) -> None:
        for client in self._clients:
            client.close()
        self._clients.clear()


def _failure(request: dict[str, Any], code: str, message: str) -> dict[str, Any]:
    cmd = request.get("cmd")
    return {
        "ok": False,
        "cmd": cmd if isinstance(cmd, str) else None,
        "code": code,
        "error": message,
        "choices": [],
        "source": "viewer",
    }
