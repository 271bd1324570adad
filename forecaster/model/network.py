"""AM-GAN: Aggregated Multi-GANs for Controlled 3D Human Motion Prediction (AAAI 2021).

The network of the paper's "Architecture Overview", one sub-GAN per kinematic chain
(torso and four limbs) plus a global GAN:

* ``ChainGenerator`` (one per chain, built from the chain's feature indices): a VAE whose
  GRU encoder maps the chain's observed frames to z_j (eq. 1) and whose GRU decoder
  generates the chain's future frames recursively from z_j (eq. 2). Each decoder step
  reads the previous predicted frame, z_j and an optional action embedding, and adds a
  velocity to the previous frame; the velocity layer starts at zero, so an untrained
  decoder repeats the last observed frame (the zero-velocity baseline). Both GRUs also
  read each frame's velocity (its difference from the frame before), scaled to unit
  variance with statistics of the training data: normalised velocities are ~10x smaller
  than normalised poses, and without the explicit, scaled velocity a small GRU learns
  the motion's momentum several times more slowly.
* ``Aggregation`` (eq. 3): a fully connected layer mapping the five chains' outputs and
  latent contexts to the whole future pose sequence, as a residual correction (zero at
  initialisation) on top of the chain outputs scattered back into the pose vector;
  optionally (``model.aggregation_observed_frames``; not in the paper) it also reads the
  observed frames before the last, as offsets from it.
* ``smoothing.InputSmoother`` (optional, ``model.input_smoothing_taps``; not in the paper):
  a learned causal smoothing of the observed frames and of the decoder's start frame and velocity,
  gated by the window's roughness, for jittered pose-estimator input (docs/robustness.md).
* ``denoising.WindowDenoiser`` (optional, ``model.input_denoiser``; not in the
  paper): a Wiener filter of the whole observed window, fitted on the training windows,
  ahead of the smoother; with ``denoising.NoiseLevelInputs`` (``model.
  input_denoiser_level_inputs``) the jitter level it reads also enters the decoders and
  the linear forecast's blend.
* ``linear_forecast.LinearForecast`` (optional, ``model.linear_forecast_frames``; not in
  the paper): a ridge regression of the future on the last observed frames, blended with
  the aggregated forecast frame by frame, with learned weights.
* ``cross_chain.CrossChainStart`` and ``CrossChainFrames`` (optional,
  ``model.cross_chain_start`` / ``model.cross_chain_frames``; not in the paper): every
  chain's encoder state read into each chain decoder's initial state, and every chain's
  previous frame into each decoder step.
* ``Generator``: the chains plus aggregation, ``forward(observed, actions, noise)``,
  free of data-dependent control flow so it traces to ONNX. Control ("Action transfer",
  "Fine-grained pose control"): optional ``target_actions`` and a per-chain, per-step
  ``blend`` move each chain's decoder context from the observed motion's
  [z1_j, emb(source)] to the target's [z2_j, emb(target)], z2_j from a latent bank of
  mean posteriors per chain and action (``forecaster.control.forecast.build_latent_bank``).
* ``Critic``: the three-layer fully connected critic used both per chain (local, eq. 4)
  and over the aggregated pose (global, eq. 7).
* ``AMGAN``: the generator and its critics, as one module for training and checkpoints.

Inputs are normalised features ``(B, T, D)`` float32; ``chain_dims`` names which of the
D features belong to each chain. The losses (eqs. 4-9) live in ``forecaster.model.losses``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from forecaster.errors import ForecasterError
from forecaster.model.config import ModelConfig
from forecaster.model.cross_chain import CrossChainFrames, CrossChainStart
from forecaster.model.denoising import NoiseLevelInputs, WindowDenoiser, WindowPrior
from forecaster.model.linear_forecast import LinearFit, LinearForecast
from forecaster.model.smoothing import InputSmoother

WHOLE_BODY = "body"  # the single chain when sub-GANs are switched off
LEAKY_SLOPE = 0.2  # of the aggregation and critic activations (DCGAN/WGAN-GP practice)
MIN_VELOCITY_STD = 1e-6  # guards the velocity scale of (nearly) still features


class GeneratorOutput(NamedTuple):
    """What one generator pass produces, for the losses.

    Attributes:
        future: (B, T_fut, D) aggregated future pose sequence P'.
        chains: (B, T_fut, D) the chain outputs C'_j scattered into the pose vector,
            before aggregation.
        mu: (B, C, L) posterior means of z, one row per chain.
        logvar: (B, C, L) posterior log-variances of z.
    """

    future: torch.Tensor
    chains: torch.Tensor
    mu: torch.Tensor
    logvar: torch.Tensor


class ChainGenerator(nn.Module):
    """The generator of one sub-GAN: a GRU VAE over one kinematic chain (eqs. 1-2).

    Args:
        config: model sizes.
        n_dims: number of features in this chain.
    """

    def __init__(self, config: ModelConfig, n_dims: int) -> None:
        super().__init__()
        self.encoder = nn.GRUCell(2 * n_dims, config.encoder_hidden)  # [frame, velocity]
        self.posterior = nn.Linear(config.encoder_hidden, 2 * config.latent)
        context = config.latent
        self.action_embedding: nn.Embedding | None = None
        if config.action_conditioning:
            # one extra row: the "no label" embedding
            self.action_embedding = nn.Embedding(config.n_actions + 1, config.action_embedding)
            context += config.action_embedding
        self.initial_hidden = nn.Linear(context, config.decoder_hidden)
        # input: [previous frame, its velocity, context]
        self.decoder = nn.GRUCell(2 * n_dims + context, config.decoder_hidden)
        self.velocity = nn.Linear(config.decoder_hidden, n_dims)
        nn.init.zeros_(self.velocity.weight)
        nn.init.zeros_(self.velocity.bias)

    def context(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """What every decoder step reads besides the previous frame and its velocity.

        Args:
            z: (B, L) latent code.
            action: (B,) int64 action index, ``n_actions`` meaning "no label".

        Returns:
            (B, L + A) z with the action embedding (A = 0 without action conditioning).
        """
        if self.action_embedding is None:
            return z
        return torch.cat([z, self.action_embedding(action)], dim=-1)


class Aggregation(nn.Module):
    """The aggregation layer (eq. 3): chains and latent contexts to the whole pose.

    Computes ``P' = scatter(C'_1..C'_5) + FC([C'_1..C'_5, z_1..z_5])``; the last layer
    starts at zero, so at initialisation P' is exactly the chains' own prediction. With
    ``model.aggregation_observed_frames`` = K > 0 (not in the paper) the FC also reads the
    K observed frames before the last, each as its offset from the last one: a direct
    path from the observed motion to the whole future, as the MLP forecasters over
    time have (siMLPe, Guo et al. 2023), beside the chains' recursive one.

    Args:
        config: model sizes.
        n_features: D, features per pose.
        n_chains: C, number of chains.
    """

    def __init__(self, config: ModelConfig, n_features: int, n_chains: int) -> None:
        super().__init__()
        size = config.predicted * n_features
        self.observed_frames = config.aggregation_observed_frames
        reads = size + n_chains * config.latent + self.observed_frames * n_features
        self.hidden = nn.Linear(reads, config.agg_hidden)
        self.activation = nn.LeakyReLU(LEAKY_SLOPE)
        self.correction = nn.Linear(config.agg_hidden, size)
        self.dropout = config.aggregation_dropout  # training only (``model.aggregation_dropout``)
        nn.init.zeros_(self.correction.weight)
        nn.init.zeros_(self.correction.bias)

    def forward(
        self, chains: torch.Tensor, z: torch.Tensor, observed: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Aggregate.

        Args:
            chains: (B, T_fut, D) chain outputs scattered into the pose vector.
            z: (B, C, L) latent codes.
            observed: (B, T_obs, D) the observed frames as the encoders read them; read
                only with ``model.aggregation_observed_frames`` (then required).

        Returns:
            (B, T_fut, D) aggregated future poses.
        """
        parts = [chains.flatten(1), z.flatten(1)]
        if self.observed_frames:
            if observed is None:
                raise ForecasterError("this aggregation reads the observed frames: pass them")
            earlier = observed[:, -self.observed_frames - 1 : -1]  # the K before the last
            parts.append((earlier - observed[:, -1:]).flatten(1))  # offsets from the last frame
        flat = torch.cat(parts, dim=-1)  # (B, T*D + C*L [+ K*D])
        hidden = self.activation(self.hidden(flat))
        if self.dropout:
            hidden = F.dropout(hidden, self.dropout, self.training)
        correction = self.correction(hidden)  # (B, T*D)
        return chains + correction.view_as(chains)


