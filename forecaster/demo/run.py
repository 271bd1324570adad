"""``forecaster demo``: the whole pipeline on a bundled clip, steered mid-stream, rendered.

Starts ``forecaster serve`` (by default the shipped model on onnxruntime) and
``forecaster replay`` of the bundled clip (``forecaster/assets/demo_clip.npz``: S1 of
Human3.6M walks, then sits down) as child processes on free loopback ports, and
subscribes to the service's output here. Mid-stream it steers the forecast through the
control endpoint (:class:`~forecaster.net.client.ControlClient`): a switch of action with
transition frames, then a chain override, then it clears both. Then it stops the
children, renders ``OUT/demo.mp4`` (the observed skeleton, the rolling forecast as ghosts,
the controls and the latency on every frame) and ``OUT/contact_sheet.png`` (six moments),
writes ``OUT/summary.json`` and the recorded stream (``OUT/frames.npz``,
``OUT/predictions.npz``, which ``forecaster render`` reads), and prints the summary:
frames in, predictions out, latency, skipped frames, the controls and whether prediction
headers reported them, and the error of the uncontrolled predictions against the clip's
real future (:mod:`forecaster.demo.scoring`).

Exit code 0 when every part worked, 1 with a message naming what did not. The children
are always stopped (SIGTERM to their process groups, then SIGKILL), on Ctrl-C and SIGTERM
too. Nothing needs a display.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import numpy as np

from forecaster.arguments import command_parser
from forecaster.data.recordings import Recording, load_frames, save_frames, save_predictions
from forecaster.demo.report import clip_segments, format_summary, render_outputs
from forecaster.demo.scenario import Scenario, Session
from forecaster.demo.scoring import percentiles, score_against_clip
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.client import ControlClient, PredictionSubscriber
from forecaster.net.processes import Children, free_endpoint, signals_interrupt
from forecaster.net.wire import FRAME, PRED, Frame
from forecaster.resources import DEMO_CLIP
from forecaster.serving.predictors import PREDICTORS, RUNTIMES

PROG = "forecaster demo"
CLIP = DEMO_CLIP
LAYOUT = "h36m17"
STREAM = "demo"
READY_TIMEOUT_S = 120.0  # loading a model on a busy machine can take a while
FIRST_FRAME_TIMEOUT_S = 30.0
DRAIN_S = 0.3  # after the replay stops, for the last predictions to arrive


def _send_step(client: ControlClient, label: str, at: float, requests: list[tuple[str, dict]]):
    """Send one step's requests; its record holds the last reply's revision."""
    record: dict[str, Any] = {"t_s": round(at, 2), "label": label, "ok": True, "requests": []}
    for cmd, params in requests:
        reply = client.request(cmd, STREAM, **params)
        record["requests"].append({"cmd": cmd, **params})
        if not reply.get("ok"):
            record.update(ok=False, error=f"{cmd}: {reply.get('code')}: {reply.get('error')}")
            return record
        record["revision"] = reply["state"]["controls"][STREAM]["revision"]
        record["controls"] = reply["state"]["controls"][STREAM]
    return record


def _stream(
    children: Children,
    subscriber: PredictionSubscriber,
    client: ControlClient,
    duration_s: float,
    scenario: Scenario,
) -> Session:
    """Receive until ``duration_s`` after the first frame, sending the scenario's steps."""
    session = Session()
    steps = scenario.steps(duration_s)
    first_deadline = time.monotonic() + FIRST_FRAME_TIMEOUT_S
    while True:
        children.check_running()
        message = subscriber.receive(0.05)
        now = time.time()
        if message is not None:
            session.messages.append((now, message))
            if session.t0 is None and isinstance(message, Frame):
                session.t0 = now
        if session.t0 is None:
            if time.monotonic() > first_deadline:
                raise ForecasterError(f"no frames came back within {FIRST_FRAME_TIMEOUT_S:g} s")
            continue
        elapsed = now - session.t0
        while steps and elapsed >= steps[0][0]:
            _, label, requests = steps.pop(0)
            session.controls.append(_send_step(client, label, elapsed, requests))
        if elapsed >= duration_s:
            return session


