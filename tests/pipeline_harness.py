"""Helpers for the end-to-end tests: run ``forecaster serve`` as a subprocess, talk to it.

Every helper is bounded in time and closes what it opens; a started service is always
terminated (then killed) by :func:`running_service`.
"""

from __future__ import annotations

import json
import socket
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.net.client import ControlClient, FramePublisher, PredictionSubscriber
from forecaster.net.keys import ClientKeys
from forecaster.net.processes import Child, start_child
from forecaster.net.wire import ERROR, FRAME, PRED, ErrorReport, Frame, Message, Prediction

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 30.0
STOP_GRACE_S = 5.0
REPLY_TIMEOUT_S = 3.0
NO_PREDICTION_GRACE_S = 0.05


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def tcp_endpoints() -> dict[str, str]:
    return {role: f"tcp://127.0.0.1:{free_port()}" for role in ("frames", "predictions", "control")}


def ipc_endpoints(folder: Path) -> dict[str, str]:
    return {role: f"ipc://{folder}/{role[0]}.sock" for role in ("frames", "predictions", "control")}


def endpoint_args(endpoints: dict[str, str]) -> list[str]:
    return [arg for role, end in endpoints.items() for arg in (f"--{role}", end)]


@dataclass
class Service:
    """A running ``forecaster serve`` subprocess."""

    child: Child
    endpoints: dict[str, str]

    @property
    def process(self) -> subprocess.Popen:
        return self.child.process

    @property
    def log(self) -> Path:
        return self.child.log

    def output(self) -> str:
        return self.child.output()


def start_service(
    folder: Path,
    endpoints: dict[str, str],
    config: dict,
    predictor: str,
    extra_args: Sequence[str] = (),
) -> Service:
    """Start the service (``extra_args`` appended) and wait until it prints ``ready``."""
    folder.mkdir(parents=True, exist_ok=True)
    config_path = folder / "stream.json"
    config_path.write_text(json.dumps(config))
    log = folder / f"serve-{time.monotonic_ns()}.log"
    args = ["--predictor", predictor, "--config", str(config_path)]
    args += [*endpoint_args(endpoints), *extra_args]
    # the test process has threads (ZeroMQ): no pre-exec hook
    child = start_child("serve", "pipelines.serve", args, log, STOP_GRACE_S, dies_with_parent=False)
    try:
        child.wait_for("ready", START_TIMEOUT_S)
    except ForecasterError as error:
        child.stop()
        raise AssertionError(f"service did not start: {error}") from None
    return Service(child, endpoints)


def stop_service(service: Service) -> None:
    service.child.stop()


@contextmanager
def running_service(
    folder: Path,
    endpoints: dict[str, str],
    config: dict,
    predictor: str = "constant-velocity",
    extra_args: Sequence[str] = (),
) -> Iterator[Service]:
    service = start_service(folder, endpoints, config, predictor, extra_args)
    try:
        yield service
    finally:
        stop_service(service)


@dataclass
class Clients:
    """A publisher, a subscriber (predictions, errors, echoed frames) and a control client."""

    publisher: FramePublisher
    subscriber: PredictionSubscriber
    control: ControlClient

    def close(self) -> None:
        self.publisher.close()
        self.subscriber.close()
        self.control.close()


@contextmanager
def clients(
    endpoints: dict[str, str], streams: list[str], curve: ClientKeys | None = None
) -> Iterator[Clients]:
    probe = f"probe{time.monotonic_ns() % 10**9}"
    bundle = Clients(
        FramePublisher(endpoints["frames"], curve=curve),
        PredictionSubscriber(
            endpoints["predictions"],
            streams=[*streams, probe],
            kinds=(PRED, ERROR, FRAME),
            curve=curve,
        ),
        ControlClient(endpoints["control"], timeout_s=REPLY_TIMEOUT_S, curve=curve),
    )
    try:
        handshake(bundle.publisher, bundle.subscriber, probe)
        yield bundle
    finally:
        bundle.close()


def handshake(publisher: FramePublisher, subscriber: PredictionSubscriber, probe: str) -> None:
    """Publish probe frames until their echo arrives: both connections are then up."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        publisher.publish(probe, np.zeros((17, 3), np.float32), time.time())
        message = subscriber.receive(0.05)
        while message is not None:
            if isinstance(message, Frame) and message.stream == probe:
                return
            message = subscriber.receive(0.0)
    raise AssertionError("no echo from the service within 10 s")


def send_and_wait(
    bundle: Clients,
    stream: str,
    seq: int,
    joints: np.ndarray,
    t: float,
    expect: type,
    grace_s: float = NO_PREDICTION_GRACE_S,
) -> Message:
    """Publish one frame and return what answers it.

    Args:
        expect: ``Prediction`` (its prediction), ``ErrorReport`` (its rejection) or
            ``Frame`` (its echo, and no prediction within ``grace_s``).
    """
    bundle.publisher.publish(stream, joints, t, seq=seq)
    return expect_answer(bundle.subscriber, stream, seq, expect, grace_s)


def expect_answer(
    subscriber: PredictionSubscriber, stream: str, seq: int, expect: type, grace_s: float
) -> Message:
    echo = None
    deadline = time.monotonic() + REPLY_TIMEOUT_S
    while time.monotonic() < deadline:
        wait = grace_s if echo is not None else deadline - time.monotonic()
        message = subscriber.receive(max(0.0, wait))
        if message is None:
            if echo is not None:
                return echo
            continue
        if message.stream != stream:
            continue
        if isinstance(message, Prediction):
            assert expect is Prediction and message.input_seq == seq, (
                f"unexpected prediction for input {message.input_seq} (sent {seq})"
            )
            return message
        if isinstance(message, ErrorReport):
            assert expect is ErrorReport, f"unexpected error for {seq}: {message}"
            if message.seq == seq:
                return message
        if isinstance(message, Frame) and message.seq == seq:
            assert expect is not ErrorReport, f"frame {seq} was accepted"
            if expect is Frame:
                echo = message
    raise AssertionError(f"no answer to frame {seq} of {stream}")
