"""Write a shipped model's card from its training run, re-measuring every number.

``forecaster model-card --name default --run runs/default`` reads the run's
``config.json`` and ``metrics.csv``, evaluates the shipped model on the validation subject
S11 (dense256 for xyz models, srnn8 for expmap ones, plus dense256 for both), times one
25-to-25 forecast at batch 1 on one thread, and writes ``forecaster/assets/models/<name>.md``.
Every figure in the card is produced by this command; S5 is never read.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from forecaster.arguments import command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.evaluation.protocols import HORIZONS_MS
from forecaster.evaluation.scoring import Evaluation, evaluate_predictor, wrap_note
from forecaster.model.config import ModelConfig
from forecaster.model.runtime import set_mirror_average
from forecaster.model.shipped import MODELS_DIR, resolve
from forecaster.reports.evaluate import load_predictor


def _time_forecast(name: str, runtimes: tuple[str, ...]) -> dict[str, dict[str, float]]:
    """runtime -> p50 / p99 ms of one batch-1 forecast on one thread, back to back and
    paced one frame period apart (``forecaster.bench.model_latency``; timed before anything else
    runs in this process)."""
    from forecaster.bench.model_latency import ModelBenchConfig, run_model_bench

    config = ModelBenchConfig(name, runtimes, batches=(1,), threads=(1,), iterations=300)
    report = run_model_bench(config, lambda line: None)
    paced = {row["runtime"]: row for row in report["paced"]}
    return {
        row["runtime"]: {
            "p50_ms": row["p50_ms"],
            "p99_ms": row["p99_ms"],
            "paced_p50_ms": paced[row["runtime"]]["p50_ms"],
        }
        for row in report["runs"]
    }


def lineage(run: Path) -> list[tuple[Path, dict, list[dict]]]:
    """The run and the runs its weights started from (``train.init_from``), newest first:
    (run folder, config, metrics rows); a start outside a run folder ends the chain."""
    chain = []
    seen = set()
    while run not in seen and (run / "metrics.csv").is_file():
        seen.add(run)
        config = json.loads((run / "config.json").read_text())
        with open(run / "metrics.csv") as handle:
            chain.append((run, config, list(csv.DictReader(handle))))
        start = config["train"].get("init_from", "")
        if not start:
            break
        run = Path(start).parent
    return chain


def train_commands(chain: list[tuple[Path, dict, list[dict]]]) -> list[str]:
    """The ``forecaster train`` commands that rebuild a lineage, oldest first: each run as
    the overrides of its parent's config (the oldest: of the ``realtime`` preset)."""
    from forecaster.model.config import RunConfig, preset

    commands = []
    parent = preset("realtime").to_dict()
    base = "--preset realtime"
    for run, stored, _ in reversed(chain):
        config = RunConfig.from_dict(stored).to_dict()  # fields added since: their defaults
        sets = [
            f"--set {section}.{key}={json.dumps(value)}"
            for section in config
            for key, value in config[section].items()
            if key != "steps" and parent[section].get(key) != value
        ]
        steps = config["train"]["steps"]
        commands.append(f"forecaster train --out {run} {base} --steps {steps} " + " ".join(sets))
        parent, base = config, f"--config {run}/config.json"
    return commands


def _steering_classifier_lines(chain: list[tuple[Path, dict, list[dict]]]) -> list[str]:
    """How the steering classifier of a steered lineage was made (from its stored config)."""
    from forecaster.model.action_classifier import ClassifierBank
    from forecaster.model.config import checkpoint_paths

    paths = {
        p for _, c, _ in chain for p in checkpoint_paths(c["train"].get("steer_classifier", ""))
    }
    lines = []
    for path in sorted(paths):
        try:
            cfg = ClassifierBank.load(path).cfg
        except ForecasterError:
            lines.append(f"- steering classifier `{path}` (not on this machine)")
            continue
        lines.append(
            f"- steering classifier: `forecaster train-classifier --out {path} "
            f"--steps "
            f"{cfg.steps} --seed {cfg.seed} --hidden {cfg.hidden} --kernel {cfg.kernel} "
            f"--arch {cfg.arch} --layers {cfg.layers}` "
            "(training subjects only; not a classifier `evaluate-control` measures with)"
        )
    return lines


