"""Trained AM-GAN models behind the predictor interface of ``forecaster.evaluation.baselines``.

:class:`TorchPredictor` (eager torch) and :class:`OnnxPredictor` (onnxruntime, a graph
written by ``forecaster export-onnx``) take raw features (expmap radians or xyz
millimetres, the representation and layout the model was trained on), normalise them,
keep the modelled dimensions, run the generator and map the result back:

    observed (B, T_obs, D_raw)  ->  future (B, horizon, D_raw) float64

Dimensions the model does not predict (constant in training) repeat the last observed
frame. Horizons beyond the model's 25 frames are rolled out by feeding predictions back
as observations. Per-chain action labels: ``predict(..., actions=...)``, see
:func:`chain_action_indices`; action transfer and chain control: ``target_actions`` and
``blend`` (built by ``forecaster.model.control_inputs``). A model with
``mirror_average`` (``forecaster.model.config.ModelConfig``) averages its point forecast
with the mirror image of the forecast of the mirrored window; one with
``normalize_proportions`` first brings each window's limbs to its skeleton's bone lengths
(``forecaster.data.proportions``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from forecaster.data.augmentation import mirror_chain_order, mirror_features
from forecaster.data.features import Normalizer
from forecaster.data.proportions import forecast_in_proportions
from forecaster.errors import ForecasterError
from forecaster.model.config import ModelConfig
from forecaster.model.control_inputs import Actions, chain_action_indices

if TYPE_CHECKING:
    from forecaster.model.network import AMGAN, Generator


class _RawPredictor:
    """Raw features in and out around one normalised-feature generator call.

    Subclasses set ``runtime`` and implement :meth:`_generate`. Not thread-safe.

    Args:
        normalizer: the normaliser of the features the model was trained on.
        config: the model configuration (representation, layout, frame counts).
        chain_names: the model's chains, in the order of actions, noise and blend rows.
        name: the predictor's name in tables and messages.
        torso_template: the stored canonical-frame template (``joints_32``,
            ``positions_mm``, ``weights``; ``forecaster.data.canonical_frame.Template``), or None.
    """

    runtime = ""
    # whether the model file carried a latent bank (packaged and shipped files do, a
    # training run's checkpoints do not); None where the file does not say (a graph
    # exported before the metadata held it)
    has_latent_bank: bool | None = None

    def __init__(
        self,
        normalizer: Normalizer,
        config: ModelConfig,
        chain_names: Sequence[str],
        name: str,
        torso_template: dict[str, Any] | None = None,
    ) -> None:
        self.normalizer = normalizer
        self.config = config
        self.name = name
        self.representation = config.representation
        self.layout = config.layout
        self.chain_names = tuple(chain_names)
        self.torso_template = torso_template

    def predict(
        self,
        observed: np.ndarray,
        horizon: int,
        actions: Actions = None,
        noise: np.ndarray | None = None,
        target_actions: Actions = None,
        blend: np.ndarray | None = None,
    ) -> np.ndarray:
        """Forecast ``horizon`` frames.

        Args:
            observed: (B, T_obs, D_raw) raw features, oldest first; the last
                ``config.observed`` frames are used (fewer are padded with the first).
            horizon: frames to predict.
            actions: per-chain action labels of the observed motion (see
                :func:`chain_action_indices`).
            noise: optional (B, C, L) latent draws; None = the posterior mean.
            target_actions: per-chain target actions, same forms as ``actions``; read
                only with ``blend`` (None there: the same as ``actions``).
            blend: optional (B, C, horizon) weight of the target per chain and frame
                (0 = follow the observed motion, 1 = the target action). None = no control.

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
        batch = observed.shape[0]
        n_actions = self.config.n_actions
        codes = chain_action_indices(actions, self.chain_names, batch, n_actions)
        shape = (batch, len(self.chain_names), self.config.latent)
        if noise is None:
            draws = np.zeros(shape, np.float32)
        elif np.shape(noise) == shape:
            draws = np.asarray(noise, dtype=np.float32)
        else:
            raise ForecasterError(f"noise must have shape {shape}, got {np.shape(noise)}")
        targets, weights = codes, None
        if blend is not None:
            if target_actions is not None:
                targets = chain_action_indices(target_actions, self.chain_names, batch, n_actions)
            weights = np.asarray(blend, dtype=np.float32)
            if weights.shape != (*shape[:2], horizon):
                raise ForecasterError(
                    f"blend must have shape {(*shape[:2], horizon)}, got {weights.shape}"
                )
        return forecast_in_proportions(
            lambda windows: self._forecast(
                windows, horizon, codes, draws, targets, weights, sampled=noise is not None
            ),
            observed, self.layout, self.config.normalize_proportions,
        )  # fmt: skip

    def _forecast(
        self,
        observed: np.ndarray,
        horizon: int,
        codes: np.ndarray,
        draws: np.ndarray,
        targets: np.ndarray,
        weights: np.ndarray | None,
        sampled: bool,
    ) -> np.ndarray:
        """:meth:`predict` of checked inputs, after the proportions stage: the window's
        forecast, or (``mirror_average``, the point forecast: not ``sampled``) its mirror
        average."""
        if not self.config.mirror_average or sampled:
            future = self._roll_out(self._window(observed), horizon, codes, draws, targets, weights)
            return self.normalizer.denormalize(future, fill=observed[:, -1:])
        batch = observed.shape[0]
        flipped = mirror_features(observed, self.representation, self.layout)
        swap = list(mirror_chain_order(self.chain_names))

        def both(rows: np.ndarray | None) -> np.ndarray | None:
            return None if rows is None else np.concatenate([rows, rows[:, swap]])

        window = np.concatenate([self._window(observed), self._window(flipped)])
        future = self._roll_out(window, horizon, both(codes), both(draws), both(targets),
                                both(weights))  # fmt: skip
        plain = self.normalizer.denormalize(future[:batch], fill=observed[:, -1:])
        mirrored = self.normalizer.denormalize(future[batch:], fill=flipped[:, -1:])
        return 0.5 * (plain + mirror_features(mirrored, self.representation, self.layout))

    def _window(self, observed: np.ndarray) -> np.ndarray:
        """(B, T, D_raw) raw frames -> (B, T_obs, n_used) normalised, padded with the first."""
        window = self.normalizer.normalize(observed[:, -self.config.observed :])
        if window.shape[1] < self.config.observed:
            pad = np.repeat(window[:, :1], self.config.observed - window.shape[1], axis=1)
            window = np.concatenate([pad, window], axis=1)
        return window

    def _roll_out(
        self,
        window: np.ndarray,
        horizon: int,
        actions: np.ndarray,
        noise: np.ndarray,
        targets: np.ndarray,
        blend: np.ndarray | None,
    ) -> np.ndarray:
        """(B, T_obs, n_used) normalised window -> (B, horizon, n_used) predictions."""
        blocks = []
        produced, block_size = 0, self.config.predicted
        while produced < horizon:
            weights = None
            if blend is not None:  # this block's frames; past the horizon: the last weight
                weights = blend[:, :, produced : produced + block_size]
                short = block_size - weights.shape[2]
                weights = np.concatenate([weights, weights[:, :, -1:].repeat(short, 2)], 2)
            block = self._generate(window, actions, noise, targets, weights)
            blocks.append(block)
            produced += block.shape[1]
            window = np.concatenate([window, block], axis=1)[:, -self.config.observed :]
        return np.concatenate(blocks, axis=1)[:, :horizon].astype(np.float64)

    def _generate(
        self,
        window: np.ndarray,
        actions: np.ndarray,
        noise: np.ndarray,
        targets: np.ndarray,
        blend: np.ndarray | None,
    ) -> np.ndarray:
        """One generator call: (B, T_obs, n_used) float32 -> (B, T_fut, n_used) float32."""
        raise NotImplementedError


