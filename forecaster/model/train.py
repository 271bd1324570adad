"""``forecaster train``: fit AM-GAN on Human3.6M (paper eqs. 4-9 with WGAN-GP).

    forecaster train --out RUN_DIR [--preset realtime|paper] [--config FILE]
                     [--set key=value ...] [--steps N] [--data-dir DIR] [--resume]

Trains on the training subjects (S1, S6, S7, S8, S9) and validates on fixed S11 windows
every ``validate_every`` steps: the error in model space (mm per joint for ``xyz``,
expmap radians for ``expmap``) and, with ``forecaster.reports.evaluate``, the benchmark
protocol (srnn8 for expmap, dense256 for xyz). RUN_DIR receives ``config.json``,
``metrics.csv``, ``curves.png``, ``last.pt`` (every ``checkpoint_every`` steps, with the
optimiser state, for ``--resume``) and ``best.pt`` (lowest validation error).

With ``train.ema_decay`` > 0 an exponential moving average of the generator's weights
(``torch.optim.swa_utils``) is what validation scores and what the checkpoints store as
the model's weights; ``last.pt`` keeps the raw weights too (``training.raw_model``), for
resuming. ``train.augment_*`` augment each batch (``training_data.augment_batch``).

``--resume`` continues RUN_DIR/last.pt with its stored config; ``--steps`` may raise the
total (the cosine learning-rate schedule then stretches to the new total).

Every step's randomness (latent noise, label dropout, gradient-penalty mixing) comes
from a generator seeded by (seed, step, rank), and the windows of step s are fixed by
the seed and s, so a resumed run continues exactly as an uninterrupted one would.

Launched by ``torchrun --nproc-per-node N``, each process trains on its own windows and
gradients are averaged with one all-reduce per optimiser step (gloo on CPU); rank 0
validates and writes. (The all-reduce is done by hand rather than by wrapping the
modules in ``DistributedDataParallel``: a WGAN-GP step runs several forwards and a
double backward per optimiser step, which DDP's reducer does not support.)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn
from tqdm import tqdm

from forecaster.arguments import at_least, command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.model import losses
from forecaster.model.checkpoint import read_checkpoint, save_checkpoint
from forecaster.model.config import PRESETS, RunConfig, apply_overrides, load_config, preset
from forecaster.model.distillation import Teacher
from forecaster.model.joint_positions import JointPositions
from forecaster.model.network import AMGAN, GeneratorOutput
from forecaster.model.run_log import RunLog
from forecaster.model.steering import STEER_TERMS, Steering
from forecaster.model.training_data import (
    TrainingData,
    augment_batch,
    augments,
    feature_scale,
    load_data,
)
from forecaster.model.validation import validation_error


class Trainer:
    """The model, its optimisers and the step counter of one training run.

    Args:
        config: the run configuration.
        data: windows and normaliser.
        rank: this process's rank (0 without distributed training).
        world: number of processes.
    """

    def __init__(self, config: RunConfig, data: TrainingData, rank: int = 0, world: int = 1):
        self.config, self.data, self.rank, self.world = config, data, rank, world
        torch.manual_seed(config.train.seed)
        self.model = AMGAN(config.model, data.normalizer.n_used, data.chain_dims)
        self.model.generator.set_velocity_scale(torch.from_numpy(data.velocity_std))
        if data.window_prior is not None:
            std = data.normalizer.std[data.normalizer.used]
            self.model.generator.set_window_prior(data.window_prior, std)
        if data.linear_fit is not None:
            std = data.normalizer.std[data.normalizer.used]
            self.model.generator.set_linear_forecast(data.linear_fit, std)
        train = config.train
        if train.init_from:
            _load_initial_weights(self.model, train.init_from)
        self.steering = Steering(config, data, self.model) if train.steer_weight > 0 else None
        self.teacher = Teacher(config, data) if train.teacher_weight > 0 else None
        self.generator_optimizer = torch.optim.AdamW(
            _generator_groups(self.model, train.cross_chain_lr_scale),
            lr=train.lr,
            betas=train.betas,
            weight_decay=train.weight_decay,
        )
        self.critic_params = self.model.critic_parameters()
        self.critic_optimizer = (
            torch.optim.Adam(self.critic_params, lr=train.lr, betas=train.betas)
            if self.critic_params
            else None
        )
        self.step = 0
        self.best = math.inf
        self.wall_s = 0.0
        if world > 1:
            for tensor in self.model.state_dict().values():
                dist.broadcast(tensor, src=0)
        self.ema = (
            AveragedModel(
                self.model.generator,
                multi_avg_fn=_ema_update(train.ema_decay),
                use_buffers=True,
            )
            if train.ema_decay > 0
            else None
        )
        self._augment = augments(train)
        self.feature_scale = feature_scale(config, data)
        self.positions = (
            JointPositions(data.normalizer, config.model.layout) if train.bone_weight > 0 else None
        )

    def weights(self) -> dict[str, torch.Tensor]:
        """The model's weights as checkpoints store them: the generator's moving average
        in place of its raw weights when ``ema_decay`` > 0."""
        state = self.model.state_dict()
        if self.ema is not None:
            for name, tensor in self.ema.module.state_dict().items():
                state[f"generator.{name}"] = tensor
        return state

    # -- state -------------------------------------------------------------------------

    def training_state(self) -> dict:
        """What ``last.pt`` needs beyond the weights to resume."""
        state = {
            "generator_optimizer": self.generator_optimizer.state_dict(),
            "torch_rng": torch.get_rng_state(),
            "best": self.best,
            "wall_s": self.wall_s,
        }
        if self.critic_optimizer is not None:
            state["critic_optimizer"] = self.critic_optimizer.state_dict()
        if self.ema is not None:
            state["raw_model"] = self.model.state_dict()
            state["ema_averaged"] = int(self.ema.n_averaged)
        return state

    def resume(self, path: Path) -> None:
        """Restore weights, optimisers, RNG and counters from ``path``."""
        payload = read_checkpoint(path)
        if "training" not in payload:
            raise ForecasterError(f"{path}: holds no training state (written by best.pt?)")
        state = payload["training"]
        self.model.load_state_dict(state.get("raw_model", payload["model"]))
        if self.ema is not None:
            self.ema.module.load_state_dict(_generator_part(payload["model"]))
            self.ema.n_averaged.fill_(state.get("ema_averaged", 1))
        self.generator_optimizer.load_state_dict(state["generator_optimizer"])
        if self.critic_optimizer is not None:
            self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        torch.set_rng_state(state["torch_rng"])
        self.step, self.best, self.wall_s = payload["step"], state["best"], state["wall_s"]

    def save(self, path: Path, with_training: bool) -> None:
        """Write a checkpoint (rank 0 only calls this)."""
        save_checkpoint(
            path,
            self.model,
            self.config,
            self.step,
            self.data.normalizer.to_dict(),
            self.training_state() if with_training else None,
            weights=self.weights(),
        )

    # -- one step ----------------------------------------------------------------------

    def learning_rate(self, step: int) -> float:
        """Cosine decay from ``lr`` to ``lr * lr_min_ratio`` over ``steps``."""
        train = self.config.train
        progress = min(step / train.steps, 1.0) if train.steps else 1.0
        ratio = train.lr_min_ratio + (1 - train.lr_min_ratio) * 0.5 * (
            1 + math.cos(math.pi * progress)
        )
        return train.lr * ratio

    def _batches(self, rng: torch.Generator) -> list[tuple[torch.Tensor, ...]]:
        """This step's (observed, future, per-chain actions, labels, clean observed)
        batches, one per critic update (the per-chain actions with label dropout, the
        labels without; the observed frames before the noise and bone-scale augmentations)."""
        train = self.config.train
        count = train.critic_steps if self.critic_optimizer is not None else 1
        dataset = self.data.train
        batches = []
        for j in range(count):
            start = ((self.step * count + j) * self.world + self.rank) * train.batch_size
            items = [dataset[(start + i) % len(dataset)] for i in range(train.batch_size)]
            observed, future, action = (torch.stack(column) for column in zip(*items, strict=True))
            mirrored = torch.zeros(len(items), dtype=torch.bool)
            clean = observed
            if self._augment:
                seed = np.random.SeedSequence([train.seed, self.step, self.rank, j])
                observed, future, mirrored, clean = augment_batch(
                    observed, future, self.config, self.data.normalizer, np.random.default_rng(seed)
                )
            n_chains = len(self.model.chain_names)
            actions = action[:, None].repeat(1, n_chains)  # (B, C)
            drop = torch.rand(actions.shape, generator=rng) < train.action_dropout
            if train.augment_mirror_unlabelled:
                drop |= mirrored[:, None]
            batches.append((observed, future, actions.masked_fill(drop, -1), action, clean))
        return batches

    def _noise(self, observed: torch.Tensor, rng: torch.Generator) -> torch.Tensor:
        shape = (observed.shape[0], len(self.model.chain_names), self.config.model.latent)
        return torch.randn(shape, generator=rng)

    def train_step(self) -> dict[str, float]:
        """One generator update (after ``critic_steps`` critic updates); returns the losses."""
        seed = np.random.SeedSequence([self.config.train.seed, self.step, self.rank])
        rng = torch.Generator().manual_seed(int(seed.generate_state(1)[0]))
        for group in self.generator_optimizer.param_groups + (
            self.critic_optimizer.param_groups if self.critic_optimizer else []
        ):
            group["lr"] = self.learning_rate(self.step) * group.get("lr_scale", 1.0)
        batches = self._batches(rng)
        logs: dict[str, float] = {}
        for observed, future, actions, _, _ in batches[:-1]:
            with torch.no_grad():
                fake = self.model.generator.generate(observed, actions, self._noise(observed, rng))
            logs = self._critic_update(observed, future, fake, rng)
        observed, future, actions, labels, clean = batches[-1]
        out = self.model.generator.generate(observed, actions, self._noise(observed, rng))
        if self.critic_optimizer is not None:
            logs = self._critic_update(observed, future, _detached(out), rng)
        train = self.config.train
        seen = clean if train.teacher_reads_clean else observed
        steer = None
        if self.steering is not None:
            controlled = None
            if train.teacher_steer_weight > 0:

                def controlled(rows, noise, targets, blend, donor):
                    return self.teacher.controlled(
                        seen, actions[:rows], noise, targets, blend, donor
                    )

            steer = self.steering.loss(
                self.model, observed, future, actions, labels, out.mu, rng, controlled,
                self.feature_scale,
            )  # fmt: skip
        teacher = None
        if self.teacher is not None:
            teacher = self.teacher.forecast(seen, actions)
        logs.update(self._generator_update(observed, future, out, steer, teacher))
        if self.ema is not None:
            self.ema.update_parameters(self.model.generator)
        self.step += 1
        return logs

    def _critic_update(self, observed, future, fake, rng) -> dict[str, float]:
        """One critic step on a detached generator output."""
        mix = torch.rand(observed.shape[0], generator=rng)
        total, logs = losses.critic_objective(
            self.model, observed, future, fake, mix, self.config.train.gradient_penalty
        )
        self.critic_optimizer.zero_grad(set_to_none=True)
        total.backward()
        self._average_gradients(self.critic_params)
        self.critic_optimizer.step()
        return logs

    def _generator_update(
        self, observed, future, out, steer=None, teacher=None
    ) -> dict[str, float]:
        """One generator step (the critics are frozen for it), plus the steering loss and
        the teacher's term (``teacher``: its forecast)."""
        for p in self.critic_params:
            p.requires_grad_(False)
        try:
            total, terms = losses.generator_objective(
                self.model,
                observed,
                future,
                out,
                self.config.train,
                self.feature_scale,
                teacher,
                self.positions,
            )
        finally:
            for p in self.critic_params:
                p.requires_grad_(True)
        if steer is not None:
            total = total + steer[0]
            terms.update(steer[1])
        self.generator_optimizer.zero_grad(set_to_none=True)
        total.backward()
        params = list(self.model.generator.parameters())
        self._average_gradients(params)
        if self.config.train.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, self.config.train.grad_clip)
        self.generator_optimizer.step()
        return {"loss": total.item(), **{name: value.item() for name, value in terms.items()}}

    def _average_gradients(self, params: list[torch.nn.Parameter]) -> None:
        """Mean of the gradients over processes: one all-reduce of a flat buffer."""
        if self.world == 1:
            return
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads])
        dist.all_reduce(flat)
        flat /= self.world
        offset = 0
        for p, g in zip(params, grads, strict=True):
            p.grad = flat[offset : offset + g.numel()].view_as(p).clone()
            offset += g.numel()

    # -- validation --------------------------------------------------------------------

    def validate(self) -> dict[str, float]:
        """Validation metrics on the fixed S11 windows (and the benchmark protocol)."""
        generator = self.model.generator if self.ema is None else self.ema.module
        self.model.eval()
        generator.eval()
        try:
            return validation_error(generator, self.config, self.data)
        finally:
            self.model.train()


