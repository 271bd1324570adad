"""One stream's MediaPipe world landmarks -> retargeted ``h36m17`` poses, frame by frame."""

from __future__ import annotations

import numpy as np

from forecaster.estimation.mapping import joint_visibility, world_to_project
from forecaster.estimation.retarget import bone_directions, from_directions
from forecaster.estimation.visibility import DirectionHold, VisibilityRule


class PoseMapper:
    """Maps (``mapping``), applies the hold rule (``visibility``) and retargets
    (``retarget``) one stream's frames; it keeps the hold rule's state between them."""

    def __init__(self, rule: VisibilityRule | None = None) -> None:
        self.hold = DirectionHold(rule)

    def __call__(self, world: np.ndarray) -> np.ndarray:
        """(33, 4) world landmarks (m) and visibility -> (17, 3) float64 mm, project frame."""
        world = np.asarray(world, dtype=np.float64)
        joints = world_to_project(world[:, :3])
        directions = self.hold.apply(bone_directions(joints), joint_visibility(world[:, 3]))
        return from_directions(directions, joints[0])
