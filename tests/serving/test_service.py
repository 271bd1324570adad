"""ForecastService without sockets: batching, skipping, controls, status, isolation."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import msgpack
import numpy as np
import pytest

from forecaster.control.stream_controls import Controls
from forecaster.errors import ForecasterError
from forecaster.evaluation.baselines import ConstantVelocity
from forecaster.net.wire import (
    REPLY_LIMITS,
    ErrorReport,
    Frame,
    Prediction,
    WireLimits,
    decode_control,
    decode_message,
    encode_control,
    encode_frame,
)
from forecaster.serving.predictors import IgnoresControls, make_stream_predictor
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig

SIZES = {"h36m17": 17, "h36m22": 22, "h36m32": 32}
RNG = np.random.default_rng(7)


class Recorder:
    """A constant-velocity predictor that records each call's batch and controls."""

    name = "recorder"
    runtime = "numpy"
    mirror_average = False
    normalize_proportions = "off"

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, list[Controls]]] = []

    def predict(self, observed: np.ndarray, horizon: int, controls: Sequence[Controls]):
        self.calls.append((observed.copy(), list(controls)))
        return ConstantVelocity().predict(observed, horizon)


def _service(**changes: object) -> tuple[ForecastService, Recorder]:
    predictor = Recorder()
    config = dataclasses.replace(StreamConfig(), **changes)
    return ForecastService(config, predictor, SIZES), predictor


def _push(service: ForecastService, stream: str, seq: int, joints=None, t=None, now=0.0):
    joints = RNG.normal(size=(17, 3)).astype(np.float32) if joints is None else joints
    t = seq * 0.04 if t is None else t
    out = service.ingest(encode_frame(Frame(stream, seq, t, joints)), 100.0 + seq, now)
    return decode_message(out, WireLimits())


def _control(service: ForecastService, **request: object) -> dict:
    return decode_control(service.control([encode_control(request)], 0.0), REPLY_LIMITS)


def test_one_batched_inference_for_all_streams_with_new_frames() -> None:
    service, predictor = _service()
    frames = {s: RNG.normal(size=(30, 17, 3)).astype(np.float32) for s in ("a", "b", "c")}
    for seq in range(30):
        for stream in ("a", "b"):
            assert isinstance(_push(service, stream, seq, frames[stream][seq]), Frame)
        outputs = [decode_message(m, WireLimits()) for m in service.predict(0.0)]
        assert len(outputs) == (2 if seq >= 24 else 0)
    assert len(predictor.calls) == 6 and all(len(c) == 2 for _, c in predictor.calls)
    _push(service, "c", 0, frames["c"][0])
    assert service.predict(0.0) == []  # c is not full; a and b had no new frame
    observed, _ = predictor.calls[-1]
    np.testing.assert_array_equal(observed[0], frames["a"][-25:].reshape(25, 51))


def test_prediction_equals_the_predictor_on_the_buffer() -> None:
    service, _ = _service()
    frames = RNG.normal(size=(25, 17, 3)).astype(np.float32)
    for seq in range(25):
        _push(service, "a", seq, frames[seq])
    (message,) = service.predict(0.0)
    prediction = decode_message(message, WireLimits())
    assert isinstance(prediction, Prediction)
    expected = ConstantVelocity().predict(frames.reshape(1, 25, 51), 25).reshape(25, 17, 3)
    np.testing.assert_array_equal(prediction.joints, expected)
    assert (prediction.input_seq, prediction.t_capture, prediction.t_receive) == (24, 0.96, 124.0)
    assert prediction.rate_hz == 25.0 and prediction.model == "recorder"


def test_frames_waiting_for_inference_are_skipped_not_queued() -> None:
    service, predictor = _service()
    for seq in range(40):
        _push(service, "a", seq)
    (message,) = service.predict(0.0)
    prediction = decode_message(message, WireLimits())
    assert prediction.input_seq == 39 and prediction.skipped == 15
    assert len(predictor.calls) == 1
    status = _control(service, cmd="status")["state"]
    assert status["streams"]["a"]["skipped"] == 15
    assert status["streams"]["a"]["predictions"] == 1


