"""Every chain's state into each chain's decoder (its start, its steps): zero at
initialisation, so a model fine-tuned from one without it starts as that model; nonzero,
every chain reads the others (the batched arithmetic against per-chain GRU cells:
tests/model/test_network.py)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from forecaster.model.cross_chain import CrossChainFrames, CrossChainStart
from forecaster.model.network import AMGAN
from forecaster.model.train import Trainer, fit
from tests.model.test_network import fake_chains, inputs, perturb
from tests.model.test_train import TINY as TINY_RUN
from tests.model.test_train import state, synthetic_data
from tests.tiny_model import CONFIG as TINY


@pytest.mark.parametrize("option", ["cross_chain_start", "cross_chain_frames"])
def test_the_map_starts_at_zero_so_the_forecast_is_the_models_without_it(option):
    n, chains = fake_chains()
    plain = AMGAN(TINY, n, chains).eval()
    perturb(plain)
    crossed = AMGAN(dataclasses.replace(TINY, **{option: True}), n, chains).eval()
    missing = crossed.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing == [f"generator.{option}.weight"]
    assert not getattr(crossed.generator, option).weight.any()
    observed, actions, noise = inputs(TINY, n)
    blend = torch.rand(observed.shape[0], len(chains), TINY.predicted)
    targets = torch.randint(0, TINY.n_actions, actions.shape)
    for control in ({}, {"target_actions": targets, "blend": blend}):
        with torch.no_grad():
            expected = plain.generator(observed, actions, noise, **control)
            torch.testing.assert_close(crossed.generator(observed, actions, noise, **control),
                                       expected, rtol=0, atol=0)  # fmt: skip


def test_each_chain_reads_every_other_chains_encoder():
    encoded = torch.randn(5, 3, 8)  # (C, B, H_enc)
    cross = CrossChainStart(5, 8, 4)
    with torch.no_grad():
        cross.weight.normal_()
    out = cross(encoded)
    assert out.shape == (5, 3, 4)
    expected = torch.einsum("bk,ckh->cbh", encoded.permute(1, 0, 2).reshape(3, 40), cross.weight)
    torch.testing.assert_close(out, expected)
    moved = encoded.clone()
    moved[4] += 1.0  # the last chain's state moves: every chain's start moves with it
    assert (cross(moved) - out).abs().amax(dim=(1, 2)).min() > 0


def test_every_frame_is_read_through_its_own_block_and_the_map():
    w_frame = torch.randn(3, 2, 6)  # (C, width, 3H)
    frames = CrossChainFrames(3, 2, 2)
    with torch.no_grad():
        frames.weight.normal_()
    weights = frames.input_weights(w_frame)  # (C, C width, 3H)
    for j in range(3):
        for k in range(3):
            block = weights[j, 2 * k : 2 * k + 2] - frames.weight[j, 2 * k : 2 * k + 2]
            torch.testing.assert_close(block, w_frame[j] if j == k else torch.zeros(2, 6))
    frame = torch.randn(3, 1, 4, 2)  # (C, 1, B, width)
    body = CrossChainFrames.body(frame)
    assert body.shape == (3, 1, 4, 6)
    for j in range(3):  # every chain reads all of them, chain-major
        torch.testing.assert_close(body[j, 0], torch.cat(list(frame[:, 0]), -1))


def test_init_from_a_model_without_it_starts_as_that_model_and_then_learns_it(tmp_path):
    fit(TINY_RUN, synthetic_data(TINY_RUN), tmp_path / "plain", progress=False)
    config = dataclasses.replace(
        TINY_RUN,
        model=dataclasses.replace(TINY_RUN.model, cross_chain_start=True, cross_chain_frames=True),
        train=dataclasses.replace(TINY_RUN.train, init_from=str(tmp_path / "plain" / "last.pt")),
    )
    data = synthetic_data(config)
    trainer = Trainer(config, data)
    start = state(trainer.model)
    names = ["generator.cross_chain_start.weight", "generator.cross_chain_frames.weight"]
    assert not any(start[name].any() for name in names)
    trainer.train_step()
    assert all(state(trainer.model)[name].abs().max() > 0 for name in names)


def test_the_maps_learn_at_their_own_scale_of_the_learning_rate():
    model = dataclasses.replace(TINY_RUN.model, cross_chain_start=True, cross_chain_frames=True)
    config = dataclasses.replace(
        TINY_RUN, model=model, train=dataclasses.replace(TINY_RUN.train, cross_chain_lr_scale=10)
    )
    trainer = Trainer(config, synthetic_data(config))
    trainer.train_step()
    plain, cross = trainer.generator_optimizer.param_groups
    assert cross["lr"] == pytest.approx(10 * plain["lr"]) and plain["lr"] > 0
    generator = trainer.model.generator
    assert {id(p) for p in cross["params"]} == {
        id(generator.cross_chain_start.weight),
        id(generator.cross_chain_frames.weight),
    }
    assert len(plain["params"]) + 2 == len(list(generator.parameters()))
    alone = Trainer(TINY_RUN, synthetic_data(TINY_RUN))  # without the maps: one group
    assert len(alone.generator_optimizer.param_groups) == 1
