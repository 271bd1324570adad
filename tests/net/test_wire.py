"""The wire format: round trips, and every malformed message rejected with its own code."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from forecaster.net.wire import (
    ErrorReport,
    Frame,
    Prediction,
    WireError,
    WireLimits,
    decode_control,
    decode_frame,
    decode_message,
    encode_control,
    encode_error,
    encode_frame,
    encode_prediction,
)

LIMITS = WireLimits()
SIZES = {"h36m17": 17, "h36m22": 22, "h36m32": 32}


def _frame(joints: np.ndarray | None = None, **header: object) -> list[bytes]:
    joints = np.zeros((17, 3), np.float32) if joints is None else joints
    topic, packed, data = encode_frame(Frame("cam0", 3, 10.0, joints))
    values = msgpack.unpackb(packed) | header
    return [topic, msgpack.packb(values), data]


def _code(parts: list[bytes]) -> str:
    with pytest.raises(WireError) as caught:
        decode_frame(parts, LIMITS, SIZES)
    return caught.value.code


finite32 = st.floats(-5000, 5000, width=32, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(
    joints=arrays(np.float32, (17, 3), elements=finite32),
    seq=st.integers(0, 2**63 - 1),
    t=st.floats(-1e10, 1e10, allow_nan=False),
    stream=st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True),
)
def test_frame_round_trip(joints: np.ndarray, seq: int, t: float, stream: str) -> None:
    frame = decode_frame(encode_frame(Frame(stream, seq, t, joints)), LIMITS, SIZES)
    assert (frame.stream, frame.seq, frame.t_capture, frame.layout) == (stream, seq, t, "h36m17")
    np.testing.assert_array_equal(frame.joints, joints)


def test_prediction_and_error_round_trip() -> None:
    joints = np.arange(25 * 17 * 3, dtype=np.float32).reshape(25, 17, 3)
    controls = {"action": "walking", "transition_frames": 5, "overrides": {}, "revision": 2}
    sent = Prediction("a", 4, 9, 1.5, 1.6, 1.7, 25.0, "zero-velocity", controls, 1, joints)
    got = decode_message(encode_prediction(sent), LIMITS)
    assert isinstance(got, Prediction) and got.horizon == 25 and got.controls == controls
    assert (got.seq, got.input_seq, got.t_publish, got.skipped) == (4, 9, 1.7, 1)
    np.testing.assert_array_equal(got.joints, joints)
    report = ErrorReport("*", "bad_msgpack", "malformed", 2.0, None, ("x", "y"))
    assert decode_message(encode_error(report), LIMITS) == report


def test_control_round_trip_and_limits() -> None:
    message = {"cmd": "set_action", "action": "walking", "stream": None}
    assert decode_control(encode_control(message), LIMITS) == {"v": 1, **message}
    for data, code in [
        (b"\xc1", "bad_msgpack"),
        (msgpack.packb([1, 2]), "bad_request"),
        (msgpack.packb({"v": 2}), "bad_version"),
        (msgpack.packb({"v": 1, "cmd": "x" * 300}), "bad_msgpack"),
        (msgpack.packb({"v": 1, "x": list(range(100))}), "bad_msgpack"),
        (msgpack.packb({"v": 1, "x": "y" * 5000}), "oversized"),
        (msgpack.packb({1: 1}), "bad_msgpack"),
        (msgpack.packb({"v": 1}) + b"\x00", "bad_msgpack"),
    ]:
        with pytest.raises(WireError) as caught:
            decode_control(data, LIMITS)
        assert caught.value.code == code, data[:20]


@pytest.mark.parametrize(
    ("parts", "code"),
    [
        ([b"frame.cam0"], "bad_parts"),
        ([b"frame.cam0", b"", b"", b""], "bad_parts"),
        ([b"frame.cam0", b"\xc1\xc1", b""], "bad_msgpack"),
        ([b"frame.cam0", msgpack.packb({"v": 1}) + b"\x01", b""], "bad_msgpack"),
        ([b"frame.cam0", msgpack.packb([1, 2, 3]), b""], "bad_header"),
        ([b"frame.cam0", msgpack.packb(msgpack.ExtType(1, b"x")), b""], "bad_msgpack"),
        ([b"nope.cam0", msgpack.packb({}), b""], "bad_topic"),
        ([b"\xff\xfe", msgpack.packb({}), b""], "bad_topic"),
        ([b"frame.cam0", b"\x00" * 5000, b""], "oversized"),
        ([b"frame.cam0", b"\x00" * 10, b"\x00" * 70_000], "oversized"),
    ],
)
def test_malformed_messages(parts: list[bytes], code: str) -> None:
    assert _code(parts) == code


@pytest.mark.parametrize(
    ("header", "code"),
    [
        ({"v": 2}, "bad_version"),
        ({"v": "1"}, "bad_header"),
        ({"kind": "pred"}, "bad_header"),
        ({"stream": "cam1"}, "bad_stream"),
        ({"seq": -1}, "bad_header"),
        ({"seq": True}, "bad_header"),
        ({"seq": 1.0}, "bad_header"),
        ({"t_capture": "now"}, "bad_header"),
        ({"t_capture": float("nan")}, "bad_header"),
        ({"layout": "coco"}, "unknown_layout"),
        ({"units": "m"}, "bad_units"),
        ({"dtype": "<f8"}, "bad_dtype"),
        ({"shape": [17, 3]}, "bad_shape"),
        ({"shape": [1, 17, 2]}, "bad_shape"),
        ({"shape": [1, "17", 3]}, "bad_shape"),
        ({"shape": [1, 16, 3]}, "wrong_joint_count"),
        ({"shape": [2, 17, 3]}, "bad_data"),
        ({"layout": "h36m32"}, "wrong_joint_count"),
    ],
)
def test_bad_headers(header: dict, code: str) -> None:
    parts = _frame()
    values = msgpack.unpackb(parts[1])
    values.update(header)
    assert _code([parts[0], msgpack.packb(values), parts[2]]) == code


def test_missing_key_and_wrong_arrays() -> None:
    parts = _frame()
    values = msgpack.unpackb(parts[1])
    del values["seq"]
    assert _code([parts[0], msgpack.packb(values), parts[2]]) == "bad_header"
    assert _code(_frame(np.zeros((16, 3), np.float32))) == "wrong_joint_count"
    two = np.zeros((2, 17, 3), np.float32)
    assert _code(_frame(two.reshape(34, 3), shape=[2, 17, 3])) == "wrong_frame_count"
    for bad in (np.nan, np.inf, -np.inf):
        joints = np.zeros((17, 3), np.float32)
        joints[4, 1] = bad
        assert _code(_frame(joints)) == "non_finite"
    with pytest.raises(WireError) as caught:
        decode_frame(_frame(np.zeros((16, 3), np.float32)), LIMITS, SIZES)
    assert caught.value.seq == 3


def test_errors_name_the_choices() -> None:
    parts = _frame(layout="coco")
    with pytest.raises(WireError) as caught:
        decode_frame(parts, LIMITS, SIZES)
    assert "h36m17" in str(caught.value) and "h36m17" in caught.value.choices


def test_decoded_joints_are_a_copy_free_view_of_the_data() -> None:
    joints = np.random.default_rng(0).normal(size=(17, 3)).astype(np.float32)
    frame = decode_frame(encode_frame(Frame("s", 0, 0.0, joints)), LIMITS, SIZES)
    assert not frame.joints.flags.writeable  # a view of the received bytes, never mutated


def test_the_wire_units_are_the_skeletons():
    from forecaster.data.skeleton import POSITION_UNITS
    from forecaster.net.wire import UNITS

    assert UNITS == POSITION_UNITS


@pytest.mark.parametrize(
    ("topic", "code"),
    [
        (b"pred.cam0", "bad_topic"),  # a prediction's topic on the frame socket
        (b"error.cam0", "bad_topic"),
        (b"frame", "bad_topic"),  # no ".<stream>"
        (b"frames.cam0", "bad_topic"),
        (b"frame.", "bad_stream"),
        (b"frame.a b", "bad_stream"),
        (b"frame.*", "bad_stream"),
    ],
)
def test_frame_topics(topic: bytes, code: str) -> None:
    assert _code([topic, *_frame()[1:]]) == code


def test_control_envelope_codes() -> None:
    for message, code in [
        ({"cmd": "status"}, "missing_parameter"),
        ({"v": "1", "cmd": "status"}, "bad_type"),
        ({"v": True, "cmd": "status"}, "bad_type"),
        ({"v": 1.0, "cmd": "status"}, "bad_type"),
    ]:
        with pytest.raises(WireError) as caught:
            decode_control(msgpack.packb(message), LIMITS)
        assert caught.value.code == code, message


def test_integer_capture_times_are_accepted() -> None:
    # JavaScript's msgpack packs whole-numbered doubles as integers (docs/protocol.md)
    frame = decode_frame(_frame(t_capture=1718000000), LIMITS, SIZES)
    assert frame.t_capture == 1718000000.0 and isinstance(frame.t_capture, float)
