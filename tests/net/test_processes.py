"""Child processes are always stopped: their whole group, even when the parent is killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from forecaster.errors import ForecasterError
from forecaster.net.processes import Children

REPO = Path(__file__).resolve().parents[2]


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    return not (stat.is_file() and stat.read_text().rsplit(") ", 1)[-1].startswith("Z"))


def gone_soon(pid: int, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while alive(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def module(folder: Path, name: str, source: str) -> None:
    (folder / f"{name}.py").write_text(textwrap.dedent(source))


def test_a_child_ignoring_sigterm_is_killed_with_its_group(tmp_path, monkeypatch):
    module(tmp_path, "stubborn", """
        import signal, subprocess, sys, time
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        code = "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(60)"
        grandchild = subprocess.Popen([sys.executable, "-c", code])
        print("ready", grandchild.pid, flush=True)
        time.sleep(60)
    """)  # fmt: skip
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    with Children(tmp_path / "logs", grace_s=0.5) as children:
        child = children.start("stubborn", "stubborn", [])
        children.wait_for(child, "ready", 60)
        grandchild = int(child.output().split()[1])
        assert children.stop(child) == -signal.SIGKILL
    assert not alive(child.pid) and gone_soon(grandchild)


def test_a_child_that_dies_early_is_reported_with_its_output(tmp_path, monkeypatch):
    module(tmp_path, "quitter", "print('no model here'); raise SystemExit(3)\n")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    with Children(tmp_path / "logs") as children:
        child = children.start("quitter", "quitter", [])
        with pytest.raises(ForecasterError, match="(?s)quitter exited with code 3.*no model here"):
            children.wait_for(child, "ready", 60)


def test_children_die_with_a_killed_parent(tmp_path):
    module(tmp_path, "sleeper", "import time; time.sleep(60)\n")
    module(tmp_path, "parent", """
        import sys, time
        from pathlib import Path
        from forecaster.net.processes import Children
        child = Children(Path(sys.argv[1])).start("sleeper", "sleeper", [])
        print(child.pid, flush=True)
        time.sleep(60)
    """)  # fmt: skip
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(REPO)]))
    parent = subprocess.Popen(
        [sys.executable, "-m", "parent", str(tmp_path / "logs")],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        child = int(parent.stdout.readline())
        assert alive(child)
        parent.kill()  # no chance to clean up
        parent.wait(10)
        assert gone_soon(child)
    finally:
        parent.kill()
        parent.wait(10)
        parent.stdout.close()
