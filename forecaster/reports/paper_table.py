"""``forecaster paper-table``: a model's srnn8 table beside AM-GAN's published numbers.

    forecaster paper-table --checkpoint benchmark [--subject S11] [--out FILE.md]

Scores the model and the zero-velocity baseline with srnn8 (Euler angle error, rad) on one
subject and writes the per-action table of docs/results.md: a block per action with the
model, zero-velocity and the paper's AM-GAN row, then the mean over actions. Below the
table, two counts over the cells where the paper gives a number and the subject has the
action: cells at or below the paper's, and cells worse than zero-velocity.

The published numbers are the paper's Tables 1 and 2 ("Aggregated Multi-GANs for Controlled
3D Human Motion Prediction", AAAI 2021; full text in ``../shared/papers``), measured on S5.
On S11 (the validation subject) they are a reference, not a like-for-like comparison: the
zero-velocity baseline itself differs between the subjects by up to 60 %. S5 is never
read by the project; a user who has it may score it (with the usual note).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded

PROG = "forecaster paper-table"
HORIZONS = ("80", "160", "320", "400", "1000")  # the paper's columns (Table 2 has no 320)

# AM-GAN (Ours), Table 1 (80 160 320 400 1000 ms) and Table 2 (80 160 400 1000 ms), S5
PUBLISHED: dict[str, dict[str, float]] = {
    "walking": dict(zip(HORIZONS, (0.23, 0.51, 0.62, 0.66, 0.84), strict=True)),
    "eating": dict(zip(HORIZONS, (0.20, 0.31, 0.49, 0.66, 1.15), strict=True)),
    "smoking": dict(zip(HORIZONS, (0.25, 0.46, 0.88, 0.88, 1.10), strict=True)),
    "discussion": dict(zip(HORIZONS, (0.28, 0.55, 0.81, 0.92, 1.58), strict=True)),
    **{
        action: dict(zip(("80", "160", "400", "1000"), values, strict=True))
        for action, values in {
            "directions": (0.36, 0.57, 0.89, 1.41),
            "greeting": (0.51, 0.86, 1.36, 1.70),
            "phoning": (0.54, 1.05, 1.58, 1.79),
            "posing": (0.22, 0.51, 1.41, 2.48),
            "purchases": (0.55, 0.85, 1.23, 1.95),
            "sitting": (0.35, 0.60, 1.13, 1.60),
            "sittingdown": (0.36, 0.72, 1.20, 1.85),
            "takingphoto": (0.23, 0.41, 0.99, 1.40),
            "waiting": (0.23, 0.56, 1.29, 2.15),
            "walkingdog": (0.53, 0.85, 1.33, 1.80),
            "walkingtogether": (0.22, 0.45, 0.73, 1.19),
        }.items()
    },
}


def count_cells(
    model: dict[str, dict[str, float]], zero: dict[str, dict[str, float]]
) -> dict[str, int]:
    """Counts over the per-action tables (action -> horizon -> error, rounded to the paper's
    two decimals): ``at_or_below_paper`` of ``paper_cells`` (cells the paper gives and the
    subject has), ``worse_than_zero`` of ``cells`` (every horizon of every scored action)."""
    paper_cells = at_or_below = worse = cells = 0
    for action, row in model.items():
        for horizon in HORIZONS:
            if horizon not in row:
                continue
            cells += 1
            worse += round(row[horizon], 2) > round(zero[action][horizon], 2)
            published = PUBLISHED.get(action, {}).get(horizon)
            if published is not None:
                paper_cells += 1
                at_or_below += round(row[horizon], 2) <= published
    return {
        "paper_cells": paper_cells,
        "at_or_below_paper": at_or_below,
        "cells": cells,
        "worse_than_zero": worse,
    }


def format_table(
    model: dict[str, dict[str, float]],
    zero: dict[str, dict[str, float]],
    subject: str,
    label: str = "ours",
    wraps: dict[str, dict[str, int]] | None = None,
) -> str:
    """The markdown table (docs/results.md's layout) and the two counts under it.

    ``wraps`` (``Evaluation.wraps``): the model's cells that hold a window scored across an
    Euler angle's +-pi wrap (``protocols.euler_wraps``), named under the counts.
    """
    from forecaster.evaluation.protocols import average

    lines = [
        "| action | predictor | " + " | ".join(HORIZONS) + " |",
        "|---|---|" + "---|" * len(HORIZONS),
    ]

    def cells(row: dict[str, float] | None) -> str:
        row = row or {}
        return " | ".join(f"{row[h]:.2f}" if h in row else "—" for h in HORIZONS)

    for action in model:
        lines.append(f"| {action} | **{label}, {subject}** | {cells(model[action])} |")
        lines.append(f"| | zero-velocity, {subject} | {cells(zero[action])} |")
        lines.append(f"| | AM-GAN paper, S5 | {cells(PUBLISHED.get(action))} |")
    lines.append(f"| **average** | **{label}, {subject}** | {cells(average(model))} |")
    lines.append(f"| | zero-velocity, {subject} | {cells(average(zero))} |")
    counts = count_cells(model, zero)
    lines += [
        "",
        f"Cells at or below the paper's (S5) numbers: {counts['at_or_below_paper']} of "
        f"{counts['paper_cells']}; cells worse than zero-velocity on {subject}: "
        f"{counts['worse_than_zero']} of {counts['cells']} (two decimals, as the paper).",
    ]
    named = [f"{a} {h}" for a, row in (wraps or {}).items() for h in row if h in HORIZONS]
    if named:
        lines.append(
            "Cells holding a window with an Euler angle off by more than pi (scored across "
            f"the wrap, about +0.8 rad on an 8-window cell): {', '.join(named)}."
        )
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = command_parser(PROG, __doc__.splitlines()[0].split(": ", 1)[1])
    parser.add_argument(
        "--checkpoint", required=True, help="an expmap model: 'benchmark' or a checkpoint path"
    )
    parser.add_argument("--subject", default="S11", help="subject to score (default: %(default)s)")
    parser.add_argument("--data-dir", help="Human3.6M folder (default: as forecaster evaluate)")
    parser.add_argument("--label", default="ours", help="the model's row label")
    parser.add_argument("--out", type=Path, help="also write the table to this file")
    from forecaster.arguments import add_mirror_average_argument

    add_mirror_average_argument(parser)
    return parser


def _run(args: argparse.Namespace) -> int:
    from forecaster.data.h36m import note_test_subject
    from forecaster.evaluation.baselines import make_baseline
    from forecaster.evaluation.scoring import evaluate_predictor
    from forecaster.model.runtime import load_predictor, set_mirror_average

    note_test_subject(args.subject)
    predictor = load_predictor(args.checkpoint)
    if getattr(predictor, "representation", "expmap") != "expmap":
        raise ForecasterError(f"{args.checkpoint} is not an expmap model (srnn8 needs one)")
    set_mirror_average(predictor, args.mirror_average)
    scored = evaluate_predictor(predictor, "srnn8", args.data_dir, args.subject, progress=True)
    zero = evaluate_predictor(
        make_baseline("zero-velocity"), "srnn8", args.data_dir, args.subject
    ).results
    table = format_table(scored.results, zero, args.subject, args.label, scored.wraps)
    if args.out is not None:
        args.out.write_text(table + "\n")
    print(table)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``forecaster paper-table``: see the module docstring."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _run(args))


if __name__ == "__main__":
    raise SystemExit(main())
