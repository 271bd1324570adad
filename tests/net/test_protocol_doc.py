"""docs/protocol.md: its example messages decode with the real decoder to what it says."""

from __future__ import annotations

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
)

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
