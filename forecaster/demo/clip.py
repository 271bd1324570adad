"""Make the demo's bundled clip: ``forecaster demo-clip --data-dir ... --out ...``.

The clip (``forecaster/assets/demo_clip.npz``) is two sequences of one Human3.6M training
subject joined at their most similar poses: by default S1 walks for about 20 s, then sits
down on the floor (``sittingdown_1``). The join cross-fades the joint rotations
(expmap, global rotation and translation removed) over a few frames, so bone lengths stay
exact and the cut shows no jump; then forward kinematics gives root-relative ``h36m17``
positions in mm at 25 Hz, written in the frame-recording layout of
:mod:`forecaster.data.recordings` with the attribution and licence in the file.

Human3.6M (Ionescu, Papava, Olaru and Sminchisescu, TPAMI 2014) is licensed for
non-commercial research only; so is this clip, which is derived from it.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forecaster.arguments import command_parser
from forecaster.data.features import to_features
from forecaster.data.h36m import TRAIN_SUBJECTS, default_data_dir, downsample, read_sequence
from forecaster.data.h36m import sequence_path as _sequence_path
from forecaster.data.recordings import FRAMES
from forecaster.data.skeleton import POSITION_UNITS as UNITS
from forecaster.errors import ForecasterError, run_guarded
from forecaster.resources import DEMO_CLIP

PROG = "forecaster demo-clip"
RATE_HZ = 25.0
LAYOUT = "h36m17"
DEFAULT_OUT = DEMO_CLIP
ATTRIBUTION = (
    "Derived from Human3.6M: C. Ionescu, D. Papava, V. Olaru and C. Sminchisescu, "
    "'Human3.6M: Large Scale Datasets and Predictive Methods for 3D Human Sensing in "
    "Natural Environments', IEEE TPAMI 36(7), 2014; http://vision.imar.ro/human3.6m"
)
GLITCH_MM_S2 = 30000.0  # ordinary motion stays below ~20000 (the p99 of sittingdown)
LICENCE = (
    "Human3.6M licence: for non-commercial research only. This derived clip carries the "
    "same restriction; do not use it commercially or redistribute it outside that licence."
)


@dataclass(frozen=True)
class ClipSpec:
    """Which sequences to join, and where.

    Attributes:
        subject: a training subject (never S5, the test subject, nor S11, validation).
        first, second: ``<action>_<subaction>`` names of the two sequences.
        seconds: total length of the clip.
        cut_s: about when the second sequence takes over (the cut is searched near it).
        search_s: how far around ``cut_s`` (first sequence) and from the start of the
            second one to look for the most similar pair of poses.
        blend_frames: frames of the cross-fade.
    """

    subject: str = "S1"
    first: str = "walking_1"
    second: str = "sittingdown_1"
    seconds: float = 30.0
    cut_s: float = 20.0
    search_s: float = 2.0
    blend_frames: int = 12


def _load(data_dir: Path, subject: str, name: str) -> np.ndarray:
    action, _, sub = name.rpartition("_")
    path = _sequence_path(data_dir, subject, action, int(sub)) if sub.isdigit() else None
    if path is None:
        raise ForecasterError(f"no sequence {subject}/{name} under {data_dir}")
    expmap = downsample(read_sequence(path))
    expmap[:, :6] = 0.0  # global translation and rotation go: the stream is root-relative
    return expmap


def _positions(expmap: np.ndarray) -> np.ndarray:
    """(T, 99) -> (T, 17, 3) mm."""
    return to_features(expmap, "xyz", LAYOUT).reshape(len(expmap), -1, 3)


def first_glitch(positions: np.ndarray) -> int:
    """Index of the first frame in a capture glitch (or the length, if there is none).

    A few Human3.6M sequences have single frames where the whole upper body jumps by
    10-20 cm and back; the mean joint acceleration there exceeds :data:`GLITCH_MM_S2`.

    Args:
        positions: (T, J, 3) mm at 25 Hz.
    """
    accel = np.linalg.norm(np.diff(positions, 2, axis=0), axis=-1).mean(-1) * RATE_HZ**2
    bad = np.flatnonzero(accel > GLITCH_MM_S2)
    return int(bad[0]) if len(bad) else len(positions)


def find_cut(first: np.ndarray, second: np.ndarray, spec: ClipSpec) -> tuple[int, int]:
    """The frames (i of ``first``, j of ``second``) where the two look and move most alike.

    Args:
        first, second: (T, 17, 3) positions in mm at 25 Hz.

    Returns:
        ``(i, j)``: ``first[i]`` and ``second[j]`` are the most similar frames; the clip
        keeps ``first`` up to ``i``, then blends into ``second`` after ``j``.
    """
    centre, reach = round(spec.cut_s * RATE_HZ), round(spec.search_s * RATE_HZ)
    last_i = min(len(first) - spec.blend_frames - 1, centre + reach)
    candidates_i = np.arange(max(1, centre - reach), last_i)
    candidates_j = np.arange(1, min(len(second) - spec.blend_frames - 1, reach))
    if len(candidates_i) == 0 or len(candidates_j) == 0:
        raise ForecasterError("the sequences are too short for the requested cut")
    pose = first[candidates_i][:, None] - second[candidates_j][None]  # (I, J, 17, 3)
    vel_a = first[candidates_i] - first[candidates_i - 1]
    vel_b = second[candidates_j] - second[candidates_j - 1]
    motion = vel_a[:, None] - vel_b[None]
    # a frame's motion counts like ~5 frames of pose difference: both must match
    cost = np.linalg.norm(pose, axis=-1).mean(-1) + 5.0 * np.linalg.norm(motion, axis=-1).mean(-1)
    # the clip must end before the second sequence's first capture glitch
    total = round(spec.seconds * RATE_HZ)
    end_in_second = candidates_j[None] + total - candidates_i[:, None]
    cost[end_in_second > first_glitch(second)] = np.inf
    cost[candidates_i > first_glitch(first)] = np.inf
    if not np.isfinite(cost).any():
        raise ForecasterError("no cut gives a clip free of capture glitches; try another --cut")
    a, b = np.unravel_index(np.argmin(cost), cost.shape)
    return int(candidates_i[a]), int(candidates_j[b])


def join(first: np.ndarray, second: np.ndarray, spec: ClipSpec) -> tuple[np.ndarray, dict]:
    """Join two expmap sequences into one clip of ``spec.seconds``.

    Args:
        first, second: (T, 99) expmap at 25 Hz, global rotation and translation zeroed.

    Returns:
        (T_clip, 99) expmap, and a description of the segments for the metadata.
    """
    i, j = find_cut(_positions(first), _positions(second), spec)
    n = spec.blend_frames
    total = round(spec.seconds * RATE_HZ)
    # first[i] ~ second[j]: frame k after the cut blends first[i + k] into second[j + k]
    weight = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n + 1) / (n + 1))  # smooth ramp
    blend = (1 - weight)[:, None] * first[i + 1 : i + 1 + n] + weight[:, None] * second[
        j + 1 : j + 1 + n
    ]
    rest = second[j + 1 + n : j + 1 + n + total - (i + 1 + n)]
    clip = np.concatenate([first[: i + 1], blend, rest])
    if len(clip) < total:
        raise ForecasterError(f"{spec.second} is too short for a {spec.seconds:g} s clip")
    segments = {
        "subject": spec.subject,
        "rate_hz": RATE_HZ,
        "first": {"sequence": spec.first, "frames": [0, i], "clip_frames": [0, i]},
        "blend": {"clip_frames": [i + 1, i + n], "frames": n},
        "second": {
            "sequence": spec.second,
            "frames": [j + 1 + n, j + n + len(rest)],
            "clip_frames": [i + 1 + n, len(clip) - 1],
        },
        "frame_numbering": "25 Hz (every second frame of the 50 Hz release, from the first)",
    }
    return clip, segments


def make_clip(data_dir: str | Path, spec: ClipSpec = ClipSpec()) -> tuple[np.ndarray, dict]:
    """Build the clip from the Human3.6M expmap release.

    Returns:
        (T, 17, 3) float32 root-relative positions in mm at 25 Hz, and the metadata.
    """
    if spec.subject not in TRAIN_SUBJECTS:
        raise ForecasterError(
            f"subject {spec.subject} is not a training subject ({', '.join(TRAIN_SUBJECTS)}); "
            "the demo must not show the test (S5) or validation (S11) subject"
        )
    root = Path(data_dir)
    expmap, segments = join(
        _load(root, spec.subject, spec.first), _load(root, spec.subject, spec.second), spec
    )
    return _positions(expmap).astype(np.float32), segments


def save_clip(path: str | Path, joints: np.ndarray, segments: dict) -> Path:
    """Write the clip as a frame recording (``forecaster replay`` reads it) plus metadata."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        target,
        kind=FRAMES,
        layout=LAYOUT,
        units=UNITS,
        t=np.arange(len(joints), dtype=np.float64) / RATE_HZ,
        joints=joints.astype(np.float32),
        source=json.dumps(segments, sort_keys=True),
        attribution=ATTRIBUTION,
        licence=LICENCE,
    )
    return target


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    defaults = ClipSpec()
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("--data-dir", help="Human3.6M expmap release (default: "
                        "$FORECASTER_DATA_DIR or ../shared/data/h3.6m)")  # fmt: skip
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="the .npz to write")
    parser.add_argument(
        "--subject", default=defaults.subject, choices=TRAIN_SUBJECTS, help="a training subject"
    )
    parser.add_argument("--first", default=defaults.first, help="e.g. walking_1")
    parser.add_argument("--second", default=defaults.second, help="e.g. sittingdown_1")
    parser.add_argument(
        "--seconds", type=float, default=defaults.seconds, help="length of the clip"
    )
    parser.add_argument("--cut", type=float, default=defaults.cut_s, help="cut near (s)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Build and write the clip; returns the exit code."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        spec = ClipSpec(args.subject, args.first, args.second, args.seconds, args.cut)
        joints, segments = make_clip(args.data_dir or default_data_dir(), spec)
        path = save_clip(args.out, joints, segments)
        size_kb = path.stat().st_size / 1024
        print(f"{PROG}: wrote {len(joints)} frames ({len(joints) / RATE_HZ:g} s), "
              f"{size_kb:.0f} KiB to {path}")  # fmt: skip
        print(json.dumps(segments))
        return 0

    return run_guarded(PROG, body)


if __name__ == "__main__":
    raise SystemExit(main())
