"""Trained AM-GAN models behind the predictor interface of ``forecaster.predictors``.

:class:`TorchPredictor` takes raw features (expmap radians or xyz millimetres, the
representation and layout the checkpoint was trained on), normalises them, keeps the
modelled dimensions, runs the generator and maps the result back:

    observed (B, T_obs, D_raw)  ->  future (B, horizon, D_raw) float64

Dimensions the model does not predict (constant in training) repeat the last observed
frame. Horizons beyond the model's 25 frames are rolled out by feeding predictions back
as observations. Per-chain action control: ``predict(..., actions=...)``, see
:func:`chain_action_indices`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from forecaster.config import ModelConfig
from forecaster.errors import ForecasterError
from forecaster.features import Normalizer
from forecaster.h36m import ACTIONS, action_index
from forecaster.model import Generator

Actions = Any  # None | int | str | Mapping[str, int | str | None] | Sequence[Mapping] | ndarray


def chain_action_indices(
    actions: Actions, chain_names: Sequence[str], batch: int, n_actions: int = len(ACTIONS)
) -> np.ndarray:
    """Turn an action request into one action index per batch row and chain.

    Args:
        actions: None (no label anywhere); one action (index or name) for every chain;
            a mapping chain name -> action (index, name or None; absent chains get no
            label); a sequence of B such mappings, one per row; or an integer array of
            shape (C,) or (B, C) in ``chain_names`` order. -1 or None means "no label".
        chain_names: the model's chains, in order.
        batch: B.
        n_actions: number of action labels (index ``n_actions`` also means no label).

    Returns:
        (B, C) int64, each in ``-1 .. n_actions``.

    Raises:
        ForecasterError: an unknown action or chain name, an index out of range, or an
            array of the wrong shape.
    """
    n_chains = len(chain_names)
    if actions is None:
        return np.full((batch, n_chains), -1, dtype=np.int64)
    if isinstance(actions, int | str | np.integer):
        return np.full((batch, n_chains), _index(actions, n_actions), dtype=np.int64)
    if isinstance(actions, Mapping):
        return np.repeat(_row(actions, chain_names, n_actions)[None], batch, axis=0)
    if isinstance(actions, Sequence) and actions and isinstance(actions[0], Mapping):
        if len(actions) != batch:
            raise ForecasterError(f"got {len(actions)} per-row action mappings for {batch} rows")
        return np.stack([_row(row, chain_names, n_actions) for row in actions])
    array = np.asarray(actions)
    if not np.issubdtype(array.dtype, np.integer) or array.shape not in (
        (n_chains,),
        (batch, n_chains),
    ):
        raise ForecasterError(
            f"actions must be integers of shape ({n_chains},) or ({batch}, {n_chains}) "
            f"for chains {', '.join(chain_names)}; got {array.dtype} {array.shape}"
        )
    if array.min() < -1 or array.max() > n_actions:
        raise ForecasterError(f"action indices must be in -1..{n_actions}, got {array.tolist()}")
    return np.broadcast_to(array, (batch, n_chains)).astype(np.int64)


def _index(action: int | str | None, n_actions: int) -> int:
    if action is None:
        return -1
    if isinstance(action, str):
        return action_index(action)
    if not -1 <= int(action) <= n_actions:
        raise ForecasterError(f"action index must be in -1..{n_actions}, got {action}")
    return int(action)


def _row(mapping: Mapping, chain_names: Sequence[str], n_actions: int) -> np.ndarray:
    unknown = sorted(set(mapping) - set(chain_names))
    if unknown:
        raise ForecasterError(
            f"unknown chain {unknown[0]!r}; this model's chains are: {', '.join(chain_names)}"
        )
    return np.array([_index(mapping.get(name), n_actions) for name in chain_names], np.int64)


class TorchPredictor:
    """A trained generator run with torch (eager, CPU).

    Not thread-safe: call it from one thread at a time.

    Args:
        generator: the trained generator (its mode is left alone: noise is always passed).
        normalizer: the normaliser of the features it was trained on.
        config: the model configuration (representation, layout, frame counts).
        name: the predictor's name in tables and messages.
    """

    runtime = "torch"

    def __init__(
        self, generator: Generator, normalizer: Normalizer, config: ModelConfig, name: str = "amgan"
    ) -> None:
        self.generator = generator
        self.normalizer = normalizer
        self.config = config
        self.name = name
        self.representation = config.representation
        self.layout = config.layout
        self.chain_names = generator.chain_names

    @classmethod
    def from_checkpoint(cls, path: str | Path, name: str | None = None) -> TorchPredictor:
        """Load a checkpoint written by ``forecaster train``.

        Raises:
            ForecasterError: the file is missing, truncated or not a checkpoint.
        """
        from forecaster.checkpoint import load_checkpoint

        model, meta = load_checkpoint(path)
        normalizer = Normalizer.from_dict(meta["normalizer"])
        return cls(model.generator, normalizer, meta["config"].model, name or Path(path).stem)

    def predict(
        self,
        observed: np.ndarray,
        horizon: int,
        actions: Actions = None,
        noise: np.ndarray | None = None,
    ) -> np.ndarray:
        """Forecast ``horizon`` frames.

        Args:
            observed: (B, T_obs, D_raw) raw features, oldest first; the last
                ``config.observed`` frames are used (fewer are padded with the first).
            horizon: frames to predict.
            actions: per-chain action request (see :func:`chain_action_indices`).
            noise: optional (B, C, L) latent draws; None = the posterior mean.

        Returns:
            (B, horizon, D_raw) float64 predicted raw features.

        Raises:
            ForecasterError: bad shapes or actions.
        """
        observed = np.asarray(observed, dtype=np.float64)
        d_raw = self.normalizer.mean.shape[0]
        if observed.ndim != 3 or observed.shape[1] < 1 or observed.shape[2] != d_raw:
            raise ForecasterError(
                f"observed frames must be (B, T, {d_raw}) {self.representation} features, "
                f"got shape {observed.shape}"
            )
        if horizon < 1:
            raise ForecasterError(f"horizon must be >= 1, got {horizon}")
        batch, t_obs = observed.shape[:2]
        window = self.normalizer.normalize(observed[:, -self.config.observed :])
        if t_obs < self.config.observed:
            pad = np.repeat(window[:, :1], self.config.observed - t_obs, axis=1)
            window = np.concatenate([pad, window], axis=1)
        codes = torch.from_numpy(
            chain_action_indices(actions, self.chain_names, batch, self.config.n_actions)
        )
        shape = (batch, len(self.chain_names), self.config.latent)
        if noise is None:
            draws = torch.zeros(shape)
        elif np.shape(noise) == shape:
            draws = torch.as_tensor(noise, dtype=torch.float32)
        else:
            raise ForecasterError(f"noise must have shape {shape}, got {np.shape(noise)}")
        future = self._roll_out(torch.from_numpy(window), horizon, codes, draws)
        return self.normalizer.denormalize(future, fill=observed[:, -1:])

    def _roll_out(
        self, window: torch.Tensor, horizon: int, actions: torch.Tensor, noise: torch.Tensor
    ) -> np.ndarray:
        """(B, T_obs, n_used) normalised window -> (B, horizon, n_used) predictions."""
        blocks = []
        produced = 0
        with torch.inference_mode():
            while produced < horizon:
                block = self.generator(window, actions, noise)  # (B, T_fut, n_used)
                blocks.append(block)
                produced += block.shape[1]
                window = torch.cat([window, block], dim=1)[:, -self.config.observed :]
        return torch.cat(blocks, dim=1)[:, :horizon].numpy().astype(np.float64)


def load_predictor(checkpoint: str, runtime: str = "torch") -> TorchPredictor:
    """A predictor from a shipped model name (``default``, ``benchmark``) or a path.

    Raises:
        ForecasterError: an unknown runtime, or a missing/damaged checkpoint.
    """
    from forecaster.manifest import resolve

    if runtime != "torch":
        raise ForecasterError(f"runtime {runtime!r} is not available yet; use --runtime torch")
    return TorchPredictor.from_checkpoint(resolve(checkpoint, ".pt"))
