"""Score any predictor on Human3.6M with the srnn8 or dense256 protocol.

The protocols themselves (window draws, metrics, citations) live in
:mod:`forecaster.evaluation.protocols`; this module feeds a predictor the observed frames
of every window in the representation it works in and collects the table. It knows no
model: anything with the :class:`~forecaster.evaluation.baselines.Predictor` shape is scored,
so training validates with the same code that ``forecaster evaluate`` runs.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from forecaster.data.features import to_features
from forecaster.data.h36m import ACTIONS, VALIDATION_SUBJECTS, check_action, default_data_dir
from forecaster.data.h36m import load_subjects as _load
from forecaster.data.skeleton import forward_kinematics, layout_joints
from forecaster.errors import ForecasterError
from forecaster.evaluation import protocols
from forecaster.evaluation.baselines import Predictor

FUTURE = 25
METRICS = {
    "srnn8": ("euler", "euler-wrapped"),
    "dense256": ("mpjpe", "mpjpe-literature", "bone-length"),
}


@dataclass
class Evaluation:
    """One protocol run: the per-action table plus what it was computed on."""

    protocol: str
    subject: str
    predictor: str
    metric: str
    results: dict[str, dict[str, float]]
    skipped: list[str] = field(default_factory=list)
    indices: dict[str, list[list[int]]] = field(default_factory=dict)
    predictions: dict[str, np.ndarray] = field(default_factory=dict)
    scored_joints: int | None = None
    wraps: dict[str, dict[str, int]] = field(default_factory=dict)
    action_labels: bool = False

    def to_json(self) -> dict:
        out = {
            "protocol": self.protocol,
            "subject": self.subject,
            "predictor": self.predictor,
            "metric": self.metric,
            "results": self.results,
            "average": protocols.average(self.results),
        }
        if self.skipped:
            out["skipped"] = self.skipped
        if self.scored_joints is not None:
            out["scored_joints"] = self.scored_joints
        if self.wraps:
            out["euler_wraps"] = self.wraps
        if self.action_labels:
            out["action_labels"] = True
        return out


def _representation(predictor: Predictor, protocol: str) -> tuple[str, str]:
    """(representation, layout) the predictor is fed; baselines use the protocol's own."""
    rep = getattr(predictor, "representation", None)
    layout = getattr(predictor, "layout", None)
    if rep is None:
        return ("expmap", "h36m32") if protocol == "srnn8" else ("xyz", "h36m32")
    if protocol == "srnn8" and rep != "expmap":
        raise ForecasterError(
            f"srnn8 scores Euler angles and needs an expmap predictor; {predictor.name} "
            f"predicts {rep} (use --protocol dense256)"
        )
    return rep, layout


def protocol_for(predictor: Predictor) -> str:
    """The protocol that fits a predictor: srnn8 (Euler) for expmap models and baselines,
    dense256 (MPJPE) for models that predict joint positions."""
    return "dense256" if getattr(predictor, "representation", None) == "xyz" else "srnn8"


def _positions(frames: np.ndarray, rep: str, layout: str) -> np.ndarray:
    """(N, T, D) frames in a representation -> (N, T, 32, 3) mm (NaN where not predicted)."""
    if rep == "expmap":
        return forward_kinematics(frames, remove_global=True)
    out = np.full(frames.shape[:2] + (32, 3), np.nan)
    out[:, :, list(layout_joints(layout))] = frames.reshape(frames.shape[:2] + (-1, 3))
    return out


