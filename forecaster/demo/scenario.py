"""The demo's script: what it asks of the service and when, and what one run saw."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from forecaster.net.wire import Message, Prediction


@dataclass(frozen=True)
class Scenario:
    """What the demo asks of the service, and when (fractions of the duration).

    Attributes:
        action: the action ``set_action`` switches to.
        transition_frames: the predicted frames over which the model moves to it.
        chain, chain_action: the override (``chain`` follows ``chain_action``).
        set_at, override_at, clear_at: when each step is sent.
    """

    action: str = "sittingdown"
    transition_frames: int = 10
    chain: str = "right_arm"
    chain_action: str = "phoning"
    set_at: float = 0.3
    override_at: float = 0.45
    clear_at: float = 0.6

    def steps(self, duration_s: float) -> list[tuple[float, str, list[tuple[str, dict]]]]:
        """``(seconds after the first frame, label, [(cmd, params), ...])`` in time order."""
        switch = {"action": self.action, "transition_frames": self.transition_frames}
        return [
            (self.set_at * duration_s, f"set_action {self.action}", [("set_action", switch)]),
            (
                self.override_at * duration_s,
                f"override {self.chain} -> {self.chain_action}",
                [("override_chain", {"overrides": {self.chain: self.chain_action}})],
            ),
            (
                self.clear_at * duration_s,
                "clear overrides and action",
                [("clear_overrides", {}), ("set_action", {"action": None})],
            ),
        ]


@dataclass
class Session:
    """What one run saw: every message with its arrival time, and the control replies."""

    t0: float | None = None  # time.time() when the first frame arrived
    messages: list[tuple[float, Message]] = field(default_factory=list)
    controls: list[dict[str, Any]] = field(default_factory=list)

    def predictions(self) -> list[Prediction]:
        return [m for _, m in self.messages if isinstance(m, Prediction)]
