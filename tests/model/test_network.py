"""AM-GAN network: shapes, residual initialisation, batched GRU equivalence, ONNX tracing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from forecaster.data.features import feature_chains, feature_size
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.errors import ForecasterError
from forecaster.model.config import ModelConfig, preset
from forecaster.model.network import AMGAN, WHOLE_BODY, Generator
from tests.tiny_model import CONFIG as TINY


def fake_chains(sizes: tuple[int, ...] = (4, 3, 3, 2, 2)) -> tuple[int, dict[str, list[int]]]:
    """Interleaved chain indices (not contiguous, so the scatter is exercised)."""
    n = sum(sizes)
    order = np.random.RandomState(0).permutation(n)
    bounds = np.cumsum((0,) + sizes)
    return n, {
        name: sorted(order[a:b].tolist())
        for name, a, b in zip(CHAIN_NAMES, bounds[:-1], bounds[1:], strict=True)
    }


def inputs(config: ModelConfig, n_features: int, n_chains: int = 5, batch: int = 3):
    generator = torch.Generator().manual_seed(1)
    observed = torch.randn(batch, config.observed, n_features, generator=generator)
    actions = torch.randint(-1, config.n_actions + 1, (batch, n_chains), generator=generator)
    noise = torch.randn(batch, n_chains, config.latent, generator=generator)
    return observed, actions, noise


def perturb(module: torch.nn.Module, scale: float = 0.1) -> None:
    """Move every weight off its initialisation (the zero-initialised layers included)."""
    generator = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=generator))


@pytest.mark.parametrize("name", ["realtime", "paper"])
@pytest.mark.parametrize(("representation", "layout"), [("expmap", "h36m32"), ("xyz", "h36m17")])
def test_shapes_for_every_preset_and_representation(name, representation, layout):
    config = dataclasses.replace(preset(name).model, representation=representation, layout=layout)
    n_features = feature_size(representation, layout)
    model = AMGAN(config, n_features, feature_chains(representation, layout))
    observed, actions, noise = inputs(config, n_features, batch=2)
    out = model.generator.generate(observed, actions, noise)
    assert out.future.shape == (2, config.predicted, n_features)
    assert out.chains.shape == (2, config.predicted, n_features)
    assert out.mu.shape == out.logvar.shape == (2, 5, config.latent)
    sequence = model.critic_sequence(observed, out.future)
    assert sequence.shape == (2, config.observed + config.predicted, n_features)
    assert model.local_scores(sequence).shape == (2, 5)
    assert model.global_scores(sequence).shape == (2,)


def test_untrained_model_is_the_zero_velocity_baseline():
    n, chains = fake_chains()
    model = AMGAN(TINY, n, chains).train()
    observed, actions, noise = inputs(TINY, n)
    future = model.generator(observed, actions, noise)
    expected = observed[:, -1:].expand(-1, TINY.predicted, -1)
    assert torch.equal(future, expected)
    assert torch.equal(model.generator(observed), expected)  # random noise, no labels


def reference_smooth(
    g: Generator, x: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The input smoother frame by frame: (frames, start frame, start velocity)."""
    smoother = g.input_smoother
    taps, start_taps, length = smoother.kernel.shape[1], smoother.start_kernel.shape[1], x.shape[1]
    scale = torch.zeros(x.shape[-1])
    for j, indices in enumerate(g.split(torch.arange(x.shape[-1])[None, None].float())):
        scale[indices[0, 0].long()] = g.velocity_scale[j, 0, : indices.shape[-1]]
    accel = (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]) * scale
    log_roughness = torch.stack(
        [torch.log(accel[:, :, d].square().mean(1) + 1e-6) for d in range(x.shape[-1])]
    ).mean(0)
    gate = torch.sigmoid(smoother.gate_slope * log_roughness + smoother.gate_offset)[:, None]
    start_gate = torch.sigmoid(
        smoother.start_gate_slope * log_roughness + smoother.start_gate_offset
    )[:, None]

    def at(t: int) -> torch.Tensor:
        return x[:, max(t, 0)]

    frames = []
    for t in range(length):
        filtered = sum(smoother.kernel[:, k] * at(t - taps + 1 + k) for k in range(taps))
        frames.append(x[:, t] + gate * (filtered - x[:, t]))
    first = length - start_taps
    value = sum(smoother.start_kernel[:, k] * at(first + k) for k in range(start_taps))
    slope = sum(smoother.velocity_kernel[:, k] * at(first + k) for k in range(start_taps))
    step = x[:, -1] - x[:, -2]
    return (
        torch.stack(frames, 1),
        x[:, -1] + start_gate * (value - x[:, -1]),
        step + start_gate * (slope - step),
    )


