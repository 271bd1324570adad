"""The viewer's web server: the page, its metadata, and one WebSocket per browser tab.

Routes (all GET):

- ``/``: the page (``static/index.html``); ``/static/...``: its script and style sheet.
- ``/api/meta``: actions, chains, each layout's bones and joint chains, limits.
- ``/api/streams``: the stream list the page shows, as JSON.
- ``/ws``: the WebSocket. The server sends ``hello`` (the metadata), then ``streams`` every
  ``list_interval_s`` and, for the tab's selected stream, ``stream`` (its latest frame and
  prediction) whenever it changed, at most ``fps`` times a second. The tab sends
  ``{"type": "select", "stream": ID or null}`` and ``{"type": "control", "id": N, "cmd": ...,
  "stream": ..., ...parameters}``; a control request is answered by ``reply`` (the service's
  reply, or the validator's). Anything else gets ``{"type": "error", "error": ...}`` back
  and the connection carries on.

Each tab has one sender task that wakes at display rate and sends only the newest state,
so a slow or stalled tab never makes anything queue up: it just sees fewer updates (counted
in ``late``), and aiohttp's heartbeat closes a tab that stops answering.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from forecaster.data.h36m import ACTIONS
from forecaster.data.skeleton import (
    CHAIN_NAMES,
    LAYOUTS,
    chains,
    layout_edges,
    layout_joint_names,
)
from forecaster.net.keys import ClientKeys
from forecaster.net.wire import WireError, check_stream_id
from forecaster.serving.settings import StreamConfig
from forecaster.viewer.feed import Feed
from forecaster.viewer.relay import ControlRelay
from forecaster.viewer.state import StreamTable, ViewerConfig

STATIC = Path(__file__).resolve().parent / "static"
HEARTBEAT_S = 10.0  # ping period; a tab that does not answer within half of it is closed
HOUSEKEEPING_S = 1.0
MAX_HTTP_BODY_BYTES = 4_096  # the page only ever GETs


def layout_meta(layout: str) -> dict[str, Any]:
    """A layout's joint names, bones (parent, child) and the chain of each joint."""
    per_joint = ["torso"] * len(layout_joint_names(layout))
    for chain, joints in chains(layout).items():
        for joint in joints:
            per_joint[joint] = chain
    return {
        "joints": list(layout_joint_names(layout)),
        "edges": [list(edge) for edge in layout_edges(layout)],
        "joint_chain": per_joint,
    }


