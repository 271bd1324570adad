"""Measurements of the pose estimator behind ``docs/estimator.md``.

``python -m forecaster.bench.estimator COMMAND``:

* ``sequence DIR``: write the test image sequence, scikit-image's photograph of a person
  (``skimage.data.astronaut()``, inside the wheel of the estimator's environment),
  shifted and scaled a little more each frame;
* ``jitter``: the same photograph ``--frames`` times through the estimator: the per-joint
  standard deviation (mm) of the published, retargeted pose, and of the raw mapped one;
* ``smoothness FILE...``: for ``forecaster record`` files: of predictions, the
  capture-to-publish latency (p50, p99), how much consecutive forecasts revise the same
  future instant (mm) and the forecasts' own acceleration (mm per frame^2); of frames, the
  input's acceleration.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from forecaster.arguments import command_parser
from forecaster.data.recordings import FRAMES, load_frames, load_predictions, recording_kind
from forecaster.data.skeleton import layout_joint_names
from forecaster.errors import ForecasterError, run_guarded
from forecaster.estimation.mapping import LAYOUT, joint_visibility, world_to_project
from forecaster.estimation.pose import PoseMapper
from forecaster.estimation.session import EstimatorProcess, estimator_python
from forecaster.percentiles import summarize

PROG = "python -m forecaster.bench.estimator"
WRITE_ASTRONAUT = (
    "import sys, cv2; from skimage import data; "
    "cv2.imwrite(sys.argv[1], cv2.cvtColor(data.astronaut(), cv2.COLOR_RGB2BGR))"
)


def write_astronaut(path: Path) -> Path:
    """Write the test photograph to ``path`` (PNG), with the estimator environment."""
    path.parent.mkdir(parents=True, exist_ok=True)
    command = [str(estimator_python()), "-c", WRITE_ASTRONAUT, str(path)]
    subprocess.run(command, check=True, timeout=120, capture_output=True)
    return path


def write_sequence(source: Path, folder: Path, count: int) -> Path:
    """``count`` frames of the image ``source``, shifted (up to 15 px) and scaled (up to
    5%) along one sine period, as ``folder/frame0000.png`` ..."""
    import cv2  # OpenCV only for this

    image = cv2.imread(str(source))
    if image is None:
        raise ForecasterError(f"cannot read image {source}")
    height, width = image.shape[:2]
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        phase = 2 * np.pi * i / count
        warp = cv2.getRotationMatrix2D((width / 2, height / 2), 0.0, 1.0 + 0.05 * np.sin(phase))
        warp[0, 2] += 15.0 * np.sin(phase)
        frame = cv2.warpAffine(image, warp, (width, height), borderMode=cv2.BORDER_REPLICATE)
        cv2.imwrite(str(folder / f"frame{i:04d}.png"), frame)
    return folder


def jitter(image: Path | None, frames: int) -> dict[str, np.ndarray]:
    """Per-joint std (mm, norm of the per-axis std) over ``frames`` estimates of one image.

    Returns:
        ``retargeted`` and ``mapped`` (17,) arrays, and ``visibility`` (17,) the mean.
    """
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "still"
        if image is None:
            write_astronaut(folder / "still.png")
        else:
            folder.mkdir()
            (folder / image.name).symlink_to(image.resolve())
        mapper, published, mapped, seen = PoseMapper(), [], [], []
        args = ["--images", str(folder), "--loop", "--max-frames", str(frames), "--fps", "25"]
        with EstimatorProcess(args) as worker:
            for estimate in worker:
                if estimate.world is not None:
                    published.append(mapper(estimate.world))
                    mapped.append(world_to_project(estimate.world[:, :3]))
                    seen.append(estimate.world[:, 3])
    if len(published) < 2:
        raise ForecasterError(f"the estimator found a person in {len(published)} frames")

    def spread(poses: list[np.ndarray]) -> np.ndarray:
        return np.linalg.norm(np.std(np.stack(poses), axis=0), axis=-1)

    visibility = joint_visibility(np.stack(seen)).mean(axis=0)
    return {"retargeted": spread(published), "mapped": spread(mapped), "visibility": visibility}


def smoothness(path: Path) -> dict[str, float]:
    """The measures of one recording (see the module docstring).

    Raises:
        ForecasterError: ``path`` is not a ``forecaster record`` file (named, in one line).
    """
    kind = recording_kind(path)
    if kind == FRAMES:
        joints = load_frames(path, LAYOUT).joints.astype(np.float64)
        accel = np.linalg.norm(np.diff(joints, 2, axis=0), axis=-1)
        return {"frames": float(len(joints)), "input_accel_mm": float(accel.mean())}
    rec = load_predictions(path)
    joints = rec.joints.astype(np.float64)
    out = {"predictions": float(len(joints))}
    if rec.t_publish is not None:
        latency = (rec.t_publish - rec.t_capture) * 1e3
        stats = summarize(latency, (50, 99), digits=None, suffix="_ms", with_max=False)
        out |= {f"latency_{key}": value for key, value in stats.items()}
    # consecutive forecasts one input frame apart forecast the same instants, shifted by one
    step = np.diff(rec.t_capture) * rec.rate_hz
    next_frame = np.flatnonzero(np.abs(step - 1.0) < 0.1)
    revision = np.linalg.norm(joints[next_frame + 1, :-1] - joints[next_frame, 1:], axis=-1)
    out["forecast_revision_mm"] = float(revision.mean()) if len(next_frame) else float("nan")
    out["forecast_accel_mm"] = float(np.linalg.norm(np.diff(joints, 2, axis=1), axis=-1).mean())
    return out


def _main(args: argparse.Namespace) -> int:
    if args.command == "sequence":
        with tempfile.TemporaryDirectory() as tmp:
            image = args.image or write_astronaut(Path(tmp) / "astronaut.png")
            write_sequence(image, args.out, args.frames)
        print(f"{PROG}: {args.frames} frames in {args.out}")
    elif args.command == "jitter":
        result = jitter(args.image, args.frames)
        print(f"{args.frames} frames of one image")
        print("joint        std retargeted (mm)  std mapped (mm)  mean visibility")
        for name, a, b, v in zip(
            layout_joint_names(LAYOUT),
            result["retargeted"],
            result["mapped"],
            result["visibility"],
            strict=True,
        ):
            print(f"{name:<12} {a:19.2f}  {b:15.2f}  {v:15.2f}")
        r, m = result["retargeted"], result["mapped"]
        print(f"{'mean':<12} {r.mean():19.2f}  {m.mean():15.2f}")
        print(f"{'max':<12} {r.max():19.2f}  {m.max():15.2f}")
    else:
        for path in args.files:
            values = "  ".join(f"{k} {v:.2f}" for k, v in smoothness(path).items())
            print(f"{path}: {values}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run one measurement; returns the exit code."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    seq = sub.add_parser("sequence", help="write the test image sequence")
    seq.add_argument("out", type=Path, metavar="DIR")
    seq.add_argument("--frames", type=int, default=50)
    seq.add_argument("--image", type=Path, help="another image (default: the photograph)")
    jit = sub.add_parser("jitter", help="the estimator's jitter on one still image")
    jit.add_argument("--frames", type=int, default=100)
    jit.add_argument("--image", type=Path, help="another image (default: the photograph)")
    smooth = sub.add_parser("smoothness", help="latency and smoothness of recordings")
    smooth.add_argument("files", nargs="+", type=Path, metavar="FILE")
    args = parser.parse_args(argv)
    return run_guarded(PROG, lambda: _main(args))


if __name__ == "__main__":
    raise SystemExit(main())
