"""``forecaster evaluate``: score a baseline or a trained model with a pinned protocol.

The scoring is :mod:`forecaster.evaluation.scoring`; this module loads the predictor and
prints the table or its JSON.
"""

from __future__ import annotations

import argparse
import json
import sys

from forecaster.data.h36m import ACTIONS
from forecaster.errors import ForecasterError, run_guarded
from forecaster.evaluation import protocols
from forecaster.evaluation.baselines import BASELINES, Predictor, make_baseline
from forecaster.evaluation.scoring import evaluate_predictor, format_table, save_predictions


def load_predictor(name: str, checkpoint: str | None, runtime: str = "torch") -> Predictor:
    """A baseline by name, or ``model`` from a checkpoint name or path."""
    if name != "model":
        return make_baseline(name)
    if not checkpoint:
        raise ForecasterError("--predictor model needs --checkpoint (a name or a path)")
    from forecaster.model.runtime import load_predictor as load_model

    return load_model(checkpoint, runtime=runtime)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="forecaster evaluate",
        description="Score a predictor on Human3.6M with a standard protocol and print the "
        "table (actions x horizons in ms, then the mean over actions).",
    )
    parser.add_argument("--data-dir", help="Human3.6M expmap release (default: "
                        "$FORECASTER_DATA_DIR or ../shared/data/h3.6m)")  # fmt: skip
    parser.add_argument("--subject", default="S11", help="subject to score (default S11)")
    parser.add_argument("--protocol", default="srnn8", choices=protocols.PROTOCOLS)
    parser.add_argument(
        "--predictor", default="zero-velocity", choices=[*sorted(BASELINES), "model"]
    )
    parser.add_argument("--checkpoint", help="for --predictor model: 'default', "
                        "'benchmark' or a path")  # fmt: skip
    parser.add_argument("--runtime", default="torch", choices=("torch", "onnx"))
    parser.add_argument("--actions", nargs="+", default=list(ACTIONS), metavar="ACTION")
    parser.add_argument("--observed", type=int, default=25, help="observed frames (<= 50)")
    parser.add_argument(
        "--metric", choices=("euler", "mpjpe", "mpjpe-literature"),
        help="euler (srnn8), mpjpe or mpjpe-literature (dense256; only to compare with "
        "published tables)",
    )  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print JSON on stdout")
    parser.add_argument("--save-predictions", metavar="FILE.npz", help="srnn8 predictions")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        if args.save_predictions and args.protocol != "srnn8":
            raise ForecasterError("--save-predictions is for the srnn8 protocol")
        if args.subject == "S5":
            print("forecaster evaluate: note: S5 is the held-out test subject", file=sys.stderr)
        predictor = load_predictor(args.predictor, args.checkpoint, args.runtime)
        ev = evaluate_predictor(
            predictor, args.protocol, args.data_dir, args.subject, args.actions,
            observed=args.observed, metric=args.metric,
            keep_predictions=bool(args.save_predictions), progress=not args.json,
        )  # fmt: skip
        if args.save_predictions:
            save_predictions(ev, args.save_predictions)
        print(json.dumps(ev.to_json()) if args.json else format_table(ev))
        return 0

    return run_guarded("forecaster evaluate", body)


if __name__ == "__main__":
    raise SystemExit(main())
