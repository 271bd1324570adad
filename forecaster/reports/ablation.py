"""The paper's Table 3: AM-GAN with parts switched off, on 'Walking' and 'Discussion'.

    forecaster ablation --out runs/ablation [--steps 4000] [--seeds 0 1 2]
                        [--variants NAME ...] [--no-train]

Trains (or resumes, or reuses) four variants of the shipped benchmark model's
from-scratch recipe (the config of the oldest run its weights descend from, as
``forecaster package-model`` records it; mirror averaging off) with the same schedule and
data, once per seed (``OUT/<variant>/seed<N>``), then scores
each run's ``last.pt`` (the end of the schedule, no checkpoint picked on validation) with
srnn8 on the validation subject S11, beside the zero-velocity baseline, and reports the
mean and the spread (sample standard deviation) over the seeds. The base config never
trains on S11 (``train.train_on_validation`` is forced off: the runs are scored there).
Variants and seeds may be trained by separate processes (``--variants``, ``--seeds``,
one core each) and scored together with ``--no-train``:

* ``full``: five sub-GANs, local critics, global critic (AM-GAN);
* ``no_local_critics``: without the per-chain critics (eqs. 4-6's Wasserstein terms);
* ``no_global_critic``: without the critic over the aggregated pose (eq. 7);
* ``single_gan``: one generator over the whole pose and one (global) critic, the
  paper's single-GAN baseline.

Writes ``OUT/ablation.json`` (every run's results), ``OUT/ablation.md`` (walking,
discussion, and the mean over every action, as mean ± spread; then, as a diagnostic, the
same mean with each Euler angle difference wrapped to [-pi, pi] and the count of windows
scored across a wrap, which move an 8-window cell by about 0.8 rad) and
``OUT/ablation.png`` (the protocol's columns as curves with error bars) and prints the
table.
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
# a diagnostic beside the protocol's mean: the mean over actions with each Euler angle
# difference wrapped to [-pi, pi], and the windows per run scored across a wrap
WRAPPED, WRAPS = "euler-wrapped", "wrapped_windows"
TITLES = {
    "average": "mean over actions",
    WRAPPED: "mean over actions, angle differences wrapped to [-pi, pi] (diagnostic)",
    WRAPS: "windows scored across an Euler wrap, all actions (per run)",
}
DEFAULT_STEPS = 4000
DEFAULT_SEEDS = (0, 1, 2)
VALIDATE_EVERY = 2000
PROG = "forecaster ablation"


def base_config_path(out: Path) -> Path:
    """The shipped benchmark model's from-scratch recipe as a JSON file in ``out`` (the runs'
    base): the config of the oldest run its weights descend from, which
    ``forecaster package-model`` records (``recipe``); the shipped config itself for a
    package without one that did not start from other weights. Never trained on S11, and
    scored without mirror averaging (the network alone, as the variants differ in it).

    Raises:
        ForecasterError: the shipped weights continue other weights and carry no recipe."""
    from forecaster.model.checkpoint import read_checkpoint
    from forecaster.model.shipped import resolve

    path = out / "base_config.json"
    if not path.exists():
        shipped = read_checkpoint(resolve("benchmark", ".pt"))
        if "recipe" in shipped and shipped["recipe"] is None:
            raise ForecasterError(
                "the shipped benchmark's lineage starts from weights outside any run folder: "
                "no from-scratch recipe to retrain"
            )
        config = shipped.get("recipe") or shipped["config"]
        if config["train"].get("init_from"):
            raise ForecasterError(
                "the shipped benchmark continues other weights and records no from-scratch "
                "recipe to retrain; package it again with forecaster package-model"
            )
        config["train"]["train_on_validation"] = False  # scored on S11: never trained on it
        config["model"]["mirror_average"] = False  # an inference setting: the network alone
        out.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(config, indent=2))
    return path


def run_folder(out: Path, variant: str, seed: int) -> Path:
    """Where one variant's run with one seed lives."""
    return out / variant / f"seed{seed}"


