"""Human3.6M exponential-map release: reading, splits, 50 -> 25 Hz.

Layout of the release (Martinez et al. 2017's ``h3.6m.zip``):
``<root>/S<n>/<action>_<subaction>.txt[.gz]``, one frame a line, 99 comma-separated floats
at 50 Hz: root translation (3) then 32 joints x 3 expmap. The standard pipeline keeps every
second frame (25 Hz). Nothing is ever downloaded; the data directory comes from
``--data-dir`` or the ``FORECASTER_DATA_DIR`` environment variable.
"""

from __future__ import annotations

import gzip
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forecaster.errors import ForecasterError, note
from forecaster.resources import SOURCE_ROOT

ACTIONS: tuple[str, ...] = (
    "walking", "eating", "smoking", "discussion", "directions", "greeting", "phoning",
    "posing", "purchases", "sitting", "sittingdown", "takingphoto", "waiting",
    "walkingdog", "walkingtogether",
)  # fmt: skip

TRAIN_SUBJECTS: tuple[str, ...] = ("S1", "S6", "S7", "S8", "S9")
VALIDATION_SUBJECTS: tuple[str, ...] = ("S11",)
TEST_SUBJECTS: tuple[str, ...] = ("S5",)
SUBACTIONS: tuple[int, ...] = (1, 2)
N_VALUES = 99
DATA_DIR_ENV = "FORECASTER_DATA_DIR"


@dataclass(frozen=True)
class Split:
    """Which subjects train, validate and test (S5 is the held-out test subject)."""

    train: tuple[str, ...] = TRAIN_SUBJECTS
    validation: tuple[str, ...] = VALIDATION_SUBJECTS
    test: tuple[str, ...] = TEST_SUBJECTS


def default_data_dir() -> Path:
    """``$FORECASTER_DATA_DIR``, else ``../shared/data/h3.6m`` beside the repository."""
    env = os.environ.get(DATA_DIR_ENV)
    if env:
        return Path(env)
    return SOURCE_ROOT.parent / "shared" / "data" / "h3.6m"


def check_action(name: str) -> str:
    """Return ``name`` if it is a Human3.6M action, else raise an error listing them."""
    if name not in ACTIONS:
        raise ForecasterError(f"unknown action {name!r}; choose one of: {', '.join(ACTIONS)}")
    return name


def note_test_subject(subject: str) -> None:
    """A note (never a refusal) when a command scores the held-out test subject."""
    if subject in TEST_SUBJECTS:
        note(
            f"{subject} is the held-out test subject: report these as test-set figures, "
            "never tune on them"
        )


def action_index(name: str) -> int:
    """Position of an action in :data:`ACTIONS`."""
    return ACTIONS.index(check_action(name))


def sequence_path(data_dir: Path, subject: str, action: str, subaction: int) -> Path | None:
    """The file of one sequence (``.txt`` or ``.txt.gz``), or None if absent."""
    stem = Path(data_dir) / subject / f"{action}_{subaction}"
    for suffix in (".txt", ".txt.gz"):
        candidate = stem.with_name(stem.name + suffix)
        if candidate.is_file():
            return candidate
    return None


def read_sequence(path: str | Path) -> np.ndarray:
    """Read one sequence at its recorded rate (50 Hz).

    Returns:
        (T, 99) float64.

    Raises:
        ForecasterError: naming the file and line for an empty file, a wrong column count,
            or a non-numeric / non-finite value.
    """
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    rows: list[list[float]] = []
    try:
        with opener(path, "rt") as handle:
            for line_no, line in enumerate(handle, start=1):
                line = line.strip()
                if not line:
                    continue
                fields = line.split(",")
                if len(fields) != N_VALUES:
                    raise ForecasterError(
                        f"{path}:{line_no}: expected {N_VALUES} comma-separated values, "
                        f"got {len(fields)}"
                    )
                try:
                    values = [float(f) for f in fields]
                except ValueError:
                    raise ForecasterError(f"{path}:{line_no}: non-numeric value") from None
                if not np.all(np.isfinite(values)):
                    raise ForecasterError(f"{path}:{line_no}: NaN or infinite value")
                rows.append(values)
    except (OSError, EOFError, UnicodeDecodeError) as error:
        raise ForecasterError(f"{path}: cannot read: {error}") from None
    if not rows:
        raise ForecasterError(f"{path}: empty file (no frames)")
    return np.asarray(rows, dtype=np.float64)


def downsample(sequence: np.ndarray, phase: int = 0) -> np.ndarray:
    """50 Hz -> 25 Hz: keep every second frame, starting with frame ``phase`` (0: the first,
    the standard pipeline's; 1: the odd frames, the recording's other 25 Hz sequence)."""
    if phase not in (0, 1):
        raise ForecasterError(f"the 25 Hz phase must be 0 or 1, got {phase}")
    return sequence[phase::2]


def load_subjects(
    data_dir: str | Path,
    subjects: tuple[str, ...] | list[str],
    actions: tuple[str, ...] | list[str] = ACTIONS,
    subactions: tuple[int, ...] = SUBACTIONS,
    recorded_rate: bool = False,
) -> dict[tuple[str, str, int], np.ndarray]:
    """Load sequences at 25 Hz (``recorded_rate``: at 50 Hz, as recorded), keyed
    ``(subject, action, subaction)``.

    Missing files are skipped and summed up in one :func:`~forecaster.errors.note`
    (a ``note:`` line under the command line).

    Returns:
        key -> (T, 99) float64 at 25 Hz (or 50 Hz).
    """
    root = Path(data_dir)
    if not root.is_dir():
        raise ForecasterError(
            f"data directory {root} does not exist (set --data-dir or ${DATA_DIR_ENV})"
        )
    for action in actions:
        check_action(action)
    out: dict[tuple[str, str, int], np.ndarray] = {}
    missing: list[str] = []
    for subject in subjects:
        for action in actions:
            for sub in subactions:
                path = sequence_path(root, subject, action, sub)
                if path is None:
                    missing.append(f"{subject}/{action}_{sub}")
                    continue
                sequence = read_sequence(path)
                out[(subject, action, sub)] = sequence if recorded_rate else downsample(sequence)
    if not out:
        raise ForecasterError(f"no sequences found under {root} for subjects {list(subjects)}")
    if missing:
        listed = summarize(missing)
        note(f"{len(missing)} sequence file(s) missing under {root} ({listed}): skipped")
    return out


def summarize(names: list[str], shown: int = 4) -> str:
    """``a, b, c, d and 26 more``: a list short enough for one line."""
    if len(names) <= shown:
        return ", ".join(names)
    return f"{', '.join(names[:shown])} and {len(names) - shown} more"