def _control_lines(name: str) -> list[str]:
    """The ``evaluate-control`` summary of an xyz model, as card lines."""
    from forecaster.data.h36m import VALIDATION_SUBJECTS, default_data_dir, load_subjects
    from forecaster.model.action_classifier import ClassifierBank
    from forecaster.reports.control_eval import CLASSIFIER, CROSS_CHECKS, evaluate_control

    subject = VALIDATION_SUBJECTS[0]
    seqs = load_subjects(default_data_dir(), [subject])
    predictor = load_predictor("model", name, "torch")
    cross = {p.stem: ClassifierBank.load(p) for p in CROSS_CHECKS if p.is_file()}
    absent = [p.name for p in CROSS_CHECKS if not p.is_file()]
    summary, _ = evaluate_control(predictor, ClassifierBank.load(CLASSIFIER), seqs, subject,
                                  6, progress=False, cross_check=cross)  # fmt: skip
    keys = ("transfer_success", "chain_success", "uncontrolled_kept", "max_speed_ratio",
            "max_accel_ratio", "bone_error_mm", "apd")  # fmt: skip
    lines = ["", f"## Control on {subject} (`forecaster evaluate-control --checkpoint {name}`)", ""]
    lines += ["| metric | value |", "|---|---|"]
    lines += [f"| {key} | {summary[key]:.3f} |" for key in keys]
    best, single = summary["best_of_10"], summary["single_sample"]
    lines.append(f"| best-of-10 / single MPJPE at 400 ms (mm) | {best['400']:.1f} / "
                 f"{single['400']:.1f} |")  # fmt: skip
    lines += [f"| (cross-check bank {name} not on this machine) | |" for name in absent]
    for judge, crossed in summary.get("cross_check", {}).items():
        for key in ("transfer_success", "chain_success", "uncontrolled_kept"):
            lines.append(f"| {key}, judged by `{judge}` ({crossed['arch']}) | "
                         f"{crossed[key]:.3f} |")  # fmt: skip
    return lines


def _table(ev: Evaluation) -> list[str]:
    digits = 3 if ev.metric.startswith("euler") else 1
    head = "| action | " + " | ".join(str(h) for h in HORIZONS_MS) + " |"
    lines = [head, "|---" * (len(HORIZONS_MS) + 1) + "|"]
    rows = ev.to_json()
    for action, row in [*rows["results"].items(), ("**average**", rows["average"])]:
        cells = " | ".join(f"{row[str(h)]:.{digits}f}" for h in HORIZONS_MS)
        lines.append(f"| {action} | {cells} |")
    note = wrap_note(ev)
    return [*lines, "", note[0].upper() + note[1:] + "."] if note else lines


def _data_line(train: dict) -> str:
    """The card's data paragraph, for a run that trained on S11 or kept it unseen."""
    licence = (
        "Licence: Human3.6M is for non-commercial research; these weights inherit that restriction."
    )
    if train.get("train_on_validation"):
        return (
            "Human3.6M expmap release, training subjects S1 S6 S7 S8 S9 and S11 (this copy's "
            "missing files skipped): the literature's protocol for final weights, with the "
            "schedule chosen on a run validated on S11 (its tables below). **These weights "
            "saw S11**, so the S11 tables of the shipped weights are not a held-out measure. "
            f"S5 (the test subject) is never read. {licence}"
        )
    return (
        "Human3.6M expmap release, training subjects S1 S6 S7 S8 S9 (this copy's missing "
        f"files skipped), validated on S11. S5 (the test subject) is never read. {licence}"
    )


