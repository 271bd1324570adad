"""A run's normalised xyz features as joint positions in millimetres, differentiable.

The losses that read millimetres rather than normalised features use it: the steering
losses (``forecaster.model.steering``) and the bone-length term of the generator's
objective (``train.bone_weight``, ``forecaster.model.losses.bone_length_error``).
"""

from __future__ import annotations

import torch

from forecaster.data.features import Normalizer
from forecaster.data.skeleton import layout_edges


class JointPositions:
    """A run's normalised xyz features as root-relative joint positions in mm, and the
    lengths of the layout's bones (:func:`forecaster.data.skeleton.layout_edges`);
    differentiable, for the losses that read millimetres (the steering losses,
    ``train.bone_weight``).

    Args:
        normalizer: the run's normaliser (features it does not use keep their mean).
        layout: the run's joint layout.
    """

    def __init__(self, normalizer: Normalizer, layout: str) -> None:
        used = torch.from_numpy(normalizer.used)
        self.used = torch.nonzero(used).squeeze(1)
        self.mean = torch.from_numpy(normalizer.mean).float()
        self.std = torch.from_numpy(normalizer.std).float()[used]
        self.edges = torch.tensor(layout_edges(layout))  # (E, 2)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """(B, T, D) normalised features -> (B, T, J, 3) root-relative mm."""
        full = self.mean.expand(*x.shape[:-1], -1)
        full = full.index_copy(-1, self.used, x * self.std + self.mean[self.used])
        return full.view(*x.shape[:-1], -1, 3)

    def bones(self, mm: torch.Tensor) -> torch.Tensor:
        """(B, T, J, 3) joint positions -> (B, T, E) bone lengths (mm)."""
        return (mm[..., self.edges[:, 0], :] - mm[..., self.edges[:, 1], :]).norm(dim=-1)
