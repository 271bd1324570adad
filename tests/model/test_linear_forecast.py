"""The linear forecast (``model.linear_forecast_frames``): its ridge fit, its blend, and
how training fits it and adds it to a trained model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import load_checkpoint
from forecaster.model.config import ModelConfig, apply_overrides
from forecaster.model.export import INPUTS, example_inputs
from forecaster.model.linear_forecast import RIDGE, LinearForecast, fit_linear_forecast
from forecaster.model.network import AMGAN
from forecaster.model.train import Trainer, fit
from tests.model.test_network import fake_chains, inputs, perturb
from tests.model.test_train import TINY as TINY_RUN
from tests.model.test_train import assert_same_state, state, synthetic_data
from tests.tiny_model import CONFIG as TINY


def test_the_ridge_fit_recovers_a_linear_motion_and_its_forecast_extrapolates_it():
    rng = np.random.default_rng(0)
    n, frames, predicted, features = 400, 3, 4, 2
    start, speed = rng.normal(0, 100, (n, 1, features)), rng.normal(0, 10, (n, 1, features))
    t = np.arange(frames + predicted)[None, :, None]
    windows = start + speed * t  # constant velocity: the future is linear in the past
    fit = fit_linear_forecast(windows, frames, predicted, ridge=1e-6)
    layer = LinearForecast(frames, predicted, features, mix=0.5)
    scale = np.array([2.0, 5.0])  # mm per normalised unit
    layer.set_fit(fit, scale)
    observed = torch.as_tensor(windows[:, :frames] / scale, dtype=torch.float32)
    future = layer.linear(observed).double().numpy() * scale
    np.testing.assert_allclose(future, windows[:, frames:], atol=1e-2)


def test_the_blend_weighs_the_network_by_the_mix_and_the_mix_is_learned():
    layer = LinearForecast(2, 3, 4, mix=0.7)
    layer.weight.normal_()
    observed, network = torch.randn(5, 6, 4), torch.randn(5, 3, 4)
    linear = layer.linear(observed)
    torch.testing.assert_close(layer(observed, network), 0.7 * network + 0.3 * linear)
    layer(observed, network).sum().backward()
    assert layer.mix_logit.grad is not None and layer.mix_logit.grad.abs().sum() > 0
    assert [name for name, _ in layer.named_parameters()] == ["mix_logit"]


def test_a_fit_of_the_wrong_shape_is_refused():
    layer = LinearForecast(2, 3, 4, mix=0.5)
    fit = fit_linear_forecast(np.zeros((10, 6, 5)), 2, 3)
    with pytest.raises(ForecasterError, match="linear forecast input_mean must have shape"):
        layer.set_fit(fit, np.ones(4))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"linear_forecast_frames": 26}, "linear_forecast_frames must be in"),
        ({"linear_forecast_frames": 5, "linear_forecast_mix": 1.0}, "linear_forecast_mix"),
    ],
)
def test_bad_settings_are_refused(changes, message):
    with pytest.raises(ForecasterError, match=message):
        dataclasses.replace(ModelConfig(), **changes)


def test_a_generator_with_the_linear_forecast_traces_to_onnx_and_onnxruntime_agrees(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    n, chains = fake_chains()
    config = dataclasses.replace(TINY, linear_forecast_frames=3)
    model = AMGAN(config, n, chains).eval()
    perturb(model)
    rng = np.random.default_rng(3)
    windows = rng.normal(size=(500, 3 + config.predicted, n)).cumsum(axis=1)
    model.generator.set_linear_forecast(
        fit_linear_forecast(windows, 3, config.predicted), rng.uniform(10, 50, n)
    )
    path = tmp_path / "generator.onnx"
    with torch.no_grad():  # the graph export_model writes: the control inputs included
        torch.onnx.export(
            model.generator,
            example_inputs(model),
            str(path),
            input_names=list(INPUTS),
            output_names=["future"],
            dynamic_axes={key: {0: "batch"} for key in (*INPUTS, "future")},
            dynamo=False,
        )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    observed, actions, noise = inputs(config, n)
    targets = torch.zeros_like(actions)
    seed = torch.Generator().manual_seed(5)
    steered = torch.rand(observed.shape[0], len(chains), config.predicted, generator=seed)
    alone = AMGAN(TINY, n, chains).eval()
    alone.load_state_dict(model.state_dict(), strict=False)
    for blend in (torch.zeros_like(steered), steered):
        args = (observed, actions, noise, targets, blend)
        (onnx_out,) = session.run(None, dict(zip(INPUTS, (x.numpy() for x in args), strict=True)))
        with torch.no_grad():
            torch_out = model.generator(*args).numpy()
            network_out = alone.generator(*args).numpy()
        np.testing.assert_allclose(onnx_out, torch_out, rtol=1e-4, atol=1e-5)
        assert np.abs(torch_out - network_out).max() > 1e-3  # the blend is in the graph


def test_training_fits_the_regression_and_init_from_may_lack_it_and_0_steps_write_it(tmp_path):
    config = apply_overrides(TINY_RUN, ["linear_forecast_frames=4"])
    data = synthetic_data(config)
    assert data.linear_fit is not None
    fit(TINY_RUN, synthetic_data(TINY_RUN), tmp_path / "plain", progress=False)
    start = f"init_from={tmp_path / 'plain' / 'last.pt'}"
    blended = Trainer(apply_overrides(config, [start]), data)
    weights = state(blended.model)
    np.testing.assert_allclose(
        weights["generator.linear_forecast.weight"].numpy(), data.linear_fit.weight, atol=1e-5
    )
    mix = torch.sigmoid(weights["generator.linear_forecast.mix_logit"])
    torch.testing.assert_close(mix, torch.full_like(mix, ModelConfig().linear_forecast_mix))
    plain, _ = load_checkpoint(tmp_path / "plain" / "last.pt")
    for key, value in state(plain).items():  # the trained weights are init_from's
        torch.testing.assert_close(weights[key], value)
    fit(apply_overrides(config, [start, "steps=0"]), data, tmp_path / "zero", progress=False)
    model, meta = load_checkpoint(tmp_path / "zero" / "last.pt")
    assert meta["step"] == 0
    assert_same_state(state(model), weights)


def test_a_steered_chain_follows_the_network_and_an_unsteered_forecast_is_the_blend():
    n, chains = fake_chains()
    config = dataclasses.replace(TINY, linear_forecast_frames=2)
    model = AMGAN(config, n, chains).eval()
    perturb(model)
    g = model.generator
    g.linear_forecast.weight.normal_(0, 0.1)
    observed, actions, noise = inputs(config, n)
    targets = torch.zeros_like(actions)
    blend = torch.zeros(observed.shape[0], len(g.chain_names), config.predicted)
    blend[:, 0] = 1.0  # the first chain fully steered, the others not at all
    with torch.no_grad():
        plain = g(observed, actions, noise)
        zero = g(observed, actions, noise, targets, torch.zeros_like(blend))
        steered = g(observed, actions, noise, targets, blend)
        layer, g.linear_forecast = g.linear_forecast, None
        network = g(observed, actions, noise, targets, blend)  # the network alone
        g.linear_forecast = layer
    torch.testing.assert_close(zero, plain)
    first, rest = g.order[: g.chain_sizes[0]], g.order[g.chain_sizes[0] :]
    torch.testing.assert_close(steered[..., first], network[..., first])
    assert not torch.allclose(steered[..., rest], network[..., rest])  # still blended


def test_an_expmap_run_fits_the_regression_in_radians_and_it_beats_zero_velocity(data_dir):
    """On real joint angles (S11: fitted on subaction 1 of four actions, scored on walking's
    subaction 2) the regression, with its penalty in rad^2, forecasts the next 200 ms
    closer than repeating the last frame; with the positions' penalty (1, read as 1 rad^2)
    it shrinks to the mean pose and does not."""
    from forecaster.data.h36m import load_subjects
    from forecaster.model.training_data import prepare_data, training_linear_fit

    frames, actions = 3, ["walking", "eating", "smoking", "discussion"]
    config = apply_overrides(
        TINY_RUN, ["representation=expmap", "layout=h36m32", f"linear_forecast_frames={frames}"]
    )
    seqs = load_subjects(data_dir, ["S11"], actions)
    fitted, scored = [seqs[("S11", a, 1)] for a in actions], seqs[("S11", "walking", 2)]
    data = prepare_data(config, fitted, [0] * len(fitted), [scored], [0])
    layer = Trainer(config, data).model.generator.linear_forecast
    norm = data.normalizer
    used, std, mean = norm.used, norm.std[norm.used], norm.mean[norm.used]
    observed, predicted = config.model.observed, 5
    starts = range(0, len(scored) - observed - predicted, 7)
    windows = np.stack([scored[s : s + observed + predicted] for s in starts])
    seen = torch.as_tensor(norm.normalize(windows[:, :observed]))
    truth = windows[:, observed:, used]
    repeated = np.repeat(windows[:, observed - 1 : observed, used], predicted, axis=1)

    def error_of_linear() -> float:
        with torch.no_grad():
            forecast = layer.linear(seen).double().numpy()[:, :predicted] * std + mean
        return float(np.abs(forecast - truth).mean())

    zero_velocity = float(np.abs(repeated - truth).mean())
    assert error_of_linear() < 0.8 * zero_velocity
    stiff = training_linear_fit(
        [norm.normalize(f) for f in fitted], std, frames, config.model.predicted, RIDGE["xyz"]
    )
    layer.set_fit(stiff, std)
    assert error_of_linear() > zero_velocity
