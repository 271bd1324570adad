"""The input denoiser: its prior is the windows' eigenbasis, clean windows pass, jitter is
estimated and removed (root-relative or in the camera's frame), it exports to ONNX, and
training fits it on the training data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import load_checkpoint
from forecaster.model.config import ModelConfig, apply_overrides
from forecaster.model.denoising import WindowDenoiser, fit_window_prior, joint_means
from forecaster.model.network import AMGAN
from forecaster.model.train import Trainer, fit
from tests.model.test_network import fake_chains, inputs, onnx_session, perturb
from tests.model.test_train import TINY as TINY_RUN
from tests.model.test_train import assert_same_state, state, synthetic_data
from tests.tiny_model import CONFIG as TINY

FRAMES, FEATURES = 8, 6


def separable_windows(n: int, seed: int = 0) -> np.ndarray:
    """(n, FRAMES, FEATURES) windows in mm around an offset whose covariance is a product
    of one over frames and one over features, each with a few large and many tiny
    eigenvalues (motion in few directions, as real windows)."""
    rng = np.random.default_rng(99)
    time_axes = np.linalg.qr(rng.normal(size=(FRAMES, FRAMES)))[0]
    space_axes = np.linalg.qr(rng.normal(size=(FEATURES, FEATURES)))[0]
    time_std = np.array([40.0, 20.0, 8.0, 0.05, 0.05, 0.05, 0.05, 0.05])
    space_std = np.array([30.0, 10.0, 3.0, 0.05, 0.05, 0.05])
    draws = np.random.default_rng(seed).normal(size=(n, FRAMES, FEATURES))
    scaled = draws * time_std[:, None] * space_std[None, :]
    return 100 + np.einsum("ti,nij,dj->ntd", time_axes, scaled, space_axes)


def test_the_prior_holds_orthonormal_bases_and_each_coefficients_variance():
    windows = separable_windows(5000)
    prior = fit_window_prior(windows)
    np.testing.assert_allclose(prior.mean, windows.mean(0))
    for basis in (prior.time_basis, prior.space_basis):
        np.testing.assert_allclose(basis.T @ basis, np.eye(len(basis)), atol=1e-10)
    centred = windows - prior.mean
    coefficients = np.einsum("ti,ntd,dj->nij", prior.time_basis, centred, prior.space_basis)
    np.testing.assert_allclose(prior.variance, np.square(coefficients).mean(0), rtol=1e-8)
    # the jitter is read from the 40 % of coefficients with the least variance
    assert prior.noise_mask.sum() == round(0.4 * FRAMES * FEATURES)
    assert (
        prior.variance[prior.noise_mask == 1].max() <= prior.variance[prior.noise_mask == 0].min()
    )
    # the exact filter of the last 3 frames: the eigenbasis of their covariance
    recent = fit_window_prior(windows, recent_frames=3)
    tail = centred[:, -3:].reshape(len(windows), -1)
    covariance = tail.T @ tail / len(windows)
    np.testing.assert_allclose(recent.recent_mean, prior.mean[-3:].reshape(-1))
    np.testing.assert_allclose(recent.recent_basis.T @ recent.recent_basis, np.eye(18), atol=1e-10)
    np.testing.assert_allclose(
        covariance @ recent.recent_basis,
        recent.recent_basis * recent.recent_variance,
        atol=1e-6 * covariance.max(),
    )


def test_the_camera_frame_filter_is_the_exact_wiener_filter_of_its_noise():
    """``m + M^1/2 V diag(l / (l + s^2)) V^T M^-1/2 (y - m)`` is ``m + C (C + s^2 M)^-1
    (y - m)`` for the noise ``s^2 M``, ``M = I + 1 1^T`` per coordinate over the joints."""
    windows = separable_windows(5000)
    prior = fit_window_prior(windows, recent_frames=3)
    centred = (windows - windows.mean(0))[:, -3:].reshape(len(windows), -1)
    covariance = centred.T @ centred / len(windows)
    means = joint_means(FEATURES)  # 2 joints
    np.testing.assert_allclose(means.T @ means, np.eye(3), atol=1e-12)
    shared = np.kron(np.eye(3), np.kron(np.ones((2, 2)), np.eye(3)))  # 1 1^T per coordinate
    residual = np.random.default_rng(4).normal(0, 20, (5, 18))
    for level in (0.5, 9.0, 400.0):
        noise = level * (np.eye(18) + shared)
        exact = residual @ np.linalg.solve(covariance + noise, covariance)  # symmetric C, N
        keep = prior.camera_variance / (prior.camera_variance + level)
        filtered = (residual @ prior.camera_in * keep) @ prior.camera_out.T
        np.testing.assert_allclose(filtered, exact, atol=1e-6 * np.abs(exact).max())


def test_with_the_shared_level_as_high_as_the_iid_one_forward_is_that_filter():
    rng = np.random.default_rng(7)  # 3 joints' x, y, z, correlated, around an offset
    mixing = rng.normal(size=(FRAMES * 9, FRAMES * 9)) * np.linspace(30, 0.1, FRAMES * 9)
    windows = 50 + (rng.normal(size=(4000, FRAMES * 9)) @ mixing).reshape(-1, FRAMES, 9)
    prior = fit_window_prior(windows, recent_frames=3)
    module = WindowDenoiser(FRAMES, 9, 3, camera_noise=True)
    module.set_prior(prior, np.ones(9))
    level = torch.full((4, 1, 1), 9.0)
    module.noise_levels = lambda centred, coefficients: (level, level)  # share 1
    observed = torch.from_numpy(windows[:4] + rng.normal(0, 3, (4, FRAMES, 9))).float()
    with torch.no_grad():
        out = module(observed).double().numpy()
    centred = (windows - windows.mean(0))[:, -3:].reshape(len(windows), -1)
    covariance = centred.T @ centred / len(windows)
    shared = np.kron(np.eye(3), np.kron(np.ones((3, 3)), np.eye(3)))  # 1 1^T per coordinate
    residual = observed[:, -3:].double().flatten(1).numpy() - prior.recent_mean
    exact = residual @ np.linalg.solve(covariance + 9.0 * (np.eye(27) + shared), covariance)
    np.testing.assert_allclose(out[:, -3:].reshape(4, -1), exact + prior.recent_mean, atol=2e-3)


def test_the_camera_frame_model_needs_three_joints():
    with pytest.raises(ForecasterError, match="needs 3 or more joints, got 6 features"):
        WindowDenoiser(FRAMES, 6, 3, camera_noise=True)


@pytest.mark.parametrize("recent_frames", [0, 3])
def test_clean_windows_pass_and_jitter_is_estimated_and_removed(recent_frames):
    scale = np.linspace(20.0, 60.0, FEATURES)  # mm per normalised unit, unlike per feature
    module = WindowDenoiser(FRAMES, FEATURES, recent_frames)
    module.set_prior(fit_window_prior(separable_windows(5000), recent_frames), scale)
    clean = separable_windows(300, seed=1)  # windows the prior has not seen
    noisy = clean + np.random.default_rng(2).normal(0, 3.0, clean.shape)  # 3 mm jitter
    for mm, expected_noise in ((clean, 0.0), (noisy, 9.0)):
        with torch.no_grad():
            normalised = torch.from_numpy(mm / scale).float()
            variance = module.noise_variance(module.coefficients(normalised))
            out = module(normalised).double().numpy() * scale
        assert abs(float(variance.mean()) - expected_noise) < 0.1 * expected_noise + 0.05
        error = np.abs(out - clean).mean()
        if expected_noise == 0:
            assert error < 0.01  # mm: clean windows pass
        else:
            assert error < 0.6 * np.abs(noisy - clean).mean()  # jitter mostly removed


def test_a_prior_of_the_wrong_shape_is_refused():
    prior = fit_window_prior(separable_windows(100))
    with pytest.raises(ForecasterError, match=r"mean must have shape \(9, 6\), got \(8, 6\)"):
        WindowDenoiser(FRAMES + 1, FEATURES).set_prior(prior, np.ones(FEATURES))


def test_a_window_of_the_wrong_size_is_one_clear_error():
    module = WindowDenoiser(FRAMES, FEATURES)
    with pytest.raises(ForecasterError, match="windows of 8 frames of 6 features"):
        module(torch.zeros(1, FRAMES + 1, FEATURES))


@pytest.mark.parametrize(
    ("camera_noise", "level_inputs"), [(False, False), (True, False), (True, True)]
)
def test_a_generator_with_the_denoiser_traces_to_onnx_and_onnxruntime_agrees(
    tmp_path, camera_noise, level_inputs
):
    ort = pytest.importorskip("onnxruntime")
    n, chains = fake_chains((6, 3, 3, 3, 3))  # 6 joints' x, y, z
    config = dataclasses.replace(
        TINY,
        input_denoiser=True,
        input_denoiser_recent_frames=3,
        input_denoiser_camera_noise=camera_noise,
        input_denoiser_level_inputs=level_inputs,
        linear_forecast_frames=3 if level_inputs else 0,
    )
    model = AMGAN(config, n, chains).eval()
    perturb(model)
    rng = np.random.default_rng(3)
    windows = rng.normal(size=(500, 1, n)) * rng.uniform(1, 3, (1, config.observed, n))
    scale = rng.uniform(10, 50, n)
    model.generator.set_window_prior(fit_window_prior(windows * scale, 3), scale)
    observed, actions, noise = inputs(config, n)
    shift = torch.randn(observed.shape[0], observed.shape[1], 1, 3) * 0.5  # a jittery root
    observed = observed + (shift.expand(-1, -1, n // 3, 3).flatten(2) / torch.tensor(scale))
    observed = observed.float()
    session = onnx_session(ort, model.generator, (observed, actions, noise), tmp_path)
    feed = {"observed": observed.numpy(), "actions": actions.numpy(), "noise": noise.numpy()}
    (onnx_out,) = session.run(None, feed)
    with torch.no_grad():
        torch_out = model.generator(observed, actions, noise).numpy()
        undenoised = AMGAN(TINY, n, chains).eval()
        undenoised.load_state_dict(model.state_dict(), strict=False)
        plain_out = undenoised.generator(observed, actions, noise).numpy()
    np.testing.assert_allclose(onnx_out, torch_out, rtol=1e-4, atol=1e-5)
    assert np.abs(torch_out - plain_out).max() > 1e-3  # the denoiser is in the graph


def level_input_model(frames: int = 25) -> tuple[AMGAN, AMGAN, np.ndarray]:
    """(a perturbed model with the denoiser and the linear forecast, the same with the
    level inputs and its weights, windows) over 6 joints, the prior fitted on smooth
    random windows (mm per normalised unit: ``scale``)."""
    n, chains = fake_chains((6, 3, 3, 3, 3))
    plain_config = dataclasses.replace(
        TINY, input_denoiser=True, input_denoiser_recent_frames=3, linear_forecast_frames=3
    )
    plain = AMGAN(plain_config, n, chains).eval()
    perturb(plain)
    rng = np.random.default_rng(5)
    drift = np.cumsum(np.cumsum(rng.normal(0, 0.1, (400, frames, n)), axis=1), axis=1)
    scale = rng.uniform(10, 50, n)
    plain.generator.set_window_prior(fit_window_prior(drift * scale, 3), scale)
    with_levels = AMGAN(
        dataclasses.replace(plain_config, input_denoiser_level_inputs=True), n, chains
    )
    with_levels.eval().load_state_dict(plain.state_dict(), strict=False)
    return plain, with_levels, drift[:8]


def test_level_inputs_start_as_the_model_without_them_and_then_tell_jitter_from_mocap():
    plain, with_levels, windows = level_input_model()
    scale = plain.generator.input_denoiser.scale.numpy()
    clean = torch.from_numpy(windows).float()
    jittered = torch.from_numpy(
        windows + np.random.default_rng(1).normal(0, 20, windows.shape) / scale
    ).float()
    with torch.no_grad():
        for window in (clean, jittered):  # zero weights: the same forecast (to rounding)
            torch.testing.assert_close(
                with_levels.generator(window), plain.generator(window), rtol=0, atol=1e-5
            )
        level = with_levels.generator.input_denoiser.denoise(jittered)[1]
        assert float(level.min()) > 10.0  # ~20 mm of jitter read off each window
        assert float(with_levels.generator.input_denoiser.denoise(clean)[1].max()) < 1.0
        perturb(with_levels.generator.noise_level, scale=0.5)
        moved = [
            (with_levels.generator(w) - plain.generator(w)).abs().max().item()
            for w in (clean, jittered)
        ]
    assert moved[1] > 1e-2  # the jittered windows' forecast moves with the weights
    assert moved[0] < 0.2 * moved[1]  # the clean ones' (level near 0) far less


def test_init_from_a_model_without_level_inputs_starts_them_at_zero(tmp_path):
    config = apply_overrides(TINY_RUN, ["input_denoiser=true", "linear_forecast_frames=3"])
    data = synthetic_data(config)
    fit(config, data, tmp_path / "plain", progress=False)
    start = f"init_from={tmp_path / 'plain' / 'last.pt'}"
    levels = Trainer(apply_overrides(config, [start, "input_denoiser_level_inputs=true"]), data)
    weights = state(levels.model)
    own = [k for k in weights if k.startswith("generator.noise_level.")]
    assert sorted(own) == [f"generator.noise_level.{n}" for n in ("gates", "mix", "start")]
    assert all(float(weights[k].abs().max()) == 0.0 for k in own)
    plain, _ = load_checkpoint(tmp_path / "plain" / "last.pt")
    assert_same_state({k: v for k, v in weights.items() if k not in own}, state(plain))


def test_training_fits_the_prior_and_init_from_may_lack_the_denoiser_and_0_steps_write_it(tmp_path):
    config = apply_overrides(TINY_RUN, ["input_denoiser=true"])
    data = synthetic_data(config)
    assert data.window_prior is not None
    fit(TINY_RUN, synthetic_data(TINY_RUN), tmp_path / "plain", progress=False)
    start = f"init_from={tmp_path / 'plain' / 'last.pt'}"
    denoised = Trainer(apply_overrides(config, [start]), data)
    weights = state(denoised.model)
    assert {k.split(".")[1] for k in weights if "input_denoiser" in k} == {"input_denoiser"}
    assert not [k for k in weights if "recent_" in k]  # only with input_denoiser_recent_frames
    np.testing.assert_allclose(
        weights["generator.input_denoiser.space_basis"].numpy(),
        data.window_prior.space_basis,
        atol=1e-6,
    )
    std = data.normalizer.std[data.normalizer.used]
    np.testing.assert_allclose(weights["generator.input_denoiser.scale"].numpy(), std, rtol=1e-6)
    # a 0-step run writes that starting model, validated, as its checkpoints
    fit(apply_overrides(config, [start, "steps=0"]), data, tmp_path / "zero", progress=False)
    for name in ("last.pt", "best.pt"):
        model, meta = load_checkpoint(tmp_path / "zero" / name)
        assert meta["step"] == 0
        assert_same_state(state(model), weights)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {"input_denoiser": True, "representation": "expmap"},
            "needs model.representation=xyz",
        ),
        ({"input_denoiser_recent_frames": 4}, "with model.input_denoiser"),
        (
            {"input_denoiser": True, "input_denoiser_recent_frames": 1},
            "must be 0 or in \\[2, 25\\]",
        ),
        (
            {"input_denoiser": True, "input_denoiser_camera_noise": True},
            "needs model.input_denoiser_recent_frames > 0",
        ),
        ({"input_denoiser_level_inputs": True}, "level_inputs needs model.input_denoiser"),
    ],
)
def test_bad_denoiser_settings_are_refused(overrides, message):
    with pytest.raises(ForecasterError, match=message):
        ModelConfig(**overrides)


def test_on_real_motion_the_jitter_level_is_read_and_the_last_frame_found(data_dir):
    """Prior from S1 (one take of each action), windows of S11: the noise estimate is
    near 0 for mocap and near 10 mm under 10 mm of jitter, and the last observed frame,
    what the decoder starts from, comes out closer than the jittered one."""
    from forecaster.data.features import Normalizer, to_features
    from forecaster.data.h36m import ACTIONS, load_subjects
    from forecaster.model.training_data import training_window_prior

    train = [
        to_features(s, "xyz", "h36m17")
        for s in load_subjects(data_dir, ["S1"], ACTIONS, (1,)).values()
    ]
    normalizer = Normalizer.fit(train)
    std = normalizer.std[normalizer.used]
    prior = training_window_prior([normalizer.normalize(f) for f in train], std, 25, 8)
    module = WindowDenoiser(25, normalizer.n_used, 8)
    module.set_prior(prior, std)
    test = [
        to_features(s, "xyz", "h36m17")
        for s in load_subjects(data_dir, ["S11"], ACTIONS, (1,)).values()
    ]
    windows = np.stack(
        [normalizer.normalize(f[a : a + 25]) for f in test for a in range(0, len(f) - 25, 50)]
    )
    rng = np.random.default_rng(0)
    clean_mm = windows.astype(np.float64) * std
    for sigma in (0.0, 10.0):
        noisy_mm = clean_mm + rng.normal(0, sigma, clean_mm.shape)
        with torch.no_grad():
            normalised = torch.from_numpy(noisy_mm / std).float()
            estimate = module.noise_variance(module.coefficients(normalised)).sqrt().mean()
            out = module(normalised).double().numpy() * std
            denoised, level = module.denoise(normalised)
        assert abs(float(estimate) - sigma) < 1.5
        assert level.shape == (len(windows), 1)  # what the level inputs read, per window
        np.testing.assert_allclose(float(level.mean()), float(estimate), rtol=1e-5, atol=1e-5)
        np.testing.assert_array_equal(denoised.double().numpy() * std, out)
        last = np.linalg.norm((out - clean_mm)[:, -1].reshape(len(out), -1, 3), axis=-1).mean()
        raw = np.linalg.norm((noisy_mm - clean_mm)[:, -1].reshape(len(out), -1, 3), axis=-1).mean()
        assert last < (1.0 if sigma == 0 else 0.8 * raw)


def s1_prior_and_s11_windows(data_dir):
    """The normaliser, used-feature std and 25-frame, 8-recent-frame window prior fitted on
    S1 (one take of each action), and S11 windows every 50 frames, (N, 25, 17, 3)
    root-relative mm."""
    from forecaster.data.features import Normalizer, to_features
    from forecaster.data.h36m import ACTIONS, load_subjects
    from forecaster.model.training_data import training_window_prior

    def features(subject: str) -> list[np.ndarray]:
        taken = load_subjects(data_dir, [subject], ACTIONS, (1,)).values()
        return [to_features(s, "xyz", "h36m17") for s in taken]

    train = features("S1")
    normalizer = Normalizer.fit(train)
    std = normalizer.std[normalizer.used]
    prior = training_window_prior([normalizer.normalize(f) for f in train], std, 25, 8)
    windows = np.stack(
        [f[a : a + 25] for f in features("S11") for a in range(0, len(f) - 25, 50)]
    ).reshape(-1, 25, 17, 3)
    return normalizer, std, prior, windows


def test_on_real_motion_camera_frame_jitter_is_read_and_the_last_frame_found(data_dir):
    """As above, with the camera-frame model: root-relative jitter reads as i.i.d. (the
    filter is then the one without the model), jitter drawn in the camera's frame as both
    levels, and the last frame comes out closer than the i.i.d. filter finds it."""
    from forecaster.data.augmentation import add_noise

    normalizer, std, prior, windows = s1_prior_and_s11_windows(data_dir)
    modules = [WindowDenoiser(25, normalizer.n_used, 8, camera) for camera in (False, True)]
    for module in modules:
        module.set_prior(prior, std)
    rng = np.random.default_rng(0)
    for camera in (False, True):
        noisy = add_noise(windows, 10.0, rng, camera).reshape(len(windows), 25, -1)
        normalised = torch.from_numpy(normalizer.normalize(noisy)).float()
        clean_mm = normalizer.normalize(windows.reshape(noisy.shape)).astype(np.float64) * std
        with torch.no_grad():
            module = modules[1]
            iid, shared = (v.sqrt().mean() for v in module.noise_levels(
                module.centred(normalised), module.coefficients(normalised)))  # fmt: skip
            level = module.denoise(normalised)[1]  # what the level inputs read: a std, mm
            last = [
                np.linalg.norm(
                    (m(normalised).double().numpy() * std - clean_mm)[:, -1].reshape(
                        len(windows), -1, 3
                    ),
                    axis=-1,
                ).mean()
                for m in modules
            ]
        assert abs(float(iid) - 10.0) < 1.5
        expected = float(np.sqrt(iid**2 + shared**2)) if camera else float(iid)
        assert abs(float(level.mean()) - expected) < 1.0  # not a variance (mm^2)
        if camera:
            assert abs(float(shared) - 10.0) < 2.0
            assert last[1] < 0.9 * last[0]  # the camera-frame model finds the last frame
        else:
            assert float(shared) < 3.0
            assert abs(last[1] - last[0]) < 0.05 * last[0]  # and keeps the i.i.d. filter


def test_on_real_motion_bone_scaled_windows_read_as_clean_as_mocap(data_dir):
    """Limbs scaled as ``forecaster evaluate --bone-scale 0.1`` scales them (one factor per
    chain and window, steady over the window) add no jitter for the filter to read: the
    level the level inputs get stays that of the unscaled windows (docs/results.md, the
    split perturbations: their bone-scale cost does not come through the level)."""
    from forecaster.data.augmentation import scale_bones

    normalizer, std, prior, windows = s1_prior_and_s11_windows(data_dir)
    module = WindowDenoiser(25, normalizer.n_used, 8, True)
    module.set_prior(prior, std)
    scaled = scale_bones(windows, "h36m17", 0.1, np.random.default_rng(0))
    assert np.abs(scaled - windows).max() > 20.0  # the limbs did move
    levels = []
    for x in (windows, scaled):
        normalised = torch.from_numpy(normalizer.normalize(x.reshape(len(x), 25, -1))).float()
        with torch.no_grad():
            levels.append(module.denoise(normalised)[1].double().numpy())
    assert levels[0].mean() < 1.5
    assert abs(levels[1].mean() - levels[0].mean()) < 0.3  # mm, against 10 for 10 mm jitter


def test_init_from_a_denoiser_without_the_camera_model_refits_the_whole_filter(tmp_path):
    plain = apply_overrides(TINY_RUN, ["input_denoiser=true", "input_denoiser_recent_frames=3"])
    fit(plain, synthetic_data(plain, seed=1), tmp_path / "plain", progress=False)
    start = f"init_from={tmp_path / 'plain' / 'last.pt'}"
    camera = apply_overrides(plain, ["input_denoiser_camera_noise=true", start])
    data = synthetic_data(camera)  # other motion than the checkpoint's filter was fitted on
    weights = state(Trainer(camera, data).model)
    prior = data.window_prior
    for name in ("space_basis", "recent_basis", "common_gain", "camera_in"):
        np.testing.assert_allclose(
            weights[f"generator.input_denoiser.{name}"].numpy(), getattr(prior, name), atol=1e-5
        )
