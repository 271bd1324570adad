"""Model and training configuration: frozen dataclasses, two presets, JSON loading.

A run is fully described by a :class:`ModelConfig` (what the network is) and a
:class:`TrainConfig` (how it is fitted). Both are frozen; a JSON file holds
``{"model": {...}, "train": {...}}`` with any subset of fields, applied on top of a
preset, and an unknown key is an error that names it.

Presets:

* ``paper``: the sizes of AM-GAN's "Implementation Details" (GRU 1024 encoder and
  decoder per chain, aggregation 1024, local critics 3 FC layers of 512, global critic
  3 FC of 1024, Adam 5e-5, batch 16) with WGAN-GP's 5 critic steps per generator step
  (Gulrajani et al. 2017).
* ``realtime``: small enough that one 25-to-25 forecast (generator + aggregation,
  batch 1) runs in a few milliseconds on one CPU core, with a learning rate and one
  critic step per generator step chosen for a ~1 hour CPU training budget.

The paper gives no values for its loss weights (alpha ... eta); both presets share the
defaults below, chosen so the ground-truth terms dominate the gradient (see
``TrainConfig``).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forecaster.config_files import read_json_file, replace_fields
from forecaster.data.proportions import PROPORTION_MODES
from forecaster.errors import ForecasterError

REPRESENTATIONS = ("expmap", "xyz")
LAYOUTS = ("h36m32", "h36m17", "h36m22")
GROUND_TRUTH_LOSSES = ("l1", "l2", "mpjpe", "radians", "l1_radians")
# the ground-truth losses that read a feature scale, and the representation each needs
SCALED_LOSSES = {"mpjpe": "xyz", "radians": "expmap", "l1_radians": "expmap"}
PRESETS = ("realtime", "paper")


@dataclass(frozen=True)
class ModelConfig:
    """The network and the features it reads.

    Attributes:
        representation: ``expmap`` (the 99 exponential-map values) or ``xyz`` (joint
            positions in mm, global rotation and translation removed).
        layout: joint subset for ``xyz`` features (``h36m32``, ``h36m17``, ``h36m22``).
        observed: observed frames at 25 Hz (the paper: 25).
        predicted: predicted frames at 25 Hz (the paper: 25).
        encoder_hidden: GRU hidden size of each chain's VAE encoder.
        decoder_hidden: GRU hidden size of each chain's VAE decoder.
        latent: size of each chain's latent code z.
        agg_hidden: hidden units of the aggregation layer (paper eq. 3).
        local_critic_hidden: units per hidden layer of each local critic.
        global_critic_hidden: units per hidden layer of the global critic.
        critic_layers: fully connected layers per critic, output layer included.
        critic_sees_observed: critics score observed+future frames (a conditional
            critic) rather than the future alone.
        action_conditioning: feed a learned action embedding to each chain decoder.
        n_actions: number of action labels (Human3.6M: 15); index ``n_actions`` or -1
            means "no label".
        action_embedding: size of the action embedding.
        local_critics: ablation switch: one critic per chain (paper eq. 4-5).
        global_critic: ablation switch: a critic over the aggregated pose (eq. 7).
        sub_gans: ablation switch: False = one GAN over the whole pose, i.e. a single
            chain holding every feature.
        input_smoothing_taps: a learned smoothing of the observed frames before anything
            reads them (``smoothing.InputSmoother``): per feature a causal filter of this
            many taps for the frames the encoders read, and two filters of
            ``input_smoothing_start_taps`` taps for the frame and the velocity the
            decoder starts from, all starting as least-squares line fits (value and
            slope at the last frame), mixed in by gates on the window's roughness, so
            clean mocap passes nearly untouched and jittered estimator input is
            smoothed. 0 = off; otherwise at least 2. Meant for training with
            ``train.augment_noise_mm`` (docs/robustness.md).
        input_smoothing_start_taps: the length of the filters for the frame and the
            velocity the decoder starts from (a shorter one lags less on fast motion);
            0 = ``input_smoothing_taps``; otherwise at least 2, and only with
            ``input_smoothing_taps``.
        input_denoiser: a Wiener filter of the whole observed window before anything
            else reads it (``denoising.WindowDenoiser``): the least-squares linear
            estimate of the clean window under i.i.d. jitter, in a separable basis of the
            training windows' covariance (over frames, over features; in mm), with the
            jitter's level estimated per window; clean mocap passes nearly untouched.
            xyz only. Can be added to a trained model with ``train.init_from`` (nothing
            in it is trained; docs/robustness.md).
        input_denoiser_recent_frames: with ``input_denoiser``, the last this many frames
            (what the decoder starts from) are estimated again by the exact Wiener filter
            of windows of that length (the full covariance over their frames and
            features); 0 = off, otherwise in [2, observed].
        input_denoiser_camera_noise: with ``input_denoiser_recent_frames``, the filter
            also models jitter drawn in the camera's frame (an estimator's hip jitter,
            which the root-relative frames carry into every joint): it estimates that
            share per window and the last frames' exact filter holds it (docs/robustness.md).
        input_denoiser_level_inputs: with ``input_denoiser``, the jitter level it reads off
            each window (``log1p(s / 5 mm)``, 0 on mocap) also enters every chain decoder's
            gates and initial state and the linear forecast's blend, through weights that
            start at zero (``denoising.NoiseLevelInputs``), so the network can tell clean
            windows from jittered ones instead of hedging between them. Can be added to a
            trained model with ``train.init_from`` (it then starts as that model).
        linear_forecast_frames: blend the forecast, frame by frame, with the ridge
            regression of the future on the last this many observed frames, fitted on the
            training windows (``linear_forecast.LinearForecast``; the blend's weights are
            learned); 0 = off, otherwise in [1, observed]. Fitted in mm (xyz) or rad
            (expmap). Can be added to a trained model with ``train.init_from``
            (docs/results.md).
        linear_forecast_mix: the network's initial weight in that blend, in (0, 1).
        aggregation_observed_frames: the aggregation layer (eq. 3) also reads this many
            observed frames before the last (as the encoders read them), each as its
            offset from the last one: a direct path from the observed motion to every
            future frame beside the chain decoders' recursion (``network.Aggregation``; not
            in the paper); 0 = off (the paper's eq. 3), otherwise in [1, observed - 1].
            Can be added to a trained model with ``train.init_from`` (its weights on the
            frames start at zero).
        mirror_average: the model's point forecast (latent z at its posterior mean) is the
            mean of two: the forecast of the window and the mirror image of the forecast of
            its left/right mirror image (chains and their controls swapped with it),
            computed in one batch of twice the rows. Inference only (``forecaster.model.
            runtime``: evaluation, serving, the protocol columns of training validation);
            training and the model-space validation error see the network alone; sampled
            forecasts (explicit latent draws) stay single forecasts. Meant for models
            trained with ``train.augment_mirror``; measured in docs/results.md.
        normalize_proportions: before each forecast, bring the window's chains to the
            bone lengths of the skeleton the model was trained on
            (``forecaster.data.proportions``, one factor per chain and window), as the
            service's ``StreamConfig.normalize_proportions`` does for any predictor:
            ``off`` (windows as they are), ``model`` (the forecast has the model's
            proportions) or ``stream`` (the window's factors applied to the forecast
            again). Inference only (``forecaster.model.runtime``), xyz models only;
            mocap (one skeleton) passes unchanged. ``forecaster package-model
            --normalize-proportions`` sets it; measured in docs/robustness.md.
        recurrent_dropout: training only: the share of each GRU's hidden units (every
            chain's encoder and decoder) whose value the next step's gates do not read,
            one mask per window held over all its steps (variational dropout, Gal and
            Ghahramani 2016, "A theoretically grounded application of dropout in recurrent
            neural networks"); the units kept are scaled by 1 / (1 - share), so evaluation
            and the exported model use every unit as they are. 0 = off, else in [0, 1).
        aggregation_dropout: training only: dropout (Srivastava et al. 2014) on the
            aggregation layer's hidden units (eq. 3); 0 = off, else in [0, 1).
        cross_chain_start: each chain decoder's initial hidden state also reads every
            chain's encoder state (``forecaster.model.cross_chain``; zero at
            initialisation; not in the paper).
        cross_chain_frames: each chain decoder's step also reads the frame every chain
            predicted at the step before (the same module; zero at initialisation).
    """

    representation: str = "xyz"
    layout: str = "h36m17"
    observed: int = 25
    predicted: int = 25
    encoder_hidden: int = 64
    decoder_hidden: int = 64
    latent: int = 32
    agg_hidden: int = 256
    local_critic_hidden: int = 128
    global_critic_hidden: int = 256
    critic_layers: int = 3
    critic_sees_observed: bool = True
    action_conditioning: bool = True
    n_actions: int = 15
    action_embedding: int = 8
    local_critics: bool = True
    global_critic: bool = True
    sub_gans: bool = True
    input_smoothing_taps: int = 0
    input_smoothing_start_taps: int = 0
    input_denoiser: bool = False
    input_denoiser_recent_frames: int = 0
    input_denoiser_camera_noise: bool = False
    input_denoiser_level_inputs: bool = False
    linear_forecast_frames: int = 0
    linear_forecast_mix: float = 0.6
    aggregation_observed_frames: int = 0
    mirror_average: bool = False
    normalize_proportions: str = "off"
    recurrent_dropout: float = 0.0
    aggregation_dropout: float = 0.0
    cross_chain_start: bool = False
    cross_chain_frames: bool = False

    def __post_init__(self) -> None:
        _check_choice("model.representation", self.representation, REPRESENTATIONS)
        _check_choice("model.layout", self.layout, LAYOUTS)
        for name in (
            "observed",
            "predicted",
            "encoder_hidden",
            "decoder_hidden",
            "latent",
            "agg_hidden",
            "local_critic_hidden",
            "global_critic_hidden",
            "n_actions",
            "action_embedding",
        ):
            _check_positive(f"model.{name}", getattr(self, name))
        if self.critic_layers < 2:
            raise ForecasterError(f"model.critic_layers must be >= 2, got {self.critic_layers}")
        for name in ("input_smoothing_taps", "input_smoothing_start_taps"):
            taps = getattr(self, name)
            if taps == 1 or not 0 <= taps <= self.observed:
                raise ForecasterError(
                    f"model.{name} must be 0 or in [2, {self.observed}] (model.observed), "
                    f"got {taps}"
                )
        if self.input_smoothing_start_taps and not self.input_smoothing_taps:
            raise ForecasterError(
                "model.input_smoothing_start_taps needs model.input_smoothing_taps > 0"
            )
        recent = self.input_denoiser_recent_frames
        if recent and (not self.input_denoiser or not 2 <= recent <= self.observed):
            raise ForecasterError(
                "model.input_denoiser_recent_frames must be 0 or in "
                f"[2, {self.observed}] (model.observed) with model.input_denoiser, got {recent}"
            )
        if self.input_denoiser_camera_noise and not recent:
            raise ForecasterError(
                "model.input_denoiser_camera_noise needs model.input_denoiser_recent_frames > 0"
            )
        if self.input_denoiser_level_inputs and not self.input_denoiser:
            raise ForecasterError("model.input_denoiser_level_inputs needs model.input_denoiser")
        if not 0 <= self.linear_forecast_frames <= self.observed:
            raise ForecasterError(
                "model.linear_forecast_frames must be in [0, "
                f"{self.observed}] (model.observed), got {self.linear_forecast_frames}"
            )
        frames = self.aggregation_observed_frames
        if not 0 <= frames < self.observed:
            raise ForecasterError(
                "model.aggregation_observed_frames must be in "
                f"[0, {self.observed - 1}] (model.observed - 1), got {frames}"
            )
        if not 0 < self.linear_forecast_mix < 1:
            raise ForecasterError(
                f"model.linear_forecast_mix must be in (0, 1), got {self.linear_forecast_mix}"
            )
        _check_choice("model.normalize_proportions", self.normalize_proportions, PROPORTION_MODES)
        if self.normalize_proportions != "off" and self.representation != "xyz":
            raise ForecasterError(
                "model.normalize_proportions needs model.representation=xyz (bone lengths)"
            )
        if self.input_denoiser and self.representation != "xyz":
            raise ForecasterError(
                "model.input_denoiser needs model.representation=xyz "
                "(jitter in mm is what it removes)"
            )
        for name in ("recurrent_dropout", "aggregation_dropout"):
            share = getattr(self, name)
            if not 0 <= share < 1:
                raise ForecasterError(f"model.{name} must be in [0, 1), got {share}")


@dataclass(frozen=True)
class TrainConfig:
    """How the model is fitted (paper eqs. 4-9 and WGAN-GP).

    The generator minimises
    ``sum_j(alpha L_chain_j + gamma L_gt_j) + beta L_stability
    + lambda_ L_pose + mu L_consistency + eta L_gt + kl_weight KL``.
    A critic's gradient penalty keeps its input gradient norm near 1, so a Wasserstein
    term's gradient is ~sqrt(T*D) times that of an L1 ground-truth mean over the same
    T*D values; alpha and lambda_ of a few 1e-3 keep the adversarial gradient at about
    a tenth of the ground-truth one.

    Attributes:
        alpha: chain Wasserstein loss weight (eq. 6).
        beta: stability loss weight (eq. 5-6).
        gamma: chain ground-truth loss weight (eq. 6).
        lambda_: pose Wasserstein loss weight (eq. 9).
        mu: consistency loss weight (eq. 8-9).
        eta: pose ground-truth loss weight (eq. 9).
        gradient_penalty: WGAN-GP weight (Gulrajani et al. 2017: 10).
        kl_weight: weight of the VAE KL term (summed over latent dims and chains).
        ground_truth_loss: ``l1`` or ``l2`` on normalised features, ``mpjpe`` (xyz
            only): the mean per-joint distance in mm over the mean feature std, the
            metric the evaluation reports, or ``radians`` (expmap only): the mean absolute
            angle difference in radians over the mean feature std, so every radian counts
            alike as in the Euler-angle metric (``losses.ground_truth``), or ``l1_radians``
            (expmap only): the mean of ``l1`` and ``radians``.
        velocity_weight: weight of the ground truth of frame-to-frame motion
            (``losses.velocity_ground_truth``; 0 = off).
        horizon_weight_power: the ground-truth terms weigh future frame t by
            ``t ** -power`` (scaled to mean 1, ``losses.horizon_weights``): 0 = every
            frame alike; larger values favour the near future.
        critic_steps: critic updates per generator update.
        lr: Adam learning rate (generator and critics).
        betas: Adam betas.
        weight_decay: decoupled weight decay of the generator's weights (AdamW,
            Loshchilov and Hutter 2019: each step shrinks every weight by ``lr *
            weight_decay`` of itself; 0 = plain Adam); the critics are not decayed.
        lr_min_ratio: cosine decay of the learning rate to ``lr * lr_min_ratio`` at the
            last step (1.0 = constant).
        grad_clip: generator gradient-norm clip (0 = off).
        batch_size: windows per step and per process.
        steps: generator steps in total; 0 writes the starting model (``init_from``'s
            weights with this run's data statistics, e.g. a new input denoiser's prior),
            validated, as the run's checkpoints.
        seed: seeds initialisation, data order and noise.
        action_dropout: probability of replacing a chain's action label by "no label"
            in training, so the model also works unlabelled.
        validate_every: steps between validations on S11.
        checkpoint_every: steps between writes of ``last.pt``.
        log_every: steps between rows of ``metrics.csv``.
        val_windows: fixed S11 windows scored at each validation.
        protocol_validation: also run the benchmark protocol (srnn8 for expmap,
            dense256 for xyz) at each validation, when ``forecaster.reports.evaluate`` exists.
        num_threads: torch intra-op threads (0 = torch's default).
        init_from: a checkpoint whose model weights start the run ("" = fresh weights);
            the optimisers and the step counter start anew, and the run normalises its
            features with that checkpoint's statistics (its weights' inputs).
        steer_weight: weight of the steering classifier's cross-entropy on controlled
            forecasts (``forecaster.model.steering``; 0 = off).
        steer_classifier: the frozen steering classifier bank (``python -m
            forecaster.model.action_classifier``), or several, comma-separated (their losses are
            averaged); never one that ``evaluate-control`` measures with.
        steer_fraction: fraction of each batch re-generated under a random control.
        steer_keep: weight of the L1 of uncontrolled chains to the real future.
        steer_bone: weight of the bone-length drift (per mm) of controlled forecasts.
        steer_accel: weight of the acceleration hinge (per mm/frame^2) on them.
        steer_speed: weight of the speed hinge (per mm/frame) on them.
        steer_chain_share: fraction of the controlled rows that are chain control (the
            rest is action transfer).
        augment_mirror: probability of mirroring a training window left/right
            (``forecaster.data.augmentation``; xyz positions or expmap angles; 0 = off).
        augment_mirror_unlabelled: mirrored windows train without their action label
            (every chain's label is "no label", as with ``action_dropout``); measured in
            docs/results.md (arm D).
        augment_rotation_deg: training windows are rotated about the vertical axis by an
            angle uniform in +-this many degrees (xyz only; 0 = off).
        augment_speed: training windows are played at a speed uniform in
            ``[1 - augment_speed, 1 + augment_speed]`` (0 = off; the issue's 0.9-1.1x is 0.1).
        augment_noise_mm: Gaussian jitter on the observed frames of training windows, as
            ``forecaster evaluate --input-noise-mm``, its std (mm) uniform in [0, this]
            per window (xyz only; 0 = off).
        augment_noise_rad: the same for expmap runs: Gaussian jitter on every joint-angle
            value of the observed frames (not the root's position and orientation), its std
            (rad) uniform in [0, this] per window, on the share ``augment_perturbed_share``
            of them (expmap only; 0 = off).
        augment_noise_camera_share: the share of jittered windows whose jitter is drawn in
            the camera's frame and then made root-relative, as ``forecaster evaluate
            --noise-frame global`` (``forecaster.data.augmentation.add_noise``); the rest
            are jittered on the root-relative joints (0 = all of them).
        augment_bone_scale: one bone scale per chain and window, uniform in ``[1 - F,
            1 + F]``, on the observed frames, as ``forecaster evaluate --bone-scale``
            (xyz only; 0 = off).
        augment_perturbed_share: the share of training windows that get the noise and
            bone-scale augmentations (the rest stay clean, so the model keeps its accuracy
            on clean mocap; 1.0 = all).
        augment_split_perturbations: each perturbed window gets bone scale and jitter (a
            third of them, at random), bone scale alone (a third) or jitter alone (a third),
            so the model also meets each perturbation without the other, as ``forecaster
            evaluate --bone-scale`` and ``--input-noise-mm`` measure them; false: every
            perturbed window gets both (xyz; needs ``augment_noise_mm`` and
            ``augment_bone_scale``).
        bone_weight: weight of the bone-length error (mm) of the forecast against the
            real future's (``losses.bone_length_error``; xyz only; 0 = off).
        cross_chain_lr_scale: the cross-chain maps (``model.cross_chain_start``,
            ``model.cross_chain_frames``) learn at ``lr`` times this (they start at zero
            beside trained weights when added with ``init_from``); > 0.
        ema_decay: exponential moving average of the generator's weights (0 = off);
            validation scores the average and checkpoints store it as the model's weights
            (``last.pt`` also keeps the raw weights, for resuming).
        train_on_validation: also train on the validation subject (S11), the literature's
            protocol for final benchmark weights (choose the schedule on a run without
            it); validation then scores windows the model has seen.
        odd_frame_sequences: each training recording (50 Hz) also gives its odd frames
            (1, 3, 5, ...) as a second 25 Hz sequence beside the standard even ones, so
            every training window has a twin shifted by 20 ms: twice the windows, all of
            them recorded frames (validation and the protocols keep the even frames).
        teacher: a trained checkpoint of the same data whose forecasts are a second ground
            truth (``forecaster.model.distillation``; "" = none); several, comma-separated:
            the mean of their forecasts is.
        teacher_weight: weight of the ground-truth loss to the teacher's forecast (0 = off).
        teacher_reads_clean: the teacher forecasts from each window as it was before the
            noise and bone-scale augmentations, the student from the perturbed one
            (learning using privileged information); off: both read the same input.
        teacher_mirror_average: the teacher's forecast is the mean of its forecast and the
            mirror image of its forecast of the mirrored window, as ``model.mirror_average``
            serves (a two-member ensemble distilled into one model at no serving cost);
            uncontrolled forecasts only (``teacher_steer_weight``'s target is plain).
        teacher_mirror_unlabelled_only: with ``teacher_mirror_average``, only the windows
            without any action label (the path ``evaluate`` and an uncontrolled stream
            forecast with) get the mirror-averaged target; labelled windows the teacher's
            plain forecast.
        teacher_steer_weight: weight of the ground-truth loss of the steering loss's
            controlled forecasts to the teacher's forecast under the same controls and
            draws (its own codes for the target windows): the control the teacher had is
            kept while the rest of the recipe moves the uncontrolled forecast (0 = off).
    """

    alpha: float = 0.003
    beta: float = 0.001
    gamma: float = 1.0
    lambda_: float = 0.003
    mu: float = 0.01
    eta: float = 1.0
    gradient_penalty: float = 10.0
    kl_weight: float = 1e-4
    ground_truth_loss: str = "l1"
    velocity_weight: float = 0.0
    horizon_weight_power: float = 0.0
    critic_steps: int = 1
    lr: float = 2e-3
    betas: tuple[float, float] = (0.5, 0.9)
    weight_decay: float = 0.0
    lr_min_ratio: float = 0.05
    grad_clip: float = 1.0
    batch_size: int = 64
    steps: int = 20000
    seed: int = 0
    action_dropout: float = 0.2
    validate_every: int = 1000
    checkpoint_every: int = 500
    log_every: int = 100
    val_windows: int = 512
    protocol_validation: bool = True
    num_threads: int = 1
    init_from: str = ""
    steer_weight: float = 0.0
    steer_classifier: str = ""
    steer_fraction: float = 0.5
    steer_keep: float = 1.0
    steer_bone: float = 0.01
    steer_accel: float = 0.0
    steer_speed: float = 0.0
    steer_chain_share: float = 0.5
    augment_mirror: float = 0.0
    augment_mirror_unlabelled: bool = False
    augment_rotation_deg: float = 0.0
    augment_speed: float = 0.0
    augment_noise_mm: float = 0.0
    augment_noise_rad: float = 0.0
    augment_noise_camera_share: float = 0.0
    augment_bone_scale: float = 0.0
    augment_perturbed_share: float = 1.0
    augment_split_perturbations: bool = False
    ema_decay: float = 0.0
    train_on_validation: bool = False
    odd_frame_sequences: bool = False
    bone_weight: float = 0.0
    cross_chain_lr_scale: float = 1.0
    teacher: str = ""
    teacher_weight: float = 0.0
    teacher_reads_clean: bool = False
    teacher_mirror_average: bool = False
    teacher_mirror_unlabelled_only: bool = False
    teacher_steer_weight: float = 0.0

    def __post_init__(self) -> None:
        _check_choice("train.ground_truth_loss", self.ground_truth_loss, GROUND_TRUTH_LOSSES)
        for name in (
            "critic_steps",
            "batch_size",
            "validate_every",
            "checkpoint_every",
            "log_every",
            "val_windows",
        ):
            _check_positive(f"train.{name}", getattr(self, name))
        if not isinstance(self.steps, int) or self.steps < 0:
            raise ForecasterError(f"train.steps must be an integer >= 0, got {self.steps!r}")
        if not self.lr > 0:
            raise ForecasterError(f"train.lr must be > 0, got {self.lr}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ForecasterError(f"train.betas must be two numbers in [0, 1), got {self.betas}")
        if not 0 < self.lr_min_ratio <= 1:
            raise ForecasterError(f"train.lr_min_ratio must be in (0, 1], got {self.lr_min_ratio}")
        if not 0 <= self.action_dropout <= 1:
            raise ForecasterError(
                f"train.action_dropout must be in [0, 1], got {self.action_dropout}"
            )
        if self.num_threads < 0:
            raise ForecasterError(f"train.num_threads must be >= 0, got {self.num_threads}")
        if self.steer_weight < 0:
            raise ForecasterError(f"train.steer_weight must be >= 0, got {self.steer_weight}")
        if self.steer_weight > 0 and not self.steer_classifier:
            raise ForecasterError("train.steer_weight > 0 needs train.steer_classifier (a path)")
        if not 0 <= self.steer_chain_share <= 1:
            raise ForecasterError(
                f"train.steer_chain_share must be in [0, 1], got {self.steer_chain_share}"
            )
        if not 0 < self.augment_perturbed_share <= 1:
            raise ForecasterError(
                "train.augment_perturbed_share must be in (0, 1], "
                f"got {self.augment_perturbed_share}"
            )
        if not 0 <= self.augment_noise_camera_share <= 1:
            raise ForecasterError(
                "train.augment_noise_camera_share must be in [0, 1], "
                f"got {self.augment_noise_camera_share}"
            )
        if not 0 < self.steer_fraction <= 1:
            raise ForecasterError(
                f"train.steer_fraction must be in (0, 1], got {self.steer_fraction}"
            )
        if not self.cross_chain_lr_scale > 0:  # NaN too
            raise ForecasterError(
                f"train.cross_chain_lr_scale must be > 0, got {self.cross_chain_lr_scale}"
            )
        for name in ("augment_mirror", "augment_speed", "augment_bone_scale", "ema_decay"):
            if not 0 <= getattr(self, name) < 1:
                raise ForecasterError(f"train.{name} must be in [0, 1), got {getattr(self, name)}")
        if self.teacher_weight > 0 and not self.teacher:
            raise ForecasterError("train.teacher_weight > 0 needs train.teacher (a checkpoint)")
        if self.teacher and not self.teacher_weight > 0:
            raise ForecasterError("train.teacher needs train.teacher_weight > 0 (its loss weight)")
        if self.teacher_reads_clean and not self.teacher:
            raise ForecasterError("train.teacher_reads_clean needs train.teacher (a checkpoint)")
        if self.teacher_steer_weight and not (self.teacher and self.steer_weight > 0):
            raise ForecasterError(
                "train.teacher_steer_weight needs train.teacher and train.steer_weight > 0 "
                "(it scores the steered forecasts against the teacher's)"
            )
        if self.teacher_mirror_unlabelled_only and not self.teacher_mirror_average:
            raise ForecasterError(
                "train.teacher_mirror_unlabelled_only needs train.teacher_mirror_average"
            )
        if self.teacher_mirror_unlabelled_only and not (
            self.augment_mirror > 0 and self.augment_mirror_unlabelled
        ):
            raise ForecasterError(
                "train.teacher_mirror_unlabelled_only needs train.augment_mirror > 0 and "
                "train.augment_mirror_unlabelled (without them there are hardly any "
                "label-free windows to average)"
            )
        if self.teacher_mirror_average and not self.teacher:
            raise ForecasterError("train.teacher_mirror_average needs train.teacher (a checkpoint)")
        if self.augment_split_perturbations and not (
            self.augment_noise_mm > 0 and self.augment_bone_scale > 0
        ):
            raise ForecasterError(
                "train.augment_split_perturbations needs train.augment_noise_mm > 0 and "
                "train.augment_bone_scale > 0 (it splits the windows between the two)"
            )
        perturbs = self.augment_noise_mm or self.augment_noise_rad or self.augment_bone_scale
        if self.teacher_reads_clean and not perturbs:
            raise ForecasterError(
                "train.teacher_reads_clean needs train.augment_noise_mm, augment_noise_rad or "
                "augment_bone_scale (without them the teacher reads what the model reads)"
            )
        for name in (
            "velocity_weight",
            "bone_weight",
            "horizon_weight_power",
            "weight_decay",
            "teacher_weight",
            "teacher_steer_weight",
            "augment_noise_mm",
            "augment_noise_rad",
            "augment_rotation_deg",
        ):
            if not getattr(self, name) >= 0:  # NaN too
                raise ForecasterError(f"train.{name} must be >= 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class RunConfig:
    """A model and its training: what a run directory's ``config.json`` holds."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def __post_init__(self) -> None:
        """The training options that depend on the representation, checked before any
        data is read."""
        train = self.train
        wanted = SCALED_LOSSES.get(train.ground_truth_loss)
        if wanted and self.model.representation != wanted:
            raise ForecasterError(
                f"train.ground_truth_loss={train.ground_truth_loss} needs the {wanted} "
                "representation"
            )
        if self.model.representation == "expmap":
            positional = [
                name
                for name in ("augment_rotation_deg", "augment_noise_mm", "augment_bone_scale")
                if getattr(train, name)
            ]
            if positional:
                raise ForecasterError(
                    f"train.{', train.'.join(positional)} need the xyz representation "
                    "(augment_mirror and augment_speed work on both; expmap jitter is "
                    "train.augment_noise_rad)"
                )
            if train.bone_weight:
                raise ForecasterError(
                    "train.bone_weight scores the forecast's bone lengths and needs the xyz "
                    "representation (an expmap forecast keeps its bones through forward "
                    "kinematics)"
                )
        elif train.augment_noise_rad:
            raise ForecasterError(
                "train.augment_noise_rad jitters expmap angles (xyz: train.augment_noise_mm)"
            )

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Plain nested dict (JSON- and ``weights_only``-checkpoint-safe)."""
        train = dataclasses.asdict(self.train)
        train["betas"] = list(train["betas"])
        return {"model": dataclasses.asdict(self.model), "train": train}

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: RunConfig | None = None) -> RunConfig:
        """Apply ``{"model": {...}, "train": {...}}`` on top of ``base`` (default fields).

        Raises:
            ForecasterError: an unknown section or key (named), or a bad value.
        """
        return replace_fields(base or cls(), data, "config")


def checkpoint_paths(spec: str) -> list[str]:
    """The paths of a comma-separated checkpoint setting (``train.teacher``,
    ``train.steer_classifier``), blanks dropped."""
    return [p.strip() for p in spec.split(",") if p.strip()]


def preset(name: str) -> RunConfig:
    """The named preset (``realtime`` or ``paper``).

    Raises:
        ForecasterError: an unknown preset name.
    """
    if name == "realtime":
        return RunConfig()
    if name == "paper":
        return RunConfig(
            model=ModelConfig(
                encoder_hidden=1024,
                decoder_hidden=1024,
                agg_hidden=1024,
                local_critic_hidden=512,
                global_critic_hidden=1024,
            ),
            train=TrainConfig(
                lr=5e-5, batch_size=16, critic_steps=5, lr_min_ratio=1.0, grad_clip=0.0
            ),
        )
    raise ForecasterError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")


def load_config(
    path: str | Path, base: RunConfig | None = None, assignments: list[str] | None = None
) -> RunConfig:
    """Read a JSON config file and apply it on top of ``base``, with ``--set``
    ``assignments`` (:func:`apply_overrides`) over the file's values.

    The file and the assignments are merged before the config is made, so the checks
    across fields judge the result: a file that is only valid with its ``--set`` values
    (say ``augment_noise_rad`` with ``--set model.representation=expmap``) is accepted.

    Raises:
        ForecasterError: a missing or malformed file, an unknown key (named), or a
            config that its checks refuse.
    """
    data = read_json_file(path, "config file")
    base = base or RunConfig()
    overrides = override_values(base, assignments or [])
    if isinstance(data, dict):
        for section, values in overrides.items():
            here = data.get(section, {})
            data[section] = {**here, **values} if isinstance(here, dict) else here
    where = f"{path} with the command line's values" if assignments else str(path)
    try:
        return RunConfig.from_dict(data, base)
    except ForecasterError as error:
        raise ForecasterError(f"{where}: {error}") from None


def apply_overrides(config: RunConfig, assignments: list[str]) -> RunConfig:
    """Apply ``--set`` assignments such as ``train.lr=3e-4`` or ``latent=16``.

    A bare key is looked up in both sections and must name exactly one field. Values
    are parsed as JSON where possible (numbers, booleans, lists), else taken as strings.

    Raises:
        ForecasterError: a malformed assignment, an unknown or ambiguous key.
    """
    return RunConfig.from_dict(override_values(config, assignments), config)


def override_values(config: RunConfig, assignments: list[str]) -> dict[str, dict[str, Any]]:
    """``--set`` assignments as ``{"model": {...}, "train": {...}}`` (see
    :func:`apply_overrides`; bare keys are looked up in ``config``'s sections).

    Raises:
        ForecasterError: a malformed assignment, an unknown or ambiguous key.
    """
    data: dict[str, dict[str, Any]] = {"model": {}, "train": {}}
    for assignment in assignments:
        key, sep, raw = assignment.partition("=")
        if not sep or not key:
            raise ForecasterError(f"--set expects key=value, got {assignment!r}")
        section, _, name = key.rpartition(".")
        if not section:
            owners = [
                s
                for s, c in (("model", config.model), ("train", config.train))
                if name in _field_names(c)
            ]
            if len(owners) != 1:
                raise ForecasterError(
                    f"unknown config key {key!r}"
                    if not owners
                    else f"ambiguous config key {key!r}; prefix a section"
                )
            section = owners[0]
        if section not in data:
            raise ForecasterError(f"unknown config section {section!r} in --set {assignment!r}")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        data[section][name] = value
    return data


def _field_names(obj: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(obj)}


def _check_choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ForecasterError(f"{name} must be one of {', '.join(choices)}; got {value!r}")


def _check_positive(name: str, value: int) -> None:
    if not isinstance(value, int) or value < 1:
        raise ForecasterError(f"{name} must be a positive integer, got {value!r}")
