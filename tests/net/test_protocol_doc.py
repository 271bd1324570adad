"""docs/protocol.md: its examples decode to what it says; its error codes, their order and
the initial controls are what the service does."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import msgpack
import numpy as np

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
from forecaster.serving.predictors import make_stream_predictor
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
EXAMPLE = re.compile(r"```wire (\w+)\n(.*?)```.*?```json\n(.*?)```", re.S)


def _examples() -> dict[str, tuple[list[bytes], dict]]:
    found = {}
    for name, body, shown in EXAMPLE.findall(DOC.read_text()):
        parts: list[bytes] = []
        for line in body.splitlines():
            if line.startswith("part 0 topic"):
                parts.append(line.split(": ", 1)[1].encode())
            elif line.startswith("part"):
                parts.append(b"")
            else:
                parts[-1] += bytes.fromhex(line)
        found[name] = (parts, json.loads(shown))
    return found


def test_streamed_examples_decode() -> None:
    examples = _examples()
    sizes = {"h36m17": 17}
    decoded = {}
    for name in ("frame", "prediction", "error"):
        parts, shown = examples[name]
        assert msgpack.unpackb(parts[1]) == shown, name
        decoded[name] = decode_message(parts, WireLimits(), sizes)
    frame, prediction, error = decoded["frame"], decoded["prediction"], decoded["error"]
    assert isinstance(frame, Frame) and frame.joints.shape == (17, 3)
    assert isinstance(prediction, Prediction) and prediction.horizon == 2
    assert prediction.controls["overrides"] == {"left_arm": "phoning"}
    np.testing.assert_array_equal(prediction.joints[0], frame.joints)
    assert frame.joints[1].tolist() == [-133.0, 0.0, 0.0]  # r_hip of the rest pose
    assert isinstance(error, ErrorReport) and error.code == "wrong_joint_count"


def test_control_examples_decode() -> None:
    examples = _examples()
    for name in ("request", "reply", "error_reply"):
        (data,), shown = examples[name]
        assert decode_control(data, REPLY_LIMITS) == shown, name
    assert examples["error_reply"][1]["choices"][0] == "walking"


# -- the doc's lists of error codes against what the service answers ----------------------

REPO = DOC.parents[1]
CODE_CELL = re.compile(r"`(\w+)`")
RAISED = re.compile(r"WireError\(\s*\"(\w+)\"")


def _section(title: str) -> str:
    text = DOC.read_text()
    start = text.index(f"\n{title}\n")
    level = title.split(" ")[0]
    end = text.find(f"\n{level} ", start + len(title) + 2)
    return text[start : end if end > 0 else None]


def _code_table(title: str) -> list[list[str]]:
    """The codes of each row of the section's first table headed ``| code``, in order."""
    rows, inside = [], False
    for line in _section(title).splitlines():
        if line.startswith("| code"):
            inside = True
        elif inside and line.startswith("|") and not line.startswith("|--"):
            rows.append(CODE_CELL.findall(line.split("|")[1]))
        elif inside and not line.startswith("|"):
            break
    assert rows, f"no code table in {title}"
    return rows


def _rank(rows: list[list[str]], code: str, last: bool = False) -> int:
    found = [i for i, codes in enumerate(rows) if code in codes]
    assert found, f"{code} is not in the documented table"
    return found[-1] if last else found[0]


FRAME_ROWS = _code_table("### Validation")
CONTROL_ROWS = _code_table("## Control")


def test_every_raised_code_is_documented() -> None:
    documented = {code for rows in (FRAME_ROWS, CONTROL_ROWS) for codes in rows for code in codes}
    raised = set()
    for path in (REPO / "forecaster").rglob("*.py"):
        raised |= set(RAISED.findall(path.read_text()))
    assert raised, "the scan found no WireError"
    assert raised - documented == set()
    assert "`inference_failed`" in _section("### Validation")


class _Failing:
    name, runtime = "failing", "numpy"
    mirror_average = False
    normalize_proportions = "off"

    def predict(self, observed: np.ndarray, horizon: int, controls: object) -> np.ndarray:
        raise RuntimeError("broken on purpose")


def _service(predictor: object = None, **changes: object) -> ForecastService:
    config = dataclasses.replace(StreamConfig(), **changes)
    predictor = predictor or make_stream_predictor("zero-velocity", None, "onnx", "h36m17")
    return ForecastService(config, predictor, {"h36m17": 17, "h36m32": 32})


