"""The viewer's HTTP and WebSocket endpoints against real ZeroMQ sockets and a real service.

Publishers here are real PUB sockets bound on tcp://127.0.0.1 sending wire-format messages
(``forecaster.net.wire``), as ``forecaster serve`` does; the control tests run a real
``forecaster serve`` (``tests/pipeline_harness.py``). Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import numpy as np
import zmq
from aiohttp import WSMsgType
from aiohttp.test_utils import TestClient, TestServer

from forecaster.data.h36m import ACTIONS
from forecaster.data.skeleton import layout_edges
from forecaster.net.wire import Frame, Prediction, encode_frame, encode_prediction
from forecaster.viewer.server import Viewer
from forecaster.viewer.state import ViewerConfig
from tests.pipeline_harness import clients, free_port, running_service, tcp_endpoints

TIMEOUT_S = 15.0
CONFIG = ViewerConfig(fps=30.0, list_interval_s=0.1, control_timeout_s=0.5)


@contextlib.asynccontextmanager
async def viewer_client(
    predictions: str, control: str, config: ViewerConfig = CONFIG
) -> AsyncIterator[TestClient]:
    """A running viewer (feed and relay included) and an HTTP client for it."""
    client = TestClient(TestServer(Viewer(config, [predictions], control).application()))
    await client.start_server()
    try:
        yield client
    finally:
        await client.close()


class Publisher:
    """A bound PUB socket publishing one frame and one prediction per stream per tick."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.PUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.SNDHWM, 100_000)
        self.socket.bind(endpoint)
        self.seq = 0

    def tick(self, streams: list[str], revision: int = 0) -> int:
        t = time.time()
        for stream in streams:
            joints = np.arange(25 * 17 * 3, dtype=np.float32).reshape(25, 17, 3) + self.seq
            controls = {"action": None, "transition_frames": 0, "overrides": {}}
            prediction = Prediction(
                stream, self.seq, self.seq, t, t, t, 25.0, "test",
                {**controls, "revision": revision}, 0, joints,
            )  # fmt: skip
            self.socket.send_multipart(encode_frame(Frame(stream, self.seq, t, joints[0])))
            self.socket.send_multipart(encode_prediction(prediction))
        self.seq += 1
        return self.seq - 1

    def close(self) -> None:
        self.socket.close(linger=0)
        self.context.term()


@contextlib.asynccontextmanager
async def publishing(endpoint: str, streams: list[str]) -> AsyncIterator[Publisher]:
    """A publisher ticking every 20 ms until the block ends (so the subscription settles)."""
    publisher = Publisher(endpoint)

    async def keep_ticking() -> None:
        while True:
            publisher.tick(streams)
            await asyncio.sleep(0.02)

    task = asyncio.create_task(keep_ticking())
    try:
        yield publisher
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        publisher.close()


async def receive(ws: Any, kind: str, until: Callable[[dict], bool] = lambda m: True) -> dict:
    """The next message of ``kind`` from the viewer that satisfies ``until``."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        message = await ws.receive(timeout=deadline - time.monotonic())
        assert message.type == WSMsgType.TEXT, f"connection ended: {message}"
        data = json.loads(message.data)
        if data["type"] == kind and until(data):
            return data
    raise AssertionError(f"no {kind} message within {TIMEOUT_S} s")


async def until_shown(ws: Any, publisher: Publisher) -> None:
    """Publish until the viewer shows the tab's selected stream (the subscription is up)."""
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        publisher.tick(["cam0"])
        with contextlib.suppress(asyncio.TimeoutError):
            message = await ws.receive(timeout=0.05)
            if message.type == WSMsgType.TEXT and json.loads(message.data)["type"] == "stream":
                return
    raise AssertionError(f"the viewer showed nothing within {TIMEOUT_S} s")


async def messages_within(ws: Any, seconds: float) -> list[dict]:
    """Every message the viewer sends within ``seconds``."""
    deadline = time.monotonic() + seconds
    out = []
    with contextlib.suppress(asyncio.TimeoutError):
        while (left := deadline - time.monotonic()) > 0:
            message = await ws.receive(timeout=left)
            assert message.type == WSMsgType.TEXT, f"connection ended: {message}"
            out.append(json.loads(message.data))
    return out


def unused_endpoint() -> str:
    return f"tcp://127.0.0.1:{free_port()}"


def run(body: Callable[[], Any]) -> None:
    asyncio.run(asyncio.wait_for(body(), 60))


def test_page_static_files_and_meta_are_served() -> None:
    async def body() -> None:
        async with viewer_client(unused_endpoint(), unused_endpoint()) as client:
            page = await client.get("/")
            assert page.status == 200 and 'id="skeleton"' in await page.text()
            for path, kind in (("/static/viewer.js", "javascript"), ("/static/viewer.css", "css")):
                response = await client.get(path)
                assert response.status == 200 and kind in response.content_type
            meta = await (await client.get("/api/meta")).json()
            assert meta["actions"] == list(ACTIONS)
            assert meta["layouts"]["h36m17"]["edges"] == [list(e) for e in layout_edges("h36m17")]
            assert meta["layouts"]["h36m17"]["joint_chain"][0] == "torso"
            streams = await (await client.get("/api/streams")).json()
            assert streams["streams"] == [] and streams["feed"]["silent_s"] is None

    run(body)


