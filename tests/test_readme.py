"""The README's integration snippets run as written, against a real service.

The three ``python`` blocks of README.md's "Integrate" section (publisher, subscriber,
control) are extracted verbatim and run as separate processes from the repository root,
on the default loopback endpoints, against ``forecaster serve`` with the shipped model.
"""

from __future__ import annotations

import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.pipeline_harness import REPO, running_service

README = REPO / "README.md"
DEFAULT_PORTS = (5570, 5571, 5572)


def snippets() -> dict[str, str]:
    """The Integrate section's python blocks, named by the client they build."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Integrate", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    named = {}
    for block in blocks:
        for name in ("FramePublisher", "PredictionSubscriber", "ControlClient"):
            if f"with {name}(" in block:
                named[name] = block
    return named


def _ports_free() -> bool:
    for port in DEFAULT_PORTS:
        with socket.socket() as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def test_the_readme_has_the_three_integration_snippets():
    assert set(snippets()) == {"FramePublisher", "PredictionSubscriber", "ControlClient"}


@pytest.mark.slow
def test_the_readme_snippets_stream_forecast_and_steer(tmp_path: Path, data_dir: Path):
    if not _ports_free():
        pytest.skip("the default ports 5570-5572 are taken on this machine")
    code = snippets()
    endpoints = {
        "frames": "tcp://127.0.0.1:5570",
        "predictions": "tcp://127.0.0.1:5571",
        "control": "tcp://127.0.0.1:5572",
    }

    def run(name: str) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-c", code[name]],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    with running_service(tmp_path, endpoints, {}, predictor="model"):
        subscriber = run("PredictionSubscriber")
        publisher = run("FramePublisher")
        try:
            out, err = subscriber.communicate(timeout=120)
            assert subscriber.returncode == 0, err
            control = subprocess.run(
                [sys.executable, "-c", code["ControlClient"]],
                cwd=REPO,
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert control.returncode == 0, control.stderr
            _, publisher_err = publisher.communicate(timeout=120)
            assert publisher.returncode == 0, publisher_err
        finally:
            for process in (subscriber, publisher):
                if process.poll() is None:
                    process.kill()
                    process.wait(10)
    lines = out.splitlines()
    assert len(lines) == 50  # every forecast the snippet asked for arrived
    assert all(line.startswith("cam0 ") and "(25, 17, 3)" in line for line in lines)
