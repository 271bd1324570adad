"""The AM-GAN losses (paper eqs. 4-9), WGAN-GP and the VAE KL term, as pure functions.

Equation numbers refer to "Aggregated Multi-GANs for Controlled 3D Human Motion
Prediction" (AAAI 2021), section "Loss Function":

* eq. 4  chain Wasserstein loss   ``E D_j[C_j] - E D_j[C'_j]``  -> :func:`wasserstein`
* eq. 5  stability loss           variance of the five chain losses -> :func:`stability`
* eq. 6  chain ground-truth loss  -> :func:`chain_ground_truth`
* eq. 7  pose Wasserstein loss    ``E D_G[P] - E D_G[P']``  -> :func:`wasserstein`
* eq. 8  consistency loss         squared frame-to-frame differences -> :func:`consistency`
* eq. 9  pose ground-truth loss   -> :func:`ground_truth`

The gradient penalty is that of Gulrajani et al. 2017 ("Improved Training of Wasserstein
GANs", eq. 3); the KL term is the VAE's (Kingma and Welling 2014). Every tensor is in
normalised feature units; ``B`` batch, ``T`` frames, ``D`` features, ``C`` chains.

:func:`critic_objective` and :func:`generator_objective` combine the terms into what
the critics and the generator minimise; they compute, they do not step optimisers.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from forecaster.errors import ForecasterError
from forecaster.model.config import SCALED_LOSSES, TrainConfig
from forecaster.model.joint_positions import JointPositions
from forecaster.model.network import AMGAN, GeneratorOutput


def wasserstein(real_scores: torch.Tensor, fake_scores: torch.Tensor) -> torch.Tensor:
    """Wasserstein loss ``E D[real] - E D[fake]`` (eq. 4 per chain, eq. 7 for the pose).

    The critic maximises it; the generator minimises it (only the fake term depends on
    the generator).

    Args:
        real_scores: (B,) or (B, C) critic scores of real sequences.
        fake_scores: same shape, scores of generated sequences.

    Returns:
        () for (B,) scores, or (C,) one loss per chain for (B, C) scores.
    """
    return real_scores.mean(dim=0) - fake_scores.mean(dim=0)


def stability(chain_losses: torch.Tensor) -> torch.Tensor:
    """Stability loss (eq. 5): the variance of the chain Wasserstein losses.

    Args:
        chain_losses: (C,) the losses of eq. 4, one per chain.

    Returns:
        () ``mean_j (L_j - mean(L))^2``.
    """
    return (chain_losses - chain_losses.mean()).pow(2).mean()


def ground_truth(
    predicted: torch.Tensor,
    target: torch.Tensor,
    kind: str,
    feature_scale: torch.Tensor | None = None,
    frame_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Pose ground-truth loss (eq. 9's L_GroundTruth): mean L1, L2 or joint distance.

    Args:
        predicted: (B, T, D) predicted future.
        target: (B, T, D) real future.
        kind: ``l1`` (mean absolute), ``l2`` (mean squared), ``mpjpe`` (mean Euclidean
            distance per joint, the features read as consecutive (x, y, z) triples, each
            scaled back by ``feature_scale``: the evaluation's metric, in units of the
            mean feature std) or ``radians`` (mean absolute difference, each feature
            scaled back by ``feature_scale``: expmap angles in radians over the mean std);
            ``l1_radians``, the mean of ``l1`` and ``radians``, is ``radians`` with the
            mean of 1 and that scale as ``feature_scale``.
        feature_scale: (D,) multiplier of each feature's difference (``mpjpe``,
            ``radians`` and ``l1_radians`` only): the normaliser's std over its mean, see
            :func:`joint_feature_scale` (``training_data.feature_scale`` gives each).
        frame_weights: (T,) weight of each future frame (:func:`horizon_weights`);
            None = every frame alike.

    Returns:
        () the loss.
    """
    difference = predicted - target
    if kind == "l1":
        error = difference.abs()
    elif kind == "l2":
        error = difference.pow(2)
    elif kind in SCALED_LOSSES:
        if feature_scale is None:
            raise ValueError(f"the {kind} ground-truth loss needs a feature scale")
        scaled = difference * feature_scale
        error = scaled.unflatten(-1, (-1, 3)).norm(dim=-1) if kind == "mpjpe" else scaled.abs()
    else:
        raise ValueError(f"unknown ground-truth loss {kind!r}")
    if frame_weights is not None:
        if frame_weights.shape != (error.shape[1],):
            raise ValueError(
                f"frame_weights must be ({error.shape[1]},), got {tuple(frame_weights.shape)}"
            )
        error = error * frame_weights[:, None]
    return error.mean()


