"""What happens to joints the estimator cannot see: the hold rule.

MediaPipe reports every landmark with a visibility in [0, 1]; out of the picture or
hidden, it still guesses a position, from the rest of the body. The rule, per frame:

* no person detected: the frame is dropped (nothing is published; the service
  interpolates gaps up to 0.2 s, holds the last pose up to 0.5 s and restarts the stream
  after longer ones, ``docs/protocol.md``, "Timing");
* a joint whose visibility (the lowest of its landmarks', :func:`mapping.joint_visibility`)
  is below ``threshold`` keeps the direction of its bone from the last frame in which it
  was visible, for at most ``max_hold_frames`` frames;
* a joint not visible for longer, or never yet, takes the estimator's guess: a body seen
  down to the waist gets MediaPipe's legs rather than none (the model needs every joint).

Directions, not positions, are held, so a held joint stays attached to its (visible)
parent, and the retargeted bone lengths hold too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forecaster.errors import ForecasterError


@dataclass(frozen=True)
class VisibilityRule:
    """Attributes:
    threshold: a joint below this visibility is not trusted.
    max_hold_frames: how many frames a hidden joint's last good direction is held
        (12: about 0.5 s at 25 Hz, the service's own longest hold).
    """

    threshold: float = 0.5
    max_hold_frames: int = 12

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold <= 1.0:
            raise ForecasterError(f"visibility threshold must be in [0, 1], got {self.threshold}")
        if self.max_hold_frames < 0:
            raise ForecasterError(f"max_hold_frames must be >= 0, got {self.max_hold_frames}")


class DirectionHold:
    """Applies a :class:`VisibilityRule` frame by frame to one stream's bone directions."""

    def __init__(self, rule: VisibilityRule | None = None) -> None:
        self.rule = rule or VisibilityRule()
        self._last: np.ndarray | None = None  # (J, 3) last good direction of each bone
        self._age: np.ndarray | None = None  # (J,) frames since it was good (inf: never)
        self.held = 0  # joint-frames held so far

    def apply(self, directions: np.ndarray, visibility: np.ndarray) -> np.ndarray:
        """Directions (J, 3) with each hidden joint's held where the rule says so.

        Args:
            directions: this frame's unit bone directions (:func:`retarget.bone_directions`).
            visibility: (J,) this frame's joint visibilities.
        """
        directions = np.asarray(directions, dtype=np.float64)
        if self._last is None or self._age is None:
            self._last = directions.copy()
            self._age = np.full(len(directions), np.inf)
        good = np.asarray(visibility) >= self.rule.threshold
        self._age = np.where(good, 0.0, self._age + 1)
        hold = ~good & (self._age <= self.rule.max_hold_frames)
        out = np.where(hold[:, None], self._last, directions)
        self._last = np.where(good[:, None], directions, self._last)
        self.held += int(hold.sum())
        return out
