"""``forecaster evaluate-control``: how well action transfer and chain control work.

There is no ground truth for transitions, so controlled predictions are judged by the
action classifiers of :mod:`forecaster.model.action_classifier` (trained on the training
subjects) on S11 windows (the srnn8 draws of every action), as action-conditioned generation is:

- ``transfer_success``: fraction of transferred forecasts whose frames after the
  transition the whole-body classifier assigns to the target action, over every
  (source, target) pair with source != target (``transfer_success_by_target``: per
  target action, over its sources);
- ``chain_success``: the same for chain control, judged by the controlled chain's own
  classifier on that chain's joints only (so the other chains cannot earn it);
- ``uncontrolled_kept``: fraction of uncontrolled chains whose own classifier gives the
  same action as on the uncontrolled forecast of the same window (they keep following
  the source motion);
- ``max_speed_ratio`` / ``max_accel_ratio``: the largest joint speed / acceleration inside
  the transition (the junction with the last observed frame included), averaged over
  forecasts, over the 99th percentile of real S11 motion;
- ``bone_error_mm``: bone-length drift of transferred forecasts from the observed pose;
- ``apd`` and ``best_of_10``: diversity of K=10 samples and the per-horizon MPJPE of the
  best of them, beside the deterministic forecast's ``single_sample`` error;
- ``classifier_accuracy`` / ``chain_classifier_accuracy``: the judge on *real* S11 windows
  (whole body; mean over chains), and ``transfer_vs_real`` / ``chain_vs_real``, the success
  rates over them: 1.0 means forecasts are as recognisable as real people's motion.

The success rates are judged by the measuring classifiers (``classifier.pt``, a temporal
CNN) and, as ``cross_check``, by banks of other families (shipped: ``classifier_gru.pt``,
a GRU, and ``classifier_mlp.pt``, an order-free MLP on window statistics), none of which
ever enters training. A family the model was steered with (``train.steer_classifier``)
shares that steering's taste; a family it never met judges the action, not the taste.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from forecaster.arguments import at_least, command_parser
from forecaster.control.forecast import forecast, training_latent_bank
from forecaster.data.features import to_features
from forecaster.data.h36m import (
    ACTIONS,
    VALIDATION_SUBJECTS,
    default_data_dir,
    load_subjects,
    note_test_subject,
)
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError, note, run_guarded
from forecaster.evaluation import control_metrics as cm
from forecaster.evaluation.protocols import HORIZONS_MS, draw_windows, horizon_frames
from forecaster.model.action_classifier import VIEWS, ClassifierBank
from forecaster.model.control_inputs import PAPER_TRANSITION
from forecaster.model.shipped import MODELS_DIR, NAMES, resolve

if TYPE_CHECKING:
    from forecaster.model.runtime import OnnxPredictor, TorchPredictor

CLASSIFIER = MODELS_DIR / "classifier.pt"
CROSS_CHECKS = (MODELS_DIR / "classifier_gru.pt", MODELS_DIR / "classifier_mlp.pt")


def _windows(seqs: dict, subject: str, layout: str, observed: int) -> dict[str, tuple]:
    """action -> (observed (N, T_obs, D), future (N, 25, D)) xyz on the srnn8 draws."""
    out = {}
    for action in ACTIONS:
        if (subject, action, 1) not in seqs or (subject, action, 2) not in seqs:
            continue
        feats = {s: to_features(seqs[(subject, action, s)], "xyz", layout) for s in (1, 2)}
        wins = draw_windows("srnn8", len(feats[1]), len(feats[2]))
        obs = np.stack([feats[s][f - observed : f] for s, f in wins])
        fut = np.stack([feats[s][f : f + 25] for s, f in wins])
        out[action] = (obs, fut)
    return out


def _joints(x: np.ndarray) -> np.ndarray:
    return x.reshape(x.shape[:-1] + (-1, 3))


@dataclass
class _Success:
    """One classifier bank's judgement of the controlled forecasts."""

    bank: ClassifierBank
    transfer: dict = field(default_factory=dict)  # (source, target) -> success
    chain: dict = field(default_factory=dict)  # chain -> (source, target) -> success
    kept: list = field(default_factory=list)
    plain: dict = field(default_factory=dict)  # chain -> votes on the uncontrolled forecast

    def summary(self) -> dict:
        return {
            "arch": self.bank.cfg.arch,
            "transfer_success": float(np.mean(list(self.transfer.values()))),
            "transfer_success_by_target": {
                target: float(np.mean([v for (_, t), v in self.transfer.items() if t == target]))
                for target in dict.fromkeys(t for _, t in self.transfer)
            },
            "chain_success": float(np.mean([v for c in self.chain.values() for v in c.values()])),
            "chain_success_by_chain": {
                c: float(np.mean(list(v.values()))) for c, v in self.chain.items()
            },  # fmt: skip
            "uncontrolled_kept": float(np.mean(self.kept)),
        }


