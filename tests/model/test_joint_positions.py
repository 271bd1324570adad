"""The run's features as millimetres: JointPositions inverts the normaliser and measures
the skeleton's bones."""

from __future__ import annotations

import numpy as np
import torch

from forecaster.data.features import Normalizer, to_features
from forecaster.data.skeleton import layout_edges
from forecaster.model.joint_positions import JointPositions


def test_joint_positions_invert_the_normaliser_and_a_rigid_skeleton_keeps_its_bones() -> None:
    rng = np.random.default_rng(0)
    frames = to_features(rng.normal(0, 0.4, (40, 99)), "xyz", "h36m17")  # (T, 51) mm
    normalizer = Normalizer.fit([frames])
    assert not normalizer.used.all()  # the root stays at the origin: a feature left out
    positions = JointPositions(normalizer, "h36m17")
    features = torch.from_numpy(normalizer.normalize(frames)[None]).float()  # (1, T, n_used)
    mm = positions(features)
    assert mm.shape == (1, 40, 17, 3)
    np.testing.assert_allclose(mm.flatten(2)[0].numpy(), frames, atol=1e-3)
    bones = positions.bones(mm)[0].numpy()  # (T, E)
    assert bones.shape == (40, len(layout_edges("h36m17")))
    # rtol: a few of the 17-joint layout's edges span a tiny bone of the full skeleton
    np.testing.assert_allclose(bones, np.broadcast_to(bones[:1], bones.shape), rtol=1e-3)
    assert (bones > 0).all()
