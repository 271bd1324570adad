"""TorchPredictor: raw features in and out, unused dims, actions, roll-out, checkpoints."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from forecaster.data.augmentation import mirror_chain_order, mirror_features, scale_chains
from forecaster.data.features import Normalizer, feature_chains, to_features, used_chains
from forecaster.data.skeleton import CHAIN_NAMES, chains
from forecaster.errors import ForecasterError
from forecaster.evaluation.baselines import Predictor, ZeroVelocity
from forecaster.model.checkpoint import save_checkpoint
from forecaster.model.config import RunConfig
from forecaster.model.control_inputs import chain_action_indices
from forecaster.model.network import AMGAN
from forecaster.model.runtime import TorchPredictor, load_predictor, set_normalize_proportions
from tests.tiny_model import CONFIG, synthetic_frames, tiny_model


def make_predictor(perturbed: bool) -> tuple[TorchPredictor, np.ndarray, AMGAN]:
    """A predictor over xyz h36m17 (root joint unused) and some raw observed frames."""
    rng = np.random.RandomState(0)
    frames = rng.normal(0, 100, (4, 60, 51)) + rng.uniform(-300, 300, 51)
    frames[..., :3] = 0.0
    normalizer = Normalizer.fit(list(frames))
    chains = used_chains(feature_chains("xyz", "h36m17"), normalizer.used)
    model = AMGAN(CONFIG, normalizer.n_used, chains).eval()
    if perturbed:
        generator = torch.Generator().manual_seed(0)
        with torch.no_grad():
            for p in model.parameters():
                p.add_(0.05 * torch.randn(p.shape, generator=generator))
    return TorchPredictor(model.generator, normalizer, CONFIG), frames[:, :30], model


def test_untrained_predictor_is_zero_velocity_in_raw_units():
    predictor, observed, _ = make_predictor(perturbed=False)
    assert isinstance(predictor, Predictor)
    future = predictor.predict(observed, 25)
    assert future.shape == (4, 25, 51) and future.dtype == np.float64
    np.testing.assert_allclose(future, ZeroVelocity().predict(observed, 25), atol=1e-3)


def test_unused_dimensions_repeat_the_last_observed_frame():
    predictor, observed, _ = make_predictor(perturbed=True)
    observed = observed.copy()
    observed[..., :3] = 7.0  # the root: constant in training, so not modelled
    future = predictor.predict(observed, 10)
    assert (future[..., :3] == 7.0).all()
    assert not np.allclose(future[..., 3:], observed[:, -1:, 3:])


def test_short_observations_are_padded_and_long_horizons_rolled_out():
    predictor, observed, _ = make_predictor(perturbed=True)
    assert predictor.predict(observed[:, -3:], 5).shape == (4, 5, 51)
    long = predictor.predict(observed, 60)
    assert long.shape == (4, 60, 51)
    np.testing.assert_allclose(long[:, :25], predictor.predict(observed, 25))


def test_actions_per_chain():
    names = CHAIN_NAMES
    assert (chain_action_indices(None, names, 2) == -1).all()
    assert (chain_action_indices("walking", names, 2) == 0).all()
    rows = chain_action_indices([{"right_arm": "eating"}, {}], names, 2)
    assert rows.tolist() == [[-1, -1, 1, -1, -1], [-1] * 5]
    assert chain_action_indices(np.arange(5), names, 3).shape == (3, 5)
    for bad in ({"tail": "walking"}, "flying", 99, np.zeros((2, 4), int)):
        with pytest.raises(ForecasterError):
            chain_action_indices(bad, names, 2)
    predictor, observed, _ = make_predictor(perturbed=True)
    plain = predictor.predict(observed, 5)
    steered = predictor.predict(observed, 5, actions={"left_leg": "walking"})
    assert not np.allclose(plain, steered)
    np.testing.assert_array_equal(plain, predictor.predict(observed, 5, actions=-1))


def test_noise_selects_a_sample():
    predictor, observed, _ = make_predictor(perturbed=True)
    noise = np.random.RandomState(1).randn(4, 5, CONFIG.latent)
    assert not np.allclose(
        predictor.predict(observed, 5, noise=noise), predictor.predict(observed, 5)
    )
    with pytest.raises(ForecasterError, match="noise"):
        predictor.predict(observed, 5, noise=noise[:, :2])


def test_bad_shapes_are_user_errors():
    predictor, observed, _ = make_predictor(perturbed=False)
    with pytest.raises(ForecasterError, match="51"):
        predictor.predict(observed[..., :48], 5)
    with pytest.raises(ForecasterError, match="horizon"):
        predictor.predict(observed, 0)


def test_load_predictor_from_a_checkpoint_path(tmp_path):
    predictor, observed, model = make_predictor(perturbed=True)
    path = tmp_path / "mine.pt"
    save_checkpoint(path, model, RunConfig(model=CONFIG), 7, predictor.normalizer.to_dict())
    loaded = load_predictor(str(path))
    assert loaded.name == "mine" and loaded.representation == "xyz" and loaded.layout == "h36m17"
    np.testing.assert_allclose(loaded.predict(observed, 25), predictor.predict(observed, 25))
    with pytest.raises(ForecasterError, match="runtime"):
        load_predictor(str(path), runtime="tensorrt")


def flip(frames: np.ndarray) -> np.ndarray:
    return mirror_features(frames, "xyz", "h36m17")


def test_mirror_average_is_the_mean_with_the_mirrored_forecast_of_the_mirror_image():
    plain, observed, _ = make_predictor(perturbed=True)
    averaged = TorchPredictor(
        plain.generator, plain.normalizer, replace(CONFIG, mirror_average=True)
    )
    expected = 0.5 * (plain.predict(observed, 30) + flip(plain.predict(flip(observed), 30)))
    np.testing.assert_allclose(averaged.predict(observed, 30), expected, atol=1e-9)
    assert not np.allclose(expected, plain.predict(observed, 30))
    # so it is mirror-equivariant, controls included: the mirror image of a window with a
    # left-arm control forecasts the mirror image with the same control on the right arm
    names = averaged.chain_names
    blend = np.zeros((4, len(names), 30))
    blend[:, names.index("left_arm"), 5:] = 1.0
    swapped = blend[:, list(mirror_chain_order(names))]
    assert (
        swapped[:, names.index("right_arm")].any() and not swapped[:, names.index("left_arm")].any()
    )
    left = averaged.predict(observed, 30, target_actions={"left_arm": "eating"}, blend=blend)
    right = averaged.predict(
        flip(observed), 30, target_actions={"right_arm": "eating"}, blend=swapped
    )
    np.testing.assert_allclose(right, flip(left), atol=1e-9)
    # a sample (explicit latent draws) stays one forecast of the network
    noise = np.random.RandomState(1).randn(4, 5, CONFIG.latent)
    np.testing.assert_array_equal(
        averaged.predict(observed, 5, noise=noise), plain.predict(observed, 5, noise=noise)
    )


def test_mirror_average_is_the_same_on_onnx_and_travels_in_the_graph(tmp_path):
    model, normalizer = tiny_model()
    path = tmp_path / "tiny.pt"
    config = RunConfig(model=replace(CONFIG, mirror_average=True))
    save_checkpoint(path, model, config, 3, normalizer.to_dict())
    observed = synthetic_frames(3, 25, seed=2)
    onnx_predictor = load_predictor(str(path), runtime="onnx")
    assert onnx_predictor.config.mirror_average
    torch_predictor = load_predictor(str(path), runtime="torch")
    np.testing.assert_allclose(
        onnx_predictor.predict(observed, 25), torch_predictor.predict(observed, 25), atol=1e-3
    )


def test_mirror_average_of_an_expmap_model_keeps_unmodelled_angles_and_is_equivariant():
    rng = np.random.RandomState(4)
    frames = rng.normal(0, 0.3, (4, 60, 99))
    frames[..., :6] = 0.0  # global translation and rotation: not modelled
    frames[..., 3 * 8 : 3 * 9] = 0.2  # one joint's angles constant in training: not modelled
    normalizer = Normalizer.fit(list(frames))
    config = replace(CONFIG, representation="expmap", layout="h36m32")
    chains = used_chains(feature_chains("expmap", "h36m32"), normalizer.used)
    model = AMGAN(config, normalizer.n_used, chains).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    plain = TorchPredictor(model.generator, normalizer, config)
    averaged = TorchPredictor(model.generator, normalizer, replace(config, mirror_average=True))
    observed = frames[:, :25]
    swap = lambda x: mirror_features(x, "expmap", "h36m32")  # noqa: E731
    expected = 0.5 * (plain.predict(observed, 25) + swap(plain.predict(swap(observed), 25)))
    future = averaged.predict(observed, 25)
    np.testing.assert_allclose(future, expected, atol=1e-9)
    np.testing.assert_allclose(averaged.predict(swap(observed), 25), swap(future), atol=1e-9)
    unmodelled = ~normalizer.used & ~normalizer.used[list(_mirror_dims())]
    np.testing.assert_allclose(future[..., unmodelled], observed[:, -1:, unmodelled].repeat(25, 1))


def _mirror_dims() -> list[int]:
    """Where each expmap value goes under the mirror (from a probe of distinct values)."""
    probe = np.arange(1, 100, dtype=float)
    image = mirror_features(probe, "expmap", "h36m32")
    return [int(np.flatnonzero(np.abs(image) == v)[0]) for v in probe]


def _skeleton_windows(n: int = 4, t: int = 30) -> np.ndarray:
    """(n, t, 51) h36m17 xyz windows of the model's skeleton (forward kinematics of smooth
    random joint angles), root-relative: every bone at the training skeleton's length."""
    rng = np.random.default_rng(5)
    angles = np.cumsum(rng.normal(0, 0.05, (n, t, 99)), axis=1) + rng.normal(0, 0.3, (n, 1, 99))
    return to_features(angles, "xyz", "h36m17")


