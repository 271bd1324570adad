"""The 1€ input filter: its invariants, and the service applying it per stream."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from forecaster.errors import ForecasterError
from forecaster.evaluation.baselines import ZeroVelocity
from forecaster.net.wire import Frame, encode_frame
from forecaster.serving.input_filter import OneEuroConfig, OneEuroFilter
from forecaster.serving.predictors import IgnoresControls
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig, stream_config_from_dict

TIMES = np.arange(200) * 0.04  # 25 Hz capture times


def _run(config: OneEuroConfig, signal: np.ndarray) -> np.ndarray:
    flt = OneEuroFilter(config)
    return np.stack([flt(float(t), x) for t, x in zip(TIMES[: len(signal)], signal, strict=True)])


def test_constant_input_passes_unchanged() -> None:
    signal = np.full((200, 17, 3), 123.5)
    out = _run(OneEuroConfig(True, 1.0, 0.01, 1.0), signal)
    np.testing.assert_allclose(out, signal)


def test_jitter_on_a_constant_is_reduced() -> None:
    rng = np.random.default_rng(0)
    signal = 100.0 + rng.normal(0, 10, (200, 17, 3))
    out = _run(OneEuroConfig(True, 1.0, 0.0, 1.0), signal)
    assert np.var(out[50:]) < 0.25 * np.var(signal[50:])
    assert abs(out[50:].mean() - 100.0) < 1.0


def test_higher_beta_lags_less_on_a_ramp() -> None:
    ramp = (1000.0 * TIMES)[:, None] * np.ones((1, 3))  # 1 m/s
    lag = [
        np.abs(ramp[100:] - _run(OneEuroConfig(True, 1.0, beta, 1.0), ramp)[100:]).mean()
        for beta in (0.0, 0.001, 0.01)
    ]
    assert lag[0] > lag[1] > lag[2] > 0


def test_reset_starts_afresh_and_dtype_is_kept() -> None:
    flt = OneEuroFilter(OneEuroConfig(True, 1.0, 0.0, 1.0))
    flt(0.0, np.zeros(3, np.float32))
    assert flt(0.04, np.ones(3, np.float32))[0] < 1.0
    flt.reset()
    out = flt(0.08, np.full(3, 5.0, np.float32))
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, 5.0)


def test_settings_hold_the_parameters_and_reject_bad_ones() -> None:
    config = stream_config_from_dict({"input_filter_enabled": True, "input_filter_beta": 0.02})
    assert config.input_filter == OneEuroConfig(True, config.input_filter_min_cutoff_hz, 0.02,
                                                config.input_filter_d_cutoff_hz)  # fmt: skip
    with pytest.raises(ForecasterError, match="input_filter_min_cutoff_hz"):
        StreamConfig(input_filter_min_cutoff_hz=0.0)
    with pytest.raises(ForecasterError, match="input_filter_beta"):
        stream_config_from_dict({"input_filter_beta": -1})


class Recorder(IgnoresControls):
    """Zero-velocity, keeping every observed batch."""

    def __init__(self) -> None:
        super().__init__(ZeroVelocity())
        self.seen: list[np.ndarray] = []

    def predict(self, observed, horizon, controls):
        self.seen.append(observed.copy())
        return super().predict(observed, horizon, controls)


def _serve(enabled: bool, frames: dict[str, np.ndarray]) -> list[np.ndarray]:
    """Push every stream's frames at 25 Hz, interleaved; return the last window per stream."""
    config = dataclasses.replace(
        StreamConfig(),
        input_filter_enabled=enabled,
        input_filter_min_cutoff_hz=1.0,
        input_filter_beta=0.0,
        input_filter_d_cutoff_hz=1.0,
    )
    predictor = Recorder()
    service = ForecastService(config, predictor, {"h36m17": 17})
    for seq in range(len(TIMES[:40])):
        for stream, joints in frames.items():
            frame = Frame(stream, seq, float(TIMES[seq]), joints[seq].astype(np.float32))
            assert service.ingest(encode_frame(frame), 0.0, 0.0)[0].startswith(b"frame")
    service.predict(0.0)
    return list(predictor.seen[-1].reshape(len(frames), 25, 17, 3))


def test_the_service_filters_each_stream_on_its_own_when_enabled() -> None:
    rng = np.random.default_rng(1)
    noisy = 50.0 + rng.normal(0, 10, (40, 17, 3))
    still = np.full((40, 17, 3), -300.0)
    raw_noisy, raw_still = _serve(False, {"a": noisy, "b": still})
    np.testing.assert_allclose(raw_noisy, noisy[15:], atol=1e-4)  # off: frames as sent
    out_noisy, out_still = _serve(True, {"a": noisy, "b": still})
    expected = _run(OneEuroConfig(True, 1.0, 0.0, 1.0), noisy)
    np.testing.assert_allclose(out_noisy, expected[15:], atol=1e-3)
    np.testing.assert_allclose(out_still, still[15:])  # the other stream's state is its own
    assert np.var(out_noisy) < 0.5 * np.var(raw_noisy)
