"""Client library against real sockets: retries on a fresh REQ, exact stream filtering."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zmq

from forecaster.errors import ForecasterError
from forecaster.net.client import ControlClient, FramePublisher, PredictionSubscriber
from forecaster.net.wire import (
    Prediction,
    WireLimits,
    decode_control,
    decode_frame,
    encode_control,
    encode_prediction,
)
from tests.pipeline_harness import free_port


def test_control_client_retries_on_a_fresh_socket() -> None:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    context = zmq.Context()
    router = context.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    router.bind(endpoint)
    seen: list[bytes] = []

    def serve() -> None:  # drops the first request, answers the second
        for attempt in range(2):
            if not router.poll(5000):
                return
            identity, empty, body = router.recv_multipart()
            seen.append(identity)
            if attempt == 1:
                request = decode_control(body, WireLimits())
                router.send_multipart([identity, empty, encode_control({"ok": True, **request})])

    thread = threading.Thread(target=serve)
    thread.start()
    try:
        with ControlClient(endpoint, timeout_s=0.3, retries=2) as client:
            reply = client.request("status", "cam0")
        assert reply["ok"] and reply["cmd"] == "status" and reply["stream"] == "cam0"
        assert len(seen) == 2 and seen[0] != seen[1]  # the retry came from a new socket
    finally:
        thread.join(5)
        router.close()
        context.term()


def test_control_client_gives_up_with_a_clear_error() -> None:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    with ControlClient(endpoint, timeout_s=0.1, retries=1) as client:
        with pytest.raises(ForecasterError, match="no reply .* after 2 attempts"):
            client.request("status")


CONTROLS = {"action": None, "transition_frames": 0, "overrides": {}, "revision": 0}


def prediction(stream: str, seq: int = 0, t: float = 0.0) -> list[bytes]:
    joints = np.zeros((25, 17, 3), np.float32)
    return encode_prediction(Prediction(stream, seq, seq, t, t, t, 25.0, "m", CONTROLS, 0, joints))


def bound_publisher() -> tuple[str, zmq.Context, zmq.Socket]:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    context = zmq.Context()
    pub = context.socket(zmq.PUB)
    pub.setsockopt(zmq.LINGER, 0)
    pub.bind(endpoint)
    return endpoint, context, pub


def test_subscriber_matches_whole_stream_ids_and_publisher_validates() -> None:
    endpoint, context, pub = bound_publisher()
    try:
        with PredictionSubscriber(endpoint, streams=["cam1"]) as subscriber:
            got = None
            deadline = time.monotonic() + 5
            while got is None and time.monotonic() < deadline:
                pub.send_multipart(prediction("cam10"))
                pub.send_multipart([b"pred.cam1", b"\xc1", b""])  # malformed: skipped
                pub.send_multipart(prediction("cam1"))
                got = subscriber.receive(0.05)
            assert isinstance(got, Prediction) and got.stream == "cam1"
            assert subscriber.rejected >= 1
            assert set(subscriber.latest(0.1)) <= {"cam1"}
    finally:
        pub.close()
        context.term()
    with FramePublisher(endpoint) as publisher:
        with pytest.raises(ForecasterError, match="stream id"):
            publisher.publish("cam 0", np.zeros((17, 3)))
        with pytest.raises(ForecasterError, match=r"\(J, 3\)"):
            publisher.publish("cam0", np.zeros(51))


def test_publisher_numbers_frames_per_stream() -> None:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.bind(endpoint)
    try:
        with FramePublisher(endpoint) as publisher:
            deadline = time.monotonic() + 5
            while not sub.poll(50) and time.monotonic() < deadline:
                publisher.publish("warmup", np.zeros((17, 3)))
            assert [publisher.publish(s, np.ones((17, 3))) for s in "aab"] == [0, 1, 0]
            received = []
            while len(received) < 3 and sub.poll(2000):
                frame = decode_frame(sub.recv_multipart(), WireLimits())
                if frame.stream != "warmup":
                    received.append((frame.stream, frame.seq))
            assert received == [("a", 0), ("a", 1), ("b", 0)]
    finally:
        sub.close()
        context.term()


def test_a_spinning_subscriber_receives_every_prediction_of_a_steady_stream() -> None:
    from forecaster.net.spin import SpinConfig

    endpoint, context, pub = bound_publisher()
    try:
        spin = SpinConfig(lead_s=0.003, late_s=0.005, budget=0.5)
        with PredictionSubscriber(endpoint, spin=spin) as subscriber:
            while subscriber.receive(0.05) is None:  # until the subscription is through
                pub.send_multipart(prediction("cam", 0, time.time()))
            while subscriber.receive(0.1) is not None:  # the probes still on their way
                pass
            got = []
            start = time.monotonic()
            for seq in range(1, 16):  # a steady 25 Hz stream, sent from another thread
                sender = threading.Timer(
                    max(0.0, start + seq * 0.04 - time.monotonic()),
                    lambda s=seq: pub.send_multipart(prediction("cam", 1000 + s, time.time())),
                )
                sender.start()
                message = subscriber.receive(1.0)
                sender.join()
                got.append(message.seq if isinstance(message, Prediction) else None)
            assert got == list(range(1001, 1016))
            assert subscriber._arrivals.next_due(0.0) is not None  # it learnt the cadence
            assert subscriber._spin is not None and subscriber._spin.spun_s > 0  # and spun
            assert subscriber.receive(0.01) is None  # and still times out when nothing comes
    finally:
        pub.close()
        context.term()