def _with_proportions(plain: TorchPredictor, mode: str) -> TorchPredictor:
    """``plain``'s network as shipped with ``normalize_proportions`` ``mode``."""
    config = replace(plain.config, normalize_proportions=mode)
    return TorchPredictor(plain.generator, plain.normalizer, config)


def test_normalize_proportions_forecasts_a_scaled_skeleton_as_the_models_own():
    windows = _skeleton_windows()
    factors = np.random.default_rng(6).uniform(0.85, 1.15, (4, len(chains("h36m17"))))
    scaled = scale_chains(windows.reshape(4, 30, 17, 3), "h36m17", factors).reshape(4, 30, 51)
    plain, _, _ = make_predictor(perturbed=True)
    model, stream = _with_proportions(plain, "model"), _with_proportions(plain, "stream")
    reference = plain.predict(windows, 25)
    assert not np.allclose(plain.predict(scaled, 25), reference, atol=1.0)  # scale matters
    np.testing.assert_allclose(model.predict(scaled, 25), reference, atol=0.5)
    np.testing.assert_allclose(model.predict(windows, 25), reference, atol=0.5)  # mocap
    # stream: the same forecast, given the window's proportions back
    back = scale_chains(reference.reshape(4, 25, 17, 3), "h36m17", factors).reshape(4, 25, 51)
    np.testing.assert_allclose(stream.predict(scaled, 25), back, atol=0.5)


