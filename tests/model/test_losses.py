"""Losses (paper eqs. 4-9), WGAN-GP and KL against hand computations."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from forecaster.model import losses
from forecaster.model.config import TrainConfig
from forecaster.model.network import AMGAN
from tests.tiny_model import CONFIG as TINY


def test_wasserstein_is_mean_real_minus_mean_fake_per_chain():
    real = torch.tensor([[1.0, 2.0], [3.0, 4.0]])  # (B=2, C=2)
    fake = torch.tensor([[0.0, 1.0], [1.0, 1.0]])
    torch.testing.assert_close(losses.wasserstein(real, fake), torch.tensor([1.5, 2.0]))
    torch.testing.assert_close(losses.wasserstein(real[:, 0], fake[:, 0]), torch.tensor(1.5))


def test_stability_is_the_population_variance_of_the_chain_losses():
    chain = torch.tensor([0.5, 1.0, -2.0, 3.0, 0.0])
    torch.testing.assert_close(losses.stability(chain), torch.tensor(np.var(chain.numpy())))
    assert losses.stability(torch.full((5,), 2.0)) == 0


def test_ground_truth_l1_and_l2():
    predicted = torch.tensor([[[1.0, -1.0]], [[0.0, 2.0]]])
    target = torch.zeros_like(predicted)
    assert losses.ground_truth(predicted, target, "l1") == pytest.approx(1.0)
    assert losses.ground_truth(predicted, target, "l2") == pytest.approx(1.5)
    with pytest.raises(ValueError):
        losses.ground_truth(predicted, target, "huber")


def test_mpjpe_ground_truth_is_the_mean_joint_distance_in_scaled_units():
    # two joints; joint 0 off by (3, 4, 0) in scaled units, joint 1 exact
    predicted = torch.tensor([[[3.0, 2.0, 0.0, 1.0, 1.0, 1.0]]])
    target = torch.tensor([[[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]]])
    scale = torch.tensor([1.0, 2.0, 1.0, 5.0, 5.0, 5.0])  # 2.0 * 2 = 4 on joint 0's y
    assert losses.ground_truth(predicted, target, "mpjpe", scale) == pytest.approx(2.5)
    with pytest.raises(ValueError):
        losses.ground_truth(predicted, target, "mpjpe")


def test_horizon_weights_have_mean_one_and_weigh_each_frame_of_the_ground_truth():
    weights = losses.horizon_weights(4, 1.0)
    assert weights.mean() == pytest.approx(1.0)
    torch.testing.assert_close(weights / weights[0], torch.tensor([1.0, 1 / 2, 1 / 3, 1 / 4]))
    torch.testing.assert_close(losses.horizon_weights(4, 0.0), torch.ones(4))
    # frame t off by t in one feature: frame t's weighted error is w_t * t
    predicted = torch.arange(1.0, 5.0)[None, :, None] * torch.tensor([1.0, 0.0])
    target = torch.zeros_like(predicted)
    expected = (weights * torch.arange(1.0, 5.0)).sum() / 8  # 4 frames x 2 features
    got = losses.ground_truth(predicted, target, "l1", frame_weights=weights)
    assert got == pytest.approx(expected.item())
    chains = losses.chain_ground_truth([predicted], [target], "l1", frame_weights=weights)
    torch.testing.assert_close(chains, expected[None])


def test_joint_feature_scale_has_mean_one_and_keeps_the_ratios():
    std = torch.tensor([10.0, 20.0, 30.0, 60.0])
    scale = losses.joint_feature_scale(std)
    assert scale.mean() == pytest.approx(1.0)
    torch.testing.assert_close(scale / scale[0], std / std[0])


def test_velocity_ground_truth_compares_frame_to_frame_motion_from_the_last_observed():
    last = torch.zeros(1, 2)
    target = torch.tensor([[[1.0, 1.0], [2.0, 2.0]]])
    shifted = target + 5.0  # every frame off by 5: the first step's motion is off by 5, then exact
    value = losses.velocity_ground_truth(last, shifted, target, "l1")
    assert value == pytest.approx(2.5)  # mean of |5|, |5|, 0, 0
    assert losses.velocity_ground_truth(last, target, target, "l1") == 0


def test_chain_ground_truth_is_one_loss_per_chain():
    predicted = [torch.ones(2, 3, 1), torch.full((2, 3, 2), 3.0)]
    target = [torch.zeros(2, 3, 1), torch.ones(2, 3, 2)]
    torch.testing.assert_close(
        losses.chain_ground_truth(predicted, target, "l1"), torch.tensor([1.0, 2.0])
    )


def test_consistency_sums_squared_steps_from_the_last_observed_frame():
    last = torch.tensor([[0.0, 0.0]])  # (B=1, D=2)
    predicted = torch.tensor([[[1.0, 0.0], [1.0, 2.0], [4.0, 2.0]]])  # (1, T=3, 2)
    # steps: (1,0), (0,2), (3,0): squares summed over time per feature = (1+0+9, 0+4+0)
    assert losses.consistency(last, predicted) == pytest.approx((10 + 4) / 2)
    still = last[:, None].expand(-1, 3, -1)
    assert losses.consistency(last, still) == 0


class LinearCritic(torch.nn.Module):
    """D(x) = <w, x> + b: its input gradient is w for every sample."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.arange(1.0, 1.0 + np.prod(shape)).view(shape) / 10)
        self.b = torch.nn.Parameter(torch.tensor(0.3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x * self.w).flatten(1).sum(1) + self.b


def test_gradient_penalty_matches_the_hand_computation_for_a_linear_critic():
    critic = LinearCritic((2, 3))  # T=2, D=3
    real, fake = torch.randn(4, 2, 3), torch.randn(4, 2, 3)
    mix = torch.rand(4)
    penalty = losses.gradient_penalty(critic, real, fake, mix)
    norm = critic.w.detach().norm()
    assert penalty.item() == pytest.approx((norm.item() - 1) ** 2, rel=1e-5)
    penalty.backward()  # create_graph: the penalty trains the critic
    expected = 2 * (norm - 1) * critic.w.detach() / norm
    torch.testing.assert_close(critic.w.grad, expected)


def test_gradient_penalty_per_chain_critic():
    critics = [LinearCritic((2, 1)), LinearCritic((2, 2))]  # chain 0: feature 2; chain 1: 0, 1

    def split(x):
        return [x[..., 2:], x[..., :2]]

    def scores(x):
        return torch.stack([c(part) for c, part in zip(critics, split(x), strict=True)], 1)

    real, fake, mix = torch.randn(3, 2, 3), torch.randn(3, 2, 3), torch.rand(3)
    penalty = losses.gradient_penalty(scores, real, fake, mix, split)
    expected = [(c.w.detach().norm().item() - 1) ** 2 for c in critics]
    np.testing.assert_allclose(penalty.detach().numpy(), expected, rtol=1e-5)


def test_gradient_penalty_interpolates_between_real_and_fake():
    seen = {}

    def critic(x):
        seen["x"] = x.detach().clone()
        return x.flatten(1).sum(1)

    real, fake = torch.ones(2, 1, 1), torch.zeros(2, 1, 1)
    losses.gradient_penalty(critic, real, fake, torch.tensor([0.25, 1.0]))
    torch.testing.assert_close(seen["x"].flatten(), torch.tensor([0.25, 1.0]))


def test_kl_divergence():
    zeros = torch.zeros(2, 5, 4)
    assert losses.kl_divergence(zeros, zeros) == 0
    mu = torch.zeros(1, 1, 2)
    mu[0, 0, 0] = 2.0
    logvar = torch.zeros(1, 1, 2)
    logvar[0, 0, 1] = np.log(2.0)
    expected = 0.5 * 4 + 0.5 * (2 - 1 - np.log(2))
    assert losses.kl_divergence(mu, logvar).item() == pytest.approx(expected, rel=1e-6)


def tiny_model() -> tuple[AMGAN, torch.Tensor, torch.Tensor]:
    config = TINY
    chains = {"torso": [0, 3], "left_arm": [1], "right_arm": [2], "left_leg": [4], "right_leg": [5]}
    torch.manual_seed(0)
    observed, future = torch.randn(3, 25, 6), torch.randn(3, 25, 6)
    return AMGAN(config, 6, chains), observed, future


def test_generator_objective_is_the_weighted_sum_of_eqs_6_and_9():
    model, observed, future = tiny_model()
    out = model.generator.generate(observed)
    weights = TrainConfig(
        alpha=2.0, beta=3.0, gamma=5.0, lambda_=7.0, mu=11.0, eta=13.0, kl_weight=17.0
    )
    total, terms = losses.generator_objective(model, observed, future, out, weights)
    expected = (
        2 * terms["w_chain"]
        + 3 * terms["stability"]
        + 5 * terms["gt_chain"]
        + 7 * terms["w_pose"]
        + 11 * terms["consistency"]
        + 13 * terms["gt_pose"]
        + 17 * terms["kl"]
    )
    torch.testing.assert_close(total, expected)
    split = model.generator.split
    torch.testing.assert_close(
        terms["gt_chain"],
        sum((p - t).abs().mean() for p, t in zip(split(out.chains), split(future), strict=True)),
    )
    with_velocity = dataclasses.replace(weights, velocity_weight=19.0)
    total_v, terms_v = losses.generator_objective(model, observed, future, out, with_velocity)
    torch.testing.assert_close(total_v, expected + 19 * terms_v["gt_velocity"])
    near = dataclasses.replace(with_velocity, horizon_weight_power=1.0)
    _, terms_h = losses.generator_objective(model, observed, future, out, near)
    frames = losses.horizon_weights(future.shape[1], 1.0)
    weighted = ((out.future - future).abs() * frames[:, None]).mean()
    torch.testing.assert_close(terms_h["gt_pose"], weighted)
    chains = sum(
        ((p - t).abs() * frames[:, None]).mean()
        for p, t in zip(split(out.chains), split(future), strict=True)
    )
    torch.testing.assert_close(terms_h["gt_chain"], chains)
    start = observed[:, -1:]
    motion = torch.diff(out.future, dim=1, prepend=start) - torch.diff(future, dim=1, prepend=start)
    torch.testing.assert_close(terms_h["gt_velocity"], (motion.abs() * frames[:, None]).mean())
    with pytest.raises(ValueError, match="frame_weights"):
        losses.ground_truth(out.future, future, "l1", frame_weights=frames[:3])
    no_critics = dataclasses.replace(model.config, local_critics=False, global_critic=False)
    bare = AMGAN(no_critics, 6, model.chain_dims)
    _, bare_terms = losses.generator_objective(bare, observed, future, out, weights)
    assert set(bare_terms) == {"gt_chain", "gt_pose", "consistency", "kl"}


def test_critic_objective_without_penalty_is_minus_the_wasserstein_losses():
    model, observed, future = tiny_model()
    with torch.no_grad():
        fake = model.generator.generate(observed)
    total, logs = losses.critic_objective(model, observed, future, fake, torch.rand(3), 0.0)
    assert total.item() == pytest.approx(
        -(logs["critic_w_chain"] + logs["critic_w_pose"]), rel=1e-5
    )
    with_penalty, logs = losses.critic_objective(model, observed, future, fake, torch.rand(3), 10.0)
    assert logs["gp_local"] > 0 and logs["gp_global"] > 0


def test_bone_length_error_is_zero_for_a_rigid_motion_and_the_mean_length_change_else():
    edges = torch.tensor([[0, 1], [1, 2], [1, 3]])

    def bones(mm: torch.Tensor) -> torch.Tensor:
        return (mm[..., edges[:, 0], :] - mm[..., edges[:, 1], :]).norm(dim=-1)

    torch.manual_seed(0)
    poses = torch.randn(2, 5, 4, 3) * 100  # (B, T, J, 3) mm
    turn = torch.linalg.qr(torch.randn(3, 3))[0]  # an orthogonal matrix
    moved = poses @ turn.T + torch.tensor([10.0, -20.0, 30.0])
    torch.testing.assert_close(
        losses.bone_length_error(moved, poses, bones), torch.tensor(0.0), atol=1e-4, rtol=0
    )
    grown = poses * 1.1  # every bone 10 % longer
    torch.testing.assert_close(
        losses.bone_length_error(grown, poses, bones), 0.1 * bones(poses).mean()
    )
    first = poses[:, :1]  # one reference pose per window, broadcast over the frames
    expected = (bones(grown) - bones(first)).abs().mean()
    torch.testing.assert_close(losses.bone_length_error(grown, first, bones), expected)