def evaluate_control(
    predictor,
    bank: ClassifierBank,
    seqs: dict,
    subject: str,
    transition: int,
    progress: bool,
    cross_check: dict[str, ClassifierBank] | None = None,
) -> tuple[dict, dict]:
    """Every metric of the module docstring; returns (summary, per-pair tables).

    ``cross_check`` (name -> bank, of other classifier families) judge the same forecasts
    too (``summary["cross_check"][name]``): success that only one family sees is that
    family's taste, not the action.
    """
    layout = predictor.layout
    wins = _windows(seqs, subject, layout, predictor.config.observed)
    actions = list(wins)
    real = [_joints(to_features(s, "xyz", layout)) for s in seqs.values()]
    speed_p99, accel_p99 = cm.real_motion_p99(real)
    cross_check = cross_check or {}
    judges = [_Success(bank)] + [_Success(other) for other in cross_check.values()]
    speed, accel, bones = [], [], []
    for n, source in enumerate(actions):
        if progress:
            print(f"[{n + 1}/{len(actions)}] control from {source}", file=sys.stderr, flush=True)
        obs = wins[source][0]
        plain = _joints(forecast(predictor, obs)[:, 0])
        for judge in judges:
            judge.plain = {c: judge.bank.predict(plain, c) for c in CHAIN_NAMES}
        last = _joints(obs[:, -1:])
        for target in actions:
            if target == source:
                continue
            label = ACTIONS.index(target)
            moved = _joints(forecast(predictor, obs, action=target, transition=transition)[:, 0])
            after = moved[:, transition:]
            for judge in judges:
                judge.transfer[(source, target)] = float(
                    np.mean(judge.bank.predict(after, "body") == label)
                )
            window = np.concatenate([last, moved[:, : transition + 1]], 1)
            speed.append(cm.joint_speed(window).max(axis=(1, 2)))
            accel.append(cm.joint_accel(window).max(axis=(1, 2)))
            bones.append(cm.bone_length_error(moved, last[:, 0], layout))
            for chain in CHAIN_NAMES:
                ctrl = _joints(forecast(predictor, obs, chain_actions={chain: target})[:, 0])
                for judge in judges:
                    hit = judge.bank.predict(ctrl, chain) == label
                    judge.chain.setdefault(chain, {})[(source, target)] = float(np.mean(hit))
                    for other in CHAIN_NAMES:
                        if other != chain:
                            same = judge.bank.predict(ctrl, other) == judge.plain[other]
                            judge.kept.append(np.mean(same))
    frames = horizon_frames(HORIZONS_MS)
    apd, best, single = [], [], []
    for obs, fut in wins.values():
        samples = _joints(forecast(predictor, obs, samples=10, seed=0))
        truth = _joints(fut)
        apd.append(cm.average_pairwise_distance(samples))
        best.append(cm.best_of_k_error(samples, truth, frames))
        mean = _joints(forecast(predictor, obs)[:, 0])
        single.append(np.linalg.norm(mean - truth, axis=-1).mean(-1)[:, frames].mean(0))
    primary = judges[0].summary()
    del primary["arch"]
    summary = {
        "classifier_accuracy": None,
        **primary,
        "max_speed_ratio": float(np.mean(np.concatenate(speed)) / speed_p99),
        "max_accel_ratio": float(np.mean(np.concatenate(accel)) / accel_p99),
        "bone_error_mm": float(np.mean(bones)),
        "apd": float(np.mean(apd)),
        "best_of_10": dict(zip(map(str, HORIZONS_MS), np.mean(best, 0).tolist(), strict=True)),
        "single_sample": dict(
            zip(map(str, HORIZONS_MS), np.mean(single, 0).tolist(), strict=True)
        ),  # fmt: skip
        "transition_frames": transition,
        "subject": subject,
    }
    if cross_check:
        summary["cross_check"] = {
            name: judge.summary() for name, judge in zip(cross_check, judges[1:], strict=True)
        }
    first = judges[0]
    return summary, {
        "transfer": first.transfer,
        **{f"chain:{c}": v for c, v in first.chain.items()},
    }


