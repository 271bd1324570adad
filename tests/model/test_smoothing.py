"""The learned input smoother: line-fit start, exactness at constant speed, the gates."""

import pytest
import torch

from forecaster.model.smoothing import GATE_OFFSET, InputSmoother, line_fit_weights

OBSERVED = 25


@pytest.mark.parametrize("start_taps", [0, 3])
def test_input_smoother_is_exact_at_constant_speed_and_gates_on_roughness(start_taps):
    taps, n = 9, 6
    value, slope = line_fit_weights(taps)
    torch.testing.assert_close(value.sum(), torch.tensor(1.0))
    torch.testing.assert_close(slope @ torch.arange(taps).float(), torch.tensor(1.0))
    small = InputSmoother(n, taps, start_taps)
    t = torch.arange(OBSERVED).float()
    speeds = torch.linspace(-0.3, 0.3, n)
    ramp = (t[None, :, None] * speeds).expand(200, -1, -1).contiguous()
    scale = torch.ones(n)
    with torch.no_grad():  # gates wide open: the line fits themselves (a ramp has no roughness)
        small.gate_offset.fill_(50.0)
        small.start_gate_offset.fill_(50.0)
    frames, start, velocity = small(ramp, scale)
    torch.testing.assert_close(frames[:, taps - 1 :], ramp[:, taps - 1 :])
    torch.testing.assert_close(start, ramp[:, -1])
    torch.testing.assert_close(velocity, speeds.expand(200, -1))
    torch.testing.assert_close(small.start_kernel[0], line_fit_weights(start_taps or taps)[0])
    torch.testing.assert_close(small.velocity_kernel[0], line_fit_weights(start_taps or taps)[1])
    with torch.no_grad():
        small.gate_offset.fill_(GATE_OFFSET)
        small.start_gate_offset.fill_(GATE_OFFSET)
    draw = torch.Generator().manual_seed(3)
    jittered = ramp + torch.randn(ramp.shape, generator=draw)  # std 1
    rough_frames, rough_start, rough_velocity = small(jittered, scale)
    # a window's gate: ~0.98 here (log roughness ~log 6), ~0 for the ramp; a line fit's
    # noise variance at its last frame: 0.38 over 9 frames, 0.83 over 3 (the raw frame's: 1)
    assert (rough_frames[:, -1] - ramp[:, -1]).square().mean() < 0.6
    assert (rough_start - ramp[:, -1]).square().mean() < (0.6 if start_taps == 0 else 0.95)
    assert (rough_velocity - speeds).square().mean() < (0.2 if start_taps == 0 else 0.7)
    with torch.no_grad():  # gates closed: the input as it came
        small.gate_offset.fill_(-50.0)
        small.start_gate_offset.fill_(-50.0)
    closed, last, step = small(jittered, scale)
    torch.testing.assert_close(closed, jittered, atol=1e-6, rtol=0)
    torch.testing.assert_close(last, jittered[:, -1], atol=1e-6, rtol=0)
    torch.testing.assert_close(step, jittered[:, -1] - jittered[:, -2], atol=1e-6, rtol=0)