def test_hostile_http_requests_get_clear_answers() -> None:
    async def body() -> None:
        async with viewer_client(unused_endpoint(), unused_endpoint()) as client:
            traversal = await client.get("/static/../server.py")
            assert traversal.status in (403, 404)
            assert (await client.get("/static/%2e%2e/server.py")).status in (403, 404)
            assert (await client.get("/static/")).status in (403, 404)  # no listing
            assert (await client.post("/", data=b"x" * 100_000)).status == 405
            plain = await client.get("/ws")
            assert plain.status == 400 and "WebSocket endpoint" in await plain.text()
            assert (await client.get("/api/streams")).status == 200  # still serving

    run(body)


def test_websocket_pushes_the_selected_streams_latest_skeletons() -> None:
    predictions = unused_endpoint()

    async def body() -> None:
        async with (
            viewer_client(predictions, unused_endpoint()) as client,
            publishing(predictions, ["cam0", "cam1"]),
            client.ws_connect("/ws") as ws,
        ):
            hello = await receive(ws, "hello")
            assert hello["horizon"] == 25 and "h36m17" in hello["layouts"]
            listed = await receive(ws, "streams", lambda m: len(m["streams"]) == 2)
            assert [s["stream"] for s in listed["streams"]] == ["cam0", "cam1"]
            await ws.send_json({"type": "select", "stream": "cam1"})
            assert (await receive(ws, "selected"))["stream"] == "cam1"
            shown = await receive(ws, "stream", lambda m: m["prediction"] and m["frame"])
            assert shown["stream"] == "cam1"
            pred = shown["prediction"]
            assert pred["horizon"] == 25 and len(pred["joints"]) == 25 * 17 * 3
            assert pred["joints"][1] - pred["joints"][0] == 1.0  # np.arange, as published
            assert len(shown["frame"]["joints"]) == 17 * 3 and pred["controls"]["revision"] == 0

    run(body)


def test_hostile_websocket_messages_get_errors_and_the_connection_carries_on() -> None:
    async def body() -> None:
        async with (
            viewer_client(unused_endpoint(), unused_endpoint()) as client,
            client.ws_connect("/ws") as ws,
        ):
            await receive(ws, "hello")
            bad = {
                "not json": "malformed JSON",
                "[1, 2]": "expected a JSON object",
                '{"type": "launch"}': "expected a JSON object",
                "[" * 2000 + "]" * 2000: "malformed JSON",  # deeper than json's recursion
                '{"type": "select", "stream": "no spaces allowed"}': "stream id must be",
                '{"type": "control", "id": "seven", "cmd": "reset"}': "'id' must be an integer",
                json.dumps({"type": "select", "pad": "x" * 5000}): "exceeds the limit of 4096",
            }
            for text, expected in bad.items():
                await ws.send_str(text)
                assert expected in (await receive(ws, "error"))["error"]
            await ws.send_bytes(b"\x00\x01")
            assert "binary" in (await receive(ws, "error"))["error"]
            await ws.send_json({"type": "select", "stream": "cam0"})
            assert (await receive(ws, "selected"))["stream"] == "cam0"  # still answering
            await ws.send_str("x" * (CONFIG.max_ws_message_bytes + 1))
            closed = await ws.receive(timeout=TIMEOUT_S)
            while closed.type == WSMsgType.TEXT:  # updates sent before the close
                closed = await ws.receive(timeout=TIMEOUT_S)
            assert closed.type == WSMsgType.CLOSE and closed.data == 1009  # message too big
            assert (await client.get("/api/streams")).status == 200

    run(body)


def test_control_requests_are_validated_before_they_leave_the_viewer() -> None:
    async def body() -> None:
        async with (
            viewer_client(unused_endpoint(), unused_endpoint()) as client,
            client.ws_connect("/ws") as ws,
        ):
            await receive(ws, "hello")
            cases = [
                ({"cmd": "fly"}, "unknown_command"),
                ({"cmd": "set_action", "stream": "cam0", "action": "flying"}, "unknown_action"),
                ({"cmd": "set_action", "action": "walking", "transition_frames": 99}, "bad_value"),
                ({"cmd": "override_chain", "overrides": {"tail": "walking"}}, "unknown_chain"),
                ({"cmd": "reset", "colour": "red"}, "unknown_parameter"),
            ]
            for ident, (request, code) in enumerate(cases):
                await ws.send_json({"type": "control", "id": ident, **request})
                reply = (await receive(ws, "reply", lambda m, i=ident: m["id"] == i))["reply"]
                assert reply["ok"] is False and reply["code"] == code
                assert reply["source"] == "viewer"
            # valid, but nobody answers on the control endpoint: a clear failure, in time
            await ws.send_json({"type": "control", "id": 99, "cmd": "status"})
            reply = (await receive(ws, "reply"))["reply"]
            assert reply["ok"] is False and reply["code"] == "no_reply"
            assert "is 'forecaster serve' running" in reply["error"]

    run(body)


