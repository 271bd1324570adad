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
    content_sha256  SHA-256 of every other entry (:func:`content_digest`): loading
                  recomputes it, so a checkpoint copied on its own still fails, in one line,
                  when what it loads has changed since it was saved

Beside each file ``save_checkpoint`` writes ``<file>.sha256`` (``sha256sum -c`` format),
the SHA-256 of the file's bytes: where it is present, loading checks every byte. The
shipped models carry the inner digest and are also checked by their folder's manifest
(:mod:`forecaster.model.shipped`).

Files are written to a temporary name and renamed, so a run killed mid-write leaves the
previous checkpoint intact. A file that holds pickled objects other than tensors and plain
containers (which could run code when loaded) is refused, never loaded.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch

from forecaster.errors import ForecasterError
from forecaster.model.config import RunConfig
from forecaster.model.network import AMGAN
from forecaster.model.shipped import sha256

FORMAT = "forecaster-amgan/1"
REQUIRED = ("format", "config", "step", "n_features", "chain_dims", "normalizer", "model")
DIGEST = "content_sha256"


def content_digest(payload: dict[str, Any]) -> str:
    """Hex SHA-256 of a checkpoint's entries (all but :data:`DIGEST`), in a fixed order.

    Tensors contribute their dtype, shape and bytes; containers their items in key order;
    other values their ``repr``. So the digest depends on what loads, not on how torch
    laid the file out.
    """
    digest = hashlib.sha256()

    def feed(value: Any) -> None:
        if isinstance(value, torch.Tensor):
            flat = value.detach().cpu().contiguous().reshape(-1)
            digest.update(f"T{value.dtype}{tuple(value.shape)}".encode())
            digest.update(flat.view(torch.uint8).numpy().tobytes())
        elif isinstance(value, dict):
            digest.update(b"{")
            for key in sorted(value, key=repr):
                digest.update(repr(key).encode())
                feed(value[key])
            digest.update(b"}")
        elif isinstance(value, list | tuple):
            digest.update(b"[")
            for item in value:
                feed(item)
            digest.update(b"]")
        else:
            digest.update(repr(value).encode())

    feed({key: value for key, value in payload.items() if key != DIGEST})
    return digest.hexdigest()


def save_checkpoint(
    path: str | Path,
    model: AMGAN,
    config: RunConfig,
    step: int,
    normalizer: dict[str, list],
    training: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    weights: dict[str, Any] | None = None,
    sidecar: bool = True,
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
        sidecar: also write ``<path>.sha256`` (shipped models go without: the manifest
            checks them).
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
    payload[DIGEST] = content_digest(payload)
    tmp = path.with_name(path.name + ".tmp")
    digest_file = sidecar_path(path)
    try:
        torch.save(payload, tmp)
        if sidecar:
            digest_tmp = digest_file.with_name(digest_file.name + ".tmp")
            digest_tmp.write_text(f"{sha256(tmp)}  {path.name}\n")
        os.replace(tmp, path)
        if sidecar:
            os.replace(digest_tmp, digest_file)
    except (OSError, RuntimeError) as error:  # torch reports a missing folder as RuntimeError
        raise ForecasterError(f"cannot write checkpoint {path}: {error}") from None


def sidecar_path(path: Path) -> Path:
    """``RUN/best.pt`` -> ``RUN/best.pt.sha256``."""
    return path.with_name(path.name + ".sha256")


def _check_file_digest(path: Path) -> None:
    sidecar = sidecar_path(path)
    if not sidecar.is_file():
        return
    try:
        expected = sidecar.read_text().split()[0]
    except (OSError, UnicodeDecodeError, IndexError):
        raise ForecasterError(f"{sidecar}: unreadable (expected '<sha256>  {path.name}')") from None
    if sha256(path) != expected:
        raise ForecasterError(
            f"{path}: SHA-256 does not match {sidecar.name} (file corrupted or altered)"
        )


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Load a checkpoint's dict (``weights_only=True``), check its keys and its digest.

    Raises:
        ForecasterError: naming the file, when it is missing, truncated, not a checkpoint,
            holds objects that loading would have to run code for, or its content differs
            from what was saved.
    """
    path = Path(path)
    if not path.is_file():
        raise ForecasterError(f"checkpoint not found: {path}")
    _check_file_digest(path)
    try:
        with warnings.catch_warnings():
            # a plain pickle makes torch warn about its protocol before it is refused below
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        if "weights only load failed" in str(error).lower():
            raise ForecasterError(
                f"{path}: refused: it holds Python objects other than tensors and plain data, "
                "and loading them could run code (a forecaster checkpoint never does)"
            ) from None
        raise ForecasterError(f"{path}: not a readable checkpoint (truncated or corrupt)") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError):
        raise ForecasterError(
            f"{path}: not a readable checkpoint (truncated or not a torch file)"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ForecasterError(f"{path}: not a forecaster checkpoint (expected format {FORMAT})")
    missing = [key for key in REQUIRED if key not in payload]
    if missing:
        raise ForecasterError(f"{path}: checkpoint lacks {', '.join(missing)}")
    if DIGEST in payload and payload[DIGEST] != content_digest(payload):
        raise ForecasterError(
            f"{path}: content does not match its SHA-256 (corrupted or altered since it was saved)"
        )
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