def train_variant(out: Path, variant: str, steps: int, progress: bool, seed: int = 0) -> None:
    """Train ``variant`` with ``seed`` into its run folder, resuming a run cut short;
    skip a finished one."""
    from forecaster.model import train
    from forecaster.model.checkpoint import read_checkpoint

    run = run_folder(out, variant, seed)
    args = ["--out", str(run), "--steps", str(steps)]
    if (run / "last.pt").exists():  # resume with the stored config
        if read_checkpoint(run / "last.pt")["step"] >= steps:
            return
        args.append("--resume")
    else:
        args += ["--config", str(base_config_path(out))]
        args += ["--set", f"train.validate_every={VALIDATE_EVERY}", "--set", f"train.seed={seed}"]
        for assignment in VARIANTS[variant]:
            args += ["--set", assignment]
    if not progress:
        args.append("--no-progress")
    print(f"{PROG}: training {variant} seed {seed} -> {run}", file=sys.stderr, flush=True)
    if train.main(args) != 0:
        raise ForecasterError(f"training {variant} seed {seed} failed (see above)")


def finished_runs(
    out: Path, seeds: tuple[int, ...], steps: int
) -> dict[str, list[tuple[int, Path]]]:
    """variant -> (seed, ``last.pt``) of its runs with these seeds that reached ``steps`` (a
    run still training, or cut short, is left out: its ``last.pt`` is not the schedule's
    end)."""
    from forecaster.model.checkpoint import read_checkpoint

    runs = {}
    for variant in VARIANTS:
        paths = [(seed, run_folder(out, variant, seed) / "last.pt") for seed in seeds]
        done = [(s, p) for s, p in paths if p.exists() and read_checkpoint(p)["step"] >= steps]
        if done:
            runs[variant] = done
    return runs


def score(
    out: Path, seeds: tuple[int, ...] = DEFAULT_SEEDS, steps: int = DEFAULT_STEPS
) -> dict[str, dict]:
    """srnn8 on S11 of every finished run and of zero-velocity.

    Returns:
        name -> ``{"seeds": [...], "steps": [...], "runs": [per-run {walking, discussion,
        average}], "mean": {...}, "spread": {...}}`` (spread: sample std over the runs,
        0 for a single run; zero-velocity has one deterministic run).
    """
    from forecaster.data.h36m import VALIDATION_SUBJECTS, default_data_dir, load_subjects
    from forecaster.evaluation.baselines import make_baseline
    from forecaster.evaluation.protocols import average
    from forecaster.evaluation.scoring import evaluate_predictor
    from forecaster.model.checkpoint import read_checkpoint
    from forecaster.model.runtime import TorchPredictor

    sequences = load_subjects(default_data_dir(), [VALIDATION_SUBJECTS[0]])

    def columns(predictor) -> dict[str, dict[str, float]]:
        ev = evaluate_predictor(predictor, "srnn8", sequences=sequences)
        wrapped = evaluate_predictor(predictor, "srnn8", sequences=sequences, metric=WRAPPED)
        return {
            **{action: ev.results[action] for action in TABLE_ACTIONS},
            "average": average(ev.results),
            WRAPPED: average(wrapped.results),
            WRAPS: {
                h: sum(row.get(h, 0) for row in ev.wraps.values())
                for h in ev.results[TABLE_ACTIONS[0]]
            },
        }

    table = {"zero-velocity": _summary([columns(make_baseline("zero-velocity"))], [], [])}
    for variant, done in finished_runs(out, seeds, steps).items():
        runs = [columns(TorchPredictor.from_checkpoint(path)) for _, path in done]
        run_steps = [int(read_checkpoint(path)["step"]) for _, path in done]
        table[variant] = _summary(runs, [seed for seed, _ in done], run_steps)
    return table


def _summary(runs: list[dict], seeds: list[int], steps: list[int]) -> dict:
    """Mean and sample std over runs, per column and horizon."""
    import numpy as np

    mean, spread = {}, {}
    for column in runs[0]:
        horizons = list(runs[0][column])
        values = np.array([[run[column][h] for h in horizons] for run in runs])
        std = values.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(len(horizons))
        mean[column] = dict(zip(horizons, values.mean(axis=0).tolist(), strict=True))
        spread[column] = dict(zip(horizons, std.tolist(), strict=True))
    return {"seeds": seeds, "steps": steps, "runs": runs, "mean": mean, "spread": spread}