def test_normalize_proportions_composes_with_mirror_averaging_and_travels_in_the_graph(
    tmp_path,
):
    model, normalizer = tiny_model()
    path = tmp_path / "tiny.pt"
    shipped = replace(CONFIG, mirror_average=True, normalize_proportions="model")
    save_checkpoint(path, model, RunConfig(model=shipped), 3, normalizer.to_dict())
    windows = _skeleton_windows(3, 25)
    scaled = scale_chains(windows.reshape(3, 25, 17, 3), "h36m17", np.full((3, 5), 1.1))
    onnx_predictor = load_predictor(str(path), runtime="onnx")
    assert onnx_predictor.config.normalize_proportions == "model"
    torch_predictor = load_predictor(str(path), runtime="torch")
    forecast = torch_predictor.predict(scaled.reshape(3, 25, 51), 25)
    np.testing.assert_allclose(onnx_predictor.predict(scaled.reshape(3, 25, 51), 25), forecast,
                               atol=1e-3)  # fmt: skip
    np.testing.assert_allclose(torch_predictor.predict(windows, 25), forecast, atol=0.5)
    set_normalize_proportions(torch_predictor, "off")
    assert not np.allclose(torch_predictor.predict(scaled.reshape(3, 25, 51), 25), forecast,
                           atol=1.0)  # fmt: skip


def test_normalize_proportions_is_refused_where_there_are_no_bones():
    with pytest.raises(ForecasterError, match="normalize_proportions"):
        replace(CONFIG, normalize_proportions="yes")
    with pytest.raises(ForecasterError, match="representation=xyz"):
        replace(CONFIG, representation="expmap", normalize_proportions="model")
    with pytest.raises(ForecasterError, match="trained model"):
        set_normalize_proportions(ZeroVelocity(), "model")
