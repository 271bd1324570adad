"""``forecaster evaluate``: score a baseline or a trained model with a pinned protocol.

The scoring is :mod:`forecaster.evaluation.scoring`; this module loads the predictor and
prints the table or its JSON.
"""

from __future__ import annotations

import argparse
import json

from forecaster.arguments import command_parser
from forecaster.data.h36m import ACTIONS, note_test_subject
from forecaster.errors import ForecasterError, run_guarded
from forecaster.evaluation import protocols
from forecaster.evaluation.baselines import BASELINES, Predictor, make_baseline
from forecaster.evaluation.scoring import (
    evaluate_predictor,
    format_table,
    protocol_for,
    save_predictions,
)


def load_predictor(name: str, checkpoint: str | None, runtime: str = "torch") -> Predictor:
    """A baseline by name, or ``model`` from a checkpoint name or path."""
    if name != "model":
        return make_baseline(name)
    if not checkpoint:
        raise ForecasterError("--predictor model needs --checkpoint (a name or a path)")
    from forecaster.model.runtime import load_predictor as load_model

    return load_model(checkpoint, runtime=runtime)


def build_parser() -> argparse.ArgumentParser:
    parser = command_parser(
        "forecaster evaluate",
        "Score a predictor on Human3.6M with a standard protocol and print the "
        "table (actions x horizons in ms, then the mean over actions).",
    )
    parser.add_argument("--data-dir", help="Human3.6M expmap release (default: "
                        "$FORECASTER_DATA_DIR or ../shared/data/h3.6m)")  # fmt: skip
    parser.add_argument("--subject", default="S11", help="subject to score")
    parser.add_argument(
        "--protocol",
        choices=protocols.PROTOCOLS,
        help="srnn8: 8 windows per action, Euler angle error; dense256: 256 windows, MPJPE "
        "(default: the one that fits the predictor: srnn8 for baselines and expmap "
        "models, dense256 for xyz models)",
    )
    parser.add_argument(
        "--predictor",
        default="zero-velocity",
        choices=[*sorted(BASELINES), "model"],
        help="a baseline, or 'model' with --checkpoint",
    )
    parser.add_argument("--checkpoint", help="for --predictor model: 'default', "
                        "'benchmark' or a path")  # fmt: skip
    parser.add_argument(
        "--runtime",
        default="torch",
        choices=("torch", "onnx"),
        help="for --predictor model: run the checkpoint in torch or its ONNX graph",
    )
    parser.add_argument(
        "--actions",
        nargs="+",
        default=list(ACTIONS),
        metavar="ACTION",
        help="actions to score (default: all 15)",
    )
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
        note_test_subject(args.subject)
        predictor = load_predictor(args.predictor, args.checkpoint, args.runtime)
        protocol = args.protocol or protocol_for(predictor)
        if args.save_predictions and protocol != "srnn8":
            raise ForecasterError("--save-predictions is for the srnn8 protocol")
        ev = evaluate_predictor(
            predictor, protocol, args.data_dir, args.subject, args.actions,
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