def _ema_update(decay: float) -> Callable[..., None]:
    """The generator's EMA step: floating tensors averaged, integer buffers (the chains'
    feature orders) copied; torch's EMA rounds those through floats and truncates them,
    which at some decays (0.9, 0.95) moves indices by one."""
    average = get_ema_multi_avg_fn(decay)

    def update(ema: list[torch.Tensor], current: list[torch.Tensor], count: torch.Tensor) -> None:
        if ema[0].is_floating_point():  # AveragedModel groups the tensors by dtype
            average(ema, current, count)
        else:
            for kept, value in zip(ema, current, strict=True):
                kept.copy_(value)

    return update


def _generator_groups(model: AMGAN, cross_chain_lr_scale: float) -> list[dict]:
    """The generator's optimiser groups: the cross-chain maps (``model.cross_chain_*``)
    apart, at ``lr`` times ``train.cross_chain_lr_scale`` (``lr_scale``)."""
    generator = model.generator
    cross = [
        parameter
        for layer in (generator.cross_chain_start, generator.cross_chain_frames)
        if layer is not None
        for parameter in layer.parameters()
    ]
    kept = {id(parameter) for parameter in cross}
    rest = [parameter for parameter in generator.parameters() if id(parameter) not in kept]
    groups: list[dict] = [{"params": rest}]
    if cross:
        groups.append({"params": cross, "lr_scale": cross_chain_lr_scale})
    return groups


