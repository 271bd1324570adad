"""What ``forecaster demo`` leaves behind: the video, the contact sheet, the summary text.

The video is rendered after the stream has ended, from the messages recorded with their
arrival times, so drawing never delays the receiving loop (and never inflates the latency
it measures); each frame shows what a live viewer had at that moment
(:class:`forecaster.viz.live_render.StreamRenderer`, the renderer of ``listen --render``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from forecaster.viz import render
from forecaster.viz.live_render import StreamRenderer

if TYPE_CHECKING:
    from forecaster.demo.scenario import Scenario, Session

CAPTION_PX = 30
SHEET_COLUMNS = 3
VIDEO_SIZE = (864, 480)


def snapshot_moments(scenario: Scenario, duration_s: float) -> list[tuple[float, str]]:
    """Six ``(seconds after the first frame, caption)``: before, during and after control."""
    set_s, over_s, clear_s = (at * duration_s for at in (scenario.set_at, scenario.override_at,
                                                         scenario.clear_at))  # fmt: skip
    settle = min(2.0, 0.8 * (over_s - set_s))  # long enough for the transition to show
    late = max(clear_s + settle, duration_s - 0.5)
    return [
        (max(1.5, set_s - 1.0), "no control yet"),
        (set_s + settle, f"set_action {scenario.action}"),
        (over_s + settle, f"+ {scenario.chain} follows {scenario.chain_action}"),
        (clear_s + settle, "controls cleared"),
        ((clear_s + settle + late) / 2, "no control"),
        (late, "no control"),
    ]


def clip_segments(path: str | Path) -> list[tuple[int, str]]:
    """``(first clip frame, source)`` of each part of a clip made by ``forecaster.demo.clip``
    (from its ``source`` metadata); empty for any other recording."""
    try:
        with np.load(path, allow_pickle=False) as data:
            source = json.loads(str(data["source"]))
    except (OSError, KeyError, ValueError):
        return []
    parts = [(source[key]["clip_frames"][0], key) for key in ("first", "blend", "second")]
    names = {key: source[key].get("sequence", "cross-fade") for _, key in parts}
    return [(start, f"{source['subject']} {names[key]}") for start, key in parts]


def _segment(segments: list[tuple[int, str]], frame: int) -> str:
    current = [name for start, name in segments if start <= frame]
    return f"  |  clip: {current[-1]}" if current else ""


def control_caption(controls: list[dict[str, Any]], elapsed_s: float) -> str:
    """The last control step sent by ``elapsed_s`` and when, for a video frame's caption.

    Args:
        controls: the session's step records (``t_s``, ``label``, ``ok``), in time order.
        elapsed_s: seconds since the first frame.
    """
    sent = [step for step in controls if step["t_s"] <= elapsed_s]
    if not sent:
        return "no control yet"
    last = sent[-1]
    state = "" if last.get("ok", True) else " (FAILED)"
    return f"{last['label']} at {last['t_s']:.1f} s{state}"


def _captioned(image: np.ndarray, caption: str) -> np.ndarray:
    band = np.full((CAPTION_PX, image.shape[1], 3), render.PAPER, np.uint8)
    cv2.putText(band, caption, (8, 21), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (40, 40, 40), 1,
                cv2.LINE_AA)  # fmt: skip
    return np.vstack([band, image])


def render_outputs(
    session: Session,
    scenario: Scenario,
    duration_s: float,
    out: Path,
    clip: np.ndarray,
    segments: list[tuple[int, str]] = (),
) -> dict[str, Any]:
    """Write ``out/demo.mp4`` and ``out/contact_sheet.png`` from a recorded session.

    Args:
        clip: (T, J, 3) the frames replayed; the fixed view is fitted to them.
        segments: the clip's parts (:func:`clip_segments`), named in the captions.

    Returns:
        ``{"video": path, "video_frames": n, "contact_sheet": path}``.
    """
    moments = snapshot_moments(scenario, duration_s)
    shots: list[np.ndarray] = []
    t0 = session.t0 or 0.0
    # wide enough that the overlay text top-left stays clear of the figure in the middle
    camera = render.Camera(VIDEO_SIZE[0], VIDEO_SIZE[1]).fit(clip, margin=0.1)
    with StreamRenderer(out / "demo.mp4", stream="demo", camera=camera) as renderer:
        for arrival, message in session.messages:
            caption = control_caption(session.controls, arrival - t0)
            image = renderer.feed(message, arrival, caption)
            if image is None or len(shots) == len(moments):
                continue
            at, caption = moments[len(shots)]
            if arrival - t0 >= at:
                where = _segment(list(segments), message.seq % len(clip))
                shots.append(_captioned(image, f"t = {arrival - t0:4.1f} s   {caption}{where}"))
        if renderer.last_image is not None:
            while len(shots) < len(moments):  # a short run: the last frame stands in
                shots.append(_captioned(renderer.last_image, moments[len(shots)][1]))
    outputs: dict[str, Any] = {"video": str(renderer.path), "video_frames": renderer.frames_written}
    if shots:
        sheet = render.contact_sheet(shots, SHEET_COLUMNS)
        outputs["contact_sheet"] = str(render.write_png(sheet, out / "contact_sheet.png"))
    return outputs


def _ms(values: dict[str, float | None]) -> str:
    return ", ".join(f"{k} {v:.1f} ms" if v is not None else f"{k} n/a" for k, v in values.items())


def _errors(values: dict[str, float]) -> str:
    return ", ".join(f"{ms} ms {mm:.1f}" for ms, mm in values.items()) + " mm"


def format_summary(summary: dict[str, Any]) -> str:
    """The summary as the lines the demo prints."""
    latency, score = summary["latency_ms"], summary["score"]
    lines = [
        f"forecaster demo: {summary['predictor']} ({summary['runtime']}), "
        f"{summary['duration_s']:g} s of {Path(summary['clip']).name}",
        f"  frames in        {summary['frames_in']} (service), "
        f"{summary['frames_echoed']} echoed back here",
        f"  predictions out  {summary['predictions_out']} (service), "
        f"{summary['predictions_received']} received, {summary['predictions_lost']} lost",
        f"  latency          capture to here: {_ms(latency['end_to_end'])}; "
        f"service: {_ms(latency['service'])}",
        f"  skipped frames   {summary['skipped']}",
    ]
    for k, step in enumerate(summary["controls"]):
        head = "  controls         " if k == 0 else " " * 19
        if step["ok"]:
            state = (f"ok, revision {step['revision']}, reported by "
                     f"{step['seen_in_predictions']} predictions")  # fmt: skip
        else:
            state = f"FAILED: {step['error']}"
        lines.append(f"{head}t = {step['t_s']:4.1f} s  {step['label']}: {state}")
    if score["windows"]:
        lines.append(
            f"  error vs clip    {score['windows']} uncontrolled predictions, MPJPE over "
            f"17 joints: {_errors(score['mpjpe_mm'])}"
        )
        lines.append(f"{' ' * 19}(zero-velocity on the same: {_errors(score['zero_velocity_mm'])})")
    else:
        lines.append(
            "  error vs clip    n/a (no uncontrolled prediction with its future in the clip)"
        )
    for key in ("video", "contact_sheet"):
        if key in summary.get("outputs", {}):
            lines.append(f"  {key.replace('_', ' '):<16} {summary['outputs'][key]}")
    lines.append(f"  {'result':<16} {'ok' if summary['ok'] else 'FAILED'}")
    return "\n".join(lines)
