"""Every chain's state into each chain's decoder (``model.cross_chain_start``,
``model.cross_chain_frames``; not in the paper).

AM-GAN's chains are separate VAEs: chain j's decoder starts from its own z_j, which its
encoder drew from its own chain's frames only, and the chains meet first in the
aggregation layer, on their finished forecasts. Human motion couples the chains (the arms
swing against the legs in walking), which full-body predictors such as siMLPe (Guo et
al. 2023) read at every layer. :class:`CrossChainStart` adds to each chain decoder's
initial hidden state (before its tanh) a linear read of all five encoders' last hidden
states; :class:`CrossChainFrames` lets every decoder step read the frame every chain
predicted at the step before, not its own chain's only. Both start at zero, so a model
fine-tuned from one without them (``train.init_from``) starts as that model.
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


class CrossChainFrames(nn.Module):
    """What every chain's previous frame adds to each chain decoder step's input gates.

    Args:
        n_chains: C, the chains.
        width: the chains' frames, zero-padded to the widest chain.
        decoder_hidden: H_dec, each decoder's state (its gates: 3 H_dec).
    """

    def __init__(self, n_chains: int, width: int, decoder_hidden: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.zeros(n_chains, n_chains * width, 3 * decoder_hidden))

    def input_weights(self, w_frame: torch.Tensor) -> torch.Tensor:
        """(C, width, 3H) each decoder's weights on its own frame -> (C, C width, 3H) its
        weights on every chain's frame (:meth:`body`): its own block plus the map."""
        chains, width, gates = w_frame.shape
        eye = torch.eye(chains, dtype=w_frame.dtype, device=w_frame.device)
        own = (eye[:, :, None, None] * w_frame[:, None]).reshape(chains, chains * width, gates)
        return own + self.weight

    @staticmethod
    def body(frame: torch.Tensor) -> torch.Tensor:
        """(C, 1, B, width) each chain's frame -> (C, 1, B, C width): all of them, chain-major,
        for every chain."""
        chains = frame.shape[0]
        return frame.permute(1, 2, 0, 3).flatten(2).unsqueeze(0).expand(chains, -1, -1, -1)
