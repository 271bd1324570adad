"""A frozen teacher whose forecasts a training run also learns from (knowledge distillation).

Hinton et al. 2015 ("Distilling the Knowledge in a Neural Network") train a network on
another's outputs as well as on the labels; for regression the teacher's output is a
second, smoother target. The teacher here is a trained ``forecaster`` model of the same
representation, layout and data (``train.teacher``), run in eval mode (z = its posterior
mean, as the service forecasts); its forecast is scored with the run's ground-truth loss
and horizon weights and weighed by ``train.teacher_weight``
(:func:`forecaster.model.losses.generator_objective`).

With ``train.teacher_reads_clean`` the teacher forecasts from each training window as it
was before the noise and bone-scale augmentations while the student reads the perturbed
one: learning using privileged information (Vapnik and Vashist 2009; Lopez-Paz et al.
2016, "Unifying distillation and privileged information"). Under a squared loss and a
teacher that forecast the clean-input expectation exactly, that target would have the
real future's optimum with less of the future's own spread in it; with the mpjpe loss and
a real teacher it is a second, smoother target that pulls the student toward the forecast
it would make from clean input. The shipped ``default`` is trained so, with its
predecessor as the teacher (docs/results.md, "A teacher's forecast as a second target");
a teacher reading the same input bought nothing there, and a wider student no better than
the 64-unit one ("Wider GRUs") left no wider teacher worth training.

With ``train.teacher_mirror_average`` the teacher's forecast is the mean of its forecast
and the mirror image of its forecast of the window's mirror image (the left and right
chains, and their action labels, swapped), as ``model.mirror_average`` serves
(``forecaster.model.runtime``): a two-member ensemble whose mean is a better target than
either member (Hinton et al. 2015; Furlanello et al. 2018, "Born-Again Neural Networks"),
learned by one model that is then served alone. With
``train.teacher_mirror_unlabelled_only`` only windows without any action label (the path
``forecaster evaluate`` and an uncontrolled stream forecast with) get that target, the
labelled ones the teacher's plain forecast.

With ``train.teacher_steer_weight`` the steering loss's controlled forecasts
(``forecaster.model.steering``) are also scored against the teacher's forecast under the
same controls and draws, the target codes its own posterior means of the same donor
windows (:meth:`Teacher.controlled`): the rest of the recipe moves the uncontrolled
forecast, and this keeps the control the teacher had.

``train.teacher`` may name several checkpoints, comma-separated: the target is then the
mean of their forecasts (each mirror-averaged under ``train.teacher_mirror_average``, and
each under the same controls and draws for ``teacher_steer_weight``), an ensemble of
independently trained models distilled into one (Hinton et al. 2015, section 3; an
ensemble's mean is a better regression target than any member when their errors are not
fully correlated). The teacher costs training time only: one forward pass per member.
"""

from __future__ import annotations

import dataclasses

import torch

from forecaster.data.features import Normalizer
from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import load_checkpoint
from forecaster.model.config import RunConfig, checkpoint_paths
from forecaster.model.runtime import TorchPredictor
from forecaster.model.training_data import TrainingData

# what the student and the teacher must share for the teacher's forecast to be a target
SHARED_MODEL_FIELDS = ("representation", "layout", "observed", "predicted", "n_actions")


