"""End to end with every process: restart after SIGKILL, replay -> serve -> record/listen,
the control command line, and a subscriber written from docs/protocol.md alone."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from forecaster.data.recordings import Recording, load_frames, save_frames
from forecaster.evaluation.baselines import ConstantVelocity
from forecaster.net.client import ControlClient, FramePublisher, PredictionSubscriber
from forecaster.net.wire import Prediction
from tests.pipeline_harness import (
    REPO,
    endpoint_args,
    ipc_endpoints,
    running_service,
    start_service,
    stop_service,
    tcp_endpoints,
)

CONFIG = {"silence_timeout_s": 2.0, "poll_interval_s": 0.02}
PROCESS_TIMEOUT_S = 30


@contextmanager
def publishing(endpoint: str, stream: str) -> Iterator[list[int]]:
    """Publish a moving pose at 25 Hz from a thread (its own publisher) until exit."""
    stop, sent = threading.Event(), []

    def run() -> None:
        with FramePublisher(endpoint) as publisher:
            start = time.monotonic()
            while not stop.is_set():
                publisher.publish(stream, np.full((17, 3), len(sent), np.float32))
                sent.append(1)
                time.sleep(max(0.0, start + len(sent) * 0.04 - time.monotonic()))

    thread = threading.Thread(target=run)
    thread.start()
    try:
        yield sent
    finally:
        stop.set()
        thread.join(5)


def _predictions(subscriber: PredictionSubscriber, count: int, within_s: float) -> list:
    got, deadline = [], time.monotonic() + within_s
    while len(got) < count and time.monotonic() < deadline:
        message = subscriber.receive(0.1)
        if isinstance(message, Prediction):
            got.append(message)
    assert len(got) == count, f"{len(got)} of {count} predictions within {within_s} s"
    return got


def test_service_restart_after_sigkill(tmp_path: Path) -> None:
    endpoints = ipc_endpoints(tmp_path)
    service = start_service(tmp_path, endpoints, CONFIG, "zero-velocity")
    try:
        with (
            publishing(endpoints["frames"], "cam") as sent,
            PredictionSubscriber(endpoints["predictions"], streams=["cam"]) as subscriber,
            ControlClient(endpoints["control"], timeout_s=0.5, retries=30) as control,
        ):
            first = _predictions(subscriber, 3, within_s=10)
            assert control.request("status")["state"]["streams"]["cam"]["predictions"] >= 3
            service.process.send_signal(signal.SIGKILL)
            service.process.wait(5)
            sent_at_kill = len(sent)
            service = start_service(tmp_path, endpoints, CONFIG, "zero-velocity")
            # the same client objects carry on: reconnect, refill the buffer, predict
            again = _predictions(subscriber, 3, within_s=15)
            assert again[0].seq < first[-1].seq  # a fresh service numbers afresh
            assert again[0].input_seq >= sent_at_kill + 24  # the publisher never stopped
            status = control.request("status")["state"]
            assert status["streams"]["cam"]["predictions"] >= 3
    finally:
        stop_service(service)


def _run(args: list[str], **kwargs: object) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=PROCESS_TIMEOUT_S,
        **kwargs,
    )


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_for_line(process: subprocess.Popen, pattern: str) -> None:
    """Read the first stderr line and check it; a silent process is killed after a timeout."""
    watchdog = threading.Timer(PROCESS_TIMEOUT_S, process.kill)
    watchdog.start()
    try:
        line = process.stderr.readline()
    finally:
        watchdog.cancel()
    assert re.search(pattern, line), line


def _finish(process: subprocess.Popen) -> tuple[str, str]:
    try:
        out, err = process.communicate(timeout=PROCESS_TIMEOUT_S)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, err
    return out, err


def test_replay_record_listen(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    source = Recording(
        np.arange(40) * 0.04 + 123.0, rng.normal(0, 300, (40, 17, 3)).astype(np.float32), "h36m17"
    )
    save_frames(tmp_path / "take.npz", source)
    endpoints = tcp_endpoints()
    flags = endpoint_args(endpoints)
    with running_service(tmp_path, endpoints, CONFIG):
        record = _start(["pipelines.record", str(tmp_path / "rec.npz"), "--count", "40", *flags])
        listen = _start(["pipelines.listen", "--json", "--count", "16", "--stream", "take", *flags])
        try:
            _wait_for_line(record, "recording")
            _wait_for_line(listen, "listening")
            time.sleep(0.3)  # their subscriptions reach the service
            replay = _run(["pipelines.replay", str(tmp_path / "take.npz"), *flags])
            assert replay.returncode == 0, replay.stderr
            assert "published 40 frames" in replay.stdout
            listened, _ = _finish(listen)
            _finish(record)
        finally:
            for process in (record, listen):
                if process.poll() is None:
                    process.kill()
                    process.communicate()
    recorded = load_frames(tmp_path / "rec.npz", "h36m17")
    np.testing.assert_array_equal(recorded.joints, source.joints)  # replays exactly
    np.testing.assert_allclose(np.diff(recorded.t), np.diff(source.t), atol=1e-6)
    predictions = [json.loads(line) for line in listened.splitlines()]
    assert [p["input_seq"] for p in predictions] == list(range(24, 40))
    for p in predictions:
        window = source.joints[p["input_seq"] - 24 : p["input_seq"] + 1].reshape(1, 25, 51)
        expected = ConstantVelocity().predict(window, 25).reshape(25, 17, 3)
        np.testing.assert_allclose(np.array(p["joints"]), expected, atol=1e-3)


def test_control_command_line_and_protocol_doc_subscriber(tmp_path: Path) -> None:
    endpoints = tcp_endpoints()
    flags = endpoint_args(endpoints)
    doc = (REPO / "docs" / "protocol.md").read_text()
    snippet = re.search(r"```python\n(.*?)```", doc, re.S).group(1)
    (tmp_path / "subscriber.py").write_text(snippet)
    with running_service(tmp_path, endpoints, CONFIG), publishing(endpoints["frames"], "cli"):
        # written from the document alone: no forecaster import
        doc_subscriber = subprocess.run(
            [sys.executable, str(tmp_path / "subscriber.py"), endpoints["predictions"], "3"],
            capture_output=True,
            text=True,
            timeout=PROCESS_TIMEOUT_S,
        )
        assert doc_subscriber.returncode == 0, doc_subscriber.stderr
        lines = doc_subscriber.stdout.splitlines()
        assert len(lines) == 3 and all(line.startswith("cli ") for line in lines)
        ok = _run(["pipelines.control", "set_action", "walking", "--stream", "cli", *flags])
        assert ok.returncode == 0, ok.stderr
        assert json.loads(ok.stdout)["state"]["controls"]["cli"]["action"] == "walking"
        bad = _run(["pipelines.control", "override_chain", "tail=walking", *flags])
        assert bad.returncode == 1 and "choose one of: torso, left_arm" in bad.stderr
        summary = _run(["pipelines.listen", "--duration", "1.5", "--interval", "0.5", *flags])
        assert summary.returncode == 0 and re.search(r"cli: +\d+\.\d pred/s", summary.stdout)
        status = _run(["pipelines.control", "status", *flags])
        assert json.loads(status.stdout)["state"]["streams"]["cli"]["controls"]["revision"] == 1
    gone = _run(["pipelines.control", "status", "--timeout", "0.2", "--retries", "0", *flags])
    assert gone.returncode == 1 and "no reply" in gone.stderr