class Generator(nn.Module):
    """Sub-GAN generators plus aggregation: observed poses to future poses.

    The five chain decoders run as one batched GRU (their weights stacked along a chain
    axis, chain features zero-padded to the widest chain): the same arithmetic as
    stepping each chain's ``GRUCell`` in turn, with a fifth of the operator calls.

    Args:
        config: model sizes.
        n_features: D, features per pose.
        chain_dims: chain name -> indices into the D features (a partition of range(D)).
    """

    def __init__(
        self, config: ModelConfig, n_features: int, chain_dims: dict[str, list[int]]
    ) -> None:
        super().__init__()
        self.chain_names = tuple(chain_dims)
        self.chain_sizes = [len(indices) for indices in chain_dims.values()]
        self.width = max(self.chain_sizes)  # chains are zero-padded to this many features
        self.horizon = config.predicted
        self.latent = config.latent
        self.no_label = config.n_actions
        self.recurrent_dropout = config.recurrent_dropout  # training only
        self.chains = nn.ModuleList(ChainGenerator(config, size) for size in self.chain_sizes)
        order = torch.tensor([i for indices in chain_dims.values() for i in indices])
        self.register_buffer("order", order, persistent=False)  # chain-major feature order
        self.register_buffer("inverse_order", torch.argsort(order), persistent=False)
        # chain-major and zero-padded: feature n_features (a zero appended) fills the padding
        padded = torch.full((len(self.chain_sizes), self.width), n_features)
        for j, indices in enumerate(chain_dims.values()):
            padded[j, : len(indices)] = torch.tensor(indices)
        self.register_buffer("padded_order", padded.flatten(), persistent=False)
        unpadded = torch.argsort(padded.flatten())[:n_features]  # where each feature sits
        self.register_buffer("unpadded_order", unpadded, persistent=False)
        # (D,) each feature's chain
        self.register_buffer("feature_chain", unpadded // self.width, persistent=False)
        # per chain, padded: 1 / std of frame-to-frame velocities (set from the training data)
        self.register_buffer("velocity_scale", torch.ones(len(self.chain_sizes), 1, self.width))
        # per chain and action (row n_actions: no label, zeros): the mean posterior mu over
        # training windows; not in the state dict, it comes from checkpoint metadata
        bank = torch.zeros(len(self.chain_sizes), config.n_actions + 1, config.latent)
        self.register_buffer("latent_bank", bank, persistent=False)
        self.aggregation = Aggregation(config, n_features, len(self.chain_names))
        self.input_denoiser: WindowDenoiser | None = None
        if config.input_denoiser:
            self.input_denoiser = WindowDenoiser(
                config.observed,
                n_features,
                config.input_denoiser_recent_frames,
                config.input_denoiser_camera_noise,
            )
        self.noise_level: NoiseLevelInputs | None = None
        if config.input_denoiser_level_inputs:
            self.noise_level = NoiseLevelInputs(
                len(self.chain_sizes), config.decoder_hidden, config.predicted
            )
        self.linear_forecast: LinearForecast | None = None
        if config.linear_forecast_frames:
            self.linear_forecast = LinearForecast(
                config.linear_forecast_frames,
                config.predicted,
                n_features,
                config.linear_forecast_mix,
            )
        self.cross_chain_start: CrossChainStart | None = None
        if config.cross_chain_start:
            self.cross_chain_start = CrossChainStart(
                len(self.chain_sizes), config.encoder_hidden, config.decoder_hidden
            )
        self.cross_chain_frames: CrossChainFrames | None = None
        if config.cross_chain_frames:
            self.cross_chain_frames = CrossChainFrames(
                len(self.chain_sizes), self.width, config.decoder_hidden
            )
        self.input_smoother: InputSmoother | None = None
        if config.input_smoothing_taps:
            self.input_smoother = InputSmoother(
                n_features, config.input_smoothing_taps, config.input_smoothing_start_taps
            )

    def set_velocity_scale(self, velocity_std: torch.Tensor) -> None:
        """Scale velocity inputs to unit variance: (D,) std of velocities, normalised units."""
        parts = self.split(velocity_std.to(self.velocity_scale).view(1, 1, -1))
        scale = [_pad_last(1 / part.clamp_min(MIN_VELOCITY_STD), self.width)[0] for part in parts]
        self.velocity_scale.copy_(torch.stack(scale))  # (C, 1, width)

    def set_window_prior(self, prior: WindowPrior, scale: np.ndarray) -> None:
        """Set the input denoiser's training-window statistics (mm) and the features' mm
        per normalised unit ``scale`` (D,).

        Raises:
            ForecasterError: this generator has no denoiser or the prior does not fit it.
        """
        if self.input_denoiser is None:
            raise ForecasterError("this model has no input denoiser")
        self.input_denoiser.set_prior(prior, scale)

    def set_linear_forecast(self, fit: LinearFit, scale: np.ndarray) -> None:
        """Set the linear forecast's regression (feature units: mm or rad) and the features'
        units per normalised unit ``scale`` (D,).

        Raises:
            ForecasterError: this generator has no linear forecast or the fit does not fit it.
        """
        if self.linear_forecast is None:
            raise ForecasterError("this model has no linear forecast")
        self.linear_forecast.set_fit(fit, scale)

    def set_latent_bank(self, bank: torch.Tensor) -> None:
        """Set the action-transfer targets: (C, n_actions + 1, L) mean z per chain and action.

        Raises:
            ForecasterError: the bank's shape does not fit this generator.
        """
        bank = torch.as_tensor(bank, dtype=self.latent_bank.dtype)
        if bank.shape != self.latent_bank.shape:
            raise ForecasterError(
                f"latent bank must have shape {tuple(self.latent_bank.shape)}, "
                f"got {tuple(bank.shape)}"
            )
        self.latent_bank.copy_(bank)

    def split(self, poses: torch.Tensor) -> list[torch.Tensor]:
        """Per-chain views of poses: (B, T, D) -> [(B, T, d_j)] in chain order."""
        return list(poses.index_select(-1, self.order).split(self.chain_sizes, dim=-1))

    def merge(self, chains: list[torch.Tensor]) -> torch.Tensor:
        """Inverse of :meth:`split`: [(B, T, d_j)] -> (B, T, D)."""
        return torch.cat(chains, dim=-1).index_select(-1, self.inverse_order)

    def padded(self, poses: torch.Tensor) -> torch.Tensor:
        """Every chain's features, zero-padded to the widest chain, in one gather:
        (B, T, D) -> (C, B, T, width)."""
        flat = F.pad(poses, (0, 1)).index_select(-1, self.padded_order)  # (B, T, C width)
        return flat.reshape(-1, poses.shape[1], len(self.chain_sizes), self.width).permute(
            2, 0, 1, 3
        )

    def unpadded(self, chains: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`padded`, from frames first: (C, T, B, width) -> (B, T, D)."""
        flat = chains.permute(2, 1, 0, 3).reshape(-1, chains.shape[1], chains.shape[0] * self.width)
        return flat.index_select(-1, self.unpadded_order)

    def generate(
        self,
        observed: torch.Tensor,
        actions: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        target_actions: torch.Tensor | None = None,
        blend: torch.Tensor | None = None,
        target_codes: torch.Tensor | None = None,
    ) -> GeneratorOutput:
        """Forecast, keeping the intermediate results the losses need.

        Args:
            observed: (B, T_obs, D) observed normalised poses.
            actions: (B, C) int64 action index per chain; -1 or ``n_actions`` = no label;
                None = no label anywhere.
            noise: (B, C, L) standard-normal draws for the reparameterisation
                z = mu + sigma * noise. None: random in training mode, zeros (z = mu)
                in eval mode. The target code z2 = bank + sigma * noise uses the same draws.
            target_actions: (B, C) int64 target action per chain (-1 = no label); None =
                ``actions``. Read only with ``blend``.
            blend: (B, C, T_fut) weight of the target at each decoding step, per chain.
                The context enters the decoder GRU's gates linearly, so blending contexts
                is blending their gate contributions; the initial hidden state uses the
                step-0 weight and the aggregation the last step's blended z. None (or
                zeros): the uncontrolled forecast, bit for bit.
            target_codes: (B, C, L) target codes z2 in place of the latent bank's rows
                (training: the posterior mean of a window of the target action).

        Returns:
            The :class:`GeneratorOutput` (``mu``/``logvar``: the observed motion's posterior).
        """
        actions = self._labels(actions, observed)
        targets = actions if target_actions is None else self._labels(target_actions, observed)
        window, level = self._denoise(observed)
        frames, start = self._smooth(window)
        encoded = self._encode(frames)  # (C, B, H)
        mu, logvar = self._posterior(encoded)  # (C, B, L) each
        eps = None if noise is None else noise.transpose(0, 1)
        if eps is None and self.training:
            eps = torch.randn_like(mu)
        sigma = None if eps is None else torch.exp(0.5 * logvar)
        z = mu if sigma is None else mu + sigma * eps
        contexts = self._contexts(z, actions)  # (C, B, K)
        target_contexts = None
        if blend is not None:
            if target_codes is None:  # the latent bank's row of each chain's target
                rows = self.latent_bank.flatten(0, 1)  # (C (n_actions + 1), L)
                z2 = rows[self._table_rows(targets)]  # (C, B, L)
            else:
                z2 = target_codes.transpose(0, 1)
            if sigma is not None:
                z2 = z2 + sigma * eps
            target_contexts = self._contexts(z2, targets)
            z = z + blend.transpose(0, 1)[:, :, -1:] * (z2 - z)
        body = None if self.cross_chain_start is None else self.cross_chain_start(encoded)
        jitter = None if self.noise_level is None else self.noise_level.feature(level)
        decoded = self._decode(
            self._start(frames, start), contexts, target_contexts, blend, body, jitter
        )
        future = self.aggregation(decoded, z.transpose(0, 1), frames)
        if self.linear_forecast is not None:
            steer = None  # each feature's control weight: its chain's
            if blend is not None:
                steer = blend.index_select(1, self.feature_chain).transpose(1, 2)
            shift = None  # the blend's logit, moved by the jitter level
            if jitter is not None and self.noise_level is not None:
                shift = jitter[:, None] * self.noise_level.mix  # (B, T_fut, 1)
            future = self.linear_forecast(window, future, steer, shift)
        return GeneratorOutput(future, decoded, mu.transpose(0, 1), logvar.transpose(0, 1))

    def posterior(self, observed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The posterior of z per chain (eq. 1): (B, T_obs, D) -> mu, logvar (B, C, L)."""
        mu, logvar = self._posterior(self._encode(self._smooth(self._denoise(observed)[0])[0]))
        return mu.transpose(0, 1), logvar.transpose(0, 1)

    def _posterior(self, encoded: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every chain's posterior layer at once: (C, B, H) -> mu, logvar (C, B, L)."""
        weight = torch.stack([chain.posterior.weight.t() for chain in self.chains])
        bias = torch.stack([chain.posterior.bias for chain in self.chains])[:, None]
        mu, logvar = torch.baddbmm(bias, encoded, weight).split([self.latent, self.latent], -1)
        return mu, logvar

    def _table_rows(self, actions: torch.Tensor) -> torch.Tensor:
        """(B, C) action indices (``n_actions`` = no label) -> (C, B) rows of a per-chain
        table of ``n_actions + 1`` rows stacked chain after chain."""
        offsets = torch.arange(len(self.chains), device=actions.device) * (self.no_label + 1)
        return actions.t() + offsets[:, None]

    def _contexts(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """What every decoder step reads besides its frame (:meth:`ChainGenerator.context`,
        every chain at once): z (C, B, L) and (B, C) action indices -> (C, B, K)."""
        if self.chains[0].action_embedding is None:
            return z
        table = torch.cat([chain.action_embedding.weight for chain in self.chains])
        return torch.cat([z, table[self._table_rows(actions)]], dim=-1)

    def _labels(self, actions: torch.Tensor | None, observed: torch.Tensor) -> torch.Tensor:
        """(B, C) action indices with -1 (and None: everywhere) mapped to ``n_actions``."""
        if actions is None:
            return torch.full(
                (observed.shape[0], len(self.chain_names)),
                self.no_label,
                dtype=torch.long,
                device=observed.device,
            )
        return torch.where(actions < 0, torch.full_like(actions, self.no_label), actions)

    def _smooth(
        self, observed: torch.Tensor
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor] | None]:
        """The observed frames as the encoders read them and the decoder's start frame and
        velocity (None: the last observed frame and frame-to-frame difference), see
        ``model.input_smoothing_taps``; ``observed`` as :meth:`_denoise` returns it."""
        if self.input_smoother is None:
            return observed, None
        frames, start, velocity = self.input_smoother(observed, self._feature_velocity_scale()[0])
        return frames, (start, velocity)

    def _denoise(self, observed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The observed window through ``model.input_denoiser`` (without one: as it is)
        and the jitter level the denoiser read off it, (B, 1) mm (None without one)."""
        if self.input_denoiser is None:
            return observed, None
        return self.input_denoiser.denoise(observed)

    def _feature_velocity_scale(self) -> torch.Tensor:
        """(1, D) the velocity scale of each feature, in feature order (unpadded)."""
        return self.merge(
            [self.velocity_scale[j, :, :size] for j, size in enumerate(self.chain_sizes)]
        )

    def _start(
        self, frames: torch.Tensor, start: tuple[torch.Tensor, torch.Tensor] | None
    ) -> torch.Tensor:
        """(C, B, 2, width) the two frames each decoder starts from, padded: the frame one
        start velocity before the start frame, then the start frame (no smoother: the last
        two of ``frames``, (B, T_obs, D))."""
        if start is None:
            return self.padded(frames[:, -2:])
        frame, velocity = start
        return self.padded(torch.stack([frame - velocity, frame], dim=1))

    def _encode(self, frames: torch.Tensor) -> torch.Tensor:
        """Run every chain's encoder GRU (eq. 1) over its observed frames, batched.

        Args:
            frames: (B, T_obs, D) the observed frames as the encoders read them.

        Returns:
            (C, B, H) each chain's last hidden state.
        """
        if torch.onnx.is_in_onnx_export():
            return self._encode_gru_nodes(frames)
        width = self.width
        cells = [chain.encoder for chain in self.chains]
        frames = self.padded(frames)  # (C, B, T, width)
        previous = torch.cat([frames[:, :, :1], frames[:, :, :-1]], dim=2)  # first: no motion
        velocities = frames - previous  # (aten::diff does not export to ONNX)
        velocities = velocities * self.velocity_scale[:, None]  # unit variance, like the frames
        frames = torch.cat([frames, velocities], dim=-1)  # (C, B, T, 2 width)
        w_in = torch.stack(
            [
                _stack_inputs(c.weight_ih, size, 2, width)
                for c, size in zip(cells, self.chain_sizes, strict=True)
            ]
        )  # (C, 2 width, 3H)
        b_in = torch.stack([cell.bias_ih for cell in cells])[:, None, None]  # (C, 1, 1, 3H)
        gates_in = torch.matmul(frames, w_in[:, None]) + b_in  # (C, B, T, 3H): all steps at once
        hidden = cells[0].hidden_size
        w_hh = torch.stack([cell.weight_hh.t() for cell in cells])  # (C, H, 3H)
        w_hh = _gate_weights(None, w_hh, hidden)  # (C, H, 4H)
        b_hh = torch.stack([cell.bias_hh for cell in cells])[:, None, None]  # (C, 1, 1, 3H)
        steps = _step_bias(gates_in, b_hh, hidden)  # (C, B, T, 4H)
        h = torch.zeros_like(steps[:, :, 0, :hidden])  # (C, B, H)
        keep = self._recurrent_mask(h)
        for step_gates in steps.unbind(2):  # unbind: one gradient buffer, not T
            read = h if keep is None else h * keep
            h = _gru_update(torch.baddbmm(step_gates, read, w_hh), h, hidden)
        return h

    def _recurrent_mask(self, like: torch.Tensor) -> torch.Tensor | None:
        """The variational dropout mask of ``model.recurrent_dropout`` (one per window and
        unit, held over the steps, kept units scaled by 1 / keep), shaped like the hidden
        state ``like``; None outside training or with it off."""
        if not self.training or not self.recurrent_dropout:
            return None
        keep = 1.0 - self.recurrent_dropout
        return torch.bernoulli(torch.full_like(like, keep)) / keep

    def _encode_gru_nodes(self, frames: torch.Tensor) -> torch.Tensor:
        """:meth:`_encode` as one ``aten::gru`` per chain: one ONNX ``GRU`` node each.

        The same arithmetic as the chain-batched cell loop (the export parity tests hold
        them to 1e-4), in 5 graph nodes instead of ~13 per observed frame, which takes
        onnxruntime from 1.30 to 1.14 ms per forecast (batch 1, one thread). The velocities
        are taken once over all features and each GRU reads its chain's columns of
        ``[frames, velocities]``. Eager torch keeps the loop, which is what training
        differentiates.
        """
        previous = torch.cat([frames[:, :1], frames[:, :-1]], dim=1)
        velocities = (frames - previous) * self._feature_velocity_scale()
        inputs = torch.cat([frames, velocities], dim=-1)  # (B, T, 2 D)
        h0 = inputs.new_zeros(1, inputs.shape[0], self.chains[0].encoder.hidden_size)
        n_features, states, offset = frames.shape[-1], [], 0
        for chain, size in zip(self.chains, self.chain_sizes, strict=True):
            features = self.order[offset : offset + size]
            offset += size
            columns = inputs.index_select(-1, torch.cat([features, features + n_features]))
            cell = chain.encoder
            weights = [cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh]
            _, h = torch.gru(columns, h0, weights, True, 1, 0.0, False, False, True)
            states.append(h)  # (1, B, H)
        return torch.cat(states)  # (C, B, H)

    def _decode(
        self,
        last: torch.Tensor,
        contexts: torch.Tensor,
        target_contexts: torch.Tensor | None,
        blend: torch.Tensor | None,
        body: torch.Tensor | None = None,
        jitter: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Run every chain's decoder (eq. 2) for ``horizon`` steps, batched over chains.

        A step is one product of ``[frame, h]`` with every gate's weights
        (:func:`_gate_weights`): from the second step on, the velocity the decoder reads is
        the one it predicted, ``h W_out + b_out``, so its share of the gates is folded into
        ``h``'s weights and the gates' bias, exactly; the first step adds what the start
        velocity differs by. The loop keeps a unit axis before the batch, so the frames
        stack in one concatenation: 17 ONNX nodes a step without ``cross_chain_frames``
        (its map adds a product a step; the shipped default has it), which bound
        onnxruntime's time at batch 1 (a tensor of every step's bias, sliced per step, was
        fewer nodes but copies that cost more at batch 32).

        Args:
            last: (C, B, 2, width) the two frames to start from (:meth:`_start`).
            contexts: (C, B, K) z_j with the action embedding.
            target_contexts: (C, B, K) the target's context (read with ``blend``).
            blend: (B, C, T_fut) weight of the target context per step, or None.
            body: (C, B, H) what every chain's encoder state adds to each initial hidden
                state (``model.cross_chain_start``), or None. It reads the observed
                motion, so a control leaves it as it is.
            jitter: (B, 1) the jitter level's feature
                (``model.input_denoiser_level_inputs``), or None; like ``body``, a
                control leaves what it adds as it is.

        Returns:
            (B, T_fut, D) the chains' predicted frames, scattered into the pose vector.
        """
        width = self.width
        cells = [chain.decoder for chain in self.chains]
        sizes = self.chain_sizes
        hidden = cells[0].hidden_size
        w_motion = torch.stack(
            [
                _stack_inputs(c.weight_ih, size, 2, width)
                for c, size in zip(cells, sizes, strict=True)
            ]
        )  # (C, 2 width, 3H): the [frame, velocity] part of the input weights
        w_frame = w_motion[:, :width]  # (C, width, 3H)
        w_velocity = w_motion[:, width:] * self.velocity_scale.transpose(1, 2)  # scale folded in
        w_hh = torch.stack([cell.weight_hh.t() for cell in cells])  # (C, H, 3H)
        w_out = torch.stack([_pad_last(c.velocity.weight.t(), width) for c in self.chains])
        b_out = torch.stack([_pad_last(c.velocity.bias, width) for c in self.chains])[:, None]
        w_fed_back = w_out @ w_velocity  # (C, H, 3H): what h adds through the fed-back velocity
        w_context = torch.stack(
            [c.weight_ih[:, 2 * size :].t() for c, size in zip(cells, sizes, strict=True)]
        )  # (C, K, 3H)
        b_ih = torch.stack([cell.bias_ih for cell in cells])[:, None]  # (C, 1, 3H)
        b_hh = torch.stack([cell.bias_hh for cell in cells])[:, None]  # (C, 1, 3H)
        w_start = torch.stack([chain.initial_hidden.weight.t() for chain in self.chains])
        b_start = torch.stack([chain.initial_hidden.bias for chain in self.chains])[:, None]
        # what the context, the biases and the fed-back velocity's bias add to the gates
        gates = torch.baddbmm(b_ih, contexts, w_context) + b_out @ w_velocity  # (C, B, 3H)
        if jitter is not None and self.noise_level is not None:
            gates = gates + jitter[None] * self.noise_level.gates
        bias = _step_bias(gates, b_hh, hidden)[:, None]  # (C, 1, B, 4H)
        start = torch.baddbmm(b_start, contexts, w_start)  # (C, B, H)
        step_weights: list[torch.Tensor] = []
        if blend is not None:  # linear in the context: blend the gates, not the contexts
            weights = blend.permute(1, 2, 0).unsqueeze(-1)  # (C, T_fut, B, 1)
            delta = F.pad(torch.bmm(target_contexts - contexts, w_context), (0, hidden))
            delta = delta[:, None]  # (C, 1, B, 4H): the target's share less the context's
            step_weights = list(weights.split(1, dim=1))  # (C, 1, B, 1) per step
            target_start = torch.baddbmm(b_start, target_contexts, w_start)
            start = start + weights[:, 0] * (target_start - start)
        if body is not None:
            start = start + body
        if jitter is not None and self.noise_level is not None:
            start = start + jitter[None] * self.noise_level.start
        h = torch.tanh(start)[:, None]  # (C, 1, B, H)
        frame, velocity = last[:, None, :, 1], (last[:, :, 1] - last[:, :, 0])[:, None]
        b_out, w_out = b_out[:, None], w_out[:, None]  # (C, 1, 1, width), (C, 1, H, width)
        # the first step reads the start velocity, not h W_out + b_out
        first = bias + F.pad((velocity - h @ w_out - b_out) @ w_velocity[:, None], (0, hidden))
        keep = self._recurrent_mask(h)
        every_chain = self.cross_chain_frames  # a step reads every chain's frame, not its own
        if every_chain is not None:
            w_frame = every_chain.input_weights(w_frame)
        if keep is None:
            w_step = _gate_weights(w_frame, w_hh, hidden, w_fed_back)[:, None]
        else:  # the mask reaches the recurrence only, not the fed-back velocity
            w_step = _gate_weights(w_frame, w_hh, hidden)[:, None]
            w_velocity_gates = _gate_weights(None, torch.zeros_like(w_hh), hidden, w_fed_back)
            w_velocity_gates = w_velocity_gates[:, None]  # (C, 1, H, 4H)
        outputs = []
        for step in range(self.horizon):
            step_bias = first if step == 0 else bias
            if step_weights:
                step_bias = step_bias + step_weights[step] * delta
            read = frame if every_chain is None else every_chain.body(frame)
            if keep is None:
                gates = torch.matmul(torch.cat([read, h], dim=-1), w_step) + step_bias
            else:
                gates = torch.matmul(torch.cat([read, h * keep], dim=-1), w_step)
                gates = gates + torch.matmul(h, w_velocity_gates) + step_bias
            h = _gru_update(gates, h, hidden)
            frame = frame + (torch.matmul(h, w_out) + b_out)
            outputs.append(frame)
        return self.unpadded(torch.cat(outputs, dim=1))  # from (C, T_fut, B, width)

    def forward(
        self,
        observed: torch.Tensor,
        actions: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
        target_actions: torch.Tensor | None = None,
        blend: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Forecast: (B, T_obs, D) observed -> (B, T_fut, D) future (see :meth:`generate`)."""
        return self.generate(observed, actions, noise, target_actions, blend).future


def _gru_update(gates: torch.Tensor, h: torch.Tensor, hidden: int) -> torch.Tensor:
    """One GRU step for C stacked cells (``nn.GRUCell``'s equations, gate order r, z, n).

    Args:
        gates: (C, B, 4H) the gates' pre-activations: input and hidden r, z summed, then the
            input's n and the hidden state's n (``W_hn h + b_hn``, which r multiplies).
        h: (C, B, H) previous hidden state.
        hidden: H, as a Python int: ``h.shape[-1]`` would trace to Shape/Gather nodes and
            slicing to one Slice per gate, per step; static ``split`` sizes export as one
            Split node (fewer ONNX nodes, which bound onnxruntime's time here).

    Returns:
        (C, B, H) the next hidden state.
    """
    rz, in_n, h_n = torch.split(gates, [2 * hidden, hidden, hidden], dim=-1)
    r, z = torch.split(torch.sigmoid(rz), [hidden, hidden], dim=-1)
    n = torch.tanh(in_n + r * h_n)
    return n + z * (h - n)


def _step_bias(gates_in: torch.Tensor, b_hh: torch.Tensor, hidden: int) -> torch.Tensor:
    """(..., 3H) the input's gate pre-activations (its bias included) and the hidden biases
    ``b_hh`` (broadcastable to them) -> (..., 4H) what a step adds to the product of
    :func:`_gate_weights`: [r,z with both biases | input n | the hidden n's bias]."""
    b_hh = b_hh.expand_as(gates_in)
    return torch.cat(
        [
            gates_in[..., : 2 * hidden] + b_hh[..., : 2 * hidden],
            gates_in[..., 2 * hidden :],
            b_hh[..., 2 * hidden :],
        ],
        dim=-1,
    )


def _gate_weights(
    w_input: torch.Tensor | None,
    w_hh: torch.Tensor,
    hidden: int,
    w_hidden_input: torch.Tensor | None = None,
) -> torch.Tensor:
    """The weights of one product per GRU step, for :func:`_gru_update`'s 4H gates.

    Args:
        w_input: (C, I, 3H) transposed input weights, or None (the input's share is added
            separately, :func:`_step_bias`).
        w_hh: (C, H, 3H) transposed hidden weights.
        hidden: H.
        w_hidden_input: (C, H, 3H) what h adds to the input's share of the gates (the
            decoder's fed-back velocity), or None.

    Returns:
        (C, I + H, 4H) (or (C, H, 4H)): ``[input, h]`` times it is [input and hidden r,z
        summed | input n | hidden n]; zeros where an input does not reach a gate.
    """
    rz, n = slice(0, 2 * hidden), slice(2 * hidden, 3 * hidden)
    hidden_part = [w_hh[..., rz], torch.zeros_like(w_hh[..., n]), w_hh[..., n]]
    if w_hidden_input is not None:
        hidden_part[0] = hidden_part[0] + w_hidden_input[..., rz]
        hidden_part[1] = w_hidden_input[..., n]
    if w_input is None:
        return torch.cat(hidden_part, dim=2)
    input_part = [w_input[..., rz], w_input[..., n], torch.zeros_like(w_input[..., n])]
    return torch.cat(
        [torch.cat([a, b], dim=1) for a, b in zip(input_part, hidden_part, strict=True)], dim=2
    )


def _stack_inputs(weight_ih: torch.Tensor, size: int, blocks: int, width: int) -> torch.Tensor:
    """A GRU's input weights for ``blocks`` inputs of ``size`` features, each padded to ``width``.

    Args:
        weight_ih: (3H, blocks * size + rest) the cell's input weights.

    Returns:
        (blocks * width, 3H) transposed, zero rows where the inputs are padding.
    """
    parts = [weight_ih[:, k * size : (k + 1) * size].t() for k in range(blocks)]
    return torch.cat([_pad_rows(part, width) for part in parts])


def _pad_last(x: torch.Tensor, width: int) -> torch.Tensor:
    """Zero-pad the last axis to ``width``."""
    return F.pad(x, (0, width - x.shape[-1]))


def _pad_rows(x: torch.Tensor, rows: int) -> torch.Tensor:
    """Zero-pad the second-to-last axis to ``rows``."""
    return F.pad(x, (0, 0, 0, rows - x.shape[-2]))


class Critic(nn.Module):
    """A fully connected WGAN critic over a flattened pose sequence (local or global).

    Args:
        in_features: frames times features of the sequences it scores.
        hidden: units per hidden layer.
        layers: linear layers in total, output layer included (the paper: 3).
    """

    def __init__(self, in_features: int, hidden: int, layers: int) -> None:
        super().__init__()
        blocks: list[nn.Module] = []
        width = in_features
        for _ in range(layers - 1):
            blocks += [nn.Linear(width, hidden), nn.LeakyReLU(LEAKY_SLOPE)]
            width = hidden
        blocks.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*blocks)

    def forward(self, sequence: torch.Tensor) -> torch.Tensor:
        """Score sequences: (B, T, d) -> (B,) (higher = more real)."""
        return self.net(sequence.flatten(1)).squeeze(-1)


class AMGAN(nn.Module):
    """The generator with its local (per chain) and global critics.

    Args:
        config: the model configuration.
        n_features: D, features per (normalised, used-dims) pose.
        chain_dims: chain name -> indices into the D features; must partition range(D).
            With ``config.sub_gans`` off, the chains collapse into one chain ``body``.

    Raises:
        ForecasterError: ``chain_dims`` is not a partition of range(D) into non-empty chains.
    """

    def __init__(
        self, config: ModelConfig, n_features: int, chain_dims: dict[str, list[int]]
    ) -> None:
        super().__init__()
        check_partition(chain_dims, n_features)
        self.config = config
        self.n_features = n_features
        self.chain_dims = {name: list(indices) for name, indices in chain_dims.items()}
        model_chains = self.chain_dims
        if not config.sub_gans:
            model_chains = {WHOLE_BODY: list(range(n_features))}
        self.generator = Generator(config, n_features, model_chains)
        frames = config.predicted + (config.observed if config.critic_sees_observed else 0)
        self.local_critics = nn.ModuleList()
        if config.local_critics:
            self.local_critics.extend(
                Critic(frames * len(indices), config.local_critic_hidden, config.critic_layers)
                for indices in model_chains.values()
            )
        self.global_critic: Critic | None = None
        if config.global_critic:
            self.global_critic = Critic(
                frames * n_features, config.global_critic_hidden, config.critic_layers
            )

    @property
    def chain_names(self) -> tuple[str, ...]:
        """The generator's chains, in the order of the actions and noise rows."""
        return self.generator.chain_names

    def critic_sequence(self, observed: torch.Tensor, future: torch.Tensor) -> torch.Tensor:
        """What the critics score: (B, T_obs + T_fut, D) or the future (B, T_fut, D) alone."""
        if self.config.critic_sees_observed:
            return torch.cat([observed, future], dim=1)
        return future

    def local_scores(self, sequence: torch.Tensor) -> torch.Tensor:
        """Local critic scores per chain: (B, T, D) -> (B, C) (eq. 4's D_j)."""
        parts = self.generator.split(sequence)
        return torch.stack(
            [critic(part) for critic, part in zip(self.local_critics, parts, strict=True)], dim=1
        )

    def global_scores(self, sequence: torch.Tensor) -> torch.Tensor:
        """Global critic scores: (B, T, D) -> (B,) (eq. 7's D_G)."""
        if self.global_critic is None:
            raise ForecasterError("this model has no global critic (model.global_critic=false)")
        return self.global_critic(sequence)

    def critic_parameters(self) -> list[nn.Parameter]:
        """Parameters of every critic (for their optimiser)."""
        params = list(self.local_critics.parameters())
        if self.global_critic is not None:
            params += list(self.global_critic.parameters())
        return params


def check_partition(chain_dims: dict[str, list[int]], n_features: int) -> None:
    """Raise ForecasterError unless the chains are non-empty and partition range(n_features)."""
    for name, indices in chain_dims.items():
        if not indices:
            raise ForecasterError(f"chain {name!r} has no features")
    flat = sorted(i for indices in chain_dims.values() for i in indices)
    if flat != list(range(n_features)):
        raise ForecasterError(
            f"chain dims must partition range({n_features}); got {len(flat)} indices "
            f"covering {len(set(flat))} distinct features"
        )
