"""The control state of one stream: what its user asked of its predictions.

The service hands one :class:`Controls` per batch row to its predictor
(``forecaster.serving.predictors``); the AM-GAN model turns it into per-chain
transfer/override blends (``forecaster.model.control_inputs``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any


@dataclass(frozen=True)
class Controls:
    """What the user asked of one stream's predictions.

    Attributes:
        action: target action (one of ``forecaster.data.h36m.ACTIONS``), or None to let the
            model follow the observed motion.
        transition_frames: predicted frames over which the model moves to ``action``.
        overrides: ``(chain, action)`` pairs in ``CHAIN_NAMES`` order; a chain listed here
            follows its own action instead of ``action``.
        revision: incremented by every change of the other fields (and only then: a request
            that changes nothing keeps it), so a prediction names the state that produced it.
    """

    action: str | None = None
    transition_frames: int = 0
    overrides: tuple[tuple[str, str], ...] = ()
    revision: int = 0

    def chain_actions(self, chain_names: Sequence[str]) -> dict[str, str | None]:
        """Action of each chain: its override, else the target action."""
        overridden = dict(self.overrides)
        return {chain: overridden.get(chain, self.action) for chain in chain_names}

    def changed(self, **changes: Any) -> Controls:
        """A copy with ``changes`` applied and the revision incremented; ``self`` itself
        when nothing changes (a repeated request keeps the revision)."""
        updated = replace(self, **changes, revision=self.revision)
        return self if updated == self else replace(updated, revision=self.revision + 1)

    def to_wire(self) -> dict[str, Any]:
        """The form carried in prediction headers and control replies."""
        return {
            "action": self.action,
            "transition_frames": self.transition_frames,
            "overrides": dict(self.overrides),
            "revision": self.revision,
        }
