"""A training signal that makes control steer (the control API: ``forecaster.control.forecast``).

A generator trained only to continue the observed motion learns to ignore its decoder
context: the previous frames already predict the next one, so swapping the context for
a target action's (AM-GAN's "Action transfer" and "Fine-grained pose control") changes
little. Here a part of every batch is forecast again under a random control, drawn the
way ``forecaster.control.forecast`` builds them:

* transfer: every chain ramps to the target action over ``PAPER_TRANSITION`` frames;
* chain control: one random chain takes the target action from the first frame, the
  others stay uncontrolled.

The target code z2 of each row is the posterior mean of another window of the batch,
and the target action is that window's label: the paper's z2 "from motion of the target
action". (At inference the latent bank's per-action mean of such codes stands in.) The
controlled forecast is scored, in mm, by:

* ``steer_action``: cross-entropy of a frozen *steering* classifier
  (``forecaster.model.action_classifier``, trained on the training subjects) on the frames after the
  transition (whole-body view) or on the controlled chain's joints (that chain's view).
  It is trained with another seed and width than the classifiers ``evaluate-control``
  measures with, which never enter training, so success cannot be earned by fooling
  a measuring classifier in particular. Several banks (``train.steer_classifier`` as a
  comma-separated list, e.g. a CNN and a GRU) each score it and their cross-entropies are
  averaged: a forecast must show the action to every family, not one family's taste;
* ``steer_keep``: L1 of the uncontrolled chains to the real future (they keep following
  the observed motion), in normalised units like the ground-truth loss;
* ``steer_bone``: bone-length drift from the last observed frame (mm);
* ``steer_consistency``: eq. 8 on the controlled forecast (no jump at the junction);
* ``steer_accel``: joint accelerations (mm/frame^2, the junction with the last two
  observed frames included) above the 99th percentile of real training motion, a hinge:
  a transfer may be quick, not quicker than real people move;
* ``steer_speed``: the same hinge on joint speeds (mm/frame, the junction with the last
  observed frame included) above their 99th percentile in real training motion, the
  ceiling ``evaluate-control``'s ``max_speed_ratio`` measures transitions against.

Only ``xyz`` models of the classifier's layout can be steered.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F

from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError
from forecaster.model import losses
from forecaster.model.action_classifier import VIEWS, ClassifierBank, view_joints
from forecaster.model.config import RunConfig, checkpoint_paths
from forecaster.model.control_inputs import PAPER_TRANSITION, transition_ramp
from forecaster.model.joint_positions import JointPositions
from forecaster.model.network import AMGAN
from forecaster.model.training_data import TrainingData

STEER_TERMS = (
    "steer_action",
    "steer_keep",
    "steer_bone",
    "steer_consistency",
    "steer_accel",
    "steer_speed",
    "steer_hit",
)
# (n, noise, targets, blend, donor) -> (n, T_fut, D) a teacher's forecast under those controls
ControlledTarget = Callable[
    [int, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor
]
HINGE_WINDOWS = 2048  # training windows whose speeds and accelerations set the hinges
HINGE_PERCENTILE = 99.0


class Steering:
    """The steering losses of one run (see the module docstring).

    Args:
        config: the run configuration (``train.steer_*``).
        data: the run's training data (normaliser, and real motion for the threshold).
        model: the network being trained (for its chains).

    Raises:
        ForecasterError: a model that is not ``xyz`` on the classifier's layout, a model
            without the five named chains, or a classifier that cannot be loaded.
    """

    def __init__(self, config: RunConfig, data: TrainingData, model: AMGAN) -> None:
        self.train = config.train
        paths = checkpoint_paths(config.train.steer_classifier)
        if not paths:
            raise ForecasterError(
                f"train.steer_classifier {config.train.steer_classifier!r} names no classifier"
            )
        self.banks = [ClassifierBank.load(p) for p in paths]
        layout = config.model.layout
        for path, bank in zip(paths, self.banks, strict=True):
            if config.model.representation != "xyz" or layout != bank.cfg.layout:
                raise ForecasterError(
                    f"steering needs an xyz model on the classifier's layout "
                    f"{bank.cfg.layout!r}; this run is {config.model.representation} "
                    f"{layout!r}"
                )
            bank.require_views(VIEWS, f"steering classifier {path}")
            for classifier in bank.models.values():  # loaded in eval mode; frozen here
                classifier.requires_grad_(False)
        if tuple(model.chain_names) != CHAIN_NAMES:
            raise ForecasterError(
                f"steering needs the chains {', '.join(CHAIN_NAMES)}; this model has "
                f"{', '.join(model.chain_names)} (model.sub_gans=false?)"
            )
        self.views = {view: torch.tensor(view_joints(view, layout)) for view in VIEWS}
        self.positions = JointPositions(data.normalizer, layout)
        self.horizon = config.model.predicted
        self.chain_masks = []  # per chain: (D,) True where the feature belongs to the chain
        for name in CHAIN_NAMES:
            mask = torch.zeros(model.n_features, dtype=torch.bool)
            mask[model.chain_dims[name]] = True
            self.chain_masks.append(mask)
        count = min(HINGE_WINDOWS, len(data.train))
        real = torch.stack([data.train[i][0] for i in range(count)])  # (N, T_obs, D)
        real_mm = self.positions(real)
        self.accel_limit = float(torch.quantile(_accel(real_mm).flatten(), HINGE_PERCENTILE / 100))
        self.speed_limit = float(torch.quantile(_speed(real_mm).flatten(), HINGE_PERCENTILE / 100))

    def controls(
        self, rows: int, labels: torch.Tensor, rng: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Random controls for ``rows`` rows: the first transfer, the last ``steer_chain_share``
        of them chain control.

        Args:
            rows: n, rows to steer.
            labels: (B,) true action labels of the batch (B >= n).

        Returns:
            ``donor`` (n,) batch row whose code and label are the target, ``chain`` (n,)
            controlled chain (-1 = every chain, transfer), ``targets`` (n, C) target action
            per chain (-1 = none) and ``blend`` (n, C, T_fut).
        """
        donor = torch.randint(0, labels.shape[0], (rows,), generator=rng)
        n_chains = len(CHAIN_NAMES)
        chain = torch.randint(0, n_chains, (rows,), generator=rng)
        chain[: round(rows * (1 - self.train.steer_chain_share))] = -1
        ramp = torch.from_numpy(transition_ramp(PAPER_TRANSITION, self.horizon))
        everyone = chain[:, None] < 0  # (n, 1)
        picked = torch.arange(n_chains)[None] == chain[:, None]  # (n, C)
        blend = torch.where(everyone[..., None], ramp, picked[..., None].float())
        blend = blend.expand(rows, n_chains, self.horizon).contiguous()
        targets = torch.where(everyone | picked, labels[donor][:, None], -1)
        return donor, chain, targets, blend

    def loss(
        self,
        model: AMGAN,
        observed: torch.Tensor,
        future: torch.Tensor,
        actions: torch.Tensor,
        labels: torch.Tensor,
        codes: torch.Tensor,
        rng: torch.Generator,
        teacher: ControlledTarget | None = None,
        feature_scale: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The weighted steering loss and its unweighted terms.

        Args:
            model: the network being trained.
            observed: (B, T_obs, D) observed frames (normalised).
            future: (B, T_fut, D) their real futures.
            actions: (B, C) the generator's per-chain source labels (-1 = none).
            labels: (B,) true action labels.
            codes: (B, C, L) posterior means of the batch (the donors' target codes).
            rng: this step's generator.
            teacher: the teacher's forecast under the same controls
                (``train.teacher_steer_weight``; ``Teacher.controlled``), or None.
            feature_scale: for an ``mpjpe`` ground-truth loss to the teacher's forecast.
        """
        train = self.train
        rows = max(2, round(train.steer_fraction * observed.shape[0]))
        donor, chain, targets, blend = self.controls(rows, labels, rng)
        noise = torch.randn((rows, *codes.shape[1:]), generator=rng)
        out = model.generator.generate(
            observed[:rows], actions[:rows], noise, targets, blend, codes[donor]
        )
        mm = self.positions(out.future)  # (n, T, J, 3)
        target = labels[donor]
        transfer = chain < 0
        logits, wanted = [], []
        if transfer.any():
            logits.append(self._logits("body", mm[transfer][:, PAPER_TRANSITION:]))
            wanted.append(target[transfer])
        for j, name in enumerate(CHAIN_NAMES):
            rows_j = chain == j
            if rows_j.any():
                logits.append(self._logits(name, mm[rows_j]))
                wanted.append(target[rows_j])
        logit = [torch.cat([rows_[b] for rows_ in logits]) for b in range(len(self.banks))]
        want = torch.cat(wanted)
        keep = torch.zeros(rows, out.future.shape[-1], dtype=torch.bool)  # (n, D) uncontrolled
        for j, mask in enumerate(self.chain_masks):
            keep[chain == j] = ~mask
        error = (out.future - future[:rows]).abs() * keep[:, None]
        last = self.positions(observed[:rows, -2:])  # (n, 2, J, 3)
        accel = _accel(torch.cat([last, mm], dim=1))  # (n, T_fut, J)
        speed = _speed(torch.cat([last[:, -1:], mm], dim=1))  # (n, T_fut, J)
        terms = {
            "steer_action": torch.stack([F.cross_entropy(x, want) for x in logit]).mean(),
            "steer_keep": error.sum() / (keep.sum() * out.future.shape[1]).clamp_min(1),
            "steer_bone": losses.bone_length_error(mm, last[:, -1:], self.positions.bones),
            "steer_consistency": losses.consistency(observed[:rows, -1], out.future),
            "steer_accel": (accel - self.accel_limit).clamp_min(0).mean(),
            "steer_speed": (speed - self.speed_limit).clamp_min(0).mean(),
        }
        total = (
            train.steer_weight * terms["steer_action"]
            + train.steer_keep * terms["steer_keep"]
            + train.steer_bone * terms["steer_bone"]
            + train.mu * terms["steer_consistency"]
            + train.steer_accel * terms["steer_accel"]
            + train.steer_speed * terms["steer_speed"]
        )
        if teacher is not None:
            wanted_future = teacher(rows, noise, targets, blend, donor)
            terms["steer_teacher"] = losses.ground_truth(
                out.future, wanted_future, train.ground_truth_loss, feature_scale
            )
            total = total + train.teacher_steer_weight * terms["steer_teacher"]
        hits = [(x.argmax(-1) == want).float().mean() for x in logit]
        terms["steer_hit"] = torch.stack(hits).mean().detach()
        return total, terms

    def _logits(self, view: str, mm: torch.Tensor) -> list[torch.Tensor]:
        """Each bank's logits for one view."""
        joints = mm.index_select(2, self.views[view])
        return [bank.models[view](joints) for bank in self.banks]


def _speed(mm: torch.Tensor) -> torch.Tensor:
    """(n, T, J, 3) -> (n, T - 1, J) norms of the first differences (mm / frame)."""
    return (mm[:, 1:] - mm[:, :-1]).norm(dim=-1)


def _accel(mm: torch.Tensor) -> torch.Tensor:
    """(n, T, J, 3) -> (n, T - 2, J) norms of the second differences (mm / frame^2)."""
    return (mm[:, 2:] - 2 * mm[:, 1:-1] + mm[:, :-2]).norm(dim=-1)