def _generator_part(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The generator's entries of an AMGAN state dict, without the ``generator.`` prefix."""
    prefix = "generator."
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


def _detached(out: GeneratorOutput) -> GeneratorOutput:
    """A generator output cut from the generator's graph (what the critics train on)."""
    return GeneratorOutput(*(tensor.detach() for tensor in out))


def loss_names(config: RunConfig) -> list[str]:
    """The training losses a run logs, in column order."""
    names = ["loss", "gt_chain", "gt_pose", "consistency", "kl"]
    if config.train.velocity_weight > 0:
        names.append("gt_velocity")
    if config.train.teacher_weight > 0:
        names.append("gt_teacher")
    if config.train.bone_weight > 0:
        names.append("gt_bone")
    if config.model.local_critics:
        names += ["w_chain", "stability", "critic_w_chain", "gp_local"]
    if config.model.global_critic:
        names += ["w_pose", "critic_w_pose", "gp_global"]
    if config.train.steer_weight > 0:
        names += list(STEER_TERMS)
    if config.train.teacher_steer_weight > 0:
        names.append("steer_teacher")
    return names


def fit(
    config: RunConfig,
    data: TrainingData,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
) -> Trainer:
    """Train to ``config.train.steps`` steps, writing the run directory (rank 0).

    Uses the default process group when one is initialised (torchrun), else one process.

    Args:
        config: the run configuration.
        data: windows and normaliser (see ``forecaster.model.training_data``).
        out_dir: the run directory.
        resume: continue from ``out_dir/last.pt``.
        progress: show a progress bar on rank 0.

    Returns:
        The trainer after the last step.
    """
    out_dir = Path(out_dir)
    distributed = dist.is_available() and dist.is_initialized()
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    if config.train.num_threads:
        torch.set_num_threads(config.train.num_threads)
    trainer = Trainer(config, data, rank, world)
    if resume:
        trainer.resume(out_dir / "last.pt")
    log = RunLog(
        out_dir,
        config,
        loss_names(config),
        enabled=rank == 0,
        resume_step=trainer.step if resume else None,
    )
    train = config.train
    bar = tqdm(
        total=train.steps,
        initial=trainer.step,
        disable=not progress or rank != 0,
        dynamic_ncols=True,
        mininterval=1.0,
        desc="train",
    )
    if rank == 0 and log.columns is None:  # a new run: its step-0 row is zero-velocity
        first = trainer.validate()
        log.validation(trainer.step, trainer.wall_s, first, bar)
        if train.steps == 0:  # nothing to train: the starting model is the run's
            trainer.best = first["val_err_mean"]
            trainer.save(out_dir / "best.pt", with_training=False)
            trainer.save(out_dir / "last.pt", with_training=True)
    log.start(trainer.step, trainer.wall_s)
    started = time.perf_counter() - trainer.wall_s
    while trainer.step < train.steps:
        logs = trainer.train_step()
        trainer.wall_s = time.perf_counter() - started
        step = trainer.step
        bar.update(1)
        log.add(logs)
        validating = rank == 0 and (step % train.validate_every == 0 or step == train.steps)
        if step % train.log_every == 0 or step == train.steps:
            lr = trainer.learning_rate(step)
            bar.set_postfix(log.flush_train(step, trainer.wall_s, lr, hold=validating))
        if validating:
            metrics = trainer.validate()
            log.validation(step, trainer.wall_s, metrics, bar)
            if metrics["val_err_mean"] < trainer.best:
                trainer.best = metrics["val_err_mean"]
                trainer.save(out_dir / "best.pt", with_training=False)
        if rank == 0 and (step % train.checkpoint_every == 0 or step == train.steps):
            trainer.save(out_dir / "last.pt", with_training=True)
    bar.close()
    log.plot()
    return trainer


# a 5000-step realtime run of the default's lineage (runs/steer3): 20.4 min on one core of
# the 2-core machine, two runs side by side
REALTIME_STEPS_PER_S = 4.0


def build_parser() -> argparse.ArgumentParser:
    parser = command_parser("forecaster train", __doc__.splitlines()[0])
    parser.add_argument("--out", required=True, type=Path, help="run directory")
    parser.add_argument("--preset", choices=PRESETS, help="base config (default: realtime)")
    parser.add_argument("--config", type=Path, help="JSON {'model': {...}, 'train': {...}}")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one field, e.g. train.lr=3e-4 (repeatable)",
    )
    steps = preset("realtime").train.steps
    minutes = steps / REALTIME_STEPS_PER_S / 60
    parser.add_argument(
        "--steps",
        type=at_least(0),
        help=f"total generator steps (train.steps; default: the preset's, {steps}); the "
        f"realtime preset trains at about {REALTIME_STEPS_PER_S:g} steps/s on one CPU core, "
        f"so {steps} steps take about {minutes:.0f} min; 0 writes the starting model "
        "(train.init_from's weights with this run's data statistics, such as a new "
        "model.input_denoiser prior) as a validated checkpoint",
    )
    parser.add_argument(
        "--data-dir",
        type=Path,
        help="Human3.6M folder (default: $FORECASTER_DATA_DIR, else ../shared/data/h3.6m)",
    )
    parser.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def resolve_config(args: argparse.Namespace) -> RunConfig:
    """The run's config: preset, then --config, then --set, then --steps.

    With ``--resume`` the stored config is used; options that would change it (other
    than a larger ``--steps``) are an error naming the differing keys.
    """
    config = preset(args.preset or "realtime")
    assignments = list(args.set or [])
    if args.steps is not None:
        assignments.append(f"train.steps={args.steps}")
    if args.config is not None:
        config = load_config(args.config, config, assignments)
    else:
        config = apply_overrides(config, assignments)
    if not args.resume:
        return config
    stored = RunConfig.from_dict(read_checkpoint(args.out / "last.pt")["config"])
    asked = [args.config is not None, bool(args.set), args.preset is not None]
    if any(asked):
        stored_dict, new_dict = stored.to_dict(), config.to_dict()
        differ = [
            f"{s}.{k}"
            for s in new_dict
            for k in new_dict[s]
            if new_dict[s][k] != stored_dict[s][k] and f"{s}.{k}" != "train.steps"
        ]
        if differ:
            raise ForecasterError(
                f"--resume continues {args.out / 'last.pt'} with its stored config; these "
                f"options differ from it: {', '.join(differ)}"
            )
    if args.steps is not None:
        stored = RunConfig(stored.model, dataclasses.replace(stored.train, steps=args.steps))
    return stored


