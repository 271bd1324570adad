"""The paper's Table 3: AM-GAN with parts switched off, on 'Walking' and 'Discussion'.

    forecaster ablation --out runs/ablation [--steps 4000] [--no-train]

Trains (or resumes, or reuses) four variants of the shipped benchmark model's config
with the same schedule, seed and data, then scores each run's ``last.pt`` (the end of
the schedule, no checkpoint picked on validation) with srnn8 on the validation subject
S11, beside the zero-velocity baseline:

* ``full``: five sub-GANs, local critics, global critic (AM-GAN);
* ``no_local_critics``: without the per-chain critics (eqs. 4-6's Wasserstein terms);
* ``no_global_critic``: without the critic over the aggregated pose (eq. 7);
* ``single_gan``: one generator over the whole pose and one (global) critic, the
  paper's single-GAN baseline.

Writes ``OUT/ablation.json`` and ``OUT/ablation.md`` (walking, discussion, and the mean
over every action) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded

VARIANTS: dict[str, tuple[str, ...]] = {
    "full": (),
    "no_local_critics": ("model.local_critics=false",),
    "no_global_critic": ("model.global_critic=false",),
    "single_gan": ("model.sub_gans=false", "model.local_critics=false"),
}
TABLE_ACTIONS = ("walking", "discussion")  # the paper's Table 3
DEFAULT_STEPS = 4000
VALIDATE_EVERY = 2000
PROG = "forecaster ablation"


def base_config_path(out: Path) -> Path:
    """The shipped benchmark model's config as a JSON file in ``out`` (the runs' base)."""
    from forecaster.model.checkpoint import read_checkpoint
    from forecaster.model.shipped import resolve

    path = out / "base_config.json"
    if not path.exists():
        config = read_checkpoint(resolve("benchmark", ".pt"))["config"]
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(config, indent=2))
    return path


def train_variant(out: Path, variant: str, steps: int, progress: bool) -> None:
    """Train ``variant`` into ``out/variant``, resuming a run cut short; skip a finished one."""
    from forecaster.model import train
    from forecaster.model.checkpoint import read_checkpoint

    run = out / variant
    args = ["--out", str(run), "--steps", str(steps)]
    if (run / "last.pt").exists():  # resume with the stored config
        if read_checkpoint(run / "last.pt")["step"] >= steps:
            return
        args.append("--resume")
    else:
        args += ["--config", str(base_config_path(out))]
        args += ["--set", f"train.validate_every={VALIDATE_EVERY}"]
        for assignment in VARIANTS[variant]:
            args += ["--set", assignment]
    if not progress:
        args.append("--no-progress")
    print(f"{PROG}: training {variant} -> {run}", file=sys.stderr, flush=True)
    if train.main(args) != 0:
        raise ForecasterError(f"training {variant} failed (see above)")


def score(out: Path) -> dict[str, dict]:
    """srnn8 on S11 of every finished variant and of zero-velocity: name -> results."""
    from forecaster.data.h36m import VALIDATION_SUBJECTS, default_data_dir, load_subjects
    from forecaster.evaluation.baselines import make_baseline
    from forecaster.evaluation.protocols import average
    from forecaster.evaluation.scoring import evaluate_predictor
    from forecaster.model.runtime import TorchPredictor

    sequences = load_subjects(default_data_dir(), [VALIDATION_SUBJECTS[0]])
    predictors = {"zero-velocity": make_baseline("zero-velocity")}
    for variant in VARIANTS:
        if (out / variant / "last.pt").exists():
            predictors[variant] = TorchPredictor.from_checkpoint(out / variant / "last.pt")
    table = {}
    for name, predictor in predictors.items():
        ev = evaluate_predictor(predictor, "srnn8", sequences=sequences)
        step = None
        if name != "zero-velocity":
            from forecaster.model.checkpoint import read_checkpoint

            step = read_checkpoint(out / name / "last.pt")["step"]
        table[name] = {
            "step": step,
            **{action: ev.results[action] for action in TABLE_ACTIONS},
            "average": average(ev.results),
        }
    return table


LABELS = {
    "zero-velocity": "zero-velocity",
    "full": "AM-GAN (complete)",
    "no_local_critics": "remove local critics",
    "no_global_critic": "remove global critic",
    "single_gan": "remove sub-GANs (one GAN)",
}


def format_markdown(table: dict[str, dict]) -> str:
    """Table 3's layout: a block per action (walking, discussion, then the mean over all
    actions), a row per variant, a column per horizon."""
    horizons = list(next(iter(table.values()))["walking"])
    lines = []
    for column in (*TABLE_ACTIONS, "average"):
        title = "mean over actions" if column == "average" else column
        lines += [f"| {title} (S11) | " + " | ".join(horizons) + " |"]
        lines += ["|---|" + "---:|" * len(horizons)]
        for name, row in table.items():
            cells = " | ".join(f"{row[column][h]:.3f}" for h in horizons)
            lines.append(f"| {LABELS.get(name, name)} | {cells} |")
        lines.append("")
    return "\n".join(lines).rstrip()


def build_parser() -> argparse.ArgumentParser:
    parser = command_parser(PROG, __doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ablation"), help="runs folder")
    parser.add_argument("--steps", type=int, default=DEFAULT_STEPS, help="steps per variant")
    parser.add_argument("--no-train", action="store_true", help="score the finished runs only")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Train and score the ablation; see the module docstring."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        if not args.no_train:
            for variant in VARIANTS:
                train_variant(args.out, variant, args.steps, not args.no_progress)
        if not any((args.out / variant / "last.pt").exists() for variant in VARIANTS):
            raise ForecasterError(f"no finished variant under {args.out}; train first")
        table = score(args.out)
        markdown = format_markdown(table)
        (args.out / "ablation.json").write_text(json.dumps(table, indent=1))
        (args.out / "ablation.md").write_text(markdown + "\n")
        print(markdown)
        return 0

    return run_guarded(PROG, body)


if __name__ == "__main__":
    raise SystemExit(main())
