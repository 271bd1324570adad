"""The observed-frame perturbation of ``forecaster evaluate``: seeded, observed-only,
one factor per chain, gaps filled by the service's own stream buffer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from forecaster.data.augmentation import scale_bones
from forecaster.data.h36m import load_subjects
from forecaster.data.skeleton import chains, layout_edges
from forecaster.errors import ForecasterError
from forecaster.evaluation.baselines import ZeroVelocity
from forecaster.evaluation.perturbation import Perturbation, perturb_observed
from forecaster.evaluation.scoring import evaluate_predictor
from forecaster.reports.evaluate import service_input
from forecaster.serving.settings import StreamConfig
from forecaster.serving.stream_buffer import StreamBuffer

LAYOUT = "h36m17"
CONFIG = dataclasses.replace(StreamConfig(), layout=LAYOUT, buffer_frames=25)


def _frames(n: int = 6, t: int = 25) -> np.ndarray:
    """Smooth motion of 17 joints, (n, t, 51) mm."""
    rng = np.random.default_rng(3)
    base = rng.normal(0, 300, (n, 1, 17, 3))
    drift = np.cumsum(rng.normal(0, 5, (n, t, 17, 3)), axis=1)
    return (base + drift).reshape(n, t, 51)


def test_same_seed_same_perturbation_and_another_seed_differs() -> None:
    frames = _frames()
    p = Perturbation(noise_mm=10, bone_scale=0.1, drop_frames=0.2, seed=5)
    a, kept_a = perturb_observed(frames, LAYOUT, p, "walking")
    b, kept_b = perturb_observed(frames, LAYOUT, p, "walking")
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(kept_a, kept_b)
    c, _ = perturb_observed(frames, LAYOUT, dataclasses.replace(p, seed=6), "walking")
    assert not np.allclose(a, c)
    d, _ = perturb_observed(frames, LAYOUT, p, "eating")  # each action its own draw
    assert not np.allclose(a, d)


def test_noise_has_the_requested_spread() -> None:
    frames = _frames(n=50)
    noisy, kept = perturb_observed(frames, LAYOUT, Perturbation(noise_mm=20, seed=1), "a")
    assert kept.all()
    assert np.std(noisy - frames) == pytest.approx(20, rel=0.02)


def test_global_noise_is_the_joints_draw_less_the_roots() -> None:
    frames = _frames(n=200)
    relative = Perturbation(noise_mm=10, seed=1)
    globally = dataclasses.replace(relative, noise_frame="global")
    a, _ = perturb_observed(frames, LAYOUT, relative, "a")
    b, _ = perturb_observed(frames, LAYOUT, globally, "a")
    n_a = (a - frames).reshape(200, 25, 17, 3)
    n_b = (b - frames).reshape(200, 25, 17, 3)
    # the same draw, with the root's subtracted from every joint
    np.testing.assert_allclose(n_b, n_a - n_a[:, :, :1], atol=1e-9)
    np.testing.assert_array_equal(n_b[:, :, 0], 0.0)  # the root stays where it is
    assert np.std(n_b[:, :, 1:]) == pytest.approx(10 * np.sqrt(2), rel=0.03)
    pair = np.corrcoef(n_b[:, :, 1].ravel(), n_b[:, :, 2].ravel())[0, 1]
    assert pair == pytest.approx(0.5, abs=0.03)  # correlated through the root


def test_bone_scale_keeps_one_factor_per_chain_and_window() -> None:
    frames = _frames().reshape(6, 25, 17, 3)
    scaled = scale_bones(frames, LAYOUT, 0.1, np.random.default_rng(0))
    np.testing.assert_allclose(scaled[:, :, 0], frames[:, :, 0])  # the root stays
    chain_of = {j: name for name, joints in chains(LAYOUT).items() for j in joints}
    factors: dict[tuple[int, str], set[float]] = {}
    for parent, child in layout_edges(LAYOUT):
        before = np.linalg.norm(frames[:, :, child] - frames[:, :, parent], axis=-1)
        after = np.linalg.norm(scaled[:, :, child] - scaled[:, :, parent], axis=-1)
        ratio = after / before  # (N, T)
        for window in range(len(frames)):
            np.testing.assert_allclose(ratio[window], ratio[window, 0], rtol=1e-9)
            key = (window, chain_of[child])
            factors.setdefault(key, set()).add(round(float(ratio[window, 0]), 9))
    assert all(len(values) == 1 for values in factors.values())
    values = [next(iter(v)) for v in factors.values()]
    assert all(0.9 <= v <= 1.1 for v in values) and len(set(values)) > 5


def test_drops_keep_the_first_and_last_frame() -> None:
    frames = _frames(n=200)
    _, kept = perturb_observed(frames, LAYOUT, Perturbation(drop_frames=0.3, seed=2), "a")
    assert kept[:, 0].all() and kept[:, -1].all()
    assert (~kept[:, 1:-1]).mean() == pytest.approx(0.3, abs=0.02)


def test_dropped_frames_are_filled_as_the_service_fills_them() -> None:
    frames = _frames(n=20)
    p = Perturbation(drop_frames=0.3, seed=4)
    out = service_input(p, LAYOUT, CONFIG)("walking", frames)
    _, kept = perturb_observed(frames, LAYOUT, p, "walking")
    assert (~kept).any()
    for i in range(len(frames)):
        buffer = StreamBuffer(CONFIG)  # what the service does with the frames that arrive
        for seq, k in enumerate(np.flatnonzero(kept[i])):
            buffer.push(seq, k * 0.04, frames[i, k].reshape(17, 3).astype(np.float32))
        np.testing.assert_allclose(out[i], buffer.window().reshape(25, 51), atol=1e-3)
        np.testing.assert_allclose(out[i][kept[i]], frames[i][kept[i]], atol=1e-3)
    # a dropped frame between two arrived ones lies on the line between them
    pairs = zip(*np.nonzero(~kept), strict=True)
    i, k = next((i, k) for i, k in pairs if kept[i, k - 1] and kept[i, k + 1])
    np.testing.assert_allclose(out[i, k], (frames[i, k - 1] + frames[i, k + 1]) / 2, atol=1e-2)


def test_only_observed_frames_change_and_the_future_is_scored_clean(data_dir) -> None:
    sequences = load_subjects(data_dir, ["S11"], ["walking"])
    seen: list[np.ndarray] = []

    class Spy(ZeroVelocity):
        representation, layout = "xyz", LAYOUT

        def predict(self, observed, horizon):
            seen.append(observed)
            return super().predict(observed, horizon)

    clean = evaluate_predictor(Spy(), "dense256", subject="S11", actions=["walking"],
                               sequences=sequences)  # fmt: skip
    p = Perturbation(noise_mm=20, bone_scale=0.1, drop_frames=0.03, seed=0)
    noisy = evaluate_predictor(Spy(), "dense256", subject="S11", actions=["walking"],
                               sequences=sequences,
                               observed_transform=service_input(p, LAYOUT, CONFIG))  # fmt: skip
    assert seen[0].shape == seen[1].shape == (256, 25, 51)
    assert np.abs(seen[1] - seen[0]).mean() > 10
    # zero-velocity predicts the last observed frame: its error changes exactly by how the
    # last observed frame moved, so the truth it is scored against is the clean one
    assert noisy.results["walking"]["80"] > clean.results["walking"]["80"]


def test_bad_values_get_one_clear_error() -> None:
    with pytest.raises(ForecasterError, match="bone scale"):
        Perturbation(bone_scale=1.5)
    with pytest.raises(ForecasterError, match="noise"):
        Perturbation(noise_mm=-1)
    with pytest.raises(ForecasterError, match="noise frame must be one of relative, global"):
        Perturbation(noise_mm=1, noise_frame="camera")


def test_the_command_refuses_perturbing_what_it_cannot_in_one_line(capsys) -> None:
    from forecaster.reports.evaluate import main

    assert main(["--protocol", "srnn8", "--input-noise-mm", "5"]) != 0
    assert main(["--protocol", "dense256", "--predictor", "model", "--checkpoint",
                 "benchmark", "--input-noise-mm", "5"]) != 0  # fmt: skip
    assert main(["--protocol", "dense256", "--bone-scale", "2"]) != 0
    assert main(["--protocol", "dense256", "--chain-noise-mm", "legs:30"]) != 0
    assert main(["--protocol", "dense256", "--chain-noise-mm", "legs=30"]) != 0
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 5 and all(line.startswith("forecaster evaluate") for line in lines)
    assert "dense256" in lines[0] and "xyz" in lines[1] and "bone scale" in lines[2]
    assert "CHAIN=S" in lines[3] and "unknown chain 'legs'" in lines[4]


def test_chain_noise_gives_each_chain_its_spread_and_the_rest_the_common_one() -> None:
    frames = _frames(n=200)
    p = Perturbation(noise_mm=5, seed=2, chain_noise_mm=(("left_leg", 30.0), ("torso", 0.0)))
    noisy, _ = perturb_observed(frames, LAYOUT, p, "a")
    noise = (noisy - frames).reshape(200, 25, 17, 3)
    parts = chains(LAYOUT)
    assert np.std(noise[:, :, list(parts["left_leg"])]) == pytest.approx(30, rel=0.03)
    assert np.std(noise[:, :, list(parts["right_leg"])]) == pytest.approx(5, rel=0.03)
    assert np.abs(noise[:, :, list(parts["torso"])]).max() == 0.0
    assert p.active and Perturbation(chain_noise_mm=(("torso", 3.0),)).active
    assert not Perturbation(chain_noise_mm=(("torso", 0.0),)).active


def test_chain_noise_in_the_camera_frame_takes_the_roots_draw_from_the_torso() -> None:
    frames = _frames(n=200)
    p = Perturbation(seed=2, noise_frame="global", chain_noise_mm=(("torso", 10.0),))
    noisy, _ = perturb_observed(frames, LAYOUT, p, "a")
    noise = (noisy - frames).reshape(200, 25, 17, 3)
    limbs = [j for name, joints in chains(LAYOUT).items() if name != "torso" for j in joints]
    torso = [j for j in chains(LAYOUT)["torso"] if j != 0]
    # a still limb moves with the hip's draw: minus the root's 10 mm
    assert np.std(noise[:, :, limbs]) == pytest.approx(10, rel=0.03)
    np.testing.assert_allclose(noise[:, :, limbs], noise[:, :, limbs[:1]].repeat(len(limbs), 2))
    assert np.std(noise[:, :, torso]) == pytest.approx(10 * np.sqrt(2), rel=0.03)


@pytest.mark.parametrize(
    ("chain_noise", "message"),
    [
        ((("tail", 3.0),), "unknown chain 'tail'"),
        ((("torso", -1.0),), "torso noise must be a number >= 0 mm"),
        ((("torso", float("nan")),), "torso noise must be a number >= 0 mm"),
        ((("torso", 1.0), ("torso", 2.0)), "each chain's noise may be given once"),
    ],
)
def test_bad_chain_noise_is_refused(chain_noise, message) -> None:
    with pytest.raises(ForecasterError, match=message):
        Perturbation(chain_noise_mm=chain_noise)