def _frame_parts(stream: str = "cam0", seq: int = 1, t: float = 1.0, **header: object):
    topic, packed, data = encode_frame(Frame(stream, seq, t, np.zeros((17, 3), np.float32)))
    return [topic, msgpack.packb(msgpack.unpackb(packed) | header), data]


def _bad_frames() -> list[tuple[list[bytes], str]]:
    """One frame per documented frame code (those a frame alone can trigger)."""
    good = _frame_parts()
    ok = msgpack.unpackb(good[1])
    no_v = {k: v for k, v in ok.items() if k != "v"}
    return [
        ([good[0], good[1], good[2] * 400], "oversized"),
        (good[:2], "bad_parts"),
        ([b"pred.cam0", *good[1:]], "bad_topic"),
        ([b"frame", *good[1:]], "bad_topic"),
        ([b"frame.", *good[1:]], "bad_stream"),
        ([good[0], b"\x00" * 5000, good[2]], "oversized"),
        ([good[0], b"\xc1", good[2]], "bad_msgpack"),
        ([good[0], msgpack.packb(no_v), good[2]], "bad_header"),
        (_frame_parts(v=2), "bad_version"),
        (_frame_parts(kind="pred"), "bad_header"),
        ([b"frame.cam1", *good[1:]], "bad_stream"),
        (_frame_parts(seq=True), "bad_header"),
        (_frame_parts(layout="coco"), "unknown_layout"),
        (_frame_parts(units="m"), "bad_units"),
        (_frame_parts(dtype="<f8"), "bad_dtype"),
        (_frame_parts(shape=[17, 3]), "bad_shape"),
        (_frame_parts(shape=[1, 16, 3]), "wrong_joint_count"),
        (_frame_parts(shape=[2, 17, 3]), "bad_data"),
        ([*good[:2], np.full(51, np.nan, np.float32).tobytes()], "non_finite"),
        ([good[0], _frame_parts(shape=[2, 17, 3])[1], good[2] * 2], "wrong_frame_count"),
        (_frame_parts(layout="h36m32", shape=[1, 32, 3])[:2] + [b"\x00" * 384], "wrong_layout"),
        (_frame_parts("other", seq=5, t=5.0), "too_many_streams"),
        (_frame_parts(seq=0, t=2.0), "duplicate_seq"),  # after seq 0 at t 1.5 below
        (_frame_parts(seq=3, t=1.5), "duplicate_time"),
        (_frame_parts(seq=4, t=1.0), "non_monotonic_time"),
    ]


def _report(service: ForecastService, parts: list[bytes]) -> ErrorReport:
    report = decode_message(service.ingest(parts, 0.0, 0.0), WireLimits())
    assert isinstance(report, ErrorReport), parts[:2]
    return report


def test_every_documented_frame_code_is_what_the_service_answers() -> None:
    service = _service(max_streams=1)
    assert isinstance(
        decode_message(service.ingest(_frame_parts(seq=0, t=1.5), 0, 0), WireLimits()), Frame
    )
    answered = []
    for parts, code in _bad_frames():
        report = _report(service, parts)
        assert report.code == code, (code, report)
        answered.append(code)
    failing = _service(_Failing())
    for seq in range(25):
        failing.ingest(_frame_parts(seq=seq, t=seq * 0.04), 0.0, 0.0)
    (failed,) = failing.predict(0.0)
    answered.append(decode_message(failed, WireLimits()).code)
    documented = {code for codes in FRAME_ROWS for code in codes} | {"inference_failed"}
    assert set(answered) == documented


