"""Every chain's encoder state into each chain decoder's start (``model.cross_chain_start``;
not in the paper).

AM-GAN's chains are separate VAEs: chain j's decoder starts from its own z_j, which its
encoder drew from its own chain's frames only, and the chains meet first in the
aggregation layer, on their finished forecasts. Human motion couples the chains (the arms
swing against the legs in walking), which full-body predictors such as siMLPe (Guo et
al. 2023) read at every layer. This map adds to each chain decoder's initial hidden state
(before its tanh) a linear read of all five encoders' last hidden states. It starts at
zero, so a model fine-tuned from one without it (``train.init_from``) starts as that
model, and the served graph grows by one batched product.
"""

from __future__ import annotations

import torch
from torch import nn


class CrossChainStart(nn.Module):
    """What every chain's encoder state adds to each chain decoder's start.

    Args:
        n_chains: C, the chains.
        encoder_hidden: H_enc, each encoder's state.
        decoder_hidden: H_dec, each decoder's state.
    """

    def __init__(self, n_chains: int, encoder_hidden: int, decoder_hidden: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(n_chains, n_chains * encoder_hidden, decoder_hidden))

    def forward(self, encoded: torch.Tensor) -> torch.Tensor:
        """(C, B, H_enc) every chain's last encoder state -> (C, B, H_dec) per chain."""
        chains, batch, hidden = encoded.shape
        body = encoded.permute(1, 0, 2).reshape(1, batch, chains * hidden)  # (1, B, C H_enc)
        return torch.matmul(body.expand(chains, -1, -1), self.weight)
