"""Controlled forecasting: action transfer and per-chain control, one batched call.

AM-GAN, "Action transfer": the decoder's latent code moves from z1 (encoded from the
observed motion) to z2 (a code of the target action) over a few transition frames (the
paper shows six). "Fine-grained pose control": chosen chains generate the target action
from the first frame while the others continue the observed motion; the aggregation
layer (eq. 3) makes the whole pose coherent. Here z2 comes from the generator's latent
bank, the mean posterior of each chain over the training windows of each action
(:func:`build_latent_bank`), and a control is a per-chain, per-frame ``blend`` weight
(``forecaster.model.network.Generator.generate``):

* transfer to ``action``: every chain's weight ramps 0 -> 1 over ``transition`` frames,
  frame t getting ``(t + 1) / (transition + 1)`` until it reaches 1;
* ``chain_actions``: the named chains get weight 1 from the first frame, with their own
  target; the others keep the observed motion (or transfer, when ``action`` is given).
  Every chain named is the same as transfer with ``transition=0``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from forecaster.errors import ForecasterError
from forecaster.model.control_inputs import PAPER_TRANSITION, control_inputs

if TYPE_CHECKING:
    import torch

    from forecaster.model.network import AMGAN, Generator
    from forecaster.model.training_data import TrainingData

BANK_WINDOWS = 16_384  # training windows averaged into the bank (~1000 per action)
BANK_BATCH = 512


def forecast(
    model: Any,
    observed: np.ndarray,
    horizon: int = 25,
    action: str | None = None,
    transition: int = PAPER_TRANSITION,
    chain_actions: Mapping[str, str] | None = None,
    source_action: str | None = None,
    samples: int = 1,
    seed: int | None = None,
) -> np.ndarray:
    """Forecast with control, every mode through one batched model call.

    Args:
        model: a ``TorchPredictor`` or ``OnnxPredictor`` (``forecaster.model.runtime``), or a
            shipped model name / checkpoint path (loaded with the torch runtime).
        observed: (B, T_obs, D) raw features (the model's representation and units).
        horizon: frames to predict.
        action: action transfer target for every chain (None: no transfer).
        transition: frames over which the transfer ramps in (paper: 6; 0 = at once).
        chain_actions: chain name -> action for chain control (weight 1 from frame 0).
        source_action: label of the observed motion (None: no label).
        samples: K forecasts per row, each with its own latent draws.
        seed: seeds the draws. With ``samples=1`` and no seed the posterior mean is used
            (z = mu, the deterministic forecast ``predict`` gives).

    Returns:
        (B, K, horizon, D) float64, always four axes (K = ``samples``, 1 included).

    Raises:
        ForecasterError: unknown action or chain names, bad shapes, ``samples < 1``.
    """
    predictor = _predictor(model)
    observed = np.asarray(observed, dtype=np.float64)
    if observed.ndim != 3:
        raise ForecasterError(f"observed frames must be (B, T, D), got shape {observed.shape}")
    if samples < 1:
        raise ForecasterError(f"samples must be >= 1, got {samples}")
    batch, chains = observed.shape[0], predictor.chain_names
    controls = control_inputs(
        chains, batch * samples, horizon, action, transition, chain_actions, source_action
    )
    noise = None
    if samples > 1 or seed is not None:
        shape = (batch * samples, len(chains), predictor.config.latent)
        noise = np.random.default_rng(seed).standard_normal(shape).astype(np.float32)
    future = predictor.predict(
        np.repeat(observed, samples, axis=0),  # rows b * K + k
        horizon,
        controls.actions,
        noise,
        controls.target_actions,
        controls.blend,
    )
    return future.reshape(batch, samples, horizon, -1)


def _predictor(model: Any) -> Any:
    if isinstance(model, str | Path):
        from forecaster.model.runtime import load_predictor

        return load_predictor(str(model))
    if not hasattr(model, "predict") or not hasattr(model, "chain_names"):
        raise ForecasterError(
            f"expected a TorchPredictor, an OnnxPredictor or a checkpoint, got {type(model)}"
        )
    return model


def training_latent_bank(
    model: AMGAN,
    meta: Mapping[str, Any],
    data_dir: str | Path | None = None,
    windows: int = BANK_WINDOWS,
) -> torch.Tensor:
    """The latent bank ``forecaster package-model`` ships for a checkpoint.

    A training run's checkpoints carry no bank (it is built once, from the final weights,
    when a run is packaged); this builds the same one, :func:`build_latent_bank` over the
    run's own training data, so a run can be measured as it would ship.

    Args:
        model: the checkpoint's model (``forecaster.model.checkpoint.load_checkpoint``).
        meta: that checkpoint's other entries (its ``config`` and ``normalizer``).
        data_dir: the Human3.6M expmap release (None: the default folder).
        windows: how many training windows to average.

    Raises:
        ForecasterError: the data there do not match the checkpoint's normaliser.
    """
    from forecaster.data.features import Normalizer
    from forecaster.model.training_data import load_data

    data = load_data(meta["config"], data_dir)
    if not data.normalizer.matches(Normalizer.from_dict(meta["normalizer"])):
        raise ForecasterError(
            f"the training data under {data_dir or 'the default data folder'} do not match "
            "the checkpoint's normaliser (other data or representation?)"
        )
    return build_latent_bank(model.generator, data, windows)


def build_latent_bank(
    generator: Generator, data: TrainingData, windows: int = BANK_WINDOWS
) -> torch.Tensor:
    """The action-transfer targets: mean posterior mu per chain and action.

    Averages over the first ``windows`` of ``data.train``: random windows of the
    training subjects only (S1, S6, S7, S8, S9; never the test subject S5), with their
    sequence's action label.

    Args:
        generator: the trained generator (its normaliser must be ``data.normalizer``).
        data: the run's training data (``forecaster.model.training_data.load_data``).
        windows: how many training windows to average.

    Returns:
        (C, n_actions + 1, L) float32; rows of actions without windows, and the last
        ("no label") row, are zeros.
    """
    import torch

    bank = torch.zeros_like(generator.latent_bank)  # (C, A + 1, L)
    counts = torch.zeros(bank.shape[1])
    dataset = data.train
    total = min(windows, len(dataset))
    with torch.inference_mode():
        for start in range(0, total, BANK_BATCH):
            items = [dataset[i] for i in range(start, min(total, start + BANK_BATCH))]
            observed = torch.stack([item[0] for item in items])  # (b, T_obs, D)
            labels = torch.stack([item[2] for item in items])  # (b,)
            mu, _ = generator.posterior(observed)  # (b, C, L)
            bank.index_add_(1, labels, mu.transpose(0, 1))
            counts.index_add_(0, labels, torch.ones(len(items)))
    return bank / counts.clamp_min(1)[None, :, None]
