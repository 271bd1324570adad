"""Frozen dataclass configs from JSON: one strict loader for every config in the project.

Training runs (``forecaster.model.config.RunConfig``) and the service
(``forecaster.serving.settings.StreamConfig``) both take JSON objects of overrides. Each
key must name a field (an unknown key is an error that names it and lists the valid
ones, as prescyent's ``extra="forbid"``), each value must have the field's type (an int
is accepted for a float, a list of numbers for a tuple), and a nested dataclass field
takes a nested object, checked the same way.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, TypeVar

from forecaster.errors import ForecasterError

Config = TypeVar("Config")


def read_json_file(path: str | Path, what: str) -> Any:
    """The parsed content of a JSON file.

    Raises:
        ForecasterError: the file is missing, unreadable or not JSON (``what`` names it).
    """
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ForecasterError(f"{what} not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ForecasterError(f"cannot read {what} {path}: {error}") from None


def replace_fields(base: Config, values: Any, where: str) -> Config:
    """``base`` with the fields named in ``values`` replaced, every key and value checked.

    Args:
        base: a frozen dataclass instance (the defaults, or a config to build on).
        values: a JSON object of overrides; nested objects for nested dataclass fields.
        where: what ``values`` is, for messages (``"model"``, a file name, ...).

    Raises:
        ForecasterError: ``values`` is not an object, a key is unknown, a value has the
            wrong type, or the config's own checks (``__post_init__``) refuse the result.
    """
    if not isinstance(values, dict):
        raise ForecasterError(f"{where}: expected an object, got {type(values).__name__}")
    known = {f.name for f in dataclasses.fields(base)}
    changes: dict[str, Any] = {}
    for key, value in values.items():
        if key not in known:
            raise ForecasterError(
                f"{where}: unknown key {key!r}; valid keys: {', '.join(sorted(known))}"
            )
        current = getattr(base, key)
        if dataclasses.is_dataclass(current):
            changes[key] = replace_fields(current, value, f"{where}.{key}")
        else:
            changes[key] = _checked(current, value, f"{where}.{key}")
    try:
        return dataclasses.replace(base, **changes)
    except TypeError as error:
        raise ForecasterError(f"{where}: {error}") from None


def _checked(default: Any, value: Any, where: str) -> Any:
    """``value`` converted to the type of the field's current value, or an error."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if isinstance(default, float) and number:
        return float(value)
    if isinstance(default, tuple):
        if isinstance(value, list | tuple) and all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            return tuple(float(v) for v in value)
        raise ForecasterError(f"{where} must be a list of numbers, got {value!r}")
    if type(value) is not type(default):
        raise ForecasterError(
            f"{where} must be {type(default).__name__}, got {type(value).__name__} {value!r}"
        )
    return value
