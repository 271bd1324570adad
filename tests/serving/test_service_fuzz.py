"""Hostile input: fuzz the frame and control decoders and the service behind them.

For any bytes at all (random, truncated, wrong types, huge declared sizes, deep nesting)
the decoders raise only ``WireError``, the service answers every frame with its echo or
an error report and every control request with a reply, allocates no more than a small
bound while decoding, and keeps its state bounded (streams, counters keyed by code).
"""

from __future__ import annotations

import struct
import tracemalloc
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from forecaster.control.requests import COMMANDS
from forecaster.net.wire import (
    REPLY_LIMITS,
    ErrorReport,
    Frame,
    Prediction,
    WireError,
    WireLimits,
    decode_control,
    decode_message,
    encode_control,
    encode_frame,
)
from forecaster.serving.predictors import make_stream_predictor
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig

LIMITS = WireLimits()
LAYOUTS = {"h36m17": 17, "h36m22": 22, "h36m32": 32}
FUZZ = settings(
    max_examples=3000,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
DECODE_BUDGET_BYTES = 1 << 20  # most memory one decode may allocate, whatever it is sent
FRAME_HEADER_KEYS = ("v", "kind", "stream", "seq", "t_capture", "layout", "units", "dtype")

# any msgpack value: small nested ones, and ones just past each limit (strings 256,
# arrays 64, nesting 8) that must be refused, not crash
small = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.binary(max_size=12)
)
nested = st.recursive(
    small,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=10,
)
values = (
    nested
    | st.integers(250, 270).map(lambda n: "s" * n)  # content drawn cheaply: sizes matter
    | st.integers(250, 270).map(lambda n: b"b" * n)
    | st.integers(60, 70).map(lambda n: list(range(n)))
    | st.integers(1, 12).map(lambda depth: _nest(depth))
)


def _nest(depth: int) -> Any:
    """``[[...[0]...]]`` nested ``depth`` levels."""
    value: Any = 0
    for _ in range(depth):
        value = [value]
    return value


def _service() -> ForecastService:
    predictor = make_stream_predictor("constant-velocity", None, "torch", "h36m17")
    return ForecastService(StreamConfig(), predictor, LAYOUTS)


def _valid_frame(stream: str = "cam0", seq: int = 7) -> list[bytes]:
    joints = np.arange(51, dtype=np.float32).reshape(17, 3)
    return encode_frame(Frame(stream, seq, 100.0 + seq * 0.04, joints))


def _check_answer(service: ForecastService, parts: list[bytes]) -> Any:
    """Ingest ``parts``; the answer must be the echo or a decodable error report."""
    answer = service.ingest(parts, 1.0, 1.0)
    if answer == list(parts):
        message = decode_message(answer, LIMITS, LAYOUTS)
        assert isinstance(message, Frame)
        return message
    report = decode_message(answer, LIMITS)
    assert isinstance(report, ErrorReport) and report.code and report.message
    return report


def _check_bounded(service: ForecastService) -> None:
    assert len(service.streams) <= service.config.max_streams
    assert len(service.errors) <= 32  # keyed by error code, a closed set
    for state in service.streams.values():
        assert len(state.errors) <= 32


@FUZZ
@given(st.lists(st.binary(max_size=400), max_size=5))
def test_random_parts_get_an_error_report(parts: list[bytes]) -> None:
    service = _service()
    try:
        decode_message(parts, LIMITS, LAYOUTS)
    except WireError:
        pass
    _check_answer(service, parts)
    _check_bounded(service)


@FUZZ
@given(
    st.sampled_from([0, 1, 2]),
    st.integers(min_value=0, max_value=400),
    st.binary(max_size=40),
    st.integers(min_value=0, max_value=400),
)
def test_truncated_and_corrupted_frames(part: int, cut: int, noise: bytes, at: int) -> None:
    parts = _valid_frame()
    corrupted = parts[part][:cut] + noise + parts[part][cut + len(noise) :]
    truncated = parts[part][: at % (len(parts[part]) + 1)]
    service = _service()
    for variant in (corrupted, truncated):
        message = [*parts[:part], variant, *parts[part + 1 :]]
        answer = _check_answer(service, message)
        if isinstance(answer, Frame):  # what was accepted is exactly what the header says
            assert answer.joints.shape == (17, 3) and np.isfinite(answer.joints).all()
    _check_bounded(service)


@settings(FUZZ, max_examples=2000)
@given(st.sampled_from(FRAME_HEADER_KEYS + ("shape", "extra")), values)
def test_header_fields_of_any_type(key: str, value: Any) -> None:
    topic, header, data = _valid_frame()
    fields = msgpack.unpackb(header)
    fields[key] = value
    try:
        packed = msgpack.packb(fields, use_bin_type=True)
    except (OverflowError, ValueError):
        return  # not representable in msgpack at all
    answer = _check_answer(_service(), [topic, packed, data])
    if isinstance(answer, Frame):
        assert answer.joints.shape == (17, 3)


