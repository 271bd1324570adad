"""The ``forecaster`` console script: one command, many subcommands.

Each subcommand lives in its own module exposing ``main(argv: list[str] | None) -> int``
(testable in-process); this file only dispatches. Modules are imported lazily so
``forecaster --help`` stays fast and nothing heavy runs at import.
"""

from __future__ import annotations

import importlib
import sys

# subcommand -> (module, one-line summary)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "evaluate": (
        "forecaster.reports.evaluate",
        "score a predictor on Human3.6M (srnn8 / dense256)",
    ),
    "train": ("forecaster.model.train", "train AM-GAN on Human3.6M (checkpoints, curves, resume)"),
    "export-onnx": ("forecaster.model.export", "export a checkpoint's generator to ONNX"),
    "serve": ("pipelines.serve", "run the streaming forecaster: frames in, predictions out"),
    "replay": ("pipelines.replay", "publish recorded motion files as live frame streams"),
    "estimate": (
        "pipelines.estimate",
        "live 3D pose from a camera, video or images (offline estimator) -> frames",
    ),
    "listen": ("pipelines.listen", "print predictions (JSON lines) or a live rate/latency summary"),
    "control": ("pipelines.control", "send one control command to a running service"),
    "record": ("pipelines.record", "record one frame or prediction stream to .npz/.csv"),
    "view": (
        "forecaster.viewer.command",
        "live viewer in the browser: streams, 3D skeletons, latency, controls",
    ),
    "bench": (
        "forecaster.bench.command",
        "latency benchmark: model-only and end to end (--soak too)",
    ),
    "demo": (
        "forecaster.demo.run",
        "the whole pipeline on a bundled clip, with controls and video",
    ),
    "render": (
        "forecaster.viz.render_command",
        "render recordings or predictions to MP4 / PNG strips",
    ),
    "paper-table": (
        "forecaster.reports.paper_table",
        "an expmap model's srnn8 table beside AM-GAN's published numbers, with counts",
    ),
    "evaluate-control": (
        "forecaster.reports.control_eval",
        "measure action transfer / chain control",
    ),
    "keys": (
        "forecaster.net.keys",
        "create CurveZMQ key pairs for serve --curve-dir and its clients",
    ),
    "soak": (
        "forecaster.bench.soak",
        "soak test: N streams against a real service, RSS and latency",
    ),
    "ablation": (
        "forecaster.reports.ablation",
        "the paper's Table 3: train and score AM-GAN with its parts switched off",
    ),
    "train-classifier": (
        "forecaster.model.action_classifier",
        "train an action-classifier bank (steering, judging control)",
    ),
    "model-card": ("forecaster.release.model_card", "write a shipped model's card from its run"),
    "package-model": (
        "forecaster.release.package_model",
        "ship a trained run as a named model (weights, ONNX, manifest)",
    ),
    "demo-clip": ("forecaster.demo.clip", "rebuild the demo's bundled clip from Human3.6M"),
}


def _usage() -> str:
    width = max(len(name) for name in SUBCOMMANDS)
    lines = ["usage: forecaster <command> [options]", "", "commands:"]
    for name, (_, summary) in SUBCOMMANDS.items():
        lines.append(f"  {name:<{width}}  {summary}")
    lines += ["", "Run 'forecaster <command> --help' for a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``forecaster <command> ...`` to the command's ``main``."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(_usage())
        return 0 if args else 2
    if args[0] == "--version":
        from forecaster import __version__

        print(f"forecaster {__version__}")
        return 0
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(
            f"forecaster: error: unknown command {name!r}; choose one of: {', '.join(SUBCOMMANDS)}",
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(SUBCOMMANDS[name][0])
    return int(module.main(rest))


if __name__ == "__main__":
    raise SystemExit(main())
