"""A seeded perturbation of observed poses, as a live pose estimator delivers them.

Mocap is clean; a 3D pose estimator is not. ``forecaster evaluate`` can perturb the
OBSERVED frames of every window (never the future it is scored against) in three ways,
applied in this order to xyz frames ``(N, T, J, 3)`` in mm:

1. **Bone scale** ``F``: per window, one factor per kinematic chain (torso, left/right
   arm, left/right leg; :func:`forecaster.data.skeleton.chains`) drawn uniformly from
   ``[1 - F, 1 + F]``. Every bone vector (child minus parent, along
   :func:`forecaster.data.skeleton.layout_edges`) is multiplied by its child joint's
   chain factor and the skeleton is rebuilt from the root outwards, so children move
   with their parents and the root stays where it is. The same factors hold for all
   frames of a window (a person's proportions do not change mid-window).
2. **Noise** ``S``: i.i.d. Gaussian, standard deviation ``S`` mm, added to every
   coordinate of every joint of every observed frame. With ``noise_frame="global"`` it
   is drawn for the joints as an estimator places them in the camera's frame, the root
   (the hip) included, and the root's draw is then subtracted from every joint, as the
   service does when it makes each frame root-relative: each joint gets ``n_j - n_root``
   (twice the variance, correlated across joints through the root; the root stays 0).
   The jitter that the root's noise would add through the body rotation the service
   also removes is not modelled, so this is a lower bound of what an estimator's global
   jitter does. ``chain_noise_mm`` gives chains their own standard deviation
   (heteroscedastic jitter: a camera estimator tracks the torso better than the limbs
   and guesses legs out of the picture, docs/estimator.md); the chains it does not name
   keep ``S``. In the camera's frame the root's draw is the torso's.
3. **Dropped frames** ``P``: each observed frame except the first and the last is missing
   with probability ``P``. The last is kept because the service predicts when a frame
   arrives; the first so that the window still spans the model's history. The missing
   frames are filled as the service fills them: the frames that did arrive are pushed,
   with their capture times, through the service's own
   :class:`~forecaster.serving.stream_buffer.StreamBuffer` (``forecaster evaluate`` does
   that part, since this module imports nothing above ``forecaster.data``).

Randomness: one :class:`numpy.random.Generator` per action, seeded by
``(seed, crc32(action))``, so a table row does not depend on which other actions ran. The
same seed gives the same perturbation.

Bone scaling and noise are :func:`forecaster.data.augmentation.scale_bones` and
:func:`~forecaster.data.augmentation.add_noise`, which training uses as augmentations, so
there is one implementation of each.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from forecaster.data.augmentation import add_noise, scale_bones
from forecaster.data.skeleton import CHAIN_NAMES, chain_index, check_chain, layout_size
from forecaster.errors import ForecasterError

NOISE_FRAMES = ("relative", "global")  # where the jitter is drawn (module doc)


@dataclass(frozen=True)
class Perturbation:
    """What to do to the observed frames.

    Attributes:
        noise_mm: standard deviation of the Gaussian jitter per coordinate (mm); 0 = none.
        bone_scale: half-width ``F`` of the uniform bone-scale range ``[1 - F, 1 + F]``.
        drop_frames: probability that an observed frame (not the first or last) is missing.
        seed: seeds every draw.
        noise_frame: ``relative`` (i.i.d. on the root-relative joints) or ``global``
            (i.i.d. on the joints with the root, then made root-relative; module doc).
        chain_noise_mm: ``((chain, std mm), ...)``: those chains' jitter instead of
            ``noise_mm`` (chains of :data:`forecaster.data.skeleton.CHAIN_NAMES`).
    """

    noise_mm: float = 0.0
    bone_scale: float = 0.0
    drop_frames: float = 0.0
    seed: int = 0
    noise_frame: str = "relative"
    chain_noise_mm: tuple[tuple[str, float], ...] = ()

    def __post_init__(self) -> None:
        if self.noise_frame not in NOISE_FRAMES:
            raise ForecasterError(
                f"noise frame must be one of {', '.join(NOISE_FRAMES)}, got {self.noise_frame!r}"
            )
        if self.noise_mm < 0:
            raise ForecasterError(f"input noise must be >= 0 mm, got {self.noise_mm}")
        named = [check_chain(chain) for chain, _ in self.chain_noise_mm]
        if len(set(named)) < len(named):
            raise ForecasterError(f"each chain's noise may be given once, got {', '.join(named)}")
        for chain, sigma in self.chain_noise_mm:
            if not (np.isfinite(sigma) and sigma >= 0):
                raise ForecasterError(f"{chain} noise must be a number >= 0 mm, got {sigma}")
        if not 0 <= self.bone_scale < 1:
            raise ForecasterError(f"bone scale must be in [0, 1), got {self.bone_scale}")
        if not 0 <= self.drop_frames < 1:
            raise ForecasterError(f"drop probability must be in [0, 1), got {self.drop_frames}")

    @property
    def active(self) -> bool:
        """Whether it changes anything."""
        noisy_chain = any(sigma for _, sigma in self.chain_noise_mm)
        return bool(self.noise_mm or noisy_chain or self.bone_scale or self.drop_frames)

    def joint_noise_mm(self, layout: str) -> float | np.ndarray:
        """The jitter's standard deviation: ``noise_mm``, or with ``chain_noise_mm`` one
        per joint of ``layout``, shaped (1, 1, J, 1) to broadcast over (N, T, J, 3)."""
        if not self.chain_noise_mm:
            return self.noise_mm
        per_chain = np.full(len(CHAIN_NAMES), self.noise_mm)
        for chain, sigma in self.chain_noise_mm:
            per_chain[CHAIN_NAMES.index(chain)] = sigma
        return per_chain[chain_index(layout)].reshape(1, 1, -1, 1)

    def rng(self, key: str) -> np.random.Generator:
        """The generator for one action (or any other named batch)."""
        return np.random.default_rng([self.seed, zlib.crc32(key.encode())])


def drop_mask(n: int, t: int, probability: float, rng: np.random.Generator) -> np.ndarray:
    """(n, t) bool: which observed frames arrive (the first and the last always do)."""
    kept = rng.random((n, t)) >= probability
    kept[:, 0] = kept[:, -1] = True
    return kept


def perturb_observed(
    observed: np.ndarray, layout: str, perturbation: Perturbation, key: str
) -> tuple[np.ndarray, np.ndarray]:
    """Bone-scale and jitter observed xyz frames, and draw which of them arrive.

    Args:
        observed: (N, T, J * 3) or (N, T, J, 3) xyz frames of ``layout`` in mm.
        key: names the batch (the action) for the seed.

    Returns:
        ``(frames, kept)``: the perturbed frames in ``observed``'s shape and the (N, T)
        arrival mask (all True without ``drop_frames``). Dropped frames keep their
        perturbed values in ``frames``; the caller fills them.
    """
    shape = observed.shape
    n, t = shape[:2]
    xyz = np.asarray(observed, dtype=np.float64).reshape(n, t, layout_size(layout), 3)
    rng = perturbation.rng(key)
    xyz = scale_bones(xyz, layout, perturbation.bone_scale, rng)
    sigma = perturbation.joint_noise_mm(layout)
    xyz = add_noise(xyz, sigma, rng, perturbation.noise_frame == "global")
    kept = drop_mask(n, t, perturbation.drop_frames, rng)
    return xyz.reshape(shape), kept
