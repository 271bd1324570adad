"""Faults survived, with real processes: ``kill -9`` and restart, a subscriber that stops
reading, a publisher burst at 10x the frame rate, the control client against a service
that is down, and clean shutdown on SIGINT/SIGTERM. Each prints the figures it measured
(``pytest -s`` shows them)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from forecaster.bench.soak import rss_kb, synthetic_motion
from forecaster.errors import ForecasterError
from forecaster.net.client import ControlClient, FramePublisher, PredictionSubscriber
from forecaster.net.wire import FRAME, PRED, Frame, Prediction
from tests.pipeline_harness import (
    REPO,
    endpoint_args,
    ipc_endpoints,
    running_service,
    start_service,
    stop_service,
    tcp_endpoints,
)

pytestmark = pytest.mark.slow
CONFIG = {"poll_interval_s": 0.02}
PERIOD_S = 0.04  # 25 Hz
FILL_S = 24 * PERIOD_S  # frames after the first before a stream's buffer is full
MOTION = synthetic_motion(250, 25.0, seed=3)


class Publishing:
    """Publishes streams at 25 Hz from a thread with its own publisher. ``per_tick[name]``
    frames go out per tick, back to back, their capture times spread evenly since the
    previous frame's (10: a burst at 10x the rate). ``sent[name]`` counts frames (their
    seqs are 0, 1, ...)."""

    def __init__(self, endpoint: str, streams: list[str]) -> None:
        self.per_tick = dict.fromkeys(streams, 1)
        self.sent = dict.fromkeys(streams, 0)
        self._endpoint = endpoint
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run)

    def _run(self) -> None:
        with FramePublisher(self._endpoint) as publisher:
            start, tick = time.monotonic(), 0
            last = dict.fromkeys(self.per_tick, time.time() - PERIOD_S)
            while not self._stop.is_set():
                now = time.time()
                for name, count in list(self.per_tick.items()):
                    for i in range(count):
                        joints = MOTION[self.sent[name] % len(MOTION)]
                        t_capture = last[name] + (now - last[name]) * (i + 1) / count
                        publisher.publish(name, joints, t_capture)
                        self.sent[name] += 1
                    last[name] = now
                tick += 1
                self._stop.wait(max(0.0, start + tick * PERIOD_S - time.monotonic()))

    @contextmanager
    def running(self) -> Iterator[Publishing]:
        self._thread.start()
        try:
            yield self
        finally:
            self._stop.set()
            self._thread.join(5)


def _collect(subscriber: PredictionSubscriber, seconds: float) -> list[tuple[float, object]]:
    """Every message received for ``seconds``, with its arrival time."""
    got, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        message = subscriber.receive(min(0.05, left))
        if message is not None:
            got.append((time.monotonic(), message))
    return got


def _predictions(messages: list, stream: str | None = None) -> list[Prediction]:
    return [m for _, m in messages if isinstance(m, Prediction) and stream in (None, m.stream)]


def _service_ms(predictions: list[Prediction], q: float) -> float:
    return float(np.percentile([(p.t_publish - p.t_receive) * 1e3 for p in predictions], q))


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_kill_9_and_restart_recover_by_themselves(tmp_path: Path) -> None:
    endpoints = tcp_endpoints()
    heard_file = (tmp_path / "listen.jsonl").open("w")  # a pipe could fill and block it
    listen = subprocess.Popen(
        [sys.executable, "-m", "pipelines.listen", "--json", "--duration", "12"]
        + ["--stream", "cam", *endpoint_args(endpoints)],
        cwd=REPO,
        stdout=heard_file,
        stderr=subprocess.PIPE,
        text=True,
    )
    heard_file.close()
    service = start_service(tmp_path, endpoints, CONFIG, "zero-velocity")
    try:
        watchdog = threading.Timer(30, listen.kill)
        watchdog.start()
        assert "listening" in listen.stderr.readline()  # a second subscriber, in a process
        watchdog.cancel()
        with (
            Publishing(endpoints["frames"], ["cam"]).running() as publishing,
            PredictionSubscriber(
                endpoints["predictions"], streams=["cam"], kinds=(PRED, FRAME)
            ) as subscriber,
            ControlClient(endpoints["control"], timeout_s=0.2, retries=0) as control,
        ):
            before = _predictions(_collect(subscriber, 2.5))
            assert len(before) >= 25 and control.request("status")["ok"]
            service.process.send_signal(signal.SIGKILL)
            service.process.wait(5)
            killed_at = time.monotonic()
            while subscriber.receive(0.0) is not None:
                pass  # what the old service sent
            fds, start = _open_fds(), time.monotonic()
            for _ in range(5):  # each times out cleanly; no socket is left behind
                with pytest.raises(ForecasterError, match="no reply"):
                    control.request("status")
            per_request_s = (time.monotonic() - start) / 5  # printed, not asserted
            assert _open_fds() <= fds + 2
            service = start_service(tmp_path, endpoints, CONFIG, "zero-velocity")
            ready_at = time.monotonic()
            frames, (t_pred, pred) = _first_after_restart(subscriber)
            (t_frame, frame) = frames[0]
            # predicted as soon as the buffer refilled: for the first frame 0.96 s after the
            # first (or sooner, where this subscriber reconnected after the publisher)
            full = [f for _, f in frames if f.t_capture - frame.t_capture >= FILL_S - 1e-4]
            assert pred.seq == 0 and (not full or pred.input_seq <= full[0].seq)
            status = control.request("status")["state"]  # the same REQ client carries on
            assert status["streams"]["cam"]["predictions"] >= 1
            again = _predictions(_collect(subscriber, 1.5))
            assert len(again) >= 25 and subscriber.missed == 0
            print(
                f"\nkill -9 -> restart: down {ready_at - killed_at:.2f} s (service start), "
                f"ready -> first frame {t_frame - ready_at:.3f} s, first frame -> first "
                f"prediction {t_pred - t_frame:.3f} s, {pred.input_seq - frame.seq} frames later "
                f"(buffer {FILL_S:.2f} s), control "
                f"timeout {per_request_s:.3f} s/request while down; sent {publishing.sent}"
            )
        listen.communicate(timeout=30)
    finally:
        stop_service(service)
        if listen.poll() is None:
            listen.kill()
            listen.communicate()
    assert listen.returncode == 0
    heard = [json.loads(line) for line in (tmp_path / "listen.jsonl").read_text().splitlines()]
    restarted = [i for i in range(1, len(heard)) if heard[i]["seq"] < heard[i - 1]["seq"]]
    assert len(restarted) == 1 and len(heard) - restarted[0] >= 10  # the listener carried on


def _first_after_restart(subscriber: PredictionSubscriber) -> tuple:
    """The echoed frames up to the first prediction, and that prediction, with their
    arrival times."""
    frames = []
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:
        message = subscriber.receive(0.1)
        if isinstance(message, Frame):
            frames.append((time.monotonic(), message))
        if isinstance(message, Prediction):
            assert frames
            return frames, (time.monotonic(), message)
    raise AssertionError("no prediction after the restart")


def test_stalled_subscriber_does_not_slow_others(tmp_path: Path) -> None:
    endpoints = ipc_endpoints(tmp_path)
    streams = [f"s{i}" for i in range(8)]
    config = {**CONFIG, "socket_hwm": 200}
    with (
        running_service(tmp_path, endpoints, config, "zero-velocity") as service,
        PredictionSubscriber(endpoints["predictions"]) as good,
        Publishing(endpoints["frames"], streams).running(),
    ):
        _collect(good, 1.5)  # buffers fill
        alone = _predictions(_collect(good, 2.5))
        rss_alone = rss_kb(service.process.pid)
        with PredictionSubscriber(endpoints["predictions"], kinds=(PRED, FRAME), hwm=10) as stalled:
            start = time.monotonic()
            time.sleep(0.2)  # subscribed; it reads nothing from here on
            shared, rss = [], [rss_alone]
            for _ in range(8):
                shared += _predictions(_collect(good, 0.5))
                rss.append(rss_kb(service.process.pid))
            shared_s = time.monotonic() - start
            backlog = len(_predictions(_collect(stalled, 0.5)))
            _collect(stalled, 1.0)  # reading again: the gaps show in ``missed``
            dropped = stalled.missed
        rate_alone, rate_shared = len(alone) / 2.5, len(shared) / shared_s
        print(
            f"\nstalled subscriber: {rate_alone:.1f} -> {rate_shared:.1f} predictions/s for "
            f"the other; service p50 {_service_ms(alone, 50):.2f} -> "
            f"{_service_ms(shared, 50):.2f} ms, p99 {_service_ms(alone, 99):.2f} -> "
            f"{_service_ms(shared, 99):.2f} ms; service RSS {rss_alone} -> max {max(rss)} "
            f"KiB; the stalled one had {backlog} predictions queued, {dropped} dropped"
        )
        # the other subscriber loses nothing and keeps getting every stream (speed is the
        # benchmark's business: forecaster bench)
        assert good.missed == 0 and {p.stream for p in shared} == set(streams)
        assert max(rss) - rss_alone < 16 * 1024
        assert dropped > 0 and backlog < 400  # bounded queues, drops counted


def test_burst_at_10x_rate_is_latest_state_without_backlog(tmp_path: Path) -> None:
    endpoints = ipc_endpoints(tmp_path)
    with (
        running_service(tmp_path, endpoints, CONFIG, "zero-velocity") as service,
        PredictionSubscriber(endpoints["predictions"]) as subscriber,
        Publishing(endpoints["frames"], ["steady", "burst"]).running() as publishing,
    ):
        _collect(subscriber, 1.5)
        publishing.per_tick["burst"] = 10
        start = time.monotonic()
        during = _collect(subscriber, 2.0)
        publishing.per_tick["burst"] = 1
        during += _collect(subscriber, 0.1)  # the tick under way may still be a burst
        during_s = time.monotonic() - start
        burst_end_seq = publishing.sent["burst"]
        after = _collect(subscriber, 1.5)
        with ControlClient(endpoints["control"], timeout_s=3.0) as control:
            status = control.request("status")["state"]["streams"]
    stop_service(service)
    burst = _predictions(during, "burst")
    skipped = sum(p.skipped for p in burst)
    for previous, current in zip(burst, burst[1:], strict=False):
        assert current.input_seq - previous.input_seq == current.skipped + 1  # all counted
    calm = _predictions(after, "burst")
    calm = [p for p in calm if p.input_seq >= burst_end_seq]
    assert calm[0].input_seq == burst_end_seq  # no backlog: the next frame is answered next
    assert all(p.skipped == 0 for p in calm) and calm
    steady = _predictions(during, "steady")
    assert steady and all(p.skipped == 0 for p in steady)  # the burst costs the other nothing
    assert all(b.input_seq == a.input_seq + 1 for a, b in zip(steady, steady[1:], strict=False))
    assert status["burst"]["skipped"] >= skipped and not status["burst"]["errors"]
    print(
        f"\nburst at 10x: {len(burst)} predictions for ~{10 * 25 * 2} frames in 2 s, "
        f"{skipped} skipped; service p99 {_service_ms(burst, 99):.2f} ms during, "
        f"{_service_ms(calm, 99):.2f} ms after; steady stream {len(steady) / during_s:.1f}/s, "
        f"p99 {_service_ms(steady, 99):.2f} ms"
    )


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown_on_signal(tmp_path: Path, signum: int) -> None:
    endpoints = ipc_endpoints(tmp_path)
    service = start_service(tmp_path, endpoints, CONFIG, "zero-velocity")
    try:
        with (
            PredictionSubscriber(endpoints["predictions"], streams=["cam"]) as subscriber,
            Publishing(endpoints["frames"], ["cam"]).running(),
        ):
            assert len(_predictions(_collect(subscriber, 1.6))) >= 3
            service.process.send_signal(signum)
            code = service.process.wait(10)
    finally:
        stop_service(service)
    output = service.output()
    assert code == 0, output
    stats = json.loads(output.split("final stats ", 1)[1].splitlines()[0])
    assert stats["predictions"] >= 3 and stats["frames"] >= 27 and stats["latency_ms"]["count"]
    assert output.rstrip().endswith("forecaster serve: stopped")  # after the sockets closed
    assert "Traceback" not in output