def _declared(prefix: int, size_format: str, size: int) -> bytes:
    return bytes([prefix]) + struct.pack(size_format, size)


huge_headers = st.one_of(
    # array32, map32, str32, bin32, ext32 declaring up to 4 GiB, then a few real bytes
    st.builds(
        lambda prefix, size, tail: _declared(prefix, ">I", size) + tail,
        st.sampled_from([0xDD, 0xDF, 0xDB, 0xC6, 0xC9]),
        st.integers(min_value=0, max_value=2**32 - 1),
        st.binary(max_size=64),
    ),
    # nested containers, from shallow to far past the decoder's stack
    st.builds(
        lambda opener, depth: opener * depth + b"\xc0",
        st.sampled_from([b"\x91", b"\x81\xa1k", b"\xdc\x00\x01"]),
        st.integers(min_value=1, max_value=3000),
    ),
    # a well-formed header declaring an enormous shape
    st.builds(
        lambda shape: msgpack.packb(
            msgpack.unpackb(_valid_frame()[1]) | {"shape": shape}, use_bin_type=True
        ),
        st.lists(st.integers(min_value=0, max_value=2**63 - 1), max_size=5),
    ),
)


@settings(FUZZ, max_examples=1500)
@given(huge_headers, st.binary(max_size=256))
def test_huge_declared_sizes_allocate_little(header: bytes, data: bytes) -> None:
    service = _service()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        _check_answer(service, [b"frame.cam0", header, data])
        reply = service.control([header], 1.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak - before < DECODE_BUDGET_BYTES
    assert decode_control(reply, REPLY_LIMITS)["ok"] is False


def _check_reply(service: ForecastService, body: list[bytes]) -> dict[str, Any]:
    reply = decode_control(service.control(body, 1.0), REPLY_LIMITS)
    assert isinstance(reply["ok"], bool)
    if not reply["ok"]:
        assert isinstance(reply["code"], str) and isinstance(reply["error"], str)
    return reply


@FUZZ
@given(st.lists(st.binary(max_size=300), max_size=3))
def test_random_control_bytes_get_an_error_reply(body: list[bytes]) -> None:
    try:
        decode_control(body[0] if body else b"", LIMITS)
    except WireError:
        pass
    _check_reply(_service(), body)


commands = st.sampled_from([*COMMANDS, "nope", ""]) | values
parameters = st.dictionaries(
    st.sampled_from(["stream", "action", "transition_frames", "overrides", "v", "other"]),
    values,
    max_size=3,
)


@settings(FUZZ, max_examples=2000)
@given(commands, parameters)
def test_control_requests_of_any_shape(cmd: Any, params: dict[str, Any]) -> None:
    service = _service()
    assert _check_answer(service, _valid_frame("cam0")).stream == "cam0"
    before = _controls_and_streams(service)
    try:
        body = encode_control({"cmd": cmd, **params})
    except (OverflowError, ValueError):
        return
    reply = _check_reply(service, [body])
    if not reply["ok"]:  # a failed request changes nothing
        assert _controls_and_streams(service) == before


def _controls_and_streams(service: ForecastService) -> tuple:
    status = service.status(1.0)
    return status["default_controls"], status["streams"]


frames = st.tuples(
    st.sampled_from(["a", "b"]),
    st.integers(min_value=0, max_value=2**63 - 1),
    st.floats(min_value=-1e300, max_value=1e300),
    st.integers(0, 19),  # 0: jump to the drawn seq and time; else the next frame
    st.floats(width=32, allow_nan=False, allow_infinity=False),
)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@settings(FUZZ, max_examples=150)
@given(st.lists(frames, min_size=30, max_size=60), st.floats(0.02, 0.15))
def test_frame_sequences_never_break_the_service(sequence: list, step: float) -> None:
    """Valid-looking frames with hostile numbers: any seq, time and magnitude (huge but
    finite positions overflow the baseline to Inf: reported, never published)."""
    service = _service()
    seq, t = 0, 0.0
    for index, (stream, any_seq, any_t, jump, scale) in enumerate(sequence):
        seq, t = (any_seq, any_t) if jump == 0 else (seq + 1, t + step)
        joints = np.full((17, 3), scale, np.float32) * np.float32(index % 2)
        _check_answer(service, encode_frame(Frame(stream, seq % 2**63, t, joints)))
        for message in service.predict(1.0):
            decoded = decode_message(message, LIMITS)  # a Prediction is checked finite
            assert isinstance(decoded, Prediction | ErrorReport)
    _check_bounded(service)
