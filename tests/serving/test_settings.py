"""StreamConfig: defaults are valid, files override fields, unknown keys are named."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from forecaster.errors import ForecasterError
from forecaster.serving.settings import StreamConfig, load_stream_config, stream_config_from_dict


def test_defaults() -> None:
    config = StreamConfig()
    assert (config.buffer_frames, config.horizon, config.rate_hz, config.layout) == (
        25,
        25,
        25.0,
        "h36m17",
    )
    assert config.frame_period_s == pytest.approx(0.04)
    assert stream_config_from_dict(dataclasses.asdict(config)) == config


def test_file_overrides_fields_and_limits(tmp_path: Path) -> None:
    path = tmp_path / "stream.json"
    path.write_text(json.dumps({"silence_timeout_s": 1, "limits": {"max_str_len": 64}}))
    config = load_stream_config(path)
    assert config.silence_timeout_s == 1.0 and config.limits.max_str_len == 64
    assert config.limits.max_map_len == StreamConfig().limits.max_map_len


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"buffer_length": 25}, "unknown key 'buffer_length'"),
        ({"limits": {"max_size": 1}}, "unknown key 'max_size'"),
        ({"horizon": "25"}, "horizon must be int"),
        ({"horizon": 0}, "horizon must be >= 1"),
        ({"reset_gap_s": 0.1}, "reset_gap_s must be >= interpolate_gap_s"),
        ({"interpolate_gap_s": 0.01}, "interpolate_gap_s must be >= one frame period"),
        ({"time_tolerance_s": 0.03}, "time_tolerance_s"),
    ],
)
def test_bad_values_are_named(values: dict, message: str) -> None:
    with pytest.raises(ForecasterError, match=message):
        stream_config_from_dict(values)


def test_unreadable_file(tmp_path: Path) -> None:
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ForecasterError, match="cannot read stream config"):
        load_stream_config(tmp_path / "bad.json")