def test_controls_apply_from_the_next_prediction_per_stream() -> None:
    service, predictor = _service()
    for seq in range(25):
        _push(service, "a", seq)
        _push(service, "b", seq)
    reply = _control(service, cmd="set_action", stream="a", action="eating", transition_frames=5)
    assert reply["ok"] and reply["state"]["controls"]["a"]["revision"] == 1
    reply = _control(service, cmd="override_chain", overrides={"left_arm": "phoning"})
    assert reply["state"]["default"]["overrides"] == {"left_arm": "phoning"}
    predictions = [decode_message(m, WireLimits()) for m in service.predict(0.0)]
    by_stream = {p.stream: p.controls for p in predictions}
    assert by_stream["a"] == {
        "action": "eating",
        "transition_frames": 5,
        "overrides": {"left_arm": "phoning"},
        "revision": 2,
    }
    assert by_stream["b"]["action"] is None and by_stream["b"]["revision"] == 1
    _, controls = predictor.calls[-1]
    assert [c.action for c in controls] == ["eating", None]
    _push(service, "new", 0)
    assert service.streams["new"].controls.overrides == (("left_arm", "phoning"),)


def test_reset_empties_the_buffer_and_restores_default_controls() -> None:
    service, _ = _service()
    for seq in range(25):
        _push(service, "a", seq)
    _control(service, cmd="set_action", stream="a", action="eating")
    reply = _control(service, cmd="reset", stream="a")
    assert reply["state"]["controls"]["a"] == {
        "action": None,
        "transition_frames": 10,  # the initial controls: no action, the default transition
        "overrides": {},
        "revision": 2,
    }
    again = _control(service, cmd="reset", stream="a")  # nothing left to change
    assert again["state"]["controls"]["a"]["revision"] == 2
    assert service.predict(0.0) == []
    for seq in range(25, 49):
        _push(service, "a", seq)
    assert service.predict(0.0) == []
    _push(service, "a", 49)
    assert len(service.predict(0.0)) == 1


def test_bad_frames_are_reported_counted_and_change_nothing() -> None:
    service, _ = _service()
    for seq in range(25):
        _push(service, "a", seq)
    assert len(service.predict(0.0)) == 1
    before = service.streams["a"].buffer.window().copy()
    bad = [
        [b"frame.a", b"\xc1", b""],
        encode_frame(Frame("a", 25, 1.5, np.zeros((16, 3), np.float32))),
        encode_frame(Frame("a", 24, 1.5, np.zeros((17, 3), np.float32))),
        encode_frame(Frame("a", 25, 0.5, np.zeros((17, 3), np.float32))),
        encode_frame(Frame("a", 25, 1.5, np.full((17, 3), np.nan, np.float32))),
        encode_frame(Frame("a", 25, 1.5, np.zeros((32, 3), np.float32), "h36m32")),
        [b"garbage"],
    ]
    codes = []
    for parts in bad:
        report = decode_message(service.ingest(parts, 0.0, 0.0), WireLimits())
        assert isinstance(report, ErrorReport)
        codes.append((report.stream, report.code))
    assert codes == [
        ("a", "bad_msgpack"),
        ("a", "wrong_joint_count"),
        ("a", "duplicate_seq"),
        ("a", "non_monotonic_time"),
        ("a", "non_finite"),
        ("a", "wrong_layout"),
        ("*", "bad_parts"),
    ]
    assert service.predict(0.0) == []  # no pending prediction was created by bad input
    np.testing.assert_array_equal(service.streams["a"].buffer.window(), before)
    status = _control(service, cmd="status")["state"]
    assert sum(status["errors"].values()) == 7
    assert sum(status["streams"]["a"]["errors"].values()) == 6
    assert status["streams"]["a"]["frames"] == 25


def test_control_errors_are_answered_and_counted() -> None:
    service, _ = _service()
    _push(service, "a", 0)
    for request, code in [
        (b"\xc1", "bad_msgpack"),
        (encode_control({"cmd": "fly"}), "unknown_command"),
        (encode_control({"cmd": "status", "stream": "zz"}), "unknown_stream"),
        (msgpack.packb({"cmd": "status"}), "missing_parameter"),
    ]:
        reply = decode_control(service.control([request], 0.0), REPLY_LIMITS)
        assert not reply["ok"] and reply["code"] == code, reply
    reply = decode_control(service.control([b"a", b"b"], 0.0), REPLY_LIMITS)
    assert reply["code"] == "bad_parts"
    assert sum(service.control_errors.values()) == 5
    assert _control(service, cmd="status", stream="a")["ok"]


def test_silent_streams_are_dropped() -> None:
    service, _ = _service(silence_timeout_s=1.0)
    _push(service, "a", 0, now=0.0)
    _push(service, "b", 0, now=0.8)
    assert service.expire(1.5) == ["a"]
    assert list(service.streams) == ["b"] and service.dropped_streams == 1


