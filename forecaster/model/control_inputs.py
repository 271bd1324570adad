"""The generator's control inputs, built in one place for every caller.

AM-GAN's controls (action transfer and fine-grained chain control, paper section
"Controllable motion generation") reach the generator as three per-chain arrays:
observed-motion labels ``actions`` (B, C), ``target_actions`` (B, C) and a per-frame
``blend`` weight of the target (B, C, horizon). This module turns the ways callers
express a control into them: an action request for labels
(:func:`chain_action_indices`), one control for a whole batch (:func:`control_inputs`,
the control API and steering) and one control per row (:func:`row_control_inputs`, the
service's streams).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple, Protocol

import numpy as np

from forecaster.data.h36m import ACTIONS, action_index
from forecaster.errors import ForecasterError

PAPER_TRANSITION = 6  # "the middle six frames are generated transition frames"

Actions = Any  # None | int | str | Mapping[str, int | str | None] | Sequence[Mapping] | ndarray


class RowControl(Protocol):
    """What one batch row asks for (``forecaster.control.stream_controls.Controls``)."""

    @property
    def action(self) -> str | None: ...

    @property
    def transition_frames(self) -> int: ...

    @property
    def overrides(self) -> tuple[tuple[str, str], ...]: ...


def chain_action_indices(
    actions: Actions, chain_names: Sequence[str], batch: int, n_actions: int = len(ACTIONS)
) -> np.ndarray:
    """Turn an action request into one action index per batch row and chain.

    Args:
        actions: None (no label anywhere); one action (index or name) for every chain;
            a mapping chain name -> action (index, name or None; absent chains get no
            label); a sequence of B such mappings, one per row; or an integer array of
            shape (C,) or (B, C) in ``chain_names`` order. -1 or None means "no label".
        chain_names: the model's chains, in order.
        batch: B.
        n_actions: number of action labels (index ``n_actions`` also means no label).

    Returns:
        (B, C) int64, each in ``-1 .. n_actions``.

    Raises:
        ForecasterError: an unknown action or chain name, an index out of range, or an
            array of the wrong shape.
    """
    n_chains = len(chain_names)
    if actions is None:
        return np.full((batch, n_chains), -1, dtype=np.int64)
    if isinstance(actions, int | str | np.integer):
        return np.full((batch, n_chains), _index(actions, n_actions), dtype=np.int64)
    if isinstance(actions, Mapping):
        return np.repeat(_row(actions, chain_names, n_actions)[None], batch, axis=0)
    if isinstance(actions, Sequence) and actions and isinstance(actions[0], Mapping):
        if len(actions) != batch:
            raise ForecasterError(f"got {len(actions)} per-row action mappings for {batch} rows")
        return np.stack([_row(row, chain_names, n_actions) for row in actions])
    array = np.asarray(actions)
    if not np.issubdtype(array.dtype, np.integer) or array.shape not in (
        (n_chains,),
        (batch, n_chains),
    ):
        raise ForecasterError(
            f"actions must be integers of shape ({n_chains},) or ({batch}, {n_chains}) "
            f"for chains {', '.join(chain_names)}; got {array.dtype} {array.shape}"
        )
    if array.min() < -1 or array.max() > n_actions:
        raise ForecasterError(f"action indices must be in -1..{n_actions}, got {array.tolist()}")
    return np.broadcast_to(array, (batch, n_chains)).astype(np.int64)


def _index(action: int | str | None, n_actions: int) -> int:
    if action is None:
        return -1
    if isinstance(action, str):
        return action_index(action)
    if not -1 <= int(action) <= n_actions:
        raise ForecasterError(f"action index must be in -1..{n_actions}, got {action}")
    return int(action)


def _row(mapping: Mapping, chain_names: Sequence[str], n_actions: int) -> np.ndarray:
    unknown = sorted(set(mapping) - set(chain_names))
    if unknown:
        raise ForecasterError(
            f"unknown chain {unknown[0]!r}; this model's chains are: {', '.join(chain_names)}"
        )
    return np.array([_index(mapping.get(name), n_actions) for name in chain_names], np.int64)


class ControlInputs(NamedTuple):
    """The generator's control inputs for one batch.

    Attributes:
        actions: (B, C) int64 observed-motion label per chain, -1 = no label.
        target_actions: (B, C) int64 target action per chain, -1 where none.
        blend: (B, C, horizon) float32 weight of the target; None when nothing is
            controlled (the plain forecast).
    """

    actions: np.ndarray
    target_actions: np.ndarray
    blend: np.ndarray | None


def transition_ramp(transition: int, horizon: int) -> np.ndarray:
    """(horizon,) float32 weights ramping to 1: ``min(1, (t + 1) / (transition + 1))``."""
    if transition < 0:
        raise ForecasterError(f"transition must be >= 0 frames, got {transition}")
    steps = np.arange(1, horizon + 1, dtype=np.float32)
    return np.minimum(1.0, steps / (transition + 1)).astype(np.float32)


def control_inputs(
    chain_names: Sequence[str],
    batch: int,
    horizon: int,
    action: str | None = None,
    transition: int = PAPER_TRANSITION,
    chain_actions: Mapping[str, str] | None = None,
    source_action: str | None = None,
) -> ControlInputs:
    """The same control for every row (see the module docstring for the modes).

    Args:
        chain_names: the model's chains, in order.
        batch: B.
        horizon: frames predicted.
        action: transfer every chain (not in ``chain_actions``) to this action.
        transition: frames of the transfer's ramp (0: at once).
        chain_actions: chain name -> action generated from the first frame.
        source_action: the observed motion's label, None = no label.

    Raises:
        ForecasterError: an unknown action or chain name (listing the valid ones).
    """
    overrides = dict(chain_actions or {})
    unknown = sorted(set(overrides) - set(chain_names))
    if unknown:
        raise ForecasterError(
            f"unknown chain {unknown[0]!r}; this model's chains are: {', '.join(chain_names)}"
        )
    source = -1 if source_action is None else action_index(source_action)
    ramp = transition_ramp(transition, horizon)
    targets, rows = [], []
    for chain in chain_names:
        if chain in overrides:
            targets.append(action_index(overrides[chain]))
            rows.append(np.ones(horizon, np.float32))
        elif action is not None:
            targets.append(action_index(action))
            rows.append(ramp)
        else:
            targets.append(-1)
            rows.append(np.zeros(horizon, np.float32))
    n_chains = len(chain_names)
    actions = np.full((batch, n_chains), source, np.int64)
    target_actions = np.repeat(np.array(targets, np.int64)[None], batch, axis=0)
    controlled = action is not None or bool(overrides)
    blend = np.repeat(np.stack(rows)[None], batch, axis=0) if controlled else None
    return ControlInputs(actions, target_actions, blend)


def row_control_inputs(
    controls: Sequence[RowControl], chain_names: Sequence[str], horizon: int
) -> ControlInputs:
    """Per-row control inputs, one :class:`RowControl` per row.

    Overrides of chains the model does not have (a one-chain model) are ignored.

    Returns:
        actions, target_actions (B, C) int64 and blend (B, C, horizon) float32, or blend
        None when no row is controlled.
    """
    names = tuple(chain_names)
    rows = [
        _row_inputs(names, horizon, row.action, row.transition_frames, row.overrides)
        for row in controls
    ]
    if all(row.blend is None for row in rows):
        blend = None
    else:
        zeros = np.zeros((1, len(chain_names), horizon), np.float32)
        blend = np.concatenate([zeros if row.blend is None else row.blend for row in rows])
    return ControlInputs(
        np.concatenate([row.actions for row in rows]),
        np.concatenate([row.target_actions for row in rows]),
        blend,
    )


@functools.lru_cache(maxsize=1024)
def _row_inputs(
    chain_names: tuple[str, ...],
    horizon: int,
    action: str | None,
    transition: int,
    overrides: tuple[tuple[str, str], ...],
) -> ControlInputs:
    """One row's control inputs; cached, as a stream's controls change rarely and every
    stream of a tick would otherwise rebuild the same arrays (read-only: callers copy)."""
    chains = {chain: act for chain, act in overrides if chain in chain_names}
    inputs = control_inputs(chain_names, 1, horizon, action, transition, chains)
    for array in inputs:
        if array is not None:
            array.flags.writeable = False
    return inputs