LABELS = {
    "zero-velocity": "zero-velocity",
    "full": "AM-GAN (complete)",
    "no_local_critics": "remove local critics",
    "no_global_critic": "remove global critic",
    "single_gan": "remove sub-GANs (one GAN)",
}


def format_markdown(table: dict[str, dict]) -> str:
    """Table 3's layout: a block per action (walking, discussion, then the mean over all
    actions), a row per variant (with its number of seeds), a column per horizon, each cell
    ``mean ± spread`` over the seeds."""
    first = next(iter(table.values()))["mean"]
    horizons = list(first["walking"])
    lines = []
    for column in (*TABLE_ACTIONS, "average", WRAPPED, WRAPS):
        if column not in first:  # a table scored before the diagnostic columns
            continue
        digits = 1 if column == WRAPS else 3
        title = TITLES.get(column, column)
        lines += [f"| {title} (S11) | seeds | " + " | ".join(horizons) + " |"]
        lines += ["|---|---:|" + "---:|" * len(horizons)]
        for name, row in table.items():
            mean, spread = row["mean"][column], row["spread"][column]
            if name == "zero-velocity":
                cells = " | ".join(f"{mean[h]:.{digits}f}" for h in horizons)
                seeds = "-"
            else:
                cells = " | ".join(f"{mean[h]:.{digits}f} ± {spread[h]:.{digits}f}"
                                   for h in horizons)  # fmt: skip
                seeds = str(len(row["seeds"]))
            lines.append(f"| {LABELS.get(name, name)} | {seeds} | {cells} |")
        lines.append("")
    return "\n".join(lines).rstrip()


def ablation_figure(table: dict[str, dict]):
    """Mean over actions per horizon, a line per variant with its seed spread as error
    bars (zero-velocity dashed): ``OUT/ablation.png``."""
    from matplotlib.figure import Figure  # the Agg canvas; no pyplot, no display

    figure = Figure(figsize=(12, 4), layout="constrained")
    for axis, column in zip(figure.subplots(1, 3), (*TABLE_ACTIONS, "average"), strict=True):
        for name, row in table.items():
            horizons = list(row["mean"][column])
            x = [int(h) for h in horizons]
            mean = [row["mean"][column][h] for h in horizons]
            if name == "zero-velocity":
                axis.plot(x, mean, "k--", label=LABELS[name])
                continue
            spread = [row["spread"][column][h] for h in horizons]
            n = len(row["seeds"])
            label = f"{LABELS.get(name, name)} ({n} seed{'s' if n > 1 else ''})"
            axis.errorbar(x, mean, yerr=spread, marker="o", capsize=3, label=label)
        title = "mean over actions" if column == "average" else column
        axis.set(title=f"{title} (S11)", xlabel="horizon (ms)", ylabel="Euler error (rad)")
        axis.grid(alpha=0.3)
    figure.axes[-1].legend(fontsize=8)
    return figure


def build_parser() -> argparse.ArgumentParser:
    parser = command_parser(PROG, __doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ablation"), help="runs folder")
    parser.add_argument(
        "--steps",
        type=int,
        default=DEFAULT_STEPS,
        help="steps per run (the schedule; only runs that reached it are scored)",
    )
    parser.add_argument(
        "--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS), help="seeds per variant"
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        choices=list(VARIANTS),
        default=list(VARIANTS),
        help="variants to train (scoring reads every finished one)",
    )
    parser.add_argument("--no-train", action="store_true", help="score the finished runs only")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Train and score the ablation; see the module docstring."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        seeds = tuple(args.seeds)
        if not args.no_train:
            for variant in args.variants:
                for seed in seeds:
                    train_variant(args.out, variant, args.steps, not args.no_progress, seed)
        if not finished_runs(args.out, seeds, args.steps):
            raise ForecasterError(
                f"no variant under {args.out} has finished {args.steps} steps; train first"
            )
        table = score(args.out, seeds, args.steps)
        markdown = format_markdown(table)
        (args.out / "ablation.json").write_text(json.dumps(table, indent=1))
        (args.out / "ablation.md").write_text(markdown + "\n")
        ablation_figure(table).savefig(args.out / "ablation.png", dpi=80)
        print(markdown)
        return 0

    return run_guarded(PROG, body)


if __name__ == "__main__":
    raise SystemExit(main())