def real_reference(judge: ClassifierBank, seqs: dict, scores: dict) -> dict[str, float]:
    """A judge's accuracy on real windows of ``seqs`` (whole body; the mean over chains)
    and ``scores``' success rates over it: how recognisable the forecasts are next to
    real motion, by the same judge (1.0: as recognisable as real people)."""
    from forecaster.model.action_classifier import accuracy_by_action

    by_action = accuracy_by_action(judge, seqs, "body")
    body = float(np.mean(list(by_action.values())))
    chain = float(np.mean([np.mean(list(accuracy_by_action(judge, seqs, c).values()))
                           for c in CHAIN_NAMES]))  # fmt: skip
    return {
        "classifier_accuracy": body,
        "classifier_accuracy_by_action": by_action,
        "chain_classifier_accuracy": chain,
        "transfer_vs_real": scores["transfer_success"] / body if body else None,
        "chain_vs_real": scores["chain_success"] / chain if chain else None,
    }


def _pair_table(name: str, table: dict, actions: list[str]) -> str:
    short = [a[:5] for a in actions]
    lines = [f"{name}: rows = source, columns = target", f"{'':<16}" + "".join(
        f"{s:>6}" for s in short)]  # fmt: skip
    for source in actions:
        cells = [table.get((source, t)) for t in actions]
        lines.append(f"{source:<16}" + "".join("     -" if c is None else f"{c:6.2f}"
                                                 for c in cells))  # fmt: skip
    return "\n".join(lines)


EXAMPLES = {  # file -> (source, target action, controlled chain or None), as the paper's
    "transfer": ("walking", "sitting", None),  # Fig. 5 (transfer) and Fig. 6 (chain control)
    "chain": ("walking", "directions", "right_arm"),
}


def write_examples(predictor, seqs: dict, subject: str, transition: int, out: Path) -> None:
    """Control-strip arrays (``forecaster render``'s ``.npz`` input) for :data:`EXAMPLES`,
    from the first srnn8 window of the source action."""
    layout = predictor.layout
    wins = _windows(seqs, subject, layout, predictor.config.observed)
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, (source, target, chain) in EXAMPLES.items():
            obs = wins[source][0][:1]
            if chain is None:
                moved = forecast(predictor, obs, action=target, transition=transition)
                title = f"{source} -> {target} ({transition} transition frames)"
            else:
                moved = forecast(predictor, obs, chain_actions={chain: target})
                title = f"{source}, {chain} -> {target}"
            np.savez(
                out / f"{name}.npz",
                observed=_joints(obs[0]),
                predicted=_joints(moved[0, 0]),
                n_transition=transition if chain is None else 0,
                highlight=chain or "",
                layout=layout,
                title=title,
            )
    except OSError as error:
        raise ForecasterError(f"cannot write examples to {out}: {error}") from None