def evaluate_predictor(
    predictor: Predictor,
    protocol: str = "srnn8",
    data_dir: str | Path | None = None,
    subject: str = VALIDATION_SUBJECTS[0],
    actions: tuple[str, ...] | list[str] = ACTIONS,
    observed: int = 25,
    metric: str | None = None,
    keep_predictions: bool = False,
    sequences: dict[tuple[str, str, int], np.ndarray] | None = None,
    progress: bool = False,
    observed_transform: Callable[[str, np.ndarray], np.ndarray] | None = None,
    action_labels: bool = False,
) -> Evaluation:
    """Run one protocol on one subject.

    Args:
        predictor: anything with ``predict(observed (B, T, D), horizon)``; optional
            ``representation`` / ``layout`` attributes say what it is fed.
        protocol: ``srnn8`` or ``dense256``.
        observed: frames the predictor sees before the first predicted frame (<= 50).
        metric: ``euler`` or ``euler-wrapped`` (srnn8), ``mpjpe``, ``mpjpe-literature`` or
            ``bone-length`` (dense256); None: the protocol's first.
        keep_predictions: keep (N, 25, D) predictions per action (srnn8: expmap 99).
        sequences: preloaded 25 Hz sequences (as :func:`forecaster.data.h36m.load_subjects`).
        observed_transform: ``(action, observed (N, T, D)) -> observed`` applied to the
            observed features only (the future is scored clean), e.g. the input
            perturbation of :mod:`forecaster.evaluation.perturbation`.
        action_labels: call ``predictor.predict(observed, horizon, actions=ACTION)`` with
            each window's own action (a model's conditional forecast, as the paper's
            per-action networks forecast); False: no label, as a live stream arrives.
    """
    if protocol not in protocols.PROTOCOLS:
        raise ForecasterError(
            f"unknown protocol {protocol!r}; choose one of: {', '.join(protocols.PROTOCOLS)}"
        )
    metric = metric or METRICS[protocol][0]
    if metric not in METRICS[protocol]:
        raise ForecasterError(
            f"metric {metric!r} does not go with {protocol}; choose one of: "
            f"{', '.join(METRICS[protocol])}"
        )
    if not 1 <= observed <= protocols.PREFIX:
        raise ForecasterError(f"observed frames must be in 1..{protocols.PREFIX}, got {observed}")
    actions = [check_action(a) for a in actions]
    rep, layout = _representation(predictor, protocol)
    if metric == "mpjpe-literature" and not (rep == "expmap" or layout == "h36m32"):
        raise ForecasterError("mpjpe-literature needs predictions of all 32 joints")
    if sequences is None:
        root = Path(data_dir) if data_dir else default_data_dir()
        sequences = _load(root, [subject], actions)
    scored = [j for j in layout_joints("h36m22") if rep == "expmap" or j in layout_joints(layout)]
    ev = Evaluation(protocol, subject, predictor.name, metric, {}, action_labels=action_labels)
    if protocol == "dense256" and metric == "mpjpe":
        ev.scored_joints = len(scored)
    for n, action in enumerate(actions):
        if (subject, action, 1) not in sequences or (subject, action, 2) not in sequences:
            ev.skipped.append(action)
            continue
        if progress:
            print(f"[{n + 1}/{len(actions)}] {protocol} {action}", file=sys.stderr, flush=True)
        seqs = {s: sequences[(subject, action, s)] for s in (1, 2)}
        windows = protocols.draw_windows(protocol, len(seqs[1]), len(seqs[2]))
        ev.indices[action] = [[s, f] for s, f in windows]
        raw = np.stack([seqs[s][f - observed : f + FUTURE] for s, f in windows])  # (N, T, 99)
        feats = to_features(raw, rep, layout)
        seen = feats[:, :observed]
        if observed_transform is not None:
            seen = observed_transform(action, seen)
        labels = {"actions": action} if action_labels else {}
        pred = np.asarray(predictor.predict(seen, FUTURE, **labels), dtype=np.float64)
        if pred.shape != feats[:, observed:].shape:
            raise ForecasterError(
                f"predictor {predictor.name} returned shape {pred.shape}, "
                f"expected {feats[:, observed:].shape}"
            )
        if keep_predictions:
            ev.predictions[action] = pred
        truth = raw[:, observed:]
        if metric == "euler":
            ev.results[action], wraps = protocols.euler_error_and_wraps(pred, truth)
            wraps = {h: n for h, n in wraps.items() if n}
            if wraps:
                ev.wraps[action] = wraps
            continue
        if metric == "euler-wrapped":
            ev.results[action] = protocols.euler_error_wrapped(pred, truth)
            continue
        pred_xyz = _positions(pred, rep, layout)
        true_xyz = forward_kinematics(truth, remove_global=True)
        if metric == "mpjpe":
            ev.results[action] = protocols.mpjpe(pred_xyz, true_xyz, scored)
        elif metric == "bone-length":
            joints = list(layout_joints(layout))
            ev.results[action] = protocols.bone_length_difference(
                pred_xyz[:, :, joints], true_xyz[:, :, joints], layout
            )
        else:
            ev.results[action] = protocols.mpjpe_literature(pred_xyz, true_xyz)
    return ev


def format_table(ev: Evaluation) -> str:
    """The paper's Table 1/2 layout: actions x horizons, then the mean over actions."""
    angles = ev.metric.startswith("euler")
    unit, digits = ("rad", 3) if angles else ("mm", 2 if ev.metric == "bone-length" else 1)
    horizons = [str(h) for h in protocols.HORIZONS_MS]
    head = f"{ev.protocol} on {ev.subject}, {ev.predictor}, {ev.metric} ({unit})"
    if ev.action_labels:
        head += ", given each window's action label"
    if ev.scored_joints is not None:
        head += f", {ev.scored_joints} joints"
    lines = [head, f"{'ms':<16}" + "".join(f"{h:>8}" for h in horizons)]
    rows = list(ev.results.items()) + [("average", protocols.average(ev.results))]
    for action, row in rows:
        lines.append(f"{action:<16}" + "".join(f"{row[h]:>8.{digits}f}" for h in horizons))
    if ev.skipped:
        lines.append(f"skipped (a subaction is missing): {', '.join(ev.skipped)}")
    note = wrap_note(ev)
    if note:
        lines.append(note)
    return "\n".join(lines)


def wrap_note(ev: Evaluation) -> str:
    """One line naming the srnn8 cells that hold windows scored across an Euler angle's
    +-pi wrap (``protocols.euler_wraps``), or "" when none do."""
    if not ev.wraps:
        return ""
    cells = ", ".join(
        f"{action} {h} ms ({n} of {len(ev.indices[action])})"
        for action, row in ev.wraps.items()
        for h, n in row.items()
    )
    return (
        "windows with an Euler angle off by more than pi, scored across the wrap as the "
        f"protocol does: {cells}"
    )


def save_predictions(ev: Evaluation, path: str | Path) -> None:
    """Write srnn8 predictions: ``<action>`` (8, 25, 99) float64, ``__index``, ``__subaction``."""
    arrays: dict[str, np.ndarray] = {}
    for action, pred in ev.predictions.items():
        idx = np.asarray(ev.indices[action])
        arrays[action] = pred.astype(np.float64)
        arrays[f"{action}__index"] = idx[:, 1]
        arrays[f"{action}__subaction"] = idx[:, 0]
    try:
        np.savez(path, **arrays)
    except OSError as error:
        raise ForecasterError(f"cannot write {path}: {error}") from None