def horizon_weights(length: int, power: float) -> torch.Tensor:
    """Weights ``t ** -power`` of future frames t = 1..length, scaled to mean 1.

    0 weighs every frame alike; about 0.9 makes each frame's weight inversely
    proportional to how a forecast's error grows with the horizon (S11: 10.6 mm at
    80 ms, 48.8 at 400, 94.0 at 1000), so the loss weighs relative errors alike.

    Args:
        length: T, future frames.
        power: p >= 0.

    Returns:
        (T,) the weights.
    """
    weights = torch.arange(1, length + 1, dtype=torch.float32) ** -power
    return weights / weights.mean()


def joint_feature_scale(std: torch.Tensor) -> torch.Tensor:
    """The ``mpjpe`` and ``radians`` losses' feature scale from the normaliser's (D,) std:
    ``std / mean(std)``, so a scaled difference is its error in mm (xyz) or radians
    (expmap) over one constant, the same for every joint (the normalised features weigh a
    feature by the inverse of its spread, which the evaluation's mm and radians do not)."""
    return std / std.mean()


def velocity_ground_truth(
    last_observed: torch.Tensor,
    predicted: torch.Tensor,
    target: torch.Tensor,
    kind: str,
    feature_scale: torch.Tensor | None = None,
    frame_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Ground truth of the frame-to-frame motion: :func:`ground_truth` of the predicted
    velocities against the real ones, the first from the last observed frame (the
    velocity loss of siMLPe: Guo et al., "Back to MLP: A Simple Baseline for Human Motion
    Prediction", WACV 2023).

    Args:
        last_observed: (B, D) the last observed frame.
        predicted: (B, T, D) predicted future.
        target: (B, T, D) real future.
        kind, feature_scale, frame_weights: as :func:`ground_truth`.

    Returns:
        () the loss.
    """
    start = last_observed[:, None]
    predicted_motion = torch.diff(predicted, dim=1, prepend=start)
    real_motion = torch.diff(target, dim=1, prepend=start)
    return ground_truth(predicted_motion, real_motion, kind, feature_scale, frame_weights)


def chain_ground_truth(
    predicted: list[torch.Tensor],
    target: list[torch.Tensor],
    kind: str,
    feature_scale: list[torch.Tensor] | None = None,
    frame_weights: torch.Tensor | None = None,
) -> torch.Tensor:
    """Chain ground-truth losses (eq. 6's L^j_GroundTruth), one per chain.

    Args:
        predicted: per chain (B, T, d_j) the chain generator's output C'_j.
        target: per chain (B, T, d_j) the real chain future C_j.
        kind: ``l1``, ``l2`` or ``mpjpe``.
        feature_scale: per chain (d_j,), for ``mpjpe``.
        frame_weights: (T,) as :func:`ground_truth`.

    Returns:
        (C,) the loss of each chain.
    """
    scales = feature_scale if feature_scale is not None else [None] * len(predicted)
    return torch.stack(
        [
            ground_truth(p, t, kind, s, frame_weights)
            for p, t, s in zip(predicted, target, scales, strict=True)
        ]
    )


def bone_length_error(
    predicted_mm: torch.Tensor,
    reference_mm: torch.Tensor,
    bones: Callable[[torch.Tensor], torch.Tensor],
) -> torch.Tensor:
    """Mean absolute difference of bone lengths (mm) between predicted poses and reference
    poses of the same skeleton: the real future (``train.bone_weight``) or the last
    observed frame (the steering loss's ``steer_bone``). A rigid skeleton keeps its bone
    lengths, so the term is zero for a forecast that moves the joints only as bones can.

    Args:
        predicted_mm: (B, T, J, 3) predicted joint positions.
        reference_mm: (B, T, J, 3), or (B, 1, J, 3) for one pose per window.
        bones: (B, T, J, 3) -> (B, T, E) bone lengths
            (``forecaster.model.joint_positions.JointPositions.bones``).

    Returns:
        () the loss.
    """
    return (bones(predicted_mm) - bones(reference_mm)).abs().mean()


def consistency(last_observed: torch.Tensor, predicted: torch.Tensor) -> torch.Tensor:
    """Consistency loss (eq. 8): ``sum_i |P'_{t+i} - P'_{t+i-1}|^2`` with P'_t observed.

    Summed over the T predicted frames as in eq. 8, averaged over batch and features.

    Args:
        last_observed: (B, D) the last observed frame P_t.
        predicted: (B, T, D) predicted future P'_{t+1..t+T}.

    Returns:
        () the loss.
    """
    frames = torch.cat([last_observed[:, None], predicted], dim=1)  # (B, T + 1, D)
    return (frames[:, 1:] - frames[:, :-1]).pow(2).sum(dim=1).mean()


def gradient_penalty(
    critic: Callable[[torch.Tensor], torch.Tensor],
    real: torch.Tensor,
    fake: torch.Tensor,
    mix: torch.Tensor,
    split: Callable[[torch.Tensor], list[torch.Tensor]] | None = None,
) -> torch.Tensor:
    """WGAN-GP penalty ``E[(||grad_x D(x_hat)||_2 - 1)^2]`` (Gulrajani et al. 2017, eq. 3).

    ``x_hat = mix * real + (1 - mix) * fake`` per sample. For C local critics scored in
    one call, ``critic`` returns (B, C) and ``split`` cuts the input gradient into each
    critic's own features, so each critic's gradient norm is penalised separately.

    Args:
        critic: maps (B, T, D) sequences to (B,) scores, or (B, C) with ``split``.
        real: (B, T, D) real sequences.
        fake: (B, T, D) generated sequences (detached from the generator).
        mix: (B,) interpolation weights drawn uniformly from [0, 1].
        split: (B, T, D) -> per critic (B, T, d_j); required with (B, C) scores.

    Returns:
        () the penalty, or (C,) one per critic with ``split``.
    """
    weight = mix.view(-1, *([1] * (real.dim() - 1)))
    mixed = (weight * real + (1 - weight) * fake).requires_grad_(True)
    scores = critic(mixed)
    (grad,) = torch.autograd.grad(scores.sum(), mixed, create_graph=True)  # (B, T, D)
    if split is None:
        return (grad.flatten(1).norm(dim=1) - 1).pow(2).mean()
    norms = torch.stack([part.flatten(1).norm(dim=1) for part in split(grad)], dim=1)  # (B, C)
    return (norms - 1).pow(2).mean(dim=0)


def kl_divergence(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """VAE KL term ``KL(N(mu, sigma^2) || N(0, I))``, summed over latents, mean over batch.

    Args:
        mu: (B, ..., L) posterior means (e.g. (B, C, L), one code per chain).
        logvar: same shape, posterior log-variances.

    Returns:
        () the KL divergence per sample.
    """
    terms = -0.5 * (1 + logvar - mu.pow(2) - logvar.exp())
    return terms.flatten(1).sum(dim=1).mean()


def critic_objective(
    model: AMGAN,
    observed: torch.Tensor,
    future: torch.Tensor,
    fake: GeneratorOutput,
    mix: torch.Tensor,
    gradient_penalty_weight: float,
) -> tuple[torch.Tensor, dict[str, float]]:
    """What the critics minimise: ``-L_chain_j`` (eq. 4) and ``-L_pose`` (eq. 7) plus WGAN-GP.

    Local critics score the chain outputs C'_j, the global critic the aggregated P'.

    Args:
        model: the network (its critics are scored).
        observed: (B, T_obs, D) observed frames.
        future: (B, T_fut, D) real future.
        fake: a generator output, detached from the generator.
        mix: (B,) gradient-penalty interpolation weights in [0, 1].
        gradient_penalty_weight: the WGAN-GP weight.

    Returns:
        The scalar objective and its logged parts (``critic_w_chain``, ``gp_local``,
        ``critic_w_pose``, ``gp_global``, where the critic exists).
    """
    real = model.critic_sequence(observed, future)
    total = torch.zeros(())
    logs: dict[str, float] = {}
    if len(model.local_critics):
        fake_local = model.critic_sequence(observed, fake.chains)
        w_chain = wasserstein(model.local_scores(real), model.local_scores(fake_local))  # (C,)
        gp = gradient_penalty(model.local_scores, real, fake_local, mix, model.generator.split)
        total = total + (gradient_penalty_weight * gp - w_chain).sum()
        logs.update(critic_w_chain=w_chain.sum().item(), gp_local=gp.sum().item())
    if model.global_critic is not None:
        fake_pose = model.critic_sequence(observed, fake.future)
        w_pose = wasserstein(model.global_scores(real), model.global_scores(fake_pose))
        gp = gradient_penalty(model.global_scores, real, fake_pose, mix)
        total = total + gradient_penalty_weight * gp - w_pose
        logs.update(critic_w_pose=w_pose.item(), gp_global=gp.item())
    return total, logs


def generator_objective(
    model: AMGAN,
    observed: torch.Tensor,
    future: torch.Tensor,
    out: GeneratorOutput,
    train: TrainConfig,
    feature_scale: torch.Tensor | None = None,
    teacher_future: torch.Tensor | None = None,
    positions: JointPositions | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """What the generator minimises: eq. 6 summed over the chains, eq. 9, and the KL term.

    ``sum_j (alpha L_chain_j + gamma L_gt_j) + beta L_stability + lambda_ L_pose
    + mu L_consistency + eta L_gt + kl_weight KL`` (+ ``velocity_weight`` times the
    velocity ground truth, when set; + ``teacher_weight`` times the ground truth to a
    teacher's forecast, when given; + ``bone_weight`` times :func:`bone_length_error` of
    the forecast against the real future, when set); the ground-truth terms weigh the
    future frames by ``horizon_weight_power`` (:func:`horizon_weights`); the
    real-sequence scores enter the Wasserstein terms as constants.

    Args:
        model: the network (critics are scored but receive no gradient of use here).
        observed: (B, T_obs, D) observed frames.
        future: (B, T_fut, D) real future.
        out: the generator's output, attached to its graph.
        train: the loss weights.
        feature_scale: (D,) for the ``mpjpe`` ground-truth loss (:func:`joint_feature_scale`).
        teacher_future: (B, T_fut, D) a frozen teacher's forecast of the same windows
            (``forecaster.model.distillation``), or None.
        positions: the features as millimetres, for ``train.bone_weight`` (xyz only).

    Returns:
        The scalar objective and its unweighted terms.
    """
    split = model.generator.split
    kind = train.ground_truth_loss
    chain_scale = None if feature_scale is None else split(feature_scale.view(1, 1, -1))
    chain_scale = None if chain_scale is None else [s.view(-1) for s in chain_scale]
    frame_weights = None
    if train.horizon_weight_power > 0:
        frame_weights = horizon_weights(future.shape[1], train.horizon_weight_power)
        frame_weights = frame_weights.to(future.device)
    gt_chain = chain_ground_truth(
        split(out.chains), split(future), kind, chain_scale, frame_weights
    )
    terms = {
        "gt_chain": gt_chain.sum(),
        "gt_pose": ground_truth(out.future, future, kind, feature_scale, frame_weights),
        "consistency": consistency(observed[:, -1], out.future),
        "kl": kl_divergence(out.mu, out.logvar),
    }
    if train.velocity_weight > 0:
        terms["gt_velocity"] = velocity_ground_truth(
            observed[:, -1], out.future, future, kind, feature_scale, frame_weights
        )
    if teacher_future is not None:
        terms["gt_teacher"] = ground_truth(
            out.future, teacher_future, kind, feature_scale, frame_weights
        )
    if train.bone_weight > 0:
        if positions is None:
            raise ForecasterError("train.bone_weight needs the features as joint positions")
        terms["gt_bone"] = bone_length_error(
            positions(out.future), positions(future), positions.bones
        )
    weights = {
        "gt_bone": train.bone_weight,
        "gt_teacher": train.teacher_weight,
        "gt_velocity": train.velocity_weight,
        "gt_chain": train.gamma,
        "gt_pose": train.eta,
        "consistency": train.mu,
        "kl": train.kl_weight,
        "w_chain": train.alpha,
        "stability": train.beta,
        "w_pose": train.lambda_,
    }
    real = model.critic_sequence(observed, future)
    if len(model.local_critics):
        with torch.no_grad():
            real_scores = model.local_scores(real)
        w_chain = wasserstein(
            real_scores, model.local_scores(model.critic_sequence(observed, out.chains))
        )  # (C,)
        terms.update(w_chain=w_chain.sum(), stability=stability(w_chain))
    if model.global_critic is not None:
        with torch.no_grad():
            real_scores = model.global_scores(real)
        terms["w_pose"] = wasserstein(
            real_scores, model.global_scores(model.critic_sequence(observed, out.future))
        )
    total = sum(weights[name] * value for name, value in terms.items())
    return total, terms
