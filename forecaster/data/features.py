"""Model representations, per-chain feature indices, normalisation and training windows.

Two representations share all model code:

- ``expmap``: the release's 99 values a frame (radians; the benchmark representation,
  scored in Euler angles). Only the full ``h36m32`` tree.
- ``xyz``: joint positions in mm from forward kinematics with global rotation and
  translation removed (root-relative; the streaming representation), on any layout,
  flattened ``J * 3``.

Normalisation statistics come from the training subjects only; dimensions whose std is
below 1e-4 over the training data are not modelled (Martinez et al. 2017's
``dimensions_to_ignore``) and are carried through from the last observed frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from forecaster.data.skeleton import (
    CHAIN_NAMES,
    chains,
    check_layout,
    forward_kinematics,
    joint_chain_32,
    layout_joints,
    layout_size,
)
from forecaster.errors import ForecasterError

if TYPE_CHECKING:
    import torch

REPRESENTATIONS: tuple[str, ...] = ("expmap", "xyz")
MIN_STD = 1e-4


def check_representation(representation: str, layout: str) -> None:
    """Raise a clear error for an unknown representation or an unsupported pairing."""
    if representation not in REPRESENTATIONS:
        raise ForecasterError(
            f"unknown representation {representation!r}; choose one of: "
            f"{', '.join(REPRESENTATIONS)}"
        )
    check_layout(layout)
    if representation == "expmap" and layout != "h36m32":
        raise ForecasterError("the expmap representation needs the full h36m32 layout")


def feature_size(representation: str, layout: str) -> int:
    """Number of raw feature values a frame."""
    check_representation(representation, layout)
    return 99 if representation == "expmap" else 3 * layout_size(layout)


def to_features(seq99: np.ndarray, representation: str, layout: str) -> np.ndarray:
    """Convert 99-value expmap frames to a representation.

    Args:
        seq99: (..., 99) expmap frames.

    Returns:
        (..., D) float64: the frames themselves for ``expmap``; root-relative positions in
        mm (global rotation and translation removed), flattened ``J * 3``, for ``xyz``.
    """
    check_representation(representation, layout)
    seq99 = np.asarray(seq99, dtype=np.float64)
    if representation == "expmap":
        return seq99.copy()
    xyz = forward_kinematics(seq99, remove_global=True)[..., list(layout_joints(layout)), :]
    return xyz.reshape(xyz.shape[:-2] + (-1,))


def feature_chains(representation: str, layout: str) -> dict[str, list[int]]:
    """Chain name -> indices of the raw feature vector; the chains partition ``range(D)``."""
    check_representation(representation, layout)
    if representation == "expmap":
        per_joint = joint_chain_32()
        out: dict[str, list[int]] = {name: [] for name in CHAIN_NAMES}
        out["torso"] += [0, 1, 2]  # root translation rides with the torso
        for joint, chain in enumerate(per_joint):
            out[chain] += [3 + 3 * joint, 4 + 3 * joint, 5 + 3 * joint]
        return out
    return {
        name: [3 * j + k for j in joints for k in range(3)]
        for name, joints in chains(layout).items()
    }


def used_chains(chain_dims: dict[str, list[int]], used: np.ndarray) -> dict[str, list[int]]:
    """Re-express chain indices in the compressed vector of used dimensions.

    Args:
        chain_dims: chain -> raw feature indices.
        used: (D,) bool mask of modelled dimensions.
    """
    position = np.cumsum(used) - 1
    return {name: [int(position[i]) for i in dims if used[i]] for name, dims in chain_dims.items()}


@dataclass(frozen=True)
class Normalizer:
    """Per-dimension z-scoring fitted on training data, with the mask of modelled dims."""

    mean: np.ndarray  # (D,)
    std: np.ndarray  # (D,), 1 where unused
    used: np.ndarray  # (D,) bool

    @classmethod
    def fit(cls, sequences: list[np.ndarray]) -> Normalizer:
        """Fit on a list of (T, D) training sequences."""
        frames = np.concatenate(sequences, axis=0)
        mean = frames.mean(0)
        std = frames.std(0)
        used = std >= MIN_STD
        return cls(mean=mean, std=np.where(used, std, 1.0), used=used)

    @property
    def n_used(self) -> int:
        return int(self.used.sum())

    def matches(self, other: Normalizer) -> bool:
        """Whether ``other`` holds the same statistics (to float precision): a model fitted
        with one reads the features the other makes."""
        return (
            self.mean.shape == other.mean.shape
            and np.array_equal(self.used, other.used)
            and np.allclose(self.mean, other.mean)
            and np.allclose(self.std, other.std)
        )

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """(..., D) raw -> (..., n_used) float32 normalised."""
        return ((x - self.mean) / self.std)[..., self.used].astype(np.float32)

    def denormalize(self, x_used: np.ndarray, fill: np.ndarray | None = None) -> np.ndarray:
        """(..., n_used) normalised -> (..., D) raw float64.

        Args:
            fill: (..., D) or broadcastable raw values for the unused dimensions
                (typically the last observed frame); the training mean if None.
        """
        shape = x_used.shape[:-1] + (self.mean.shape[0],)
        out = np.empty(shape, dtype=np.float64)
        out[...] = self.mean if fill is None else fill
        out[..., self.used] = x_used * self.std[self.used] + self.mean[self.used]
        return out

    def to_dict(self) -> dict[str, list]:
        return {
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
            "used": self.used.astype(bool).tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, list]) -> Normalizer:
        return cls(
            mean=np.asarray(data["mean"], dtype=np.float64),
            std=np.asarray(data["std"], dtype=np.float64),
            used=np.asarray(data["used"], dtype=bool),
        )


class WindowDataset:
    """Random (observed, future) windows over many sequences, reproducible from a seed.

    Window ``i`` is fixed by ``seed`` and ``i`` alone, drawn uniformly over every valid
    window start of every sequence, so long sequences contribute proportionally.
    Item: ``(observed (T_obs, D) float32, future (T_fut, D) float32, action int64)``.
    A map-style dataset for ``torch.utils.data.DataLoader``; torch loads only when items
    are fetched, so importing this module stays light for the streaming service.
    """

    def __init__(
        self,
        sequences: list[np.ndarray],
        labels: list[int],
        observed: int = 25,
        future: int = 25,
        length: int = 100_000,
        seed: int = 0,
    ) -> None:
        span = observed + future
        keep = [i for i, s in enumerate(sequences) if s.shape[0] >= span]
        if not keep:
            raise ForecasterError(f"no sequence is long enough for a {span}-frame window")
        self.observed, self.future = observed, future
        self._data = np.concatenate([sequences[i] for i in keep], 0).astype(np.float32)
        lengths = np.array([sequences[i].shape[0] for i in keep])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        windows = lengths - span + 1
        self._first_window = np.concatenate([[0], np.cumsum(windows)[:-1]])
        self._seq_start = starts
        self._labels = np.array([labels[i] for i in keep], dtype=np.int64)
        self._ids = np.random.RandomState(seed).randint(0, int(windows.sum()), size=length)

    def __len__(self) -> int:
        return len(self._ids)

    def locate(self, index: int) -> tuple[int, int]:
        """(sequence position among kept sequences, start frame) of window ``index``."""
        wid = self._ids[index]
        seq = int(np.searchsorted(self._first_window, wid, side="right") - 1)
        return seq, int(wid - self._first_window[seq])

    def __getitem__(self, index: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        import torch

        seq, start = self.locate(index)
        begin = self._seq_start[seq] + start
        window = self._data[begin : begin + self.observed + self.future]
        return (
            torch.from_numpy(window[: self.observed]),
            torch.from_numpy(window[self.observed :]),
            torch.tensor(self._labels[seq]),
        )
