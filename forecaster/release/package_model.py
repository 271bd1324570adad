"""``forecaster package-model --run RUN --name default``: ship a trained model.

From ``RUN_DIR/best.pt`` it writes, into ``forecaster/assets/models`` (or ``--out-dir``):

* ``<name>.pt``: a slim checkpoint (no optimiser or RNG state) with the latent bank
  (``forecaster.control.forecast.build_latent_bank``, training subjects S1, S6, S7, S8, S9 only),
  what it was packaged from (``packaged_from``: run, checkpoint file, mirror averaging), the
  from-scratch recipe (``recipe``: the config of the oldest run its weights descend from by
  ``train.init_from``, what ``forecaster ablation`` retrains) and, for xyz models, the
  template of the canonical frame (``forecaster.data.canonical_frame``);
* ``<name>.onnx``: the same model as one ONNX graph carrying its metadata
  (``forecaster.model.export``);
* ``MANIFEST.json``: SHA-256 and size of every model file there (``forecaster.model.shipped``).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Any

from forecaster.arguments import command_parser
from forecaster.data.proportions import PROPORTION_MODES
from forecaster.errors import ForecasterError, run_guarded
from forecaster.model.shipped import MODELS_DIR, NAMES, write_manifest

PROG = "forecaster package-model"
BEST = "best.pt"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("--run", required=True, metavar="RUN_DIR", help=f"holds {BEST}")
    parser.add_argument("--name", required=True, choices=NAMES, help="shipped model name")
    parser.add_argument("--out-dir", default=str(MODELS_DIR), help=f"default {MODELS_DIR}")
    parser.add_argument("--data-dir", help="Human3.6M folder (default: as forecaster train)")
    parser.add_argument("--bank-windows", type=int, default=None, help="windows for the bank")
    parser.add_argument(
        "--checkpoint", default=BEST, metavar="FILE",
        help="which checkpoint in RUN_DIR to ship: best.pt (the best on S11 validation), "
        "last.pt, or a copy of last.pt taken at the step a schedule run chose "
        "(default: %(default)s)",
    )  # fmt: skip
    parser.add_argument(
        "--mirror-average", action="store_true",
        help="ship with model.mirror_average on: the point forecast averages the window's "
        "forecast with the mirrored forecast of its mirror image (for runs trained with "
        "train.augment_mirror; docs/results.md)",
    )  # fmt: skip
    parser.add_argument(
        "--normalize-proportions", choices=PROPORTION_MODES, default=None,
        help="ship with model.normalize_proportions set: each window's limbs are brought to "
        "the bone lengths of the model's skeleton before the forecast ('model'; 'stream' "
        "gives the forecast the window's proportions back; docs/robustness.md); default: "
        "as the run was trained",
    )  # fmt: skip
    return parser


def from_scratch_recipe(run: Path, config: dict[str, Any]) -> dict[str, Any] | None:
    """The config of the oldest run that ``run``'s weights descend from (``train.init_from``
    through run folders; ``config`` is ``run``'s own when it is not a run folder), or None
    when that run itself started from weights outside any run folder."""
    from forecaster.model.config import RunConfig
    from forecaster.release.model_card import lineage

    chain = lineage(run)
    oldest = chain[-1][1] if chain else config
    if oldest["train"].get("init_from"):
        return None
    return RunConfig.from_dict(oldest).to_dict()  # fields added since: their defaults


def package(
    run: Path,
    name: str,
    out_dir: Path,
    data_dir: str | None,
    windows: int | None,
    checkpoint: str = BEST,
    mirror_average: bool = False,
    normalize_proportions: str | None = None,
) -> dict[str, Any]:
    """Write ``<name>.pt``, ``<name>.onnx`` and the manifest; return the manifest entries.

    ``mirror_average`` turns ``model.mirror_average`` on in the shipped config and
    ``normalize_proportions`` (None: as trained) sets ``model.normalize_proportions``
    (inference settings: the weights are the run's).

    Raises:
        ForecasterError: a missing or damaged checkpoint, data that does not match the
            run's normaliser, or an unwritable folder.
    """
    from forecaster.control.forecast import BANK_WINDOWS, training_latent_bank
    from forecaster.data.canonical_frame import Template
    from forecaster.data.features import Normalizer
    from forecaster.model.checkpoint import load_checkpoint, save_checkpoint
    from forecaster.model.export import export_model

    model, meta = load_checkpoint(run / checkpoint)
    config = meta["config"]
    settings: dict[str, Any] = {"mirror_average": True} if mirror_average else {}
    if normalize_proportions is not None:
        settings["normalize_proportions"] = normalize_proportions
    if settings:
        config = replace(config, model=replace(config.model, **settings))
        meta = {**meta, "config": config}
    bank = training_latent_bank(model, meta, data_dir, windows or BANK_WINDOWS)
    model.generator.set_latent_bank(bank)
    extra: dict[str, Any] = {
        "latent_bank": bank,
        # how it was packaged, so the model card can print the command
        "packaged_from": {
            "run": str(run),
            "checkpoint": checkpoint,
            "mirror_average": config.model.mirror_average,
            "normalize_proportions": config.model.normalize_proportions,
        },
        "recipe": from_scratch_recipe(run, config.to_dict()),
    }
    if config.model.representation == "xyz":
        layout = config.model.layout
        extra["torso_template"] = Template.from_normalizer(
            Normalizer.from_dict(meta["normalizer"]), layout
        ).to_dict(layout)
    out_dir.mkdir(parents=True, exist_ok=True)
    shipped = out_dir / f"{name}.pt"
    save_checkpoint(  # no sidecar: MANIFEST.json checks shipped files
        shipped, model, config, meta["step"], meta["normalizer"], extra=extra, sidecar=False
    )
    graph = export_model(model, {**meta, **extra}, name)
    try:
        (out_dir / f"{name}.onnx").write_bytes(graph)
    except OSError as error:
        raise ForecasterError(f"cannot write {out_dir / name}.onnx: {error}") from None
    return write_manifest(out_dir)


def _run(args: argparse.Namespace) -> int:
    out_dir = Path(args.out_dir)
    if Path(args.checkpoint).name != args.checkpoint:
        raise ForecasterError(f"--checkpoint names a file in RUN_DIR, got {args.checkpoint!r}")
    entries = package(
        Path(args.run), args.name, out_dir, args.data_dir, args.bank_windows, args.checkpoint,
        args.mirror_average, args.normalize_proportions,
    )  # fmt: skip
    for file, entry in entries.items():
        print(f"{PROG}: {out_dir / file}  {entry['bytes']} bytes  sha256 {entry['sha256'][:16]}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Package a run; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _run(args))


if __name__ == "__main__":
    raise SystemExit(main())