def reference_encode(g: Generator, observed) -> list[torch.Tensor]:
    """Each chain's encoder stepped alone through its nn.GRUCell: its last hidden state."""
    states = []
    for j, (chain, x) in enumerate(zip(g.chains, g.split(observed), strict=True)):
        scale = g.velocity_scale[j, 0, : x.shape[-1]]
        velocity = torch.cat([torch.zeros_like(x[:, :1]), x.diff(dim=1)], 1) * scale
        h = x.new_zeros(x.shape[0], chain.encoder.hidden_size)
        for t in range(x.shape[1]):
            h = chain.encoder(torch.cat([x[:, t], velocity[:, t]], -1), h)
        states.append(h)
    return states


def reference_step(cell: torch.nn.GRUCell, x, h, extra=None) -> torch.Tensor:
    """``cell(x, h)`` from the GRU equations, with ``extra`` (B, 3H) added to the input's
    share of the gates (what ``model.cross_chain_frames`` adds)."""
    gi = x @ cell.weight_ih.t() + cell.bias_ih + (0 if extra is None else extra)
    gh = h @ cell.weight_hh.t() + cell.bias_hh
    (ir, iz, inn), (hr, hz, hn) = gi.chunk(3, -1), gh.chunk(3, -1)
    r, z = torch.sigmoid(ir + hr), torch.sigmoid(iz + hz)
    return (1 - z) * torch.tanh(inn + r * hn) + z * h


def reference_generate(g: Generator, observed, actions, noise) -> torch.Tensor:
    """Each chain stepped through its own nn.GRUCell modules (the oracle); with
    ``model.cross_chain_start`` chain j's initial state also reads ``[h_1 .. h_C] W_j``,
    every encoder's last state, and with ``model.cross_chain_frames`` each decoder step's
    input gates also read ``[f_1 .. f_C] V_j``, every chain's previous frame (padded)."""
    start = None
    if g.input_smoother is not None:
        observed, *start = reference_smooth(g, observed)
    parts = g.split(observed)
    encoded = reference_encode(g, observed)
    contexts, frames, steps, states, codes = [], [], [], [], []
    for j, chain in enumerate(g.chains):
        x = parts[j]
        mu, logvar = chain.posterior(encoded[j]).chunk(2, -1)
        z = mu + torch.exp(0.5 * logvar) * noise[:, j]
        action = torch.where(actions[:, j] < 0, g.no_label, actions[:, j])
        contexts.append(chain.context(z, action))
        frame, step = x[:, -1], x[:, -1] - x[:, -2]
        if start is not None:
            frame = g.split(start[0][:, None])[j][:, 0]
            step = g.split(start[1][:, None])[j][:, 0]
        initial = chain.initial_hidden(contexts[j])
        if g.cross_chain_start is not None:
            initial = initial + torch.cat(encoded, -1) @ g.cross_chain_start.weight[j]
        frames.append(frame)
        steps.append(step)
        states.append(torch.tanh(initial))
        codes.append(z)
    futures = [[] for _ in g.chains]
    for _ in range(g.horizon):
        body = torch.cat([F.pad(f, (0, g.width - f.shape[-1])) for f in frames], -1)
        for j, chain in enumerate(g.chains):
            scale = g.velocity_scale[j, 0, : parts[j].shape[-1]]
            read = torch.cat([frames[j], steps[j] * scale, contexts[j]], -1)
            extra = None
            if g.cross_chain_frames is not None:
                extra = body @ g.cross_chain_frames.weight[j]
            states[j] = reference_step(chain.decoder, read, states[j], extra)
            steps[j] = chain.velocity(states[j])
        for j in range(len(g.chains)):
            frames[j] = frames[j] + steps[j]
            futures[j].append(frames[j])
    futures = [torch.stack(f, 1) for f in futures]
    return g.aggregation(g.merge(futures), torch.stack(codes, 1), observed)