def test_a_tab_that_does_not_read_gets_the_latest_state_not_a_backlog() -> None:
    predictions = unused_endpoint()

    async def body() -> None:
        publisher = Publisher(predictions)
        try:
            async with (
                viewer_client(predictions, unused_endpoint()) as client,
                client.ws_connect("/ws") as ws,
            ):
                await ws.send_json({"type": "select", "stream": "cam0"})
                await until_shown(ws, publisher)
                # within the subscriber's high-water mark, so ZeroMQ itself drops none
                burst = [publisher.tick(["cam0"]) for _ in range(400)]
                await asyncio.sleep(1.0)  # the tab reads nothing meanwhile
                updates = []
                while not updates or updates[-1]["prediction"]["seq"] < burst[-1]:
                    updates.append(await receive(ws, "stream"))
                assert updates[-1]["version"] >= 2 * len(burst)  # the viewer saw them all,
                assert len(updates) < len(burst) / 4  # the tab got a few latest states,
                kinds = [message["type"] for message in await messages_within(ws, 0.5)]
                assert "stream" not in kinds  # and nothing was left queued behind the newest
        finally:
            publisher.close()

    run(body)


def test_the_viewer_carries_on_when_the_service_restarts() -> None:
    predictions = unused_endpoint()

    async def body() -> None:
        async with viewer_client(predictions, unused_endpoint()) as client:
            async with client.ws_connect("/ws") as ws:
                async with publishing(predictions, ["cam0"]):
                    first = await receive(ws, "streams", lambda m: m["streams"])
                    assert first["feed"]["silent_s"] < CONFIG.stale_after_s
                    # ~50 more predictions: the new service's seq, which restarts at 0, must
                    # stay below this one's even if the viewer misses its first few while
                    # reconnecting (a loaded machine), or the restart looks like a loss
                    await asyncio.sleep(1.0)
                stale = CONFIG.stale_after_s  # the service is gone: the gap shows
                gap = await receive(ws, "streams", lambda m: m["streams"][0]["age_s"] > stale)
                assert gap["feed"]["silent_s"] > stale
                async with publishing(predictions, ["cam0"]):  # a new service, seq from 0
                    back = await receive(
                        ws, "streams", lambda m: m["streams"][0]["age_s"] < stale / 2
                    )
                assert back["streams"][0]["missed"] == 0

    run(body)


def test_sixty_four_streams_are_listed() -> None:
    predictions = unused_endpoint()
    names = [f"cam{index:02d}" for index in range(64)]

    async def body() -> None:
        async with (
            viewer_client(predictions, unused_endpoint()) as client,
            publishing(predictions, names),
            client.ws_connect("/ws") as ws,
        ):
            listed = await receive(ws, "streams", lambda m: len(m["streams"]) == 64)
            assert [s["stream"] for s in listed["streams"]] == names
            await ws.send_json({"type": "select", "stream": "cam63"})
            assert (await receive(ws, "stream"))["stream"] == "cam63"

    run(body)


def test_control_from_the_page_reaches_a_real_service(tmp_path: Path) -> None:
    endpoints = tcp_endpoints()
    config = {"buffer_frames": 10, "horizon": 25}

    async def body(bundle: Any) -> None:
        async def stream_frames() -> None:
            seq = 0
            while True:
                bundle.publisher.publish("cam0", np.zeros((17, 3), np.float32), time.time())
                seq += 1
                await asyncio.sleep(0.04)

        feeder = asyncio.create_task(stream_frames())
        try:
            async with (
                viewer_client(endpoints["predictions"], endpoints["control"]) as client,
                client.ws_connect("/ws") as ws,
            ):
                await ws.send_json({"type": "select", "stream": "cam0"})
                await receive(ws, "stream", lambda m: m["prediction"] is not None)
                request = {"cmd": "set_action", "stream": "cam0", "action": "walking"}
                await ws.send_json({"type": "control", "id": 1, **request, "transition_frames": 5})
                reply = (await receive(ws, "reply"))["reply"]
                assert reply["ok"] is True and reply["source"] == "service"
                controls = reply["state"]["controls"]["cam0"]
                assert controls["action"] == "walking" and controls["transition_frames"] == 5
                revision = controls["revision"]
                shown = await receive(
                    ws, "stream", lambda m: m["prediction"]["controls"]["revision"] >= revision
                )
                assert shown["prediction"]["controls"]["action"] == "walking"
                await ws.send_json({"type": "control", "id": 2, "cmd": "reset", "stream": "cam9"})
                refused = (await receive(ws, "reply"))["reply"]  # the service's own check
                assert refused["code"] == "unknown_stream" and refused["source"] == "service"
        finally:
            feeder.cancel()

    with (
        running_service(tmp_path, endpoints, config) as service,
        clients(endpoints, ["cam0"]) as bundle,
    ):
        asyncio.run(asyncio.wait_for(body(bundle), 60))
        assert service.process.poll() is None
