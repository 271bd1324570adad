"""Every chain's encoder state into each decoder's start: zero at initialisation, so a
model fine-tuned from one without it starts as that model; nonzero, every chain reads
the others."""

from __future__ import annotations

import dataclasses

import torch

from forecaster.model.cross_chain import CrossChainStart
from forecaster.model.network import AMGAN
from forecaster.model.train import Trainer, fit
from tests.model.test_network import fake_chains, inputs, perturb
from tests.model.test_train import TINY as TINY_RUN
from tests.model.test_train import state, synthetic_data
from tests.tiny_model import CONFIG as TINY


def test_the_map_starts_at_zero_so_the_forecast_is_the_models_without_it():
    n, chains = fake_chains()
    plain = AMGAN(TINY, n, chains).eval()
    perturb(plain)
    crossed = AMGAN(dataclasses.replace(TINY, cross_chain_start=True), n, chains).eval()
    missing = crossed.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing == ["generator.cross_chain_start.weight"]
    assert not crossed.generator.cross_chain_start.weight.any()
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


def test_init_from_a_model_without_it_starts_as_that_model_and_then_learns_it(tmp_path):
    fit(TINY_RUN, synthetic_data(TINY_RUN), tmp_path / "plain", progress=False)
    config = dataclasses.replace(
        TINY_RUN,
        model=dataclasses.replace(TINY_RUN.model, cross_chain_start=True),
        train=dataclasses.replace(TINY_RUN.train, init_from=str(tmp_path / "plain" / "last.pt")),
    )
    data = synthetic_data(config)
    trainer = Trainer(config, data)
    start = state(trainer.model)
    assert not start["generator.cross_chain_start.weight"].any()
    trainer.train_step()
    assert state(trainer.model)["generator.cross_chain_start.weight"].abs().max() > 0