# layers that init_from's checkpoint may lack (they keep their initialisation or, for the
# denoiser and the linear forecast, what this run's training data gives them)
ADDABLE_LAYERS = (
    "generator.cross_chain_start.",
    "generator.cross_chain_frames.",
    "generator.input_smoother.",
    "generator.input_denoiser.",
    "generator.linear_forecast.",
    "generator.noise_level.",
)


AGGREGATION_INPUT = "generator.aggregation.hidden.weight"


def _widen_aggregation(state: dict[str, torch.Tensor], model: AMGAN) -> None:
    """A checkpoint whose aggregation reads no observed frames, for a model whose
    aggregation reads some (``model.aggregation_observed_frames``): its first layer gets
    zero weights on those frames' columns (they come last, ``network.Aggregation``), so
    the starting model forecasts as the checkpoint did. Any other shape difference is left
    for the caller to refuse."""
    aggregation = model.generator.aggregation
    theirs, wanted = state.get(AGGREGATION_INPUT), aggregation.hidden.weight
    added = aggregation.observed_frames * model.generator.inverse_order.numel()
    if theirs is None or not added or theirs.shape != (wanted.shape[0], wanted.shape[1] - added):
        return
    state[AGGREGATION_INPUT] = torch.cat([theirs, theirs.new_zeros(theirs.shape[0], added)], 1)


