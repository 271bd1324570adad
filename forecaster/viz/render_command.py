"""``forecaster render``: recorded streams, saved predictions and control strips as MP4 or PNG.

The input's kind is read from the file; ``--out`` ending in ``.mp4`` (or ``.avi``) gives a
video, ``.png`` a strip of poses over time. The drawing is :mod:`forecaster.viz.render`'s, as
in ``forecaster demo`` and ``forecaster listen --render``.

- Frame recordings (``forecaster record``: ``.npz`` / ``.csv``; or a Human3.6M
  ``.txt[.gz]``): the frames as a video, or every ``--step``-th frame as a strip.
- Prediction recordings (``forecaster record --kind pred``): a video with one frame per
  prediction, the forecast as ghosts over the observed pose when ``--frames FILE`` gives
  the frame recording of the same stream (otherwise over the forecast's first frame);
  or a strip of prediction ``--index`` after its observed frames.
- ``forecaster evaluate --save-predictions`` output (srnn8, expmap): forward kinematics
  to ``--layout`` positions; one strip a window (a sheet of them), or a video of each,
  after the observed frames and beside the real future when ``--data-dir`` and
  ``--subject`` (the subject evaluated) are given.
- Control-strip arrays (``.npz`` with ``observed`` (T_obs, J, 3) and ``predicted``
  (T_pred, J, 3) in mm; optionally ``n_transition``, ``highlight``, ``layout``, ``title``):
  a strip in the style of the AM-GAN paper's Figs. 5 and 6 (:func:`render_control_strip`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from forecaster.arguments import command_parser
from forecaster.data.recordings import FRAMES, PREDICTIONS, load_frames, load_predictions
from forecaster.data.skeleton import CHAIN_NAMES, LAYOUTS
from forecaster.errors import ForecasterError, run_guarded
from forecaster.viz import render
from forecaster.viz.clips import evaluation_windows, forecast_frame, infer_layout
from forecaster.viz.video import VideoWriter

PROG = "forecaster render"
KINDS = (FRAMES, PREDICTIONS, "evaluation", "control")
VIDEO_SUFFIXES = (".mp4", ".avi")


def render_control_strip(
    observed: np.ndarray,
    predicted: np.ndarray,
    n_transition: int,
    highlight_chain: str | None,
    out: str | Path | None,
    layout: str | None = None,
    step: int = 1,
    title: str = "",
) -> np.ndarray:
    """A figure strip like the AM-GAN paper's Figs. 5 and 6 (:func:`forecaster.viz.render.strip`).

    Observed frames in blue, the first ``n_transition`` predicted frames in red, the rest in
    purple, and the controlled chain of the generated frames in green.

    Args:
        observed: (T_obs, J, 3) mm.
        predicted: (T_pred, J, 3) mm, following ``observed``.
        n_transition: how many leading predicted frames are transition frames.
        highlight_chain: the controlled chain (e.g. ``"right_arm"``), or None.
        out: the ``.png`` to write, or None.
        layout: the joints' layout; by default the one with J joints.
        step: show every ``step``-th frame (counted from the last observed one).

    Returns:
        (H, W, 3) uint8 BGR.
    """
    observed, predicted = np.asarray(observed), np.asarray(predicted)
    layout = layout or infer_layout(observed.shape[-2])
    return render.strip(observed, predicted, layout, out, n_transition, highlight_chain or None,
                        step, title=title)  # fmt: skip


def detect_kind(path: str | Path) -> str:
    """Which of :data:`KINDS` a file holds."""
    path = Path(path)
    name = path.name.lower()
    if name.endswith((".txt", ".txt.gz")):
        return FRAMES
    if name.endswith(".csv"):
        with path.open() as handle:
            return PREDICTIONS if handle.readline().startswith("seq,") else FRAMES
    if not name.endswith(".npz"):
        raise ForecasterError(f"{path}: unsupported file type; use .npz, .csv, .txt or .txt.gz")
    try:
        with np.load(path, allow_pickle=False) as data:
            keys = set(data.files)
            kind = str(data["kind"]) if "kind" in keys else None
    except (OSError, ValueError) as error:
        raise ForecasterError(f"{path}: cannot read: {error}") from None
    if kind in (FRAMES, PREDICTIONS):
        return kind
    if {"observed", "predicted"} <= keys:
        return "control"
    if any(key.endswith("__index") for key in keys):
        return "evaluation"
    raise ForecasterError(f"{path}: neither a recording, saved predictions nor strip arrays")


def _write_video(out: Path, frames: list[np.ndarray] | np.ndarray, fps: float) -> str:
    with VideoWriter(out, fps) as video:
        for image in frames:
            video.write(image)
    return f"{video.frames_written} frames to {video.path}"


def _render_frames(args: argparse.Namespace, out: Path) -> str:
    layout = args.layout or _recording_layout(args.input)
    rec = load_frames(args.input, layout)
    step = args.step or 5
    if out.suffix == ".png":
        count = args.count or 12
        frames = rec.joints[args.start : args.start + (count - 1) * step + 1]
        empty = np.zeros((0, *rec.joints.shape[1:]), np.float32)
        render.strip(frames, empty, layout, out, step=step, title=args.title)
        return f"a strip of {len(frames[::step])} frames to {out}"
    frames = rec.joints[args.start : None if args.count is None else args.start + args.count]
    fps = args.fps or (1.0 / float(np.median(np.diff(rec.t))) if len(rec.t) > 1 else 25.0)
    path = render.render_sequence(frames, layout, out, fps)
    return f"{len(frames)} frames to {path}"


def _recording_layout(path: str) -> str:
    """The layout named in a recording (a Human3.6M text file: h36m17)."""
    name = path.lower()
    if name.endswith(".npz"):
        with np.load(path, allow_pickle=False) as data:
            return str(data["layout"])
    if name.endswith(".csv"):
        from forecaster.data.skeleton import layout_joint_names

        with open(path) as handle:
            columns = handle.readline().strip().split(",")
        count = (len(columns) - 1) // 3
        return next((n for n in LAYOUTS if len(layout_joint_names(n)) == count), "h36m17")
    return "h36m17"


def _observed_for(
    args: argparse.Namespace, layout: str, t_capture: np.ndarray
) -> tuple[list[int | None], np.ndarray | None]:
    """Each prediction's frame index in ``--frames`` (None where absent), and its joints."""
    if not args.frames:
        return [None] * len(t_capture), None
    rec = load_frames(args.frames, layout)
    idx = np.clip(np.searchsorted(rec.t, t_capture), 0, len(rec.t) - 1)
    found = np.abs(rec.t[idx] - t_capture) < 1e-6
    return [int(i) if ok else None for i, ok in zip(idx, found, strict=True)], rec.joints