def load_as_packaged(
    checkpoint: str, runtime: str, data_dir: str | None
) -> TorchPredictor | OnnxPredictor:
    """The predictor of ``checkpoint`` with the latent bank it would ship with.

    A shipped model or a packaged file carries its latent bank (the action-transfer
    targets); a training run's checkpoint carries none, and scored as it is every
    transfer would aim at zeros. For such a file this builds the bank ``forecaster
    package-model`` would ship (:func:`forecaster.control.forecast.training_latent_bank`)
    and says so in a note.

    Raises:
        ForecasterError: a missing or damaged file, or training data that do not fit it.
    """
    from forecaster.model.runtime import load_predictor

    if checkpoint in NAMES or checkpoint.endswith(".onnx"):
        return load_predictor(checkpoint, runtime)
    from forecaster.model.checkpoint import load_checkpoint
    from forecaster.model.export import export_model
    from forecaster.model.runtime import OnnxPredictor, TorchPredictor

    model, meta = load_checkpoint(resolve(checkpoint, ".pt"))
    name = Path(checkpoint).stem
    if "latent_bank" not in meta:
        note(
            f"{checkpoint} has no latent bank (a training run's checkpoint): building the "
            "one forecaster package-model would ship, from the training subjects"
        )
        meta["latent_bank"] = training_latent_bank(model, meta, data_dir)
        model.generator.set_latent_bank(meta["latent_bank"])
    if runtime == "onnx":
        return OnnxPredictor(export_model(model, meta, name))
    return TorchPredictor.from_loaded(model, meta, name)


def main(argv: list[str] | None = None) -> int:
    parser = command_parser(
        "forecaster evaluate-control",
        "Measure action transfer and chain control on S11 with the shipped "
        "action classifiers (success rates, smoothness, diversity).",
    )
    parser.add_argument("--checkpoint", default="default", help="an xyz model (name or path)")
    parser.add_argument(
        "--runtime", default="torch", choices=("torch", "onnx"), help="run the model in"
    )
    parser.add_argument(
        "--classifier",
        default=str(CLASSIFIER),
        help="the action-classifier bank that judges the forecasts (forecaster train-classifier)",
    )
    parser.add_argument(
        "--cross-check",
        nargs="+",
        default=[str(p) for p in CROSS_CHECKS],
        metavar="CLASSIFIER",
        help="classifier banks of other families judging the same forecasts ('none': skip)",
    )
    parser.add_argument("--data-dir", help="Human3.6M expmap release")
    parser.add_argument("--subject", default=VALIDATION_SUBJECTS[0], help="subject to score")
    parser.add_argument(
        "--transition",
        type=at_least(0),
        default=PAPER_TRANSITION,
        metavar="FRAMES",
        help="action transfer: frames over which it ramps in (0 = at once)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--examples",
        type=Path,
        metavar="DIR",
        help="also write transfer.npz and chain.npz (walking -> sitting; walking with the "
        "right arm doing directions) for 'forecaster render'",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        note_test_subject(args.subject)
        predictor = load_as_packaged(args.checkpoint, args.runtime, args.data_dir)
        if predictor.representation != "xyz":
            raise ForecasterError("evaluate-control needs an xyz model (e.g. 'default')")
        bank = ClassifierBank.load(args.classifier)
        paths = [] if args.cross_check == ["none"] else args.cross_check
        names = [Path(p).stem for p in paths]
        if len(set(names)) < len(names):
            raise ForecasterError(f"--cross-check banks need distinct file names: {names}")
        cross = {name: ClassifierBank.load(p) for name, p in zip(names, paths, strict=True)}
        for name, judge in [("--classifier", bank), *cross.items()]:
            judge.require_views(VIEWS, f"{name} bank")
        root = Path(args.data_dir) if args.data_dir else default_data_dir()
        seqs = load_subjects(root, [args.subject])
        summary, tables = evaluate_control(
            predictor, bank, seqs, args.subject, args.transition, not args.json, cross
        )
        if args.examples is not None:
            write_examples(predictor, seqs, args.subject, args.transition, args.examples)
        summary |= real_reference(bank, seqs, summary)
        for name, other in cross.items():
            summary["cross_check"][name] |= real_reference(
                other, seqs, summary["cross_check"][name]
            )
        if args.json:
            print(json.dumps(summary))
            return 0
        actions = [a for a in ACTIONS if any(a == s for s, _ in tables["transfer"])]
        for name, table in tables.items():
            print(_pair_table(name, table, actions), end="\n\n")
        print(json.dumps(summary, indent=1))
        return 0

    return run_guarded("forecaster evaluate-control", body)


if __name__ == "__main__":
    raise SystemExit(main())
