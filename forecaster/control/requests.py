"""Control commands: validate a decoded request and say how it changes a stream's controls.

A request is a map ``{"v": 1, "cmd": NAME, "stream": ID or nil, ...parameters}``; a
missing or nil ``stream`` addresses every stream and the default for new ones. Every
problem is a :class:`~forecaster.net.wire.WireError` whose message names it and whose
``choices`` lists the valid alternatives. See ``docs/protocol.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from forecaster.control.stream_controls import Controls
from forecaster.data.h36m import ACTIONS
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.net.wire import WireError, check_stream_id

# command -> its parameters (besides "stream")
COMMANDS: dict[str, tuple[str, ...]] = {
    "set_action": ("action", "transition_frames"),
    "override_chain": ("overrides",),
    "clear_overrides": (),
    "reset": (),
    "status": (),
    "stats": (),
}
CHANGES_CONTROLS: frozenset[str] = frozenset({"set_action", "override_chain", "clear_overrides"})
_ENVELOPE = ("v", "cmd", "stream")


@dataclass(frozen=True)
class Command:
    """A validated control request.

    Attributes:
        name: one of :data:`COMMANDS`.
        stream: the addressed stream, or None for all streams.
        action: ``set_action``'s target (None clears it).
        transition_frames: ``set_action``'s transition, None for the configured default.
        overrides: ``override_chain``'s ``(chain, action)`` pairs.
    """

    name: str
    stream: str | None = None
    action: str | None = None
    transition_frames: int | None = None
    overrides: tuple[tuple[str, str], ...] = ()

    def apply(self, controls: Controls, default_transition: int) -> Controls:
        """The controls after this command (only for :data:`CHANGES_CONTROLS`)."""
        if self.name == "set_action":
            frames = (
                default_transition if self.transition_frames is None else self.transition_frames
            )
            return controls.changed(action=self.action, transition_frames=frames)
        if self.name == "override_chain":
            merged = dict(controls.overrides) | dict(self.overrides)
            ordered = tuple((chain, merged[chain]) for chain in CHAIN_NAMES if chain in merged)
            return controls.changed(overrides=ordered)
        if self.name == "clear_overrides":
            return controls.changed(overrides=())
        raise ValueError(f"{self.name} does not change controls")


def _action(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise WireError("bad_type", f"{where}: an action is a string, got {value!r}", ACTIONS)
    if value not in ACTIONS:
        raise WireError("unknown_action", f"{where}: unknown action {value!r}", ACTIONS)
    return value


def parse_command(request: dict[str, Any], horizon: int) -> Command:
    """Validate a decoded control request.

    Args:
        request: the decoded msgpack map.
        horizon: the service's horizon, the most ``transition_frames`` can be.

    Raises:
        WireError: naming the problem (a missing ``cmd`` or parameter, an unknown
            command, parameter, action, chain or stream id, a wrong type or value) with
            the valid choices; the codes are those of ``docs/protocol.md`` ("Control").
    """
    name = request.get("cmd")
    if name is None:
        raise WireError("missing_parameter", "a control request needs 'cmd'", tuple(COMMANDS))
    if not isinstance(name, str):
        raise WireError("bad_type", f"'cmd' must be a string, got {name!r}", tuple(COMMANDS))
    if name not in COMMANDS:
        raise WireError("unknown_command", f"unknown command {name!r}", tuple(COMMANDS))
    allowed = COMMANDS[name]
    for key in request:
        if key not in _ENVELOPE and key not in allowed:
            raise WireError(
                "unknown_parameter", f"{name}: unknown parameter {key!r}", ("stream", *allowed)
            )
    stream = request.get("stream")
    if stream is not None:
        if not isinstance(stream, str):
            raise WireError("bad_type", f"{name}: 'stream' must be a string or nil, got {stream!r}")
        check_stream_id(stream)
    if name == "set_action":
        return _parse_set_action(request, stream, horizon)
    if name == "override_chain":
        if "overrides" not in request:
            raise WireError(
                "missing_parameter",
                "override_chain needs 'overrides' (a map chain -> action)",
                CHAIN_NAMES,
            )
        return Command(name, stream, overrides=_parse_overrides(request["overrides"]))
    return Command(name, stream)


def _parse_set_action(request: dict[str, Any], stream: str | None, horizon: int) -> Command:
    if "action" not in request:
        raise WireError(
            "missing_parameter", "set_action needs 'action' (an action or nil)", ACTIONS
        )
    raw = request["action"]
    action = None if raw is None else _action(raw, "set_action")
    frames = request.get("transition_frames")
    if frames is not None:
        if type(frames) is not int:
            raise WireError(
                "bad_type", f"set_action: transition_frames must be an integer, got {frames!r}"
            )
        if not 0 <= frames <= horizon:
            raise WireError(
                "bad_value",
                f"set_action: transition_frames must be in [0, {horizon}], got {frames}",
            )
    return Command("set_action", stream, action=action, transition_frames=frames)


def _parse_overrides(raw: Any) -> tuple[tuple[str, str], ...]:
    if not isinstance(raw, dict):
        raise WireError(
            "bad_type",
            f"override_chain: 'overrides' must be a map chain -> action, got {raw!r}",
            CHAIN_NAMES,
        )
    if not raw:
        raise WireError("bad_value", "override_chain: 'overrides' names no chain", CHAIN_NAMES)
    pairs = []
    for chain, action in raw.items():
        if chain not in CHAIN_NAMES:
            raise WireError(
                "unknown_chain", f"override_chain: unknown chain {chain!r}", CHAIN_NAMES
            )
        pairs.append((chain, _action(action, f"override_chain: {chain}")))
    return tuple(pairs)


def ok_reply(name: str, stream: str | None, state: dict[str, Any]) -> dict[str, Any]:
    """A successful reply carrying the new state."""
    return {"ok": True, "cmd": name, "stream": stream, "state": state}


def error_reply(name: Any, error: WireError) -> dict[str, Any]:
    """A failed reply naming the problem and the valid choices."""
    return {
        "ok": False,
        "cmd": name if isinstance(name, str) else None,
        "code": error.code,
        "error": str(error),
        "choices": list(error.choices),
    }