def _drain(subscriber: PredictionSubscriber, session: Session, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while (wait := deadline - time.monotonic()) > 0:
        message = subscriber.receive(wait)
        if message is not None:
            session.messages.append((time.time(), message))


def _serve_args(args: argparse.Namespace, ends: dict[str, str]) -> list[str]:
    out = ["--predictor", args.predictor, "--layout", LAYOUT]
    if args.predictor == "model":
        out += ["--checkpoint", args.checkpoint, "--runtime", args.runtime]
    return out + [arg for role, end in ends.items() for arg in (f"--{role}", end)]


def _run(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise ForecasterError("--duration must be > 0")
    clip = load_frames(args.clip, LAYOUT)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ends = {role: free_endpoint() for role in ("frames", "predictions", "control")}
    scenario = Scenario()
    status: dict[str, Any] = {}
    with signals_interrupt(), Children(out / "logs") as children, ExitStack() as clients:
        serve = children.start("serve", "pipelines.serve", _serve_args(args, ends))
        try:
            children.wait_for(serve, "ready", READY_TIMEOUT_S)
        except ForecasterError as error:
            hint = " (is the shipped model there? try --predictor zero-velocity)"
            raise ForecasterError(f"{error}{hint if args.predictor == 'model' else ''}") from None
        replay_args = [str(Path(args.clip).resolve()), "--stream", STREAM, "--loop"]
        replay = children.start(
            "replay", "pipelines.replay", [*replay_args, "--frames", ends["frames"]]
        )
        # sockets only now: children must be started before any (ZeroMQ) thread exists;
        # the replay takes longer to start than these take to connect
        subscriber = clients.enter_context(
            PredictionSubscriber(ends["predictions"], streams=[STREAM], kinds=(PRED, FRAME))
        )
        client = clients.enter_context(ControlClient(ends["control"], timeout_s=2.0))
        pids = {"serve": serve.pid, "replay": replay.pid}
        session = _stream(children, subscriber, client, args.duration, scenario)
        children.stop(replay)
        _drain(subscriber, session, DRAIN_S)
        status = client.request("status", STREAM).get("state", {})
        missed = subscriber.missed
        serve_code = children.stop(serve)
    summary = _summarise(args, session, clip.joints, status, missed, pids)
    if serve_code != 0:
        summary["problems"].append(f"serve exited with code {serve_code}:\n{serve.tail()}")
    if not args.no_video:
        summary["outputs"] = render_outputs(
            session, scenario, args.duration, out, clip.joints, clip_segments(args.clip)
        )
    _save_recordings(session, out)
    summary["ok"] = not summary["problems"]
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary) if args.json else format_summary(summary), flush=True)
    if summary["problems"]:
        for problem in summary["problems"]:
            print(f"{PROG}: error: {problem}", file=sys.stderr)
        return 1
    return 0


def _save_recordings(session: Session, out: Path) -> None:
    """The stream as ``forecaster record`` would have written it (frames and predictions)."""
    frames = [m for _, m in session.messages if isinstance(m, Frame)]
    if frames:
        t = np.array([f.t_capture for f in frames], dtype=np.float64)
        save_frames(out / "frames.npz", Recording(t, np.stack([f.joints for f in frames]), LAYOUT))
    if predictions := session.predictions():
        save_predictions(out / "predictions.npz", predictions)


def _summarise(
    args: argparse.Namespace,
    session: Session,
    clip: Any,
    status: dict[str, Any],
    missed: int,
    pids: dict[str, int],
) -> dict[str, Any]:
    predictions = session.predictions()
    arrival = {id(m): t for t, m in session.messages}
    problems = [] if predictions else ["no predictions arrived"]
    for step in session.controls:
        revision = step.get("revision")
        step["seen_in_predictions"] = sum(
            p.controls.get("revision") == revision for p in predictions
        )
        if not step["ok"]:
            problems.append(f"control '{step['label']}' failed: {step['error']}")
        elif not step["seen_in_predictions"]:
            problems.append(f"control '{step['label']}' never appeared in a prediction header")
    totals = status.get("totals", {})
    return {
        "ok": False,
        "predictor": predictions[0].model if predictions else args.predictor,
        "runtime": status.get("runtime"),
        "clip": str(args.clip),
        "duration_s": args.duration,
        "frames_in": totals.get("frames"),
        "frames_echoed": sum(isinstance(m, Frame) for _, m in session.messages),
        "predictions_out": totals.get("predictions"),
        "predictions_received": len(predictions),
        "predictions_lost": missed,
        "skipped": totals.get("skipped", sum(p.skipped for p in predictions)),
        "latency_ms": {
            "end_to_end": percentiles((arrival[id(p)] - p.t_capture) * 1e3 for p in predictions),
            "service": percentiles((p.t_publish - p.t_receive) * 1e3 for p in predictions),
        },
        "controls": session.controls,
        "score": score_against_clip(predictions, clip),
        "children": pids,
        "problems": problems,
    }


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster demo``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument("--out", default="demo_out", metavar="DIR", help="output folder")
    parser.add_argument("--duration", type=float, default=30.0, metavar="S",
                        help="seconds of streaming (default 30: the clip once)")  # fmt: skip
    parser.add_argument("--no-video", action="store_true", help="no MP4 or contact sheet")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument("--predictor", choices=PREDICTORS, default="model",
                        help="the service's predictor (default: the shipped model)")  # fmt: skip
    parser.add_argument("--checkpoint", default="default", help="for --predictor model")
    parser.add_argument("--runtime", choices=RUNTIMES, default="onnx", help="for the model")
    parser.add_argument("--clip", default=str(CLIP), help="frame recording to replay")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster demo``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _run(args))


if __name__ == "__main__":
    raise SystemExit(main())
