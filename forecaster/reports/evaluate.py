"""``forecaster evaluate``: score a baseline or a trained model with a pinned protocol.

The scoring is :mod:`forecaster.evaluation.scoring`; this module loads the predictor and
prints the table or its JSON. ``--input-noise-mm`` (``--chain-noise-mm``,
``--noise-frame``), ``--bone-scale`` and ``--drop-frames`` perturb the observed frames
(:mod:`forecaster.evaluation.perturbation`); frames that arrive are then replayed through
the service's stream buffer
(:func:`forecaster.serving.stream_buffer.replay`), which fills the dropped ones.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from forecaster.arguments import add_mirror_average_argument, command_parser
from forecaster.data.h36m import ACTIONS, note_test_subject
from forecaster.data.proportions import PROPORTION_MODES, forecast_in_proportions
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError, run_guarded
from forecaster.evaluation import protocols
from forecaster.evaluation.baselines import BASELINES, Predictor, make_baseline
from forecaster.evaluation.ensemble import MeanForecast
from forecaster.evaluation.perturbation import NOISE_FRAMES, Perturbation, perturb_observed
from forecaster.evaluation.scoring import (
    METRICS,
    evaluate_predictor,
    format_table,
    protocol_for,
    save_predictions,
)
from forecaster.model.runtime import set_mirror_average, set_normalize_proportions
from forecaster.serving.settings import StreamConfig
from forecaster.serving.stream_buffer import replay


def load_predictor(
    name: str, checkpoint: str | list[str] | None, runtime: str = "torch"
) -> Predictor:
    """A baseline by name, or ``model`` from a checkpoint name or path; several checkpoints
    give the mean of their forecasts (:class:`forecaster.evaluation.ensemble.MeanForecast`)."""
    if name != "model":
        return make_baseline(name)
    paths = [checkpoint] if isinstance(checkpoint, str) else list(checkpoint or [])
    if not paths:
        raise ForecasterError("--predictor model needs --checkpoint (a name or a path)")
    from forecaster.model.runtime import load_predictor as load_model

    models = [load_model(path, runtime=runtime) for path in paths]
    if len(models) == 1:
        return models[0]
    for model, path in zip(models, paths, strict=True):
        model.name = path  # the members by what was typed: run folders share file names
    return MeanForecast(models)


class InProportions:
    """A baseline of xyz windows called as the service calls it under
    ``StreamConfig.normalize_proportions`` (``model`` or ``stream``; a trained model has
    the same stage itself: ``model.normalize_proportions``)."""

    representation = "xyz"

    def __init__(self, predictor: Predictor, layout: str, mode: str) -> None:
        self.inner, self.layout, self.mode = predictor, layout, mode
        self.name = predictor.name

    def predict(self, observed: np.ndarray, horizon: int, **controls: Any) -> np.ndarray:
        """Forecast ``horizon`` frames of (B, T, J * 3) windows (``controls``, e.g.
        ``actions``, go to the inner predictor)."""
        return forecast_in_proportions(
            lambda windows: self.inner.predict(windows, horizon, **controls),
            observed,
            self.layout,
            self.mode,
        )


def service_input(
    perturbation: Perturbation, layout: str, config: StreamConfig
) -> Callable[[str, np.ndarray], np.ndarray]:
    """The observed-frame transform of ``forecaster evaluate``: perturb, then replay.

    The replay drops the missing frames, filters the rest where ``config`` enables the
    input filter (here on root-relative features; the service filters what arrives) and
    resamples, all by the service's own :class:`~forecaster.serving.stream_buffer.StreamBuffer`;
    (``--normalize-proportions`` acts on the forecast call: :class:`InProportions`.)
    """

    def transform(action: str, observed: np.ndarray) -> np.ndarray:
        frames, kept = perturb_observed(observed, layout, perturbation, action)
        n, t = observed.shape[:2]
        frames = frames.reshape(n, t, -1, 3)
        times = np.arange(t) * config.frame_period_s
        windows = [replay(frames[i][kept[i]], times[kept[i]], config) for i in range(n)]
        return np.stack(windows).astype(np.float64).reshape(observed.shape)

    return transform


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
    parser.add_argument("--checkpoint", nargs="+", metavar="CHECKPOINT",
                        help="for --predictor model: 'default', 'benchmark' or a path; "
                        "several: the mean of their forecasts")  # fmt: skip
    parser.add_argument(
        "--runtime",
        default="torch",
        choices=("torch", "onnx"),
        help="for --predictor model: run the checkpoint in torch or its ONNX graph",
    )
    add_mirror_average_argument(parser, "for --predictor model: ")
    parser.add_argument(
        "--action-labels", action="store_true",
        help="for --predictor model: give the model each window's own action label (its "
        "conditional forecast; the paper trains one network per action); default: no label, "
        "as a live stream arrives and as the README's tables are scored",
    )  # fmt: skip
    parser.add_argument(
        "--actions",
        nargs="+",
        default=list(ACTIONS),
        metavar="ACTION",
        help="actions to score (default: all 15)",
    )
    parser.add_argument("--observed", type=int, default=25, help="observed frames (<= 50)")
    parser.add_argument(
        "--metric", choices=(*METRICS["srnn8"], *METRICS["dense256"]),
        help="euler or euler-wrapped (srnn8; the latter wraps each angle difference to "
        "[-pi, pi], a diagnostic for A/Bs, not the protocol), mpjpe, mpjpe-literature "
        "(dense256; only to compare with published tables) or bone-length (dense256: "
        "how far the forecast's bone lengths are from the true pose's, mm; a plausibility "
        "check, 0 for a forecast that keeps the skeleton)",
    )  # fmt: skip
    parser.add_argument(
        "--layout", choices=("h36m32", "h36m17"),
        help="for a baseline with dense256: the xyz layout it is fed and scored on "
        "(default h36m32; h36m17 scores the default model's 14 joints)",
    )  # fmt: skip
    robust = parser.add_argument_group(
        "input perturbation (dense256, xyz; observed frames only, see docs/robustness.md)"
    )
    robust.add_argument("--input-noise-mm", type=float, default=0.0, metavar="S",
                        help="Gaussian jitter, std S mm per coordinate")  # fmt: skip
    robust.add_argument("--chain-noise-mm", nargs="+", default=[], metavar="CHAIN=S",
                        help="those chains' jitter instead of --input-noise-mm, e.g. "
                        "torso=8 left_leg=30 (chains: " + ", ".join(CHAIN_NAMES) + ")")  # fmt: skip
    robust.add_argument("--noise-frame", choices=NOISE_FRAMES, default="relative",
                        help="where the jitter is drawn: on the root-relative joints, or "
                        "on the joints with the root, then made root-relative as the service "
                        "does (default: %(default)s)")  # fmt: skip
    robust.add_argument("--bone-scale", type=float, default=0.0, metavar="F",
                        help="one scale per chain and window, uniform in [1-F, 1+F]")  # fmt: skip
    robust.add_argument("--drop-frames", type=float, default=0.0, metavar="P",
                        help="each observed frame missing with probability P")  # fmt: skip
    robust.add_argument("--perturb-seed", type=int, default=0, help="seeds the perturbation")
    service = StreamConfig()
    robust.add_argument(
        "--normalize-proportions", choices=PROPORTION_MODES,
        help="bring each observed window's chains to the model's bone lengths first "
        "('model'; 'stream' then gives the forecast the window's proportions back; 'off' "
        "not), as model.normalize_proportions and the service's setting do; default: as "
        "the predictor does (a model: as shipped or trained; a baseline: off)",
    )  # fmt: skip
    robust.add_argument("--input-filter", choices=("none", "one-euro"), default="none",
                        help="filter the observed frames as the service does "
                        "(StreamConfig.input_filter_*)")  # fmt: skip
    robust.add_argument("--filter-min-cutoff", type=float, metavar="HZ",
                        default=service.input_filter_min_cutoff_hz,
                        help="1€: cutoff at rest (less jitter, more lag)")  # fmt: skip
    robust.add_argument("--filter-beta", type=float, default=service.input_filter_beta,
                        help="1€: how fast the cutoff rises with speed")  # fmt: skip
    robust.add_argument("--filter-d-cutoff", type=float, metavar="HZ",
                        default=service.input_filter_d_cutoff_hz,
                        help="1€ filter: cutoff of the speed estimate")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print JSON on stdout")
    parser.add_argument("--save-predictions", metavar="FILE.npz", help="srnn8 predictions")
    return parser


def chain_noise(items: list[str]) -> tuple[tuple[str, float], ...]:
    """``["torso=8", "left_leg=30"]`` -> ``(("torso", 8.0), ("left_leg", 30.0))``; a
    malformed item is refused in one line (names and values are checked by
    :class:`~forecaster.evaluation.perturbation.Perturbation`)."""
    out = []
    for item in items:
        chain, sep, value = item.partition("=")
        try:
            sigma = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise ForecasterError(f"--chain-noise-mm takes CHAIN=S (mm), got {item!r}")
        out.append((chain, sigma))
    return tuple(out)


def _xyz_layout(predictor: Predictor, protocol: str) -> str:
    """The layout of an xyz predictor's input; the perturbation needs xyz dense256."""
    if protocol != "dense256":
        raise ForecasterError(
            "input perturbation, filtering and --normalize-proportions are for --protocol dense256"
        )
    rep = getattr(predictor, "representation", None) or "xyz"
    if rep != "xyz":
        raise ForecasterError(
            f"input perturbation and --normalize-proportions need an xyz predictor, not {rep}"
        )
    return getattr(predictor, "layout", None) or "h36m32"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        note_test_subject(args.subject)
        predictor = load_predictor(args.predictor, args.checkpoint, args.runtime)
        if args.mirror_average != "model" and args.predictor != "model":
            raise ForecasterError("--mirror-average is for --predictor model")
        if args.action_labels and args.predictor != "model":
            raise ForecasterError("--action-labels is for --predictor model")
        set_mirror_average(predictor, args.mirror_average)
        if args.layout:
            if args.predictor == "model" or args.protocol not in (None, "dense256"):
                raise ForecasterError("--layout is for a baseline with --protocol dense256")
            predictor.representation, predictor.layout = "xyz", args.layout
        protocol = args.protocol or protocol_for(predictor)  # an xyz baseline: dense256
        if args.save_predictions and protocol != "srnn8":
            raise ForecasterError("--save-predictions is for the srnn8 protocol")
        perturbation = Perturbation(
            args.input_noise_mm,
            args.bone_scale,
            args.drop_frames,
            args.perturb_seed,
            args.noise_frame,
            chain_noise(args.chain_noise_mm),
        )
        transform = None
        mode = args.normalize_proportions
        if mode is not None and args.predictor == "model":
            _xyz_layout(predictor, protocol)  # refuses expmap and other protocols
            set_normalize_proportions(predictor, mode)
        elif mode not in (None, "off"):
            layout = _xyz_layout(predictor, protocol)
            predictor = InProportions(predictor, layout, mode)
        if perturbation.active or args.input_filter != "none":
            layout = _xyz_layout(predictor, protocol)
            config = replace(
                StreamConfig(), layout=layout, buffer_frames=args.observed,
                input_filter_enabled=args.input_filter == "one-euro",
                input_filter_min_cutoff_hz=args.filter_min_cutoff,
                input_filter_beta=args.filter_beta,
                input_filter_d_cutoff_hz=args.filter_d_cutoff,
            )  # fmt: skip
            transform = service_input(perturbation, layout, config)
        ev = evaluate_predictor(
            predictor, protocol, args.data_dir, args.subject, args.actions,
            observed=args.observed, metric=args.metric,
            keep_predictions=bool(args.save_predictions), progress=not args.json,
            observed_transform=transform, action_labels=args.action_labels,
        )  # fmt: skip
        if args.save_predictions:
            save_predictions(ev, args.save_predictions)
        print(json.dumps(ev.to_json()) if args.json else format_table(ev))
        return 0

    return run_guarded("forecaster evaluate", body)


if __name__ == "__main__":
    raise SystemExit(main())