class TorchPredictor(_RawPredictor):
    """A trained generator run with torch (eager, CPU). Not thread-safe.

    Args:
        generator: the trained generator (its mode is left alone: noise is always passed).
        normalizer: the normaliser of the features it was trained on.
        config: the model configuration (representation, layout, frame counts).
        name: the predictor's name in tables and messages.
        torso_template: the stored canonical-frame template, or None.
    """

    runtime = "torch"

    def __init__(
        self,
        generator: Generator,
        normalizer: Normalizer,
        config: ModelConfig,
        name: str = "amgan",
        torso_template: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(normalizer, config, generator.chain_names, name, torso_template)
        self.generator = generator

    @classmethod
    def from_checkpoint(cls, path: str | Path, name: str | None = None) -> TorchPredictor:
        """Load a checkpoint written by ``forecaster train`` or the release packager.

        Raises:
            ForecasterError: the file is missing, truncated or not a checkpoint.
        """
        from forecaster.model.checkpoint import load_checkpoint

        model, meta = load_checkpoint(path)
        return cls.from_loaded(model, meta, name or Path(path).stem)

    @classmethod
    def from_loaded(cls, model: AMGAN, meta: dict[str, Any], name: str) -> TorchPredictor:
        """From what :func:`forecaster.model.checkpoint.load_checkpoint` returned."""
        predictor = cls(
            model.generator,
            Normalizer.from_dict(meta["normalizer"]),
            meta["config"].model,
            name,
            meta.get("torso_template"),
        )
        predictor.has_latent_bank = "latent_bank" in meta
        return predictor

    def _generate(
        self,
        window: np.ndarray,
        actions: np.ndarray,
        noise: np.ndarray,
        targets: np.ndarray,
        blend: np.ndarray | None,
    ) -> np.ndarray:
        import torch

        with torch.inference_mode():
            future = self.generator(
                torch.from_numpy(window),
                torch.from_numpy(actions),
                torch.from_numpy(noise),
                torch.from_numpy(targets),
                None if blend is None else torch.from_numpy(np.ascontiguousarray(blend)),
            )
        return future.numpy()


class OnnxPredictor(_RawPredictor):
    """A generator graph written by :func:`forecaster.model.export.export_onnx`, on onnxruntime.

    The graph carries its normaliser and model metadata, so the ``.onnx`` file alone
    serves. The session is tuned for a small model called once per frame:

    * ``intra_op_num_threads=1`` (configurable) and ``inter_op_num_threads=1``: the
      model's matrix products are a few kB; splitting them over threads costs more in
      hand-offs than it saves, and a service running beside other processes must not
      take every core.
    * ``session.intra_op.allow_spinning=0``: idle worker threads sleep instead of
      busy-waiting between calls (at 25 Hz the model is idle >90% of the time; spinning
      burns a core and steals it from the serve loop and the other processes).
    * ``ORT_ENABLE_ALL``: constant folding and fusions; the latent bank and the weight
      stacking of the batched GRUs are folded into constants once, at load.
    * ``ORT_SEQUENTIAL``: the graph is one chain of 50 GRU steps; parallel execution of
      independent branches has nothing to overlap and adds scheduling overhead.

    Not thread-safe (one ``run`` at a time per predictor).

    Args:
        model: the ONNX file, or its bytes.
        threads: intra-op threads.
        name: the predictor's name; default: the file's stem.
    """

    runtime = "onnx"

    def __init__(
        self, model: str | Path | bytes, threads: int = 1, name: str | None = None
    ) -> None:
        import onnxruntime as ort

        from forecaster.model.export import read_metadata

        meta = read_metadata(model)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.add_session_config_entry("session.inter_op.allow_spinning", "0")
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        source = model if isinstance(model, bytes) else str(model)
        try:
            self.session = ort.InferenceSession(
                source, sess_options=options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own exception types
            raise ForecasterError(f"onnxruntime cannot load the model: {error}") from None
        super().__init__(
            Normalizer.from_dict(meta["normalizer"]),
            ModelConfig(**meta["config"]),
            meta["chain_names"],
            name or (meta.get("name") if isinstance(model, bytes) else Path(model).stem),
            meta.get("torso_template"),
        )
        self.metadata = meta
        self.has_latent_bank = meta.get("latent_bank")

    @classmethod
    def from_checkpoint(
        cls, checkpoint: str | Path, threads: int = 1, name: str | None = None
    ) -> OnnxPredictor:
        """From a shipped name, an ``.onnx`` file, or a ``.pt`` checkpoint (exported in memory).

        Raises:
            ForecasterError: the file is missing, damaged, or not a forecaster model.
        """
        from forecaster.model.shipped import NAMES, resolve

        text = str(checkpoint)
        if text in NAMES or text.endswith(".onnx"):
            return cls(resolve(text, ".onnx"), threads, name)
        from forecaster.model.export import export_checkpoint

        path = resolve(text, ".pt")
        return cls(export_checkpoint(path), threads, name or path.stem)

    def _generate(
        self,
        window: np.ndarray,
        actions: np.ndarray,
        noise: np.ndarray,
        targets: np.ndarray,
        blend: np.ndarray | None,
    ) -> np.ndarray:
        if blend is None:
            blend = np.zeros((*actions.shape, self.config.predicted), np.float32)
        feed = {
            "observed": window,
            "actions": actions,
            "target_actions": targets,
            "blend": np.ascontiguousarray(blend),
            "noise": noise,
        }
        (future,) = self.session.run(None, feed)
        return future


def set_mirror_average(predictor: Any, choice: str) -> None:
    """Override a model predictor's ``mirror_average`` (``--mirror-average``): ``model`` keeps
    the model's setting, ``on``/``off`` set it (for a mean forecast, on every member).

    Raises:
        ForecasterError: an unknown choice, or ``on``/``off`` for a predictor that is not a
            trained model (a baseline has nothing to mirror-average).
    """
    if choice == "model":
        return
    if choice not in ("on", "off"):
        raise ForecasterError(f"mirror averaging is model, on or off, got {choice!r}")
    _set_model_settings(predictor, "mirror averaging", mirror_average=choice == "on")


def set_normalize_proportions(predictor: Any, mode: str) -> None:
    """Set a model predictor's ``normalize_proportions`` (``forecaster evaluate
    --normalize-proportions``) to ``mode``, one of ``forecaster.data.proportions.
    PROPORTION_MODES`` (for a mean forecast, on every member).

    Raises:
        ForecasterError: an unknown mode, a predictor that is not a trained model, or an
            expmap model (no bone lengths to bring back).
    """
    _set_model_settings(predictor, "the proportions stage", normalize_proportions=mode)


def _set_model_settings(predictor: Any, what: str, **settings: Any) -> None:
    """Replace inference ``settings`` of a model predictor's config (for a mean forecast,
    on every member; ``ModelConfig`` checks the values).

    Raises:
        ForecasterError: ``predictor`` is not a trained model (``what`` names the setting).
    """
    members = getattr(predictor, "members", [predictor])
    if not all(isinstance(member, _RawPredictor) for member in members):
        raise ForecasterError(f"{what} is for a trained model, not a baseline")
    for member in members:
        member.config = replace(member.config, **settings)


def load_predictor(
    checkpoint: str, runtime: str = "torch", threads: int = 1
) -> TorchPredictor | OnnxPredictor:
    """A predictor from a shipped model name (``default``, ``benchmark``) or a path.

    Args:
        checkpoint: a name, a ``.pt`` checkpoint, or (``onnx`` only) an ``.onnx`` graph.
        runtime: ``torch`` or ``onnx`` (a ``.pt`` file is exported to ONNX in memory).
        threads: onnxruntime intra-op threads (torch: the caller's ``torch.set_num_threads``).

    Raises:
        ForecasterError: an unknown runtime, or a missing/damaged model file.
    """
    from forecaster.model.shipped import resolve

    if runtime == "onnx":
        return OnnxPredictor.from_checkpoint(checkpoint, threads)
    if runtime != "torch":
        raise ForecasterError(f"unknown runtime {runtime!r}; choose one of: onnx, torch")
    if str(checkpoint).endswith(".onnx"):
        raise ForecasterError(f"{checkpoint}: an ONNX graph runs with runtime onnx, not torch")
    return TorchPredictor.from_checkpoint(resolve(checkpoint, ".pt"))