def _render_predictions(args: argparse.Namespace, out: Path) -> str:
    preds = load_predictions(args.input)
    layout = preds.layout
    index, frames = _observed_for(args, layout, preds.t_capture)
    controls = preds.controls or tuple({} for _ in preds.seq)
    if out.suffix == ".png":
        k = len(preds.seq) // 2 if args.index is None else args.index
        if not 0 <= k < len(preds.seq):
            raise ForecasterError(f"--index {k} out of range: {len(preds.seq)} predictions")
        at = index[k]
        observed = np.zeros((0, *preds.joints.shape[2:]))
        if at is not None:
            observed = frames[max(0, at + 1 - args.observed) : at + 1]
        chain = args.highlight or next(iter(controls[k].get("overrides", {})), None)
        title = args.title or f"prediction {preds.seq[k]} (input frame {preds.input_seq[k]})"
        steered = controls[k].get("action") is not None
        n_transition = args.n_transition
        if n_transition is None:  # the prediction's own, where it was steered
            n_transition = int(controls[k].get("transition_frames", 0)) if steered else 0
        render_control_strip(observed, preds.joints[k], n_transition, chain, out, layout,
                             args.step or 2, title)  # fmt: skip
        return f"a strip of prediction {preds.seq[k]} to {out}"
    everything = preds.joints.reshape(-1, 3)
    if frames is not None:
        everything = np.concatenate([everything, frames.reshape(-1, 3)])
    camera = render.Camera(640, 480).fit(everything)
    images = (
        forecast_frame(
            camera,
            layout,
            preds.joints[n],
            None if i is None else frames[i],
            controls[n],
            f"{preds.seq[n]} (answers frame {preds.input_seq[n]})",
        )
        for n, i in enumerate(index)
    )
    return _write_video(out, images, args.fps or preds.rate_hz)


