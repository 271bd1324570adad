"""End to end: ``python -m pipelines.serve`` as a subprocess, real tcp sockets on 127.0.0.1.

One service (constant-velocity, short timeouts) serves every test here; each test uses
its own stream ids, which is itself a check of per-stream isolation.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import msgpack
import numpy as np
import pytest
import zmq

from forecaster.evaluation.baselines import ConstantVelocity
from forecaster.net.wire import ErrorReport, Frame, Prediction, encode_control, encode_frame
from tests.pipeline_harness import (
    Clients,
    Service,
    clients,
    running_service,
    send_and_wait,
    tcp_endpoints,
)

CONFIG = {"silence_timeout_s": 0.6, "poll_interval_s": 0.02}
VELOCITY = np.linspace(-300.0, 300.0, 51).reshape(17, 3)
RNG = np.random.default_rng(11)


def linear(t: float) -> np.ndarray:
    return (100.0 + VELOCITY * t).astype(np.float32)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    with running_service(tmp_path_factory.mktemp("serve"), tcp_endpoints(), CONFIG) as running:
        yield running


def _fill(bundle: Clients, *streams: str, t0: float = 0.0) -> None:
    """Send 25 frames of linear motion to each stream, interleaved; the last is predicted."""
    for seq in range(25):
        t = t0 + seq * 0.04
        for stream in streams:
            expect = Prediction if seq == 24 else Frame
            send_and_wait(bundle, stream, seq, linear(t), t, expect, grace_s=0.0)


def test_predictions_equal_the_in_process_predictor(service: Service) -> None:
    frames = RNG.normal(0, 400, (40, 17, 3)).astype(np.float32)
    t0 = time.time()
    with clients(service.endpoints, ["exact"]) as bundle:
        for seq in range(40):
            expect = Prediction if seq >= 24 else Frame
            answer = send_and_wait(bundle, "exact", seq, frames[seq], t0 + seq * 0.04, expect)
            if seq < 24:
                continue
            window = frames[seq - 24 : seq + 1].reshape(1, 25, 51)
            expected = ConstantVelocity().predict(window, 25).reshape(25, 17, 3)
            np.testing.assert_array_equal(answer.joints, expected)
            assert (answer.horizon, answer.rate_hz, answer.layout) == (25, 25.0, "h36m17")
            assert answer.t_capture == t0 + seq * 0.04 and answer.skipped == 0
            assert answer.t_receive <= answer.t_publish
            assert answer.model == "constant-velocity"


def test_controls_take_effect_on_the_next_prediction(service: Service) -> None:
    with clients(service.endpoints, ["ctl"]) as bundle:
        _fill(bundle, "ctl")
        seq = 25
        for cmd, params in [
            ("set_action", {"action": "walking", "transition_frames": 8}),
            ("override_chain", {"overrides": {"left_arm": "phoning", "right_leg": "sitting"}}),
            ("clear_overrides", {}),
            ("set_action", {"action": None}),
        ]:
            reply = bundle.control.request(cmd, "ctl", **params)
            assert reply["ok"], reply
            state = reply["state"]["controls"]["ctl"]
            answer = send_and_wait(bundle, "ctl", seq, linear(seq * 0.04), seq * 0.04, Prediction)
            assert answer.controls == state
            seq += 1
        assert state == {"action": None, "transition_frames": 10, "overrides": {}, "revision": 4}
        reply = bundle.control.request("reset", "ctl")  # the controls are the initial ones
        assert reply["state"]["controls"]["ctl"]["revision"] == 4
        _fill(bundle, "ctl", t0=seq * 0.04)  # the buffer refills before predicting again
        status = bundle.control.request("status", "ctl")["state"]["streams"]["ctl"]
        assert status["buffer_fill"] == 25 and status["controls"]["revision"] == 4


def test_streams_are_isolated(service: Service) -> None:
    with clients(service.endpoints, ["iso-a", "iso-b"]) as bundle:
        _fill(bundle, "iso-a", "iso-b")
        assert bundle.control.request("set_action", "iso-a", action="eating")["ok"]
        bad = np.full((17, 3), np.nan, np.float32)
        assert send_and_wait(bundle, "iso-a", 25, bad, 1.0, ErrorReport).code == "non_finite"
        b = send_and_wait(bundle, "iso-b", 25, linear(1.0), 1.0, Prediction)
        a = send_and_wait(bundle, "iso-a", 25, linear(1.0), 1.0, Prediction)
        assert a.controls["action"] == "eating" and b.controls["action"] is None
        np.testing.assert_allclose(a.joints, b.joints)


@pytest.mark.parametrize("case", ["30hz", "jitter"])
def test_other_rates_and_jitter_are_resampled(service: Service, case: str) -> None:
    if case == "30hz":
        times = np.arange(60) / 30.0
    else:
        times = np.arange(50) * 0.04 + RNG.uniform(-0.01, 0.01, 50)
    stream = f"rate-{case}"
    with clients(service.endpoints, [stream]) as bundle:
        for seq, t in enumerate(times):
            full = t - times[0] >= 0.96
            expect = Prediction if full else Frame
            answer = send_and_wait(bundle, stream, seq, linear(t), float(t), expect)
            if full:  # constant velocity on exactly resampled linear motion is exact
                future = np.stack([linear(t + (k + 1) * 0.04) for k in range(25)])
                np.testing.assert_allclose(answer.joints, future, atol=0.1)
        status = bundle.control.request("status", stream)["state"]["streams"][stream]
        assert status["input_rate_hz"] == pytest.approx(1 / np.mean(np.diff(times)), rel=0.05)


def test_gaps_are_interpolated_held_or_reset(service: Service) -> None:
    with clients(service.endpoints, ["gap"]) as bundle:
        _fill(bundle, "gap")
        t, seq = 24 * 0.04, 25
        for gap, kind in [(0.12, "interpolated"), (0.35, "held"), (1.0, "reset")]:
            t += gap
            expect = Frame if kind == "reset" else Prediction
            answer = send_and_wait(bundle, "gap", seq, linear(t), t, expect)
            if kind == "interpolated":
                future = np.stack([linear(t + (k + 1) * 0.04) for k in range(25)])
                np.testing.assert_allclose(answer.joints, future, atol=0.1)
            seq += 1
            status = bundle.control.request("status", "gap")["state"]["streams"]["gap"]
            assert status["gaps"].get(kind) == 1
        assert status["buffer_fill"] == 1
        for _ in range(23):
            t += 0.04
            send_and_wait(bundle, "gap", seq, linear(t), t, Frame)
            seq += 1
        send_and_wait(bundle, "gap", seq, linear(t + 0.04), t + 0.04, Prediction)


def test_silent_streams_are_dropped(service: Service) -> None:
    with clients(service.endpoints, ["quiet"]) as bundle:
        send_and_wait(bundle, "quiet", 0, linear(0.0), 0.0, Frame)
        assert "quiet" in bundle.control.request("status")["state"]["streams"]
        before = bundle.control.request("status")["state"]["dropped_streams"]
        time.sleep(CONFIG["silence_timeout_s"] + 0.3)
        status = bundle.control.request("status")["state"]
        assert "quiet" not in status["streams"] and status["dropped_streams"] > before
        # a dropped stream starts afresh: even an older timestamp is accepted now
        send_and_wait(bundle, "quiet", 0, linear(0.0), -5.0, Frame)


def _healthy_publisher(endpoint: str, stop: threading.Event, sent: list[int]) -> None:
    from forecaster.net.client import FramePublisher

    with FramePublisher(endpoint) as publisher:
        start = time.monotonic()
        while not stop.is_set():
            publisher.publish("healthy", linear(time.monotonic() - start))
            sent.append(1)
            time.sleep(max(0.0, start + len(sent) * 0.04 - time.monotonic()))


def _bad_frames(header: dict, good: list[bytes]) -> list[tuple[list[bytes], str]]:
    def variant(**changes: object) -> list[bytes]:
        return [good[0], msgpack.packb(header | changes), good[2]]

    return [
        ([good[0], b"\xc1\x00", good[2]], "bad_msgpack"),
        (variant(shape=[2, 17, 3]), "bad_data"),
        ([good[0], variant(shape=[2, 17, 3])[1], good[2] * 2], "wrong_frame_count"),
        (variant(shape=[1, 16, 3]), "wrong_joint_count"),
        (variant(layout="coco"), "unknown_layout"),
        ([good[0], good[1], np.full(51, np.nan, np.float32).tobytes()], "non_finite"),
        ([good[0], good[1], np.full(51, np.inf, np.float32).tobytes()], "non_finite"),
        (variant(seq=999, t_capture=header["t_capture"] - 1.0), "non_monotonic_time"),
        (variant(seq=999), "duplicate_time"),
        (variant(t_capture=header["t_capture"] + 0.04), "duplicate_seq"),
        ([good[0], good[1], good[2] * 400], "oversized"),
        ([good[0], good[1]], "bad_parts"),
        (variant(seq="7"), "bad_header"),
        ([b"frame.other", good[1], good[2]], "bad_stream"),
    ]


def test_bad_input_is_reported_and_harms_nothing(service: Service) -> None:
    stop, sent = threading.Event(), []
    args = (service.endpoints["frames"], stop, sent)
    healthy = threading.Thread(target=_healthy_publisher, args=args)
    context = zmq.Context()
    raw = context.socket(zmq.PUB)
    raw.setsockopt(zmq.LINGER, 0)
    raw.connect(service.endpoints["frames"])
    try:
        with clients(service.endpoints, ["bad", "healthy", "other"]) as bundle:
            healthy.start()
            _fill(bundle, "bad")
            good = encode_frame(Frame("bad", 24, 24 * 0.04, linear(0.96)))  # the last accepted
            header = msgpack.unpackb(good[1])
            time.sleep(0.3)  # the raw socket's connection
            before = bundle.control.request("status")["state"]["errors"]
            for parts, code in _bad_frames(header, good):
                raw.send_multipart(parts)
                report = _next_error(bundle)
                assert report.code == code, (code, report)
                assert report.stream in ("bad", "other") and report.message
            after = bundle.control.request("status")["state"]
            assert sum(after["errors"].values()) - sum(before.values()) == 14
            assert after["streams"]["bad"]["frames"] == 25
            send_and_wait(bundle, "bad", 25, linear(1.0), 1.0, Prediction)  # still working
            _check_control_errors(bundle, context, service.endpoints["control"])
            time.sleep(max(0.0, 2.5 - 0.04 * len(sent)))  # at least 2.5 s of healthy input
            status = bundle.control.request("status", "healthy")["state"]["streams"]["healthy"]
            stop.set()
            healthy.join(5)
        assert status["frames"] >= len(sent) - 10 and not status["errors"], (status, len(sent))
        # every frame after the first 24 was predicted or skipped (one may be in flight)
        assert status["predictions"] + status["skipped"] >= status["frames"] - 25
        assert status["prediction_rate_hz"] >= 20 and status["input_rate_hz"] >= 20, status
    finally:
        stop.set()
        raw.close()
        context.term()


def _next_error(bundle: Clients) -> ErrorReport:
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        message = bundle.subscriber.receive(0.1)
        if isinstance(message, ErrorReport):
            return message
    raise AssertionError("no error report within 3 s")


def _check_control_errors(bundle: Clients, context: zmq.Context, endpoint: str) -> None:
    for cmd, params, code in [
        ("dance", {}, "unknown_command"),
        ("set_action", {"action": "flying"}, "unknown_action"),
        ("set_action", {"action": "walking", "transition_frames": "ten"}, "bad_type"),
        ("override_chain", {"overrides": {"tail": "walking"}}, "unknown_chain"),
        ("override_chain", {"overrides": "left_arm"}, "bad_type"),
        ("status", {"stream": "nobody"}, "unknown_stream"),
    ]:
        stream = params.pop("stream", None)
        reply = bundle.control.request(cmd, stream, **params)
        assert not reply["ok"] and reply["code"] == code and reply["error"], reply
    req = context.socket(zmq.REQ)
    req.setsockopt(zmq.LINGER, 0)
    req.connect(endpoint)
    try:
        for parts, code in [
            ([b"\x93\xc1"], "bad_msgpack"),
            ([encode_control({"cmd": "status"}), b"x"], "bad_parts"),
            ([encode_control({"cmd": "status", "pad": "x" * 5000})], "oversized"),
        ]:
            req.send_multipart(parts)
            assert req.poll(3000), "no reply"
            assert msgpack.unpackb(req.recv())["code"] == code
    finally:
        req.close()
    assert bundle.control.request("status")["ok"]


def test_lost_input_is_logged_once_per_reason(tmp_path) -> None:
    config = {**CONFIG, "silence_timeout_s": 1.0, "max_streams": 1}
    with running_service(tmp_path, tcp_endpoints(), config) as running:
        with clients(running.endpoints, ["flood", "extra"]) as bundle:
            running.child.wait_for("dropped stream 'probe", 10.0)  # the handshake's stream
            seq, skipped = 0, 0
            for _ in range(5):  # frames as fast as a file is read: most are skipped
                for _ in range(500):
                    bundle.publisher.publish("flood", linear(seq * 0.04), seq * 0.04, seq=seq)
                    seq += 1
                for index in range(50):  # streams beyond max_streams while flood lives
                    bundle.publisher.publish("extra", linear(0.0), 1.0 + index, seq=index)
                status = bundle.control.request("status")["state"]
                skipped = status["totals"]["skipped"]
                if skipped > 1 and status["errors"].get("too_many_streams"):
                    break
            assert skipped > 1, status
            running.child.wait_for("skipped ", 10.0)
            running.child.wait_for("rejected ", 10.0)
            status = bundle.control.request("status")["state"]  # after the logged events
            skipped = status["totals"]["skipped"]
            rejected = status["errors"]["too_many_streams"]
        log = running.output().splitlines()
    skips = [line for line in log if "skipped " in line]
    rejections = [line for line in log if "rejected " in line]
    assert skips[0].startswith("forecaster serve: skipped ") and "of stream 'flood'" in skips[0]
    assert rejections[0].startswith("forecaster serve: rejected ")
    assert "of stream 'extra' beyond max_streams (1): too_many_streams" in rejections[0]
    assert len(rejections) < rejected and len(skips) < skipped  # rate-limited: counts, not lines