def test_lost_input_is_noted_for_the_log() -> None:
    service, _ = _service(silence_timeout_s=1.0, max_streams=1)
    for seq in range(30):  # five frames beyond a full buffer, then one prediction
        _push(service, "a", seq)
    service.predict(0.0)
    assert isinstance(_push(service, "b", 0), ErrorReport)  # too_many_streams
    service.expire(5.0)
    lines = service.notices.lines(5.0)
    assert [line.split(" ", 1)[0] for line in lines] == ["dropped", "rejected", "skipped"]
    assert "stream 'a'" in lines[0] and "1 frame of stream 'b'" in lines[1]
    assert lines[2].startswith("skipped 5 frames of stream 'a':")
    assert service.notices.lines(100.0) == []


def test_stream_limit() -> None:
    service, _ = _service(max_streams=2)
    _push(service, "a", 0)
    _push(service, "b", 0)
    assert _push(service, "c", 0).code == "too_many_streams"
    assert isinstance(_push(service, "a", 1), Frame)


def test_failing_predictor_is_reported_not_fatal() -> None:
    class Broken(Recorder):
        def predict(self, observed, horizon, controls):
            raise RuntimeError("boom")

    service = ForecastService(StreamConfig(), Broken(), SIZES)
    for seq in range(25):
        _push(service, "a", seq)
    (message,) = service.predict(0.0)
    assert decode_message(message, WireLimits()).code == "inference_failed"
    assert service.predict(0.0) == []


def test_stats_and_predictor_factory() -> None:
    service, _ = _service()
    for seq in range(30):
        _push(service, "a", seq)
        service.predict(0.0)
    stats = _control(service, cmd="stats")["state"]
    assert stats["latency_ms"]["count"] == 6 and stats["batch_size"]["p50"] == 1.0
    assert set(stats["inference_ms"]) == {"count", "p50", "p90", "p99", "max"}
    baseline = make_stream_predictor("zero-velocity", None, "onnx", "h36m17")
    assert isinstance(baseline, IgnoresControls)
    with pytest.raises(ForecasterError, match="not found"):
        make_stream_predictor("model", "/nonexistent/model.pt", "torch", "h36m17")
    with pytest.raises(ForecasterError, match="choose one of"):
        make_stream_predictor("magic", None, "torch", "h36m17")


def test_waiting_for_frames_only_while_a_ready_stream_lacks_this_ticks_frame() -> None:
    service, _ = _service()
    for seq in range(25):
        _push(service, "a", seq)
    assert not service.waiting_for_frames()  # one stream: nothing to wait for
    service.predict(0.0)
    for seq in range(24):
        _push(service, "b", seq)  # b is still filling its buffer: not waited for
    _push(service, "a", 25)
    assert not service.waiting_for_frames()
    service.predict(0.0)
    _push(service, "b", 24)  # now b is ready and pending, a is not
    assert service.waiting_for_frames()
    _push(service, "a", 26)
    assert not service.waiting_for_frames()
    service.predict(0.0)
    assert len(service.predictor.calls[-1][0]) == 2  # one batch for the burst


def test_normalize_proportions_hands_the_predictor_the_models_bone_lengths() -> None:
    from forecaster.data.augmentation import scale_bones, scale_chains
    from forecaster.data.features import to_features
    from forecaster.data.proportions import chain_scales

    angles = np.cumsum(RNG.normal(0, 0.05, (1, 25, 99)), axis=1)
    mocap = to_features(angles, "xyz", "h36m17").reshape(1, 25, 17, 3)
    scaled = scale_bones(mocap, "h36m17", 0.2, np.random.default_rng(1))[0].astype(np.float32)
    published = {}
    for mode in ("off", "model", "stream"):
        service, predictor = _service(normalize_proportions=mode)
        for seq in range(25):
            _push(service, "a", seq, scaled[seq])
        (message,) = service.predict(0.0)
        prediction = decode_message(message, WireLimits())
        assert isinstance(prediction, Prediction)
        published[mode] = prediction.joints[None]
        seen = predictor.calls[-1][0].reshape(1, 25, 17, 3)
        if mode == "off":
            np.testing.assert_array_equal(seen[0], scaled)
        else:
            np.testing.assert_allclose(seen, mocap, atol=0.05)
    factors = chain_scales(scaled[None].astype(np.float64), "h36m17")
    assert np.abs(factors - 1).max() > 0.02  # the stream's own proportions
    assert np.abs(published["model"] - published["off"]).max() > 1.0
    back = scale_chains(published["model"].reshape(1, 25, 17, 3), "h36m17", factors)
    np.testing.assert_allclose(published["stream"], back.reshape(published["stream"].shape),
                               atol=1e-3)  # fmt: skip
    with pytest.raises(ForecasterError, match="normalize_proportions"):
        _service(normalize_proportions="yes")