def _render_evaluation(args: argparse.Namespace, out: Path) -> str:
    layout = args.layout or "h36m17"
    windows = evaluation_windows(args.input, layout, args.actions, args.window, args.data_dir,
                                 args.subject, args.observed)  # fmt: skip
    if out.suffix == ".png":
        strips = [
            render.strip(w.observed, w.predicted, layout, None, step=args.step or 2, title=w.title)
            for w in windows
        ]
        render.write_png(render.contact_sheet(strips, 1), out)
        return f"{len(strips)} strips to {out}"
    everything = np.concatenate([np.concatenate([w.observed, w.predicted]) for w in windows])
    camera = render.Camera(640, 480).fit(everything.reshape(-1, 3))
    images = (image for w in windows for image in w.frames(camera, layout))
    return _write_video(out, images, args.fps or 25.0)


def _render_control(args: argparse.Namespace, out: Path) -> str:
    if out.suffix != ".png":
        raise ForecasterError("control strips are images: give --out FILE.png")
    with np.load(args.input, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    n_transition = args.n_transition
    if n_transition is None:
        n_transition = int(arrays.get("n_transition", 0))
    chain = args.highlight or (str(arrays["highlight"]) if "highlight" in arrays else None)
    layout = args.layout or (str(arrays["layout"]) if "layout" in arrays else None)
    title = args.title or (str(arrays["title"]) if "title" in arrays else "")
    render_control_strip(arrays["observed"], arrays["predicted"], n_transition, chain, out,
                         layout, args.step or 1, title)  # fmt: skip
    return f"a control strip to {out}"


RENDERERS = {
    FRAMES: _render_frames,
    PREDICTIONS: _render_predictions,
    "evaluation": _render_evaluation,
    "control": _render_control,
}


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster render``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("input", metavar="FILE", help="recording, saved predictions or arrays")
    parser.add_argument("--out", required=True, help="OUT.mp4 (video) or OUT.png (strip)")
    parser.add_argument("--layout", choices=LAYOUTS, help="(default: the file's; h36m17)")
    parser.add_argument("--step", type=int, metavar="N", help="strips: every N-th frame")
    parser.add_argument("--title", default="", help="strips: a caption")
    parser.add_argument("--fps", type=float, help="video frame rate (default: the stream's)")
    group = parser.add_argument_group("frame recordings")
    group.add_argument("--start", type=int, default=0, help="first frame")
    group.add_argument("--count", type=int, help="frames (video) or poses (strip, 12)")
    group = parser.add_argument_group("prediction recordings")
    group.add_argument("--frames", metavar="FILE", help="the stream's frame recording")
    group.add_argument("--index", type=int, help="strip: which prediction (default: middle)")
    group.add_argument("--observed", type=int, default=10, help="strips: observed frames")
    group = parser.add_argument_group("evaluate --save-predictions files")
    group.add_argument("--actions", nargs="+", metavar="ACTION", help="(default: all)")
    group.add_argument("--window", type=int, default=0, help="which of the 8 windows (0-7)")
    group.add_argument("--data-dir", help="Human3.6M, for the observed frames and the truth")
    group.add_argument("--subject", default="S11", help="the subject evaluated (default S11)")
    group = parser.add_argument_group("strips of control")
    group.add_argument("--n-transition", type=int, metavar="N",
                       help="transition frames (default: the file's, else 0)")  # fmt: skip
    group.add_argument("--highlight", choices=CHAIN_NAMES, help="the controlled chain")
    return parser


def _render(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (*VIDEO_SUFFIXES, ".png"):
        raise ForecasterError(f"--out {out}: use .mp4 (or .avi) for a video, .png for a strip")
    if not Path(args.input).is_file():
        raise ForecasterError(f"{args.input}: no such file")
    if args.step is not None and args.step < 1:
        raise ForecasterError("--step must be >= 1")
    kind = detect_kind(args.input)
    print(f"{PROG}: {kind} from {args.input}: wrote {RENDERERS[kind](args, out)}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster render``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _render(args))


if __name__ == "__main__":
    raise SystemExit(main())
