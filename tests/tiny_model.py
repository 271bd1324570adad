"""A tiny, perturbed xyz h36m17 AM-GAN with a random latent bank, for the control, export
and serving tests (built in memory or saved to ``tmp_path``; never a committed binary)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from forecaster.data.features import Normalizer, feature_chains, used_chains
from forecaster.model.checkpoint import save_checkpoint
from forecaster.model.config import ModelConfig, RunConfig
from forecaster.model.network import AMGAN
from forecaster.model.runtime import TorchPredictor

CONFIG = ModelConfig(
    encoder_hidden=16,
    decoder_hidden=16,
    latent=4,
    agg_hidden=16,
    local_critic_hidden=8,
    global_critic_hidden=8,
    action_embedding=3,
)


def synthetic_frames(batch: int = 4, frames: int = 60, seed: int = 0) -> np.ndarray:
    """(batch, frames, 51) root-relative xyz frames in mm (root joint at 0), smooth in time."""
    rng = np.random.RandomState(seed)
    pose = rng.uniform(-400, 400, 51)
    drift = np.cumsum(rng.normal(0, 8, (batch, frames, 51)), axis=1)
    out = pose + drift
    out[..., :3] = 0.0
    return out


def tiny_model(
    frames: np.ndarray | None = None, seed: int = 0, scale: float = 0.1
) -> tuple[AMGAN, Normalizer]:
    """A perturbed model (eval mode) over a normaliser fitted on ``frames`` (B, T, 51)."""
    frames = synthetic_frames() if frames is None else frames
    normalizer = Normalizer.fit(list(frames))
    chains = used_chains(feature_chains("xyz", "h36m17"), normalizer.used)
    model = AMGAN(CONFIG, normalizer.n_used, chains).eval()
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(scale * torch.randn(p.shape, generator=generator))
        bank = torch.randn(model.generator.latent_bank.shape, generator=generator)
        bank[:, -1] = 0.0  # the "no label" row
        model.generator.set_latent_bank(bank)
    return model, normalizer


def tiny_predictor(frames: np.ndarray | None = None, seed: int = 0) -> TorchPredictor:
    """:func:`tiny_model` behind the torch runtime."""
    model, normalizer = tiny_model(frames, seed)
    return TorchPredictor(model.generator, normalizer, CONFIG, "tiny")


def save_tiny_checkpoint(
    path: Path, frames: np.ndarray | None = None, seed: int = 0, mirror_average: bool = False
) -> Path:
    """Write :func:`tiny_model` as a checkpoint with its latent bank (shipped with
    ``model.mirror_average`` when asked); returns ``path``."""
    model, normalizer = tiny_model(frames, seed)
    save_checkpoint(
        path,
        model,
        RunConfig(model=dataclasses.replace(CONFIG, mirror_average=mirror_average)),
        3,
        normalizer.to_dict(),
        extra={"latent_bank": model.generator.latent_bank.clone()},
    )
    return path
