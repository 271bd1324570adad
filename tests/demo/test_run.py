"""``forecaster demo`` end to end, headless: its summary, its controls, no processes left.

The demo runs as a subprocess (as a user runs it), bounded in time. It uses the shipped
model where ``forecaster/assets/models/default.onnx`` exists, else the zero-velocity
baseline.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
MODEL = REPO / "forecaster" / "assets" / "models" / "default.onnx"
RUN_TIMEOUT_S = 240


def predictor_args() -> list[str]:
    if MODEL.is_file():
        return ["--predictor", "model", "--checkpoint", "default", "--runtime", "onnx"]
    return ["--predictor", "zero-velocity"]


def demo_command(out: Path, *extra: str) -> list[str]:
    return [sys.executable, "-m", "forecaster.demo.run", "--out", str(out), "--no-video", *extra]


def run_demo(command: list[str], timeout_s: float) -> subprocess.CompletedProcess:
    """Run the demo; past the timeout, SIGTERM it (it stops its children) before failing."""
    demo = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        stdout, stderr = demo.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        demo.send_signal(signal.SIGTERM)
        stdout, stderr = demo.communicate(timeout=60)
        pytest.fail(f"the demo took over {timeout_s:g} s:\n{stderr.decode()}")
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait(10)
    return subprocess.CompletedProcess(command, demo.returncode, stdout.decode(), stderr.decode())


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.is_file() and stat.read_text().split(") ")[-1].startswith("Z"))


def children_of(pid: int) -> list[int]:
    """Live processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(") ", 1)[-1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


@pytest.mark.slow
def test_demo_runs_headless_and_reports_everything(tmp_path):
    out = tmp_path / "demo"
    command = demo_command(out, "--duration", "8", "--json", *predictor_args())
    result = run_demo(command, RUN_TIMEOUT_S)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["ok"] and summary["problems"] == []
    # 8 s at 25 Hz is 200 frames; a starved machine skips frames and predicts fewer
    assert summary["frames_in"] >= 100
    assert summary["predictions_received"] >= 10
    assert summary["predictions_out"] >= summary["predictions_received"]
    assert summary["latency_ms"]["end_to_end"]["p50"] > 0
    assert summary["latency_ms"]["service"]["p99"] is not None
    # three steps, each acknowledged and then carried by prediction headers
    steps = summary["controls"]
    assert [s["requests"][0]["cmd"] for s in steps] == [
        "set_action",
        "override_chain",
        "clear_overrides",
    ]
    assert all(s["ok"] and s["seen_in_predictions"] > 0 for s in steps)
    assert steps[0]["controls"]["action"] == "sittingdown"
    assert steps[0]["controls"]["transition_frames"] == 10
    assert steps[1]["controls"]["overrides"] == {"right_arm": "phoning"}
    assert steps[2]["controls"]["action"] is None and steps[2]["controls"]["overrides"] == {}
    revisions = [s["revision"] for s in steps]
    assert revisions == sorted(revisions) and len(set(revisions)) == 3
    score = summary["score"]
    assert score["windows"] > 0 and set(score["mpjpe_mm"]) == {"80", "400", "1000"}
    if not MODEL.is_file():  # zero-velocity: its error is its own reference
        assert score["mpjpe_mm"] == pytest.approx(score["zero_velocity_mm"])
    assert all(not alive(pid) for pid in summary["children"].values())
    assert json.loads((out / "summary.json").read_text())["ok"]
    assert (out / "predictions.npz").is_file() and (out / "frames.npz").is_file()
    assert "ready" in (out / "logs" / "serve.log").read_text()


@pytest.mark.slow
def test_sigterm_stops_the_demo_and_its_children(tmp_path):
    command = demo_command(tmp_path / "demo", "--duration", "60", "--predictor", "zero-velocity")
    demo = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        children: list[int] = []
        while len(children) < 2 and time.monotonic() < deadline and demo.poll() is None:
            time.sleep(0.2)
            children = children_of(demo.pid)  # serve, then replay once serve is ready
        assert len(children) == 2, demo.stderr.read().decode() if demo.poll() else children
        time.sleep(1.0)
        demo.send_signal(signal.SIGTERM)
        _, stderr = demo.communicate(timeout=30)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait(10)
    assert demo.returncode == 130, stderr.decode()
    assert "interrupted" in stderr.decode()
    assert all(not alive(pid) for pid in children)


def test_demo_fails_clearly_when_the_service_cannot_start(tmp_path):
    missing = tmp_path / "no-such-model.pt"
    command = demo_command(tmp_path / "demo", "--predictor", "model", "--checkpoint", str(missing))
    result = run_demo(command, RUN_TIMEOUT_S)
    assert result.returncode == 1
    assert "forecaster demo: error: serve exited with code 1" in result.stderr
    assert "try --predictor zero-velocity" in result.stderr
    assert "Traceback" not in result.stderr


def test_demo_rejects_a_bad_duration(tmp_path):
    from forecaster.demo import run as demo

    assert (
        demo.main(["--duration", "0", "--out", str(tmp_path), "--predictor", "zero-velocity"]) == 1
    )