def test_frame_checks_run_in_the_documented_order() -> None:
    good = _frame_parts()
    huge = good[2] * 400
    # each message has two faults; the service reports the first, which the doc lists first
    cases = [
        ([b"pred.x", good[1], huge, b""], "oversized", "bad_parts"),
        ([b"pred.x", good[1]], "bad_parts", "bad_topic"),
        ([b"pred.cam0", b"\xc1", good[2]], "bad_topic", "bad_msgpack"),
        ([b"frame.a b", b"\xc1", good[2]], "bad_stream", "bad_msgpack"),
        ([good[0], msgpack.packb([1]), good[2]], "bad_header", "bad_version"),
        ([good[0], _frame_parts(v=2, kind="pred")[1], good[2]], "bad_version", "bad_header"),
        ([b"frame.x", _frame_parts(kind="pred")[1], good[2]], "bad_header", "bad_stream"),
        ([b"frame.x", _frame_parts(seq=-1)[1], good[2]], "bad_stream", "bad_header"),
        (_frame_parts(seq=-1, layout="coco"), "bad_header", "unknown_layout"),
        (_frame_parts(layout="coco", units="m"), "unknown_layout", "bad_units"),
        (_frame_parts(units="m", dtype="<f8"), "bad_units", "bad_dtype"),
        (_frame_parts(dtype="<f8", shape=[3]), "bad_dtype", "bad_shape"),
        (_frame_parts(shape=[1, 16, 2]), "bad_shape", "wrong_joint_count"),
        (_frame_parts(shape=[1, 16, 3]), "wrong_joint_count", "bad_data"),
        (
            _frame_parts(shape=[2, 17, 3])[:2] + [np.full(102, np.nan, np.float32).tobytes()],
            "non_finite",
            "wrong_frame_count",
        ),  # fmt: skip
    ]
    service = _service()
    for parts, first, second in cases:
        assert _report(service, parts).code == first, (first, second)
        assert _rank(FRAME_ROWS, first) < _rank(FRAME_ROWS, second, last=True), (first, second)


def _control_code(service: ForecastService, body: list[bytes]) -> str:
    reply = decode_control(service.control(body, 0.0), REPLY_LIMITS)
    assert reply["ok"] is False and isinstance(reply["choices"], list), reply
    return reply["code"]


def test_every_documented_control_code_is_what_the_service_answers() -> None:
    def packed(**request: object) -> list[bytes]:
        return [msgpack.packb(request)]

    cases = [
        ([b"a", b"b"], "bad_parts"),
        (packed(v=1, cmd="status", pad="x" * 5000), "oversized"),
        ([b"\xc1"], "bad_msgpack"),
        ([msgpack.packb([1])], "bad_request"),
        (packed(cmd="status"), "missing_parameter"),
        (packed(v=1), "missing_parameter"),
        (packed(v=1, cmd="set_action"), "missing_parameter"),
        (packed(v=1, cmd="override_chain"), "missing_parameter"),
        (packed(v="1", cmd="status"), "bad_type"),
        (packed(v=1, cmd=["status"]), "bad_type"),
        (packed(v=1, cmd="status", stream=3), "bad_type"),
        (packed(v=2, cmd="status"), "bad_version"),
        (packed(v=1, cmd="dance"), "unknown_command"),
        (packed(v=1, cmd="reset", action="walking"), "unknown_parameter"),
        (packed(v=1, cmd="status", stream="a b"), "bad_stream"),
        (packed(v=1, cmd="set_action", action="flying", transition_frames="x"), "unknown_action"),
        (packed(v=1, cmd="override_chain", overrides={"tail": "walking"}), "unknown_chain"),
        (packed(v=1, cmd="set_action", action="walking", transition_frames=99), "bad_value"),
        (packed(v=1, cmd="override_chain", overrides={}), "bad_value"),
        (packed(v=1, cmd="status", stream="nobody"), "unknown_stream"),
    ]
    service = _service()
    answered = []
    for body, code in cases:
        assert _control_code(service, body) == code, (code, body)
        answered.append(code)
    assert set(answered) == {code for codes in CONTROL_ROWS for code in codes}


def test_the_documented_initial_controls_and_revisions() -> None:
    initial = json.loads(
        re.search(r"initially `(\{.*?\})`", " ".join(_section("## Control").split())).group(1)
        .replace("nil", "null")
    )  # fmt: skip
    service = _service()
    service.ingest(_frame_parts(), 0.0, 0.0)

    def request(**fields: object) -> dict:
        reply = decode_control(service.control([encode_control(fields)], 0.0), REPLY_LIMITS)
        assert reply["ok"], reply
        return reply["state"]["controls"]["cam0"]

    status = decode_control(
        service.control([msgpack.packb({"v": 1, "cmd": "status"})], 0.0), REPLY_LIMITS
    )["state"]
    assert status["default_controls"] == initial == status["streams"]["cam0"]["controls"]
    assert request(cmd="set_action", stream="cam0", action=None) == initial  # no change
    walking = request(cmd="set_action", stream="cam0", action="walking")
    assert walking["revision"] == 1
    assert request(cmd="set_action", stream="cam0", action="walking") == walking  # repeated
    assert request(cmd="clear_overrides", stream="cam0") == walking
    assert request(cmd="reset", stream="cam0") == {**initial, "revision": 2}
    assert request(cmd="reset", stream="cam0")["revision"] == 2
