"""The message format: encode and decode every message the pipelines exchange.

This module owns the wire protocol described in ``docs/protocol.md``; pipelines never
pack bytes themselves. Streamed messages are ZeroMQ multipart messages:

    [topic, msgpack header, raw little-endian float32 array]   # frame.<s>, pred.<s>
    [topic, msgpack header]                                    # error.<s>

Control requests and replies are single-part msgpack maps. Decoding never trusts the
sender: msgpack is read with explicit size limits (:class:`WireLimits`), every header
field is type-checked, and the array is checked against its declared shape before use.
No pickle anywhere.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from forecaster.errors import ForecasterError

VERSION = 1
# the layout of frames when nobody says otherwise: what 3D pose estimators emit
DEFAULT_LAYOUT = "h36m17"
UNITS = "mm"  # = forecaster.data.skeleton.POSITION_UNITS (tests pin it; wire stays torch-free)
DTYPE = "<f4"
STREAM_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
UNATTRIBUTED = "*"  # stream id used on error topics when the sender's stream is unknown
FRAME, PRED, ERROR = "frame", "pred", "error"
_MAX_INT = 2**63 - 1
_SHOWN = 40  # characters of an offending value quoted in an error message


@dataclass(frozen=True)
class WireLimits:
    """Decoder limits; anything beyond them is rejected with an ``oversized`` error.

    Attributes:
        max_message_bytes: total size of all parts of one streamed message.
        max_header_bytes: size of one msgpack header or control message (msgpack
            ``max_buffer_size``).
        max_str_len: longest msgpack string.
        max_bin_len: longest msgpack binary (headers carry none).
        max_array_len: longest msgpack array.
        max_map_len: most keys in one msgpack map.
        max_depth: deepest nesting of arrays and maps (a header map is depth 1); deeper
            values would exhaust the recursion of ``repr`` and comparisons.
    """

    max_message_bytes: int = 65_536
    max_header_bytes: int = 4_096
    max_str_len: int = 256
    max_bin_len: int = 256
    max_array_len: int = 64
    max_map_len: int = 64
    max_depth: int = 8


# Replies to ``status`` grow with the number of streams; clients decode them with these.
REPLY_LIMITS = WireLimits(
    max_message_bytes=16_777_216,
    max_header_bytes=16_777_216,
    max_str_len=65_536,
    max_array_len=100_000,
    max_map_len=100_000,
    max_depth=32,
)


class WireError(ForecasterError):
    """A message that breaks the protocol.

    Attributes:
        code: a stable machine-readable name, e.g. ``"wrong_joint_count"``.
        choices: the valid alternatives, where there is a closed set of them.
    """

    def __init__(self, code: str, message: str, choices: Sequence[str] = ()) -> None:
        if choices:
            message = f"{message}; choose one of: {', '.join(choices)}"
        super().__init__(message)
        self.code = code
        self.choices = tuple(choices)
        self.seq: int | None = None  # the offending frame's sequence number, where known


@dataclass(frozen=True)
class Frame:
    """One captured pose of one stream.

    Attributes:
        joints: (J, 3) float32 joint positions in mm, in ``layout`` order.
    """

    stream: str
    seq: int
    t_capture: float
    joints: np.ndarray
    layout: str = "h36m17"


@dataclass(frozen=True)
class Prediction:
    """The forecast answering one input frame.

    Attributes:
        joints: (horizon, J, 3) float32 future joint positions in mm; frame ``i`` is at
            ``t_capture + (i + 1) / rate_hz``.
        controls: the controls that produced it, in their wire form.
    """

    stream: str
    seq: int
    input_seq: int
    t_capture: float
    t_receive: float
    t_publish: float
    rate_hz: float
    model: str
    controls: Mapping[str, Any]
    skipped: int
    joints: np.ndarray
    layout: str = "h36m17"

    @property
    def horizon(self) -> int:
        """Number of predicted frames."""
        return int(self.joints.shape[0])


@dataclass(frozen=True)
class ErrorReport:
    """A rejected input, reported on ``error.<stream>``."""

    stream: str
    code: str
    message: str
    t_publish: float
    seq: int | None = None
    choices: tuple[str, ...] = field(default_factory=tuple)


Message = Frame | Prediction | ErrorReport


def topic(kind: str, stream: str) -> bytes:
    """The topic frame for a message kind (``frame``, ``pred``, ``error``) and stream."""
    return f"{kind}.{stream}".encode()


def check_stream_id(stream: object) -> str:
    """Return ``stream`` if it is a valid stream id, else raise ``bad_stream``."""
    if not isinstance(stream, str) or not STREAM_ID.fullmatch(stream):
        raise WireError(
            "bad_stream",
            f"stream id must be 1-64 characters of A-Z a-z 0-9 _ -, got {_show(stream)}",
        )
    return stream


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= _SHOWN else text[:_SHOWN] + "..."


def _pack(header: Mapping[str, Any]) -> bytes:
    return msgpack.packb(dict(header), use_bin_type=True)


def unpack(data: bytes, limits: WireLimits) -> Any:
    """Decode one msgpack object with the decoder limits; trailing bytes are an error."""
    if len(data) > limits.max_header_bytes:
        raise WireError(
            "oversized", f"msgpack part of {len(data)} bytes exceeds {limits.max_header_bytes}"
        )
    unpacker = msgpack.Unpacker(
        max_buffer_size=limits.max_header_bytes,
        max_str_len=limits.max_str_len,
        max_bin_len=limits.max_bin_len,
        max_array_len=limits.max_array_len,
        max_map_len=limits.max_map_len,
        max_ext_len=0,
        raw=False,
        strict_map_key=True,
        use_list=True,
    )
    try:
        unpacker.feed(data)
        value = unpacker.unpack()
    except Exception as error:  # msgpack raises many types; all mean "malformed"
        reason = str(error)[: _SHOWN * 2] or type(error).__name__
        raise WireError("bad_msgpack", f"malformed msgpack: {reason}") from None
    if unpacker.tell() != len(data):  # never decode what follows: it may be anything
        raise WireError("bad_msgpack", "malformed msgpack: trailing bytes after the first object")
    _check_depth(value, limits.max_depth)
    return value


def _check_depth(value: Any, limit: int) -> None:
    """Reject arrays and maps nested deeper than ``limit`` (iteratively: no recursion)."""
    pending = [(value, 1)]
    while pending:
        item, depth = pending.pop()
        if isinstance(item, dict):
            children: Any = item.values()
        elif isinstance(item, list):
            children = item
        else:
            continue
        if depth > limit:
            raise WireError("bad_msgpack", f"malformed msgpack: nested deeper than {limit} levels")
        pending.extend((child, depth + 1) for child in children)


def _get(header: Mapping[str, Any], key: str, kind: type | tuple[type, ...]) -> Any:
    if key not in header:
        raise WireError("bad_header", f"header lacks required key {key!r}")
    value = header[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    wrong = isinstance(value, bool) and bool not in kinds
    if wrong or not isinstance(value, kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise WireError("bad_header", f"header key {key!r} must be {names}, got {_show(value)}")
    return value


def _get_int(header: Mapping[str, Any], key: str) -> int:
    value = _get(header, key, int)
    if not 0 <= value <= _MAX_INT:
        raise WireError("bad_header", f"header key {key!r} must be in [0, 2**63), got {value}")
    return value


def _get_time(header: Mapping[str, Any], key: str) -> float:
    value = float(_get(header, key, (int, float)))
    if not math.isfinite(value):
        raise WireError("bad_header", f"header key {key!r} must be finite, got {value}")
    return value


def _read_topic(topic_part: bytes, kinds: Sequence[str]) -> tuple[str, str]:
    """The topic's (kind, stream): ``bad_topic`` unless it is ``<kind>.<stream>`` with a
    kind of ``kinds``, ``bad_stream`` for an invalid stream id."""
    try:
        text = bytes(topic_part).decode()
    except UnicodeDecodeError:
        raise WireError("bad_topic", "topic is not UTF-8") from None
    kind, dot, stream = text.partition(".")
    if kind not in kinds or not dot:
        forms = " or ".join(f"{k}.<stream>" for k in kinds)
        raise WireError("bad_topic", f"topic must be {forms}, got {_show(text)}")
    if stream != UNATTRIBUTED or kind != ERROR:
        check_stream_id(stream)
    return kind, stream


def _read_header(
    parts: Sequence[bytes], limits: WireLimits, kinds: Sequence[str] = (FRAME, PRED, ERROR)
) -> tuple[str, str, dict]:
    """Check sizes and the topic, decode the header; return (kind, stream, header).

    The order of the checks is the one ``docs/protocol.md`` ("Validation") lists.
    """
    size = sum(len(part) for part in parts)
    if size > limits.max_message_bytes:
        raise WireError("oversized", f"message of {size} bytes exceeds {limits.max_message_bytes}")
    counts = (3,) if tuple(kinds) == (FRAME,) else (2, 3)
    if len(parts) not in counts:
        expected = " or ".join(map(str, counts))
        raise WireError("bad_parts", f"expected {expected} message parts, got {len(parts)}")
    kind, stream = _read_topic(parts[0], kinds)
    header = unpack(bytes(parts[1]), limits)
    if not isinstance(header, dict):
        raise WireError("bad_header", f"header must be a msgpack map, got {type(header).__name__}")
    version = _get(header, "v", int)
    if version != VERSION:
        raise WireError("bad_version", f"protocol version {version} unsupported; this is {VERSION}")
    if _get(header, "kind", str) != kind:
        raise WireError("bad_header", f"header kind {header['kind']!r} != topic kind {kind!r}")
    if _get(header, "stream", str) != stream:
        raise WireError(
            "bad_stream", f"header stream {_show(header['stream'])} != topic {stream!r}"
        )
    return kind, stream, header


def _read_array(
    header: Mapping[str, Any], parts: Sequence[bytes], layout_sizes: Mapping[str, int] | None
) -> tuple[str, np.ndarray]:
    """Validate layout, units, dtype and shape; return (layout, (frames, J, 3) array)."""
    if len(parts) != 3:
        raise WireError("bad_parts", "frame and prediction messages have 3 parts")
    layout = _get(header, "layout", str)
    if layout_sizes is not None and layout not in layout_sizes:
        raise WireError("unknown_layout", f"unknown layout {_show(layout)}", sorted(layout_sizes))
    if _get(header, "units", str) != UNITS:
        raise WireError("bad_units", f"units must be {UNITS!r}, got {_show(header['units'])}")
    if _get(header, "dtype", str) != DTYPE:
        raise WireError("bad_dtype", f"dtype must be {DTYPE!r}, got {_show(header['dtype'])}")
    shape = _get(header, "shape", list)
    if len(shape) != 3 or not all(type(n) is int and 0 < n <= _MAX_INT for n in shape):
        raise WireError("bad_shape", f"shape must be [frames, joints, 3], got {_show(shape)}")
    if shape[2] != 3:
        raise WireError("bad_shape", f"joints have 3 coordinates, shape says {shape[2]}")
    if layout_sizes is not None and shape[1] != layout_sizes[layout]:
        raise WireError(
            "wrong_joint_count",
            f"layout {layout!r} has {layout_sizes[layout]} joints, shape says {shape[1]}",
        )
    data = parts[2]
    expected = shape[0] * shape[1] * shape[2] * 4
    if len(data) != expected:
        raise WireError(
            "bad_data", f"shape {shape} needs {expected} bytes of float32, got {len(data)}"
        )
    array = np.frombuffer(data, dtype=DTYPE).reshape(shape)
    if not np.isfinite(array).all():
        raise WireError("non_finite", "joint positions contain NaN or Inf")
    return layout, array


def _array_header(kind: str, stream: str, layout: str, shape: tuple[int, ...]) -> dict[str, Any]:
    return {
        "v": VERSION, "kind": kind, "stream": stream, "layout": layout,
        "units": UNITS, "dtype": DTYPE, "shape": list(shape),
    }  # fmt: skip


def encode_frame(frame: Frame) -> list[bytes]:
    """Encode a frame as ``[topic, header, (1, J, 3) float32]``."""
    joints = np.ascontiguousarray(frame.joints, dtype=DTYPE)
    header = _array_header(FRAME, frame.stream, frame.layout, (1, *joints.shape))
    header |= {"seq": frame.seq, "t_capture": float(frame.t_capture)}
    return [topic(FRAME, frame.stream), _pack(header), joints.tobytes()]


def decode_frame(
    parts: Sequence[bytes], limits: WireLimits, layout_sizes: Mapping[str, int] | None = None
) -> Frame:
    """Decode and validate a frame message.

    Args:
        parts: the multipart message.
        limits: decoder limits.
        layout_sizes: joints per known layout; when given, the layout and joint count
            are checked against it.

    Returns:
        The frame, ``joints`` (J, 3) float32 (a read-only view of ``parts[2]``).
    """
    _, stream, header = _read_header(parts, limits, (FRAME,))
    return _decode_frame(stream, header, parts, layout_sizes)


def _decode_frame(
    stream: str, header: dict, parts: Sequence[bytes], layout_sizes: Mapping[str, int] | None
) -> Frame:
    seq = _get_int(header, "seq")
    try:
        t_capture = _get_time(header, "t_capture")
        layout, array = _read_array(header, parts, layout_sizes)
        if array.shape[0] != 1:
            raise WireError(
                "wrong_frame_count", f"a frame message carries 1 frame, not {array.shape[0]}"
            )
    except WireError as error:
        error.seq = seq
        raise
    return Frame(stream, seq, t_capture, array[0], layout)


def _get_str(header: Mapping[str, Any], key: str) -> str:
    return _get(header, key, str)


def _get_map(header: Mapping[str, Any], key: str) -> dict:
    return _get(header, key, dict)


# Prediction header keys beyond the array's, each with its reader
_PREDICTION_KEYS: dict[str, Callable[[Mapping[str, Any], str], Any]] = {
    "seq": _get_int, "input_seq": _get_int, "t_capture": _get_time, "t_receive": _get_time,
    "t_publish": _get_time, "rate_hz": _get_time, "model": _get_str, "controls": _get_map,
    "skipped": _get_int,
}  # fmt: skip


def encode_prediction(pred: Prediction) -> list[bytes]:
    """Encode a prediction as ``[topic, header, (horizon, J, 3) float32]``."""
    joints = np.ascontiguousarray(pred.joints, dtype=DTYPE)
    header = _array_header(PRED, pred.stream, pred.layout, joints.shape)
    header |= {key: getattr(pred, key) for key in _PREDICTION_KEYS}
    header |= {"horizon": int(joints.shape[0]), "controls": dict(pred.controls)}
    return [topic(PRED, pred.stream), _pack(header), joints.tobytes()]


def _decode_prediction(stream: str, header: dict, parts: Sequence[bytes]) -> Prediction:
    layout, array = _read_array(header, parts, None)
    horizon = _get_int(header, "horizon")
    if horizon != array.shape[0]:
        raise WireError("bad_shape", f"horizon {horizon} != shape frames {array.shape[0]}")
    fields = {key: read(header, key) for key, read in _PREDICTION_KEYS.items()}
    return Prediction(stream=stream, joints=array, layout=layout, **fields)


def encode_error(report: ErrorReport) -> list[bytes]:
    """Encode an error report as ``[topic, header]``."""
    header = {
        "v": VERSION, "kind": ERROR, "stream": report.stream, "code": report.code,
        "message": report.message, "seq": report.seq, "t_publish": report.t_publish,
        "choices": list(report.choices),
    }  # fmt: skip
    return [topic(ERROR, report.stream), _pack(header)]


def _decode_error(stream: str, header: dict, parts: Sequence[bytes]) -> ErrorReport:
    if len(parts) != 2:
        raise WireError("bad_parts", "error messages have 2 parts")
    seq = None if header.get("seq") is None else _get_int(header, "seq")
    return ErrorReport(
        stream=stream,
        code=_get_str(header, "code"),
        message=_get_str(header, "message"),
        t_publish=_get_time(header, "t_publish"),
        seq=seq,
        choices=tuple(str(choice) for choice in _get(header, "choices", list)),
    )


def decode_message(
    parts: Sequence[bytes], limits: WireLimits, layout_sizes: Mapping[str, int] | None = None
) -> Message:
    """Decode any streamed message (frame, prediction or error), dispatching on the topic."""
    kind, stream, header = _read_header(parts, limits)
    if kind == FRAME:
        return _decode_frame(stream, header, parts, layout_sizes)
    if kind == PRED:
        return _decode_prediction(stream, header, parts)
    return _decode_error(stream, header, parts)


def encode_control(message: Mapping[str, Any]) -> bytes:
    """Encode a control request or reply (a map with string keys) as one msgpack part."""
    return _pack({"v": VERSION, **message})


def decode_control(data: bytes, limits: WireLimits) -> dict[str, Any]:
    """Decode a control request or reply; it must be a map with a matching ``v``.

    Raises:
        WireError: ``oversized``, ``bad_msgpack``, ``bad_request`` (not a map),
            ``missing_parameter`` (no ``v``), ``bad_type`` (``v`` not an integer) or
            ``bad_version``.
    """
    message = unpack(data, limits)
    if not isinstance(message, dict):
        raise WireError("bad_request", f"a control message is a msgpack map, got {_show(message)}")
    if "v" not in message:
        raise WireError("missing_parameter", f"a control message needs 'v': {VERSION}")
    version = message["v"]
    if type(version) is not int:
        raise WireError("bad_type", f"'v' must be the integer {VERSION}, got {_show(version)}")
    if version != VERSION:
        raise WireError("bad_version", f"protocol version {version} unsupported; this is {VERSION}")
    return message