def _finite(value: Any) -> Any:
    """``value`` with NaN and infinities as None (JSON has no such numbers)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: _finite(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(item) for item in value]
    return value


def _dumps(message: dict[str, Any]) -> str:
    try:
        return json.dumps(message, allow_nan=False, separators=(",", ":"))
    except ValueError:  # a non-finite number somewhere, e.g. in a service's stats reply
        return json.dumps(_finite(message), allow_nan=False, separators=(",", ":"))


@dataclass(eq=False)  # tabs are kept in a set: identity, not value
class _Tab:
    """One connected browser tab (used by the event loop only)."""

    ws: web.WebSocketResponse
    selected: str | None = None
    sent_version: int | None = None
    late: int = 0  # display ticks missed because a send to this tab took too long
    lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    tasks: set[asyncio.Task] = field(default_factory=set)

    async def send(self, message: dict[str, Any]) -> None:
        async with self.lock:  # whole messages in order: the sender and replies share it
            await self.ws.send_str(_dumps(message))

    async def error(self, text: str) -> None:
        await self.send({"type": "error", "error": text})


class Viewer:
    """The web server of ``forecaster view``: :meth:`application` builds the aiohttp app.

    The feed thread and the control relay start with the app and stop with it. Use from
    one event loop.

    Args:
        config: the viewer's settings.
        predictions: the service's prediction endpoints.
        control: the service's control endpoint.
        curve: CurveZMQ client keys, for a service run with ``--curve-dir``.
    """

    def __init__(
        self,
        config: ViewerConfig,
        predictions: Sequence[str],
        control: str,
        curve: ClientKeys | None = None,
    ) -> None:
        self.config = config
        self.table = StreamTable(config)
        self.feed = Feed(self.table, predictions, curve)
        self.relay = ControlRelay(
            control, config.control_timeout_s, config.max_pending_controls, curve
        )
        self._tabs: set[_Tab] = set()
        defaults = StreamConfig()
        self.meta = {
            "actions": list(ACTIONS),
            "chains": list(CHAIN_NAMES),
            "layouts": {layout: layout_meta(layout) for layout in LAYOUTS},
            "horizon": defaults.horizon,
            "default_transition_frames": defaults.default_transition_frames,
            "predictions": list(predictions),
            "control": control,
            "config": asdict(config),
        }

    def application(self) -> web.Application:
        """The aiohttp application (routes, start-up and clean-up)."""
        app = web.Application(client_max_size=MAX_HTTP_BODY_BYTES)
        app.router.add_get("/", self._index)
        app.router.add_get("/api/meta", self._meta)
        app.router.add_get("/api/streams", self._streams)
        app.router.add_get("/ws", self._websocket)
        app.router.add_static("/static/", STATIC, show_index=False, follow_symlinks=False)
        app.cleanup_ctx.append(self._lifetime)
        app.on_shutdown.append(self._close_tabs)
        return app

    async def _lifetime(self, app: web.Application) -> Any:
        await asyncio.to_thread(self.feed.start)
        housekeeping = asyncio.create_task(self._housekeeping())
        yield
        housekeeping.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await housekeeping
        await asyncio.to_thread(self.feed.close)
        await asyncio.to_thread(self.relay.close)

    async def _housekeeping(self) -> None:
        while True:
            await asyncio.sleep(HOUSEKEEPING_S)
            self.table.forget_silent(time.monotonic())

    async def _close_tabs(self, app: web.Application) -> None:
        for tab in list(self._tabs):
            await tab.ws.close(code=1001, message=b"viewer shutting down")

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    async def _meta(self, request: web.Request) -> web.Response:
        return web.json_response(self.meta)

    def streams_message(self) -> dict[str, Any]:
        """The ``streams`` message: every stream's list entry and the feed's state."""
        now = time.monotonic()
        feed = {**self.table.feed_summary(now), "rejected": self.feed.rejected}
        return {"type": "streams", "streams": self.table.summaries(now), "feed": feed}

    async def _streams(self, request: web.Request) -> web.Response:
        return web.json_response(self.streams_message())

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(
            max_msg_size=self.config.max_ws_message_bytes, heartbeat=HEARTBEAT_S
        )
        if not ws.can_prepare(request).ok:
            raise web.HTTPBadRequest(text="/ws is a WebSocket endpoint: connect with ws://\n")
        if len(self._tabs) >= self.config.max_clients:
            raise web.HTTPServiceUnavailable(
                text=f"the viewer serves at most {self.config.max_clients} tabs at once\n"
            )
        await ws.prepare(request)
        tab = _Tab(ws)
        self._tabs.add(tab)
        sender: asyncio.Task | None = None
        try:
            await tab.send({"type": "hello", **self.meta})
            sender = asyncio.create_task(self._send_loop(tab))
            async for message in ws:
                if message.type == WSMsgType.TEXT:
                    await self._on_text(tab, message.data)
                elif message.type == WSMsgType.BINARY:
                    await tab.error("binary messages are not understood; send JSON text")
        except ConnectionError:
            pass  # the tab went away mid-send
        finally:
            self._tabs.discard(tab)
            for task in (sender, *tab.tasks):
                if task is not None:
                    task.cancel()
        return ws

    async def _send_loop(self, tab: _Tab) -> None:
        period = 1.0 / self.config.fps
        next_list = 0.0
        try:
            while not tab.ws.closed:
                start = time.monotonic()
                if start >= next_list:
                    await tab.send({**self.streams_message(), "late": tab.late})
                    next_list = start + self.config.list_interval_s
                await self._send_selected(tab)
                spent = time.monotonic() - start
                tab.late += int(spent // period)
                await asyncio.sleep(max(0.0, period - spent))
        except ConnectionError:
            pass  # closed under us: the receive loop ends too

    async def _send_selected(self, tab: _Tab) -> None:
        stream = tab.selected
        if stream is None:
            return
        version = self.table.version(stream)
        if version is None or version == tab.sent_version:
            return
        detail = self.table.detail(stream, time.monotonic())
        if detail is not None:
            tab.sent_version = detail["version"]
            await tab.send({"type": "stream", **detail})

    async def _on_text(self, tab: _Tab, text: str) -> None:
        size = len(text.encode())
        if size > self.config.max_request_bytes:
            await tab.error(
                f"message of {size} bytes exceeds the limit of {self.config.max_request_bytes}"
            )
            return
        try:
            message = json.loads(text)
        except (ValueError, RecursionError) as error:
            await tab.error(f"malformed JSON: {str(error)[:80]}")
            return
        kind = message.get("type") if isinstance(message, dict) else None
        if kind == "select":
            await self._select(tab, message)
        elif kind == "control":
            await self._control(tab, message)
        else:
            await tab.error("expected a JSON object with type 'select' or 'control'")

    async def _select(self, tab: _Tab, message: dict[str, Any]) -> None:
        stream = message.get("stream")
        try:
            tab.selected = None if stream is None else check_stream_id(stream)
        except WireError as error:
            await tab.error(f"select: {error}")
            return
        tab.sent_version = None
        await tab.send({"type": "selected", "stream": tab.selected})

    async def _control(self, tab: _Tab, message: dict[str, Any]) -> None:
        ident = message.get("id")
        if ident is not None and type(ident) is not int:
            await tab.error("control: 'id' must be an integer")
            return
        request = {key: value for key, value in message.items() if key not in ("type", "id")}
        task = asyncio.create_task(self._relay(tab, ident, request))
        tab.tasks.add(task)
        task.add_done_callback(tab.tasks.discard)

    async def _relay(self, tab: _Tab, ident: int | None, request: dict[str, Any]) -> None:
        stream = request.get("stream")
        horizon = self.table.horizon(stream if isinstance(stream, str) else None)
        reply = await self.relay.send(request, horizon)
        with contextlib.suppress(ConnectionError):
            await tab.send({"type": "reply", "id": ident, "reply": reply})