@pytest.mark.parametrize(
    ("taps", "start_taps", "aggregation_frames", "cross"),
    [
        (0, 0, 0, ()),
        (4, 0, 0, ()),
        (6, 3, 0, ()),
        (4, 0, 5, ()),
        (0, 0, 0, ("start",)),
        (4, 0, 0, ("frames",)),
        (0, 0, 0, ("start", "frames")),
    ],
)
def test_batched_chains_equal_each_chain_run_through_its_own_grucells(
    taps, start_taps, aggregation_frames, cross
):
    n, chains = fake_chains()
    config = dataclasses.replace(
        TINY,
        input_smoothing_taps=taps,
        input_smoothing_start_taps=start_taps,
        aggregation_observed_frames=aggregation_frames,
        cross_chain_start="start" in cross,
        cross_chain_frames="frames" in cross,
    )
    model = AMGAN(config, n, chains)
    perturb(model)
    model.generator.set_velocity_scale(torch.linspace(0.5, 2.0, n))
    observed, actions, noise = inputs(TINY, n)
    batched = model.generator(observed, actions, noise)
    reference = reference_generate(model.generator, observed, actions, noise)
    torch.testing.assert_close(batched, reference, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(batched, observed[:, -1:].expand_as(batched))
    out = model.generator.generate(observed, actions, noise)
    mu, logvar = model.generator.posterior(observed)  # what the latent bank reads
    torch.testing.assert_close(mu, out.mu)
    torch.testing.assert_close(logvar, out.logvar)


def test_the_aggregation_reads_the_frames_before_the_last_as_offsets_from_it():
    n, chains = fake_chains()
    frames = 4
    config = dataclasses.replace(TINY, aggregation_observed_frames=frames)
    model = AMGAN(config, n, chains).eval()
    observed, actions, noise = inputs(config, n)
    with torch.no_grad():
        untrained = model.generator(observed, actions, noise)
    torch.testing.assert_close(untrained, observed[:, -1:].expand_as(untrained))  # still ZV
    plain = AMGAN(TINY, n, chains).generator.aggregation.hidden.in_features
    assert model.generator.aggregation.hidden.in_features == plain + frames * n
    perturb(model)
    aggregation = model.generator.aggregation
    decoded = torch.randn(3, config.predicted, n)
    z = torch.randn(3, 5, config.latent)
    with torch.no_grad():
        base = aggregation(decoded, z, observed)
        unread = observed.clone()  # the frames before the K it reads
        unread[:, : -frames - 1] += torch.randn_like(unread[:, : -frames - 1])
        torch.testing.assert_close(aggregation(decoded, z, unread), base)
        torch.testing.assert_close(aggregation(decoded, z, observed + 3.0), base)  # offsets
        for index in (-frames - 1, -2, -1):  # the first and last it reads, and the origin
            read = observed.clone()
            read[:, index] += 1.0
            assert not torch.allclose(aggregation(decoded, z, read), base), index
        with pytest.raises(ForecasterError, match="observed frames"):
            aggregation(decoded, z)
    dataclasses.replace(TINY, aggregation_observed_frames=TINY.observed - 1)  # every other
    for bad in (-1, TINY.observed):
        with pytest.raises(ForecasterError, match="aggregation_observed_frames"):
            dataclasses.replace(TINY, aggregation_observed_frames=bad)


@pytest.mark.parametrize("start_taps", [0, 3])
def test_the_generator_builds_its_smoother_from_the_config(start_taps):
    taps = 9
    config = dataclasses.replace(
        TINY, input_smoothing_taps=taps, input_smoothing_start_taps=start_taps
    )
    n, chains = fake_chains()
    smoother = AMGAN(config, n, chains).generator.input_smoother
    assert smoother.kernel.shape == (n, taps)
    assert smoother.start_kernel.shape == smoother.velocity_kernel.shape == (n, start_taps or taps)
    assert AMGAN(TINY, n, chains).generator.input_smoother is None


def test_velocity_scale_is_the_inverse_std_per_chain_and_is_saved():
    n, chains = fake_chains()
    g = AMGAN(TINY, n, chains).generator
    std = torch.linspace(0.1, 1.0, n)
    g.set_velocity_scale(std)
    for j, indices in enumerate(chains.values()):
        torch.testing.assert_close(g.velocity_scale[j, 0, : len(indices)], 1 / std[indices])
        assert (g.velocity_scale[j, 0, len(indices) :] == 0).all()  # padding
    assert "velocity_scale" in g.state_dict()


def test_gradients_reach_every_generator_parameter_after_one_update():
    n, chains = fake_chains()
    model = AMGAN(TINY, n, chains)
    perturb(model.generator, scale=0.05)
    observed, actions, noise = inputs(TINY, n)
    out = model.generator.generate(observed, actions, noise)
    (out.future.square().mean() + out.chains.square().mean() + out.logvar.mean()).backward()
    used_embedding_rows_only = {"action_embedding.weight"}
    for name, p in model.generator.named_parameters():
        assert p.grad is not None, name
        if name.split(".", 2)[-1] not in used_embedding_rows_only:
            assert p.grad.abs().sum() > 0, name


def test_actions_steer_each_chain_and_minus_one_means_no_label():
    n, chains = fake_chains()
    model = AMGAN(TINY, n, chains).eval()
    perturb(model)
    g = model.generator
    observed, _, noise = inputs(TINY, n)
    unlabelled = g(observed, torch.full((3, 5), -1), noise)
    assert torch.equal(unlabelled, g(observed, torch.full((3, 5), TINY.n_actions), noise))
    assert torch.equal(unlabelled, g(observed, None, noise))
    walking_arm = torch.full((3, 5), -1)
    walking_arm[:, CHAIN_NAMES.index("right_arm")] = 0
    steered = g(observed, walking_arm, noise)
    assert not torch.allclose(steered, unlabelled)


def test_without_action_conditioning_actions_are_ignored():
    n, chains = fake_chains()
    config = dataclasses.replace(TINY, action_conditioning=False)
    model = AMGAN(config, n, chains)
    perturb(model)
    observed, actions, noise = inputs(config, n)
    assert torch.equal(
        model.generator(observed, actions, noise), model.generator(observed, None, noise)
    )


def test_noise_eval_uses_the_mean_and_training_samples():
    n, chains = fake_chains()
    model = AMGAN(TINY, n, chains)
    perturb(model)
    observed, actions, _ = inputs(TINY, n)
    zeros = torch.zeros(3, 5, TINY.latent)
    model.eval()
    assert torch.equal(
        model.generator(observed, actions), model.generator(observed, actions, zeros)
    )
    model.train()
    assert not torch.equal(model.generator(observed, actions), model.generator(observed, actions))


def test_sub_gans_off_is_one_chain_over_the_whole_pose():
    n, chains = fake_chains()
    config = dataclasses.replace(TINY, sub_gans=False)
    model = AMGAN(config, n, chains)
    assert model.chain_names == (WHOLE_BODY,)
    assert len(model.local_critics) == 1
    observed, actions, noise = inputs(config, n, n_chains=1)
    out = model.generator.generate(observed, actions, noise)
    assert out.future.shape == (3, config.predicted, n)
    assert model.chain_dims == chains  # the data's chains are kept for checkpoints


def test_critic_switches():
    n, chains = fake_chains()
    model = AMGAN(dataclasses.replace(TINY, local_critics=False, global_critic=False), n, chains)
    assert len(model.local_critics) == 0 and model.global_critic is None
    assert model.critic_parameters() == []
    with pytest.raises(ForecasterError, match="no global critic"):
        model.global_scores(torch.zeros(1, 50, n))
    future_only = AMGAN(dataclasses.replace(TINY, critic_sees_observed=False), n, chains)
    observed, _, _ = inputs(TINY, n)
    assert future_only.critic_sequence(observed, observed).shape[1] == TINY.predicted


@pytest.mark.parametrize(
    "chains",
    [
        {"torso": [0, 1], "left_arm": [1, 2]},  # overlap
        {"torso": [0, 1], "left_arm": [3]},  # gap
        {"torso": [0, 1, 2], "left_arm": []},  # empty
    ],
)
def test_chains_must_partition_the_features(chains):
    with pytest.raises(ForecasterError):
        AMGAN(TINY, 3 if "left_arm" in chains and not chains["left_arm"] else 4, chains)


def onnx_session(ort, generator: Generator, example: tuple, folder):
    """An onnxruntime session of ``generator`` traced with (observed, actions, noise)."""
    path = folder / "generator.onnx"
    torch.onnx.export(
        generator,
        example,
        str(path),
        input_names=["observed", "actions", "noise"],
        output_names=["future"],
        dynamic_axes={name: {0: "batch"} for name in ("observed", "actions", "noise", "future")},
        dynamo=False,
    )
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize(
    ("taps", "start_taps", "aggregation_frames", "dropout", "cross"),
    [(0, 0, 0, 0.0, False), (5, 3, 0, 0.0, False), (0, 0, 24, 0.3, False), (0, 0, 0, 0.3, True)],
)
def test_generator_traces_to_onnx_and_onnxruntime_agrees(
    tmp_path, taps, start_taps, aggregation_frames, dropout, cross
):
    ort = pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    n, chains = fake_chains()
    config = dataclasses.replace(
        TINY,
        input_smoothing_taps=taps,
        input_smoothing_start_taps=start_taps,
        aggregation_observed_frames=aggregation_frames,
        recurrent_dropout=dropout,
        aggregation_dropout=dropout,
        cross_chain_start=cross,
        cross_chain_frames=cross,
    )
    model = AMGAN(config, n, chains).eval()
    perturb(model)
    observed, actions, noise = inputs(TINY, n)
    session = onnx_session(ort, model.generator, (observed, actions, noise), tmp_path)
    for batch in (3, 1):
        feed = {
            "observed": observed[:batch].numpy(),
            "actions": actions[:batch].numpy(),
            "noise": noise[:batch].numpy(),
        }
        (onnx_out,) = session.run(None, feed)
        with torch.no_grad():
            torch_out = model.generator(observed[:batch], actions[:batch], noise[:batch]).numpy()
        np.testing.assert_allclose(onnx_out, torch_out, rtol=1e-4, atol=1e-5)


def controlled_reference(g: Generator, observed, actions, noise, targets, blend):
    """The oracle of a blend (B, C, T_fut): decoder step t of each chain reads the blended
    context (1 - w_t) [z1, emb(a)] + w_t [z2, emb(target)], z2 = bank + sigma * noise; the
    initial state reads step 0's, the aggregation the last step's blended z."""
    parts = g.split(observed)
    futures, codes = [], []
    for j, chain in enumerate(g.chains):
        x, scale = parts[j], g.velocity_scale[j, 0, : parts[j].shape[-1]]
        velocity = torch.cat([torch.zeros_like(x[:, :1]), x.diff(dim=1)], 1) * scale
        h = x.new_zeros(x.shape[0], chain.encoder.hidden_size)
        for t in range(x.shape[1]):
            h = chain.encoder(torch.cat([x[:, t], velocity[:, t]], -1), h)
        mu, logvar = chain.posterior(h).chunk(2, -1)
        z1 = mu + torch.exp(0.5 * logvar) * noise[:, j]
        z2 = g.latent_bank[j, targets[:, j]] + torch.exp(0.5 * logvar) * noise[:, j]
        source, target = chain.context(z1, actions[:, j]), chain.context(z2, targets[:, j])

        def context(t: int, source=source, target=target, j=j) -> torch.Tensor:
            return source + blend[:, j, t, None] * (target - source)

        h = torch.tanh(chain.initial_hidden(context(0)))
        frame, step, frames = x[:, -1], x[:, -1] - x[:, -2], []
        for t in range(g.horizon):
            h = chain.decoder(torch.cat([frame, step * scale, context(t)], -1), h)
            step = chain.velocity(h)
            frame = frame + step
            frames.append(frame)
        futures.append(torch.stack(frames, 1))
        codes.append(z1 + blend[:, j, -1:] * (z2 - z1))
    return g.aggregation(g.merge(futures), torch.stack(codes, 1))


def test_blend_is_the_decoder_run_on_the_blended_context():
    n, chains = fake_chains()
    model = AMGAN(TINY, n, chains).eval()
    perturb(model)
    g = model.generator
    g.set_velocity_scale(torch.linspace(0.5, 2.0, n))
    g.set_latent_bank(torch.randn(g.latent_bank.shape, generator=torch.Generator().manual_seed(4)))
    observed, actions, noise = inputs(TINY, n)
    actions = actions.clamp_min(0)
    targets = torch.tensor([[0, 1, 2, 3, 4], [5, 5, 5, 5, 5], [14, 0, 14, 0, 14]])
    varying = torch.rand(3, 5, TINY.predicted, generator=torch.Generator().manual_seed(5))
    blends = [torch.full((3, 5, TINY.predicted), weight) for weight in (0.0, 0.3, 1.0)]
    with torch.no_grad():
        for blend in [*blends, varying]:  # varying: a weight per chain and step
            got = g(observed, actions, noise, targets, blend)
            expected = controlled_reference(g, observed, actions, noise, targets, blend)
            torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


def test_zero_blend_is_bit_identical_to_no_control_and_the_bank_is_not_saved():
    n, chains = fake_chains()
    model = AMGAN(TINY, n, chains).eval()
    perturb(model)
    g = model.generator
    g.set_latent_bank(torch.randn(g.latent_bank.shape))
    observed, actions, noise = inputs(TINY, n)
    zeros = torch.zeros(3, 5, TINY.predicted)
    with torch.no_grad():
        assert torch.equal(
            g(observed, actions, noise, actions.flip(1), zeros), g(observed, actions, noise)
        )
        assert torch.equal(g(observed, actions, None, actions, zeros), g(observed, actions))
    assert not any("latent_bank" in key for key in model.state_dict())
    assert g.latent_bank.shape == (5, TINY.n_actions + 1, TINY.latent)


def masked_grucell(
    cell: torch.nn.GRUCell, x: torch.Tensor, h: torch.Tensor, keep: torch.Tensor
) -> torch.Tensor:
    """nn.GRUCell's equations with the gates reading ``keep * h`` (variational dropout)."""
    read = h * keep
    i_r, i_z, i_n = (x @ cell.weight_ih.t() + cell.bias_ih).chunk(3, -1)
    h_r, h_z, h_n = (read @ cell.weight_hh.t() + cell.bias_hh).chunk(3, -1)
    r, z = torch.sigmoid(i_r + h_r), torch.sigmoid(i_z + h_z)
    n = torch.tanh(i_n + r * h_n)
    return (1 - z) * n + z * h


def test_recurrent_dropout_masks_only_what_the_next_step_reads(monkeypatch):
    n, chains = fake_chains()
    config = dataclasses.replace(TINY, recurrent_dropout=0.5)
    model = AMGAN(config, n, chains).train()
    perturb(model)
    g = model.generator
    g.set_velocity_scale(torch.linspace(0.5, 2.0, n))
    observed, actions, noise = inputs(config, n)
    draws = torch.Generator().manual_seed(3)
    masks: list[torch.Tensor] = []

    def recorded_mask(like: torch.Tensor) -> torch.Tensor:
        masks.append(torch.bernoulli(torch.full(like.shape, 0.5), generator=draws) / 0.5)
        return masks[-1]

    monkeypatch.setattr(g, "_recurrent_mask", recorded_mask)
    batched = g(observed, actions, noise)
    assert len(masks) == 2  # one for the encoders, one for the decoders: held over the steps
    encoder_keep, decoder_keep = masks[0], masks[1][:, 0]
    parts, futures, codes = g.split(observed), [], []
    for j, chain in enumerate(g.chains):
        x, scale = parts[j], g.velocity_scale[j, 0, : parts[j].shape[-1]]
        velocity = torch.cat([torch.zeros_like(x[:, :1]), x.diff(dim=1)], 1) * scale
        h = x.new_zeros(x.shape[0], chain.encoder.hidden_size)
        for t in range(x.shape[1]):
            h = masked_grucell(
                chain.encoder, torch.cat([x[:, t], velocity[:, t]], -1), h, encoder_keep[j]
            )
        mu, logvar = chain.posterior(h).chunk(2, -1)
        z = mu + torch.exp(0.5 * logvar) * noise[:, j]
        context = chain.context(z, torch.where(actions[:, j] < 0, g.no_label, actions[:, j]))
        frame, step, frames = x[:, -1], x[:, -1] - x[:, -2], []
        h = torch.tanh(chain.initial_hidden(context))
        for _ in range(g.horizon):
            h = masked_grucell(
                chain.decoder, torch.cat([frame, step * scale, context], -1), h, decoder_keep[j]
            )
            step = chain.velocity(h)  # the fed-back velocity reads every unit
            frame = frame + step
            frames.append(frame)
        futures.append(torch.stack(frames, 1))
        codes.append(z)
    reference = g.aggregation(g.merge(futures), torch.stack(codes, 1), observed)
    torch.testing.assert_close(batched, reference, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(batched, reference_generate(g, observed, actions, noise), atol=1e-3)


def test_dropout_is_training_only_and_adds_no_weights():
    n, chains = fake_chains()
    plain = AMGAN(TINY, n, chains)
    perturb(plain)
    dropped = AMGAN(
        dataclasses.replace(TINY, recurrent_dropout=0.3, aggregation_dropout=0.3), n, chains
    )
    dropped.load_state_dict(plain.state_dict())  # strict: the same weights, nothing more
    observed, actions, noise = inputs(TINY, n)
    plain.eval(), dropped.eval()
    assert torch.equal(dropped.generator(observed, actions), plain.generator(observed, actions))
    dropped.train()
    torch.manual_seed(0)
    first = dropped.generator(observed, actions, noise)
    torch.manual_seed(0)
    assert torch.equal(dropped.generator(observed, actions, noise), first)  # seeded
    assert not torch.allclose(first, plain.train().generator(observed, actions, noise))
    assert not torch.allclose(first, dropped.generator(observed, actions, noise))


@pytest.mark.parametrize("name", ["recurrent_dropout", "aggregation_dropout"])
@pytest.mark.parametrize("share", [-0.1, 1.0])
def test_dropout_shares_outside_zero_to_one_are_refused(name, share):
    with pytest.raises(ForecasterError, match=f"model.{name} must be in"):
        dataclasses.replace(TINY, **{name: share})