class Teacher:
    """The frozen teacher of one run: one checkpoint, or the mean of several.

    Args:
        config: the student's run configuration (``train.teacher``).
        data: the student's training data (its normaliser must be each teacher's).

    Raises:
        ForecasterError: a teacher that cannot be loaded, or one that reads or writes
            other features than the student (named).
    """

    def __init__(self, config: RunConfig, data: TrainingData) -> None:
        paths = checkpoint_paths(config.train.teacher)
        if not paths:
            raise ForecasterError(f"train.teacher {config.train.teacher!r} names no checkpoint")
        self.members = [TeacherModel(path, config, data) for path in paths]

    @torch.no_grad()
    def forecast(self, observed: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(B, T_obs, D) observed, (B, C) per-chain actions -> (B, T_fut, D) the mean of
        the members' forecasts (:meth:`TeacherModel.forecast`)."""
        return _mean([m.forecast(observed, actions) for m in self.members])

    @torch.no_grad()
    def controlled(
        self,
        observed: torch.Tensor,
        actions: torch.Tensor,
        noise: torch.Tensor,
        targets: torch.Tensor,
        blend: torch.Tensor,
        donor: torch.Tensor,
    ) -> torch.Tensor:
        """The mean of the members' forecasts of the first n rows under the same controls
        and draws (arguments and result as :meth:`TeacherModel.controlled`)."""
        return _mean(
            [m.controlled(observed, actions, noise, targets, blend, donor) for m in self.members]
        )


def _mean(forecasts: list[torch.Tensor]) -> torch.Tensor:
    return forecasts[0] if len(forecasts) == 1 else torch.stack(forecasts).mean(dim=0)


class TeacherModel:
    """One frozen teacher checkpoint.

    Args:
        path: the checkpoint.
        config: the student's run configuration (``train.teacher_*``).
        data: the student's training data (its normaliser must be the teacher's).

    Raises:
        ForecasterError: a checkpoint that cannot be loaded, or one that reads or writes
            other features than the student (named).
    """

    def __init__(self, path: str, config: RunConfig, data: TrainingData) -> None:
        model, meta = load_checkpoint(path)
        theirs = meta["config"].model
        for name in SHARED_MODEL_FIELDS:
            if getattr(theirs, name) != getattr(config.model, name):
                raise ForecasterError(
                    f"train.teacher {path}: model.{name} is {getattr(theirs, name)!r}, "
                    f"this run's is {getattr(config.model, name)!r}"
                )
        if meta["chain_dims"] != data.chain_dims or not data.normalizer.matches(
            Normalizer.from_dict(meta["normalizer"])
        ):
            raise ForecasterError(
                f"train.teacher {path}: its features are normalised differently from this "
                "run's (another training set?); a teacher must read the student's features"
            )
        model.requires_grad_(False)
        self.generator = model.generator.eval()
        self.unlabelled_only = config.train.teacher_mirror_unlabelled_only
        self.normalizer = data.normalizer
        self.served = None  # the serving path's mirror average, for teacher_mirror_average
        if config.train.teacher_mirror_average:
            served = dataclasses.replace(config.model, mirror_average=True)
            self.served = TorchPredictor(self.generator, data.normalizer, served, "teacher")

    @torch.no_grad()
    def forecast(self, observed: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """(B, T_obs, D) observed, (B, C) per-chain actions -> (B, T_fut, D) the teacher's
        forecast with z = its posterior mean (mirror-averaged with
        ``train.teacher_mirror_average``)."""
        if self.served is None:
            return self.generator.generate(observed, actions).future
        if not self.unlabelled_only:
            return self._mirror_averaged(observed, actions)
        # only the rows without any label are averaged, so only they run the mirrored pass
        future = self.generator.generate(observed, actions).future
        unlabelled = (actions < 0).all(dim=1)
        if unlabelled.any():
            future[unlabelled] = self._mirror_averaged(observed[unlabelled], actions[unlabelled])
        return future

    def _mirror_averaged(self, observed: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The serving path's mirror average, normalised features in and out."""
        raw = self.normalizer.denormalize(observed.numpy())
        raw = self.served.predict(raw, self.served.config.predicted, actions=actions.numpy())
        return torch.from_numpy(self.normalizer.normalize(raw)).to(observed.dtype)

    @torch.no_grad()
    def controlled(
        self,
        observed: torch.Tensor,
        actions: torch.Tensor,
        noise: torch.Tensor,
        targets: torch.Tensor,
        blend: torch.Tensor,
        donor: torch.Tensor,
    ) -> torch.Tensor:
        """The teacher's forecast of the first n rows under control.

        Args:
            observed: (B, T_obs, D) the batch's observed frames (the donors are its rows).
            actions: (n, C) the rows' source labels.
            noise: (n, C, L) the draws the student's controlled forecast used.
            targets: (n, C) target actions; blend: (n, C, T_fut) control weights.
            donor: (n,) the batch row whose code is each row's target.

        Returns:
            (n, T_fut, D) the teacher's controlled forecast (no mirror averaging).
        """
        codes = self.generator.posterior(observed)[0]
        rows = actions.shape[0]
        return self.generator.generate(
            observed[:rows], actions, noise, targets, blend, codes[donor]
        ).future
