"""Control commands: validation names the problem and the choices; effects on Controls."""

from __future__ import annotations

import pytest

from forecaster.control.requests import COMMANDS, Command, parse_command
from forecaster.control.stream_controls import Controls
from forecaster.data.h36m import ACTIONS
from forecaster.data.skeleton import CHAIN_NAMES
from forecaster.net.wire import WireError


def _error(request: dict) -> WireError:
    with pytest.raises(WireError) as caught:
        parse_command(request, horizon=25)
    return caught.value


def test_every_command_parses() -> None:
    for name in COMMANDS:
        params = {
            "set_action": {"action": "walking"},
            "override_chain": {"overrides": {"left_arm": "eating"}},
        }.get(name, {})
        command = parse_command({"v": 1, "cmd": name, "stream": "cam0", **params}, 25)
        assert command.name == name and command.stream == "cam0"


@pytest.mark.parametrize(
    ("request_", "code", "choices"),
    [
        ({"cmd": "fly"}, "unknown_command", tuple(COMMANDS)),
        ({"cmd": 7}, "bad_type", tuple(COMMANDS)),
        ({}, "missing_parameter", tuple(COMMANDS)),
        ({"cmd": None}, "missing_parameter", tuple(COMMANDS)),
        ({"cmd": "set_action", "action": "flying"}, "unknown_action", ACTIONS),
        ({"cmd": "set_action", "action": 3}, "bad_type", ACTIONS),
        ({"cmd": "set_action"}, "missing_parameter", ACTIONS),
        ({"cmd": "set_action", "action": "walking", "transition_frames": "5"}, "bad_type", ()),
        ({"cmd": "set_action", "action": "walking", "transition_frames": True}, "bad_type", ()),
        ({"cmd": "set_action", "action": "walking", "transition_frames": 26}, "bad_value", ()),
        ({"cmd": "set_action", "action": "walking", "speed": 2}, "unknown_parameter", None),
        ({"cmd": "override_chain", "overrides": {"tail": "walking"}}, "unknown_chain", CHAIN_NAMES),
        ({"cmd": "override_chain", "overrides": {"torso": "x"}}, "unknown_action", ACTIONS),
        ({"cmd": "override_chain", "overrides": {"torso": 1}}, "bad_type", ACTIONS),
        ({"cmd": "override_chain", "overrides": ["torso"]}, "bad_type", CHAIN_NAMES),
        ({"cmd": "override_chain", "overrides": {}}, "bad_value", CHAIN_NAMES),
        ({"cmd": "override_chain"}, "missing_parameter", CHAIN_NAMES),
        ({"cmd": "status", "stream": "a b"}, "bad_stream", ()),
        ({"cmd": "status", "stream": 5}, "bad_type", ()),
    ],
)
def test_errors_name_problem_and_choices(request_: dict, code: str, choices: tuple | None) -> None:
    error = _error(request_)
    assert error.code == code
    if choices is not None:
        assert error.choices == tuple(choices)
        if choices:
            assert "choose one of" in str(error)


def test_effects_on_controls() -> None:
    controls = Controls()
    set_action = Command("set_action", action="walking", transition_frames=None)
    controls = set_action.apply(controls, default_transition=10)
    assert (controls.action, controls.transition_frames, controls.revision) == ("walking", 10, 1)
    both = Command("override_chain", overrides=(("right_leg", "sitting"), ("left_arm", "eating")))
    controls = both.apply(controls, 10)
    controls = Command("override_chain", overrides=(("torso", "waiting"),)).apply(controls, 10)
    assert controls.overrides == (
        ("torso", "waiting"),
        ("left_arm", "eating"),
        ("right_leg", "sitting"),
    )
    assert controls.chain_actions(CHAIN_NAMES) == {
        "torso": "waiting",
        "left_arm": "eating",
        "right_arm": "walking",
        "left_leg": "walking",
        "right_leg": "sitting",
    }
    controls = Command("clear_overrides").apply(controls, 10)
    assert controls.overrides == () and controls.revision == 4
    assert controls.to_wire() == {
        "action": "walking",
        "transition_frames": 10,
        "overrides": {},
        "revision": 4,
    }
    with pytest.raises(ValueError):
        Command("status").apply(controls, 10)


def test_revision_changes_only_with_the_controls() -> None:
    controls = Controls(transition_frames=10)
    walk = Command("set_action", action="walking", transition_frames=None)
    once = walk.apply(controls, default_transition=10)
    assert once.revision == 1 and walk.apply(once, 10) == once  # repeated: same revision
    assert Command("set_action", action=None).apply(controls, 10) == controls
    assert Command("clear_overrides").apply(once, 10) == once
    arm = Command("override_chain", overrides=(("left_arm", "eating"),))
    armed = arm.apply(once, 10)
    assert armed.revision == 2 and arm.apply(armed, 10) == armed
    slower = Command("set_action", action="walking", transition_frames=4).apply(armed, 10)
    assert slower.revision == 3 and slower.transition_frames == 4
