"""Checkpoints: a trained AM-GAN with everything needed to rebuild and use it.

A checkpoint is a ``torch.save`` of a dict of tensors and plain containers only, so it
loads with ``torch.load(..., weights_only=True)``:

    format        "forecaster-amgan/1"
    config        RunConfig.to_dict(): {"model": {...}, "train": {...}}
    step          generator steps taken
    n_features    D, modelled (used) features
    chain_dims    chain name -> indices into the D modelled features
    normalizer    forecaster.data.features.Normalizer.to_dict()
    model         AMGAN state dict (generator and critics)
    training      optional: optimiser states, RNG state, best score, wall time
    latent_bank   optional: (C, n_actions + 1, L) action-transfer targets
                  (forecaster.control.forecast)
    torso_template  optional: the canonical-frame template, mean pose and joint weights
                  (forecaster.data.canonical_frame.Template)

Files are written to a temporary name and renamed, so a run killed mid-write leaves the
previous checkpoint intact.
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from forecaster.errors import ForecasterError
from forecaster.model.config import RunConfig
from forecaster.model.network import AMGAN

FORMAT = "forecaster-amgan/1"
REQUIRED = ("format", "config", "step", "n_features", "chain_dims", "normalizer", "model")


def save_checkpoint(
    path: str | Path,
    model: AMGAN,
    config: RunConfig,
    step: int,
    normalizer: dict[str, list],
    training: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    weights: dict[str, Any] | None = None,
) -> None:
    """Write a checkpoint atomically.

    Args:
        path: destination file (e.g. ``RUN_DIR/last.pt``).
        model: the network.
        config: the run's configuration (``config.model`` must be the model's).
        step: generator steps taken.
        normalizer: ``Normalizer.to_dict()`` of the features the model reads.
        training: resume state (optimiser state dicts, RNG state, ...), tensors and
            plain containers only.
        extra: further optional entries (``latent_bank``, ``torso_template``).
        weights: the state dict stored as the model's (default ``model.state_dict()``;
            training passes the moving average of the weights).
    """
    path = Path(path)
    payload: dict[str, Any] = {
        "format": FORMAT,
        "config": config.to_dict(),
        "step": int(step),
        "n_features": model.n_features,
        "chain_dims": model.chain_dims,
        "normalizer": normalizer,
        "model": model.state_dict() if weights is None else weights,
    }
    if training is not None:
        payload["training"] = training
    payload.update(extra or {})
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(payload, tmp)
        os.replace(tmp, path)
    except OSError as error:
        raise ForecasterError(f"cannot write checkpoint {path}: {error}") from None


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint's dict (``weights_only=True``) and check its keys.

    Raises:
        ForecasterError: naming the file, when it is missing, truncated or not a checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise ForecasterError(f"checkpoint not found: {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, zipfile.BadZipFile, pickle.UnpicklingError, OSError) as error:
        first_line = str(error).strip().splitlines()[0] if str(error).strip() else type(error)
        raise ForecasterError(
            f"{path}: not a readable checkpoint (truncated or not a torch file): {first_line}"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ForecasterError(f"{path}: not a forecaster checkpoint (expected format {FORMAT})")
    missing = [key for key in REQUIRED if key not in payload]
    if missing:
        raise ForecasterError(f"{path}: checkpoint lacks {', '.join(missing)}")
    return payload


def load_checkpoint(path: str | Path) -> tuple[AMGAN, dict[str, Any]]:
    """Rebuild the model stored in a checkpoint.

    Args:
        path: a file written by :func:`save_checkpoint`.

    Returns:
        ``(model, meta)``: the model in eval mode, and the checkpoint's other entries with
        ``meta["config"]`` as a :class:`~forecaster.model.config.RunConfig`.

    Raises:
        ForecasterError: naming the file, when it is missing, truncated, not a checkpoint,
            or its weights do not fit its configuration.
    """
    payload = read_checkpoint(path)
    try:
        config = RunConfig.from_dict(payload["config"])
    except ForecasterError as error:
        raise ForecasterError(f"{path}: bad stored config: {error}") from None
    model = AMGAN(config.model, payload["n_features"], payload["chain_dims"])
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as error:
        raise ForecasterError(f"{path}: weights do not match the stored config: {error}") from None
    if "latent_bank" in payload:
        try:
            model.generator.set_latent_bank(payload["latent_bank"])
        except ForecasterError as error:
            raise ForecasterError(f"{path}: {error}") from None
    model.eval()
    meta = {key: value for key, value in payload.items() if key != "model"}
    meta["config"] = config
    return model, meta