def _start_line(chain: list[tuple[Path, dict, list[dict]]]) -> list[str]:
    """Where the oldest run of a lineage started, when that is not a run folder."""
    start = chain[-1][1]["train"].get("init_from", "")
    if not start or (Path(start).parent / "metrics.csv").is_file():
        return []
    return [
        f"- the oldest run started from the weights `{start}` (not a run folder; for a "
        "shipped model, its card in the git history of that file lists how it was made)"
    ]


def _package_lines(name: str, packaged_from: dict | None) -> list[str]:
    """The ``forecaster package-model`` command that shipped the weights (when recorded)."""
    if not packaged_from:
        return []
    command = (
        f"forecaster package-model --run {packaged_from['run']} --name {name} "
        f"--checkpoint {packaged_from['checkpoint']}"
    )
    if packaged_from.get("mirror_average"):
        command += " --mirror-average"
    proportions = packaged_from.get("normalize_proportions", "off")
    if proportions != "off":
        command += f" --normalize-proportions {proportions}"
    return [command]


# the model settings that act at inference only: packaging may set them (``package-model``)
INFERENCE_SETTINGS = ("mirror_average", "normalize_proportions")


def _shipped_settings_lines(trained: dict[str, Any], shipped: ModelConfig) -> list[str]:
    """The line over the card's configuration (``trained``: the run's ``model`` section;
    a setting it lacks had its default) naming the inference settings that the shipped
    file (``shipped``) sets otherwise."""
    defaults = ModelConfig()
    differ = [
        f"`model.{key}={json.dumps(getattr(shipped, key))}`"
        for key in INFERENCE_SETTINGS
        if trained.get(key, getattr(defaults, key)) != getattr(shipped, key)
    ]
    if not differ:
        return ["The run's `config.json`:", ""]
    return [
        "The run's `config.json`; the shipped file sets the inference settings "
        + " and ".join(differ)
        + " (`forecaster package-model`):",
        "",
    ]


def _validated_lines(
    validated: Path, checkpoint_name: str, protocols: list[str], mirror_average: bool
) -> list[str]:
    """S11 tables of the run that chose the schedule (its ``checkpoint_name``: best.pt, or
    last.pt for a schedule kept to its end), for weights that saw S11, scored with the
    shipped model's ``mirror_average``."""
    from forecaster.model.checkpoint import read_checkpoint

    checkpoint = validated / checkpoint_name
    step = int(read_checkpoint(checkpoint)["step"])
    predictor = load_predictor("model", str(checkpoint), "torch")
    set_mirror_average(predictor, "on" if mirror_average else "off")
    lines = ["", f"## Schedule run `{validated}`", ""]
    if mirror_average:
        lines += ["Scored as the shipped model is, with mirror averaging on.", ""]
    lines += ["Rebuild (the shipped run repeats it with `train.train_on_validation=true`):", ""]
    lines += ["```bash", *train_commands(lineage(validated)), "```"]
    for protocol in protocols:
        ev = evaluate_predictor(predictor, protocol, progress=True)
        lines += [
            "",
            f"## Schedule run `{validated}` ({checkpoint_name}, step {step}, S11 unseen): "
            f"{protocol}",
            "",
        ]
        lines += _table(ev)
    return lines


def _wall_time_line(step: int, wall_s: float, threads: int = 1) -> str:
    """The card's line on how long the run took to ``step`` with ``train.num_threads``
    torch threads: the run's own clock, which counts whatever else slowed the machine (the
    notes say what ran beside it)."""
    rate = f", {step / wall_s:.2f} steps/s on average" if wall_s > 0 else ""
    cores = "one CPU core" if threads == 1 else f"{threads} CPU threads"
    return (
        f"- wall time to that step: {wall_s / 60:.1f} min on {cores}{rate} (the run's "
        "own clock: whatever else ran on the machine slowed it)"
    )