def _load_initial_weights(model: AMGAN, path: str) -> None:
    """Start from ``train.init_from``'s weights; a layer that can be added to a trained
    model (``model.input_smoothing_taps``, ``model.input_denoiser``,
    ``model.input_denoiser_level_inputs``, ``model.linear_forecast_frames``,
    ``model.cross_chain_start``, ``model.cross_chain_frames``) and that
    the checkpoint lacks, wholly or in part, keeps its initialisation (the denoiser: its
    prior from this run's training data); an aggregation that reads observed frames
    (``model.aggregation_observed_frames``) where the checkpoint's read none starts with
    zero weights on them.

    Raises:
        ForecasterError: naming the file, when its weights do not fit this model otherwise.
    """
    state = dict(read_checkpoint(path)["model"])
    own = model.state_dict()
    _widen_aggregation(state, model)
    missing = [key for key in own if key not in state and not key.startswith(ADDABLE_LAYERS)]
    foreign = missing + [
        key for key, value in state.items() if key not in own or value.shape != own[key].shape
    ]
    if foreign:
        raise ForecasterError(
            f"{path}: train.init_from does not fit this model: {len(foreign)} mismatched "
            f"weights, e.g. {foreign[0]} (same model.* settings needed)"
        )
    # a layer the checkpoint holds only in part (say a denoiser without the camera-frame
    # model) comes whole from this run, so its statistics stay one fit
    partial = tuple(
        prefix
        for prefix in ADDABLE_LAYERS
        if any(key.startswith(prefix) and key not in state for key in own)
    )
    model.load_state_dict(
        {key: value for key, value in state.items() if not key.startswith(partial)},
        strict=False,
    )


def _run(args: argparse.Namespace) -> int:
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed:
        dist.init_process_group("gloo")
    try:
        config = resolve_config(args)
        if not args.resume and (args.out / "last.pt").exists():
            raise ForecasterError(
                f"{args.out} already holds a run (last.pt); pass --resume or choose another --out"
            )
        if not distributed or dist.get_rank() == 0:
            args.out.mkdir(parents=True, exist_ok=True)
        data = load_data(config, args.data_dir)
        trainer = fit(config, data, args.out, resume=args.resume, progress=not args.no_progress)
        if trainer.rank == 0:
            print(
                f"done: {trainer.step} steps, best val_err_mean {trainer.best:.4f}; "
                f"checkpoints in {args.out}"
            )
    finally:
        if distributed:
            dist.destroy_process_group()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``forecaster train``: see the module docstring."""
    args = build_parser().parse_args(argv)
    return run_guarded("forecaster train", lambda: _run(args))


if __name__ == "__main__":
    raise SystemExit(main())