def write_card(
    name: str,
    run: Path,
    runtimes: tuple[str, ...],
    validated: Path | None = None,
    notes: tuple[str, ...] = (),
    validated_checkpoint: str = "best.pt",
) -> Path:
    """Evaluate and time the shipped model ``name``; write its markdown card.

    ``validated``: the run, validated on S11, whose schedule a run that also trained on
    S11 used; the S11 tables of its ``validated_checkpoint`` go in the card."""
    timing = _time_forecast(name, runtimes)
    chain = lineage(run)
    _, config, rows = chain[0]
    checkpoint = resolve(name, ".pt")
    from forecaster.model.checkpoint import read_checkpoint

    shipped = read_checkpoint(checkpoint)
    shipped_step = int(shipped["step"])
    last = next(r for r in rows if int(r["step"]) == shipped_step)
    final = rows[-1]
    predictor = load_predictor("model", name, "torch")
    model = config["model"]
    protocols = ["srnn8", "dense256"] if model["representation"] == "expmap" else ["dense256"]
    tables = {p: evaluate_predictor(predictor, p, progress=True) for p in protocols}
    size_mb = sum(p.stat().st_size for p in MODELS_DIR.glob(f"{name}.*") if p.suffix != ".md")
    lines = [
        f"# Model card: `{name}`",
        "",
        f"AM-GAN, preset `realtime`, representation `{model['representation']}`, layout "
        f"`{model['layout']}`, action-conditioned: {model['action_conditioning']}.",
        "",
        "## Data",
        _data_line(config["train"]),
        "",
        "## Training",
        f"- shipped weights: step {shipped_step} of a {config['train']['steps']}-step "
        + (
            "run"
            if int(final["step"]) >= config["train"]["steps"]
            else f"schedule (stopped after step {final['step']})"
        )
        + f" at batch {config['train']['batch_size']}, lr {config['train']['lr']} (cosine to "
        f"x{config['train']['lr_min_ratio']})",
        _wall_time_line(
            shipped_step, float(last["wall_s"]), int(config["train"].get("num_threads", 1))
        ),
        f"- run: `forecaster train --preset realtime --out {run} ...` (config: "
        f"`{run}/config.json` as copied below)",
    ]
    for earlier, earlier_config, earlier_rows in chain[1:]:
        lines.append(
            f"- started from `{earlier}` ({earlier_rows[-1]['step']} steps, "
            f"{float(earlier_rows[-1]['wall_s']) / 60:.1f} min; steering weight "
            f"{earlier_config['train'].get('steer_weight', 0.0)})"
        )
    if len(chain) > 1:
        total = float(last["wall_s"]) + sum(float(r[-1]["wall_s"]) for _, _, r in chain[1:])
        lines.append(f"- training time in all: {total / 60:.1f} min")
    if predictor.config.mirror_average:
        lines.append(
            "- served with mirror averaging (`model.mirror_average`; `forecaster package-model "
            "--mirror-average` turns it on): each point forecast is the mean of the window's "
            "forecast and the mirror image of the forecast of its mirror image, one batch of "
            "twice the rows (the latency below includes it); `forecaster evaluate "
            "--mirror-average off` scores the network alone"
        )
    if predictor.config.normalize_proportions != "off":
        lines.append(
            "- served with its limbs brought to the training skeleton's bone lengths "
            f"(`model.normalize_proportions={predictor.config.normalize_proportions}`; "
            "`forecaster package-model --normalize-proportions` sets it): before each "
            "forecast, each chain of the window is rescaled by one factor to the model's "
            "proportions (`forecaster.data.proportions`; mocap passes unchanged), so "
            + ("the forecast has the model's bone lengths"
               if predictor.config.normalize_proportions == "model"
               else "the forecast, given the window's factors back, has the stream's")
            + "; `forecaster evaluate --normalize-proportions off` scores the model without it"
        )  # fmt: skip
    lines += [f"- {note}" for note in notes]
    lines += _start_line(chain)
    lines += _steering_classifier_lines(chain)
    lines += ["- rebuild, oldest run first:", "", "```bash", *train_commands(chain)]
    lines += [*_package_lines(name, shipped.get("packaged_from")), "```"]
    lines += [
        "",
        "## Size and latency",
        f"- files: {size_mb / 1e6:.2f} MB ({checkpoint.name} and its ONNX graph)",
    ]
    for rt, t in timing.items():
        lines.append(
            f"- one 25-to-25 forecast, batch 1, one thread, {rt}: p50 {t['p50_ms']:.2f} ms, "
            f"p99 {t['p99_ms']:.2f} ms back to back; p50 {t['paced_p50_ms']:.2f} ms at one "
            "call per 40 ms frame"
        )
    for protocol, ev in tables.items():
        lines += ["", f"## Validation on S11: {protocol} ({ev.metric})", ""]
        lines += _table(ev)
    if validated is not None:
        lines += _validated_lines(
            validated, validated_checkpoint, protocols, predictor.config.mirror_average
        )
    if model["representation"] == "xyz":
        lines += _control_lines(name)
    lines += [
        "",
        f"Measured by `forecaster model-card --name {name} --run {run}"
        + (f" --validated-run {validated}" if validated is not None else "")
        + (
            f" --validated-checkpoint {validated_checkpoint}"
            if validated is not None and validated_checkpoint != "best.pt"
            else ""
        )
        + "`"
        + (", with the training section's notes as `--note` lines" if notes else "")
        + ".",
        "",
        "## Configuration",
        "",
        *_shipped_settings_lines(model, predictor.config),
        "```json",
        json.dumps(config, indent=1),
        "```",
        "",
    ]
    out = MODELS_DIR / f"{name}.md"
    out.write_text("\n".join(lines))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = command_parser(
        "forecaster model-card",
        "Re-measure a shipped model and write its model card.",
    )
    parser.add_argument(
        "--name", required=True, choices=("default", "benchmark"), help="the shipped model"
    )
    parser.add_argument("--run", required=True, type=Path, help="the training run folder")
    parser.add_argument(
        "--runtimes", nargs="+", default=["torch", "onnx"], help="runtimes to time it on"
    )
    parser.add_argument(
        "--note",
        action="append",
        default=[],
        help="a line for the card's training section that the run folder cannot tell, "
        "e.g. how a run was resumed (repeatable)",
    )
    parser.add_argument(
        "--validated-run",
        type=Path,
        help="for weights that also trained on S11: the S11-validated run that chose their "
        "schedule (the S11 tables of its --validated-checkpoint go in the card)",
    )
    parser.add_argument(
        "--validated-checkpoint",
        default="best.pt",
        metavar="FILE",
        help="which checkpoint of --validated-run the tables score: best.pt (default), or "
        "last.pt where the shipped weights ran their schedule to its end",
    )
    args = parser.parse_args(argv)

    def body() -> int:
        if not (args.run / "metrics.csv").is_file():
            raise ForecasterError(f"{args.run} holds no metrics.csv (not a training run)")
        validated = args.validated_run
        chosen = args.validated_checkpoint
        if Path(chosen).name != chosen:
            raise ForecasterError(f"--validated-checkpoint names a file in the run, got {chosen!r}")
        if validated is None and chosen != "best.pt":
            raise ForecasterError("--validated-checkpoint needs --validated-run")
        if validated is not None and not (validated / chosen).is_file():
            raise ForecasterError(f"{validated} holds no {chosen} (not a training run's file)")
        notes = tuple(args.note)
        print(write_card(args.name, args.run, tuple(args.runtimes), validated, notes, chosen))
        return 0

    return run_guarded("forecaster model_card", body)


if __name__ == "__main__":
    raise SystemExit(main())
