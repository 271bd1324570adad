"""Pipeline commands run as child processes, each in its own process group, always stopped.

The one way the project starts its own processes: ``forecaster demo``, the benchmarks,
the soak and the end-to-end tests start ``serve``, ``replay`` and the rest this way.
Each child gets a new session (so a Ctrl-C at the terminal reaches only the parent,
which then stops the children in order) and writes its output to a log file;
:meth:`Child.stop` signals its whole group, then SIGKILLs whatever is still there after
a grace period, and reaps it. On Linux a child also gets SIGTERM when its parent dies
(``PR_SET_PDEATHSIG``), so even a parent killed by SIGKILL leaves nothing running.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import FrameType

from forecaster.errors import ForecasterError
from forecaster.resources import SOURCE_ROOT

PACKAGE_ROOT = SOURCE_ROOT
LOG_TAIL_CHARS = 1500
PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
DEFAULT_GRACE_S = 20.0


def free_endpoint() -> str:
    """A ``tcp://127.0.0.1`` endpoint on a port free right now, for a child to bind."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"tcp://127.0.0.1:{probe.getsockname()[1]}"


@dataclass
class Child:
    """One started child process, in its own process group, writing to ``log``.

    Not thread-safe: one thread starts, watches and stops it.
    """

    name: str
    process: subprocess.Popen
    log: Path
    grace_s: float = DEFAULT_GRACE_S

    @property
    def pid(self) -> int:
        return self.process.pid

    def output(self) -> str:
        """Everything it has printed so far (stdout and stderr)."""
        try:
            return self.log.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self) -> str:
        """The end of its output, for error messages."""
        text = self.output().strip()
        return text[-LOG_TAIL_CHARS:] if text else "(no output)"

    def wait_for(self, text: str, timeout_s: float) -> None:
        """Wait until it prints ``text``; raise if it exits or takes too long."""
        deadline = time.monotonic() + timeout_s
        while text not in self.output():
            if self.process.poll() is not None:
                raise ForecasterError(
                    f"{self.name} exited with code {self.process.returncode} before it "
                    f"was ready:\n{self.tail()}"
                )
            if time.monotonic() > deadline:
                raise ForecasterError(
                    f"{self.name} not ready after {timeout_s:g} s:\n{self.tail()}"
                )
            time.sleep(0.05)

    def check_running(self) -> None:
        """Raise, naming it and showing its output, if it has exited."""
        if self.process.poll() is not None:
            raise ForecasterError(
                f"{self.name} exited unexpectedly with code {self.process.returncode}:\n"
                f"{self.tail()}"
            )

    def stop(self, sig: int = signal.SIGTERM) -> int:
        """Send ``sig`` to its process group, SIGKILL after the grace period; returns its
        exit code (negative: the signal that ended it)."""
        if self.process.poll() is None:
            _signal_group(self.pid, sig)
            try:
                self.process.wait(self.grace_s)
            except subprocess.TimeoutExpired:
                _signal_group(self.pid, signal.SIGKILL)
                self.process.wait(self.grace_s)
        _signal_group(self.pid, signal.SIGKILL)  # anything it left behind in its group
        return self.process.returncode


def start_child(
    name: str,
    module: str,
    args: Sequence[str],
    log: Path,
    grace_s: float = DEFAULT_GRACE_S,
    dies_with_parent: bool = True,
) -> Child:
    """Run ``python -m module args...`` (this interpreter) from the source root.

    Args:
        name: how messages name it.
        module: the module run with ``-m``.
        args: its arguments.
        log: where its stdout and stderr go.
        grace_s: how long it may take to exit after a signal before SIGKILL (a starved
            machine can take seconds just to tear an interpreter down).
        dies_with_parent: ask Linux to SIGTERM it when this process dies. This runs a
            hook between fork and exec, so start such children before any thread exists
            (before the first ZeroMQ context); pass False from threaded code (tests).
    """
    log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(PACKAGE_ROOT), env.get("PYTHONPATH")]))
    with log.open("w") as sink:
        process = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            cwd=PACKAGE_ROOT,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=sink,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_dies_with(os.getpid()) if dies_with_parent else None,
        )
    return Child(name, process, log, grace_s)


class Children:
    """Starts and stops the child processes of one run. Use it with ``with``; not
    thread-safe (one thread starts and stops them).

    Args:
        log_dir: where each child's ``<name>.log`` goes.
        grace_s: see :func:`start_child`.
    """

    def __init__(self, log_dir: Path, grace_s: float = DEFAULT_GRACE_S) -> None:
        self.log_dir = Path(log_dir)
        self.grace_s = grace_s
        self.children: dict[str, Child] = {}

    def start(self, name: str, module: str, args: Sequence[str]) -> Child:
        """Run ``python -m module args...`` as child ``name`` (see :func:`start_child`)."""
        child = start_child(name, module, args, self.log_dir / f"{name}.log", self.grace_s)
        self.children[name] = child
        return child

    def wait_for(self, child: Child, text: str, timeout_s: float) -> None:
        """Wait until ``child`` prints ``text``; raise if it exits or takes too long."""
        child.wait_for(text, timeout_s)

    def check_running(self) -> None:
        """Raise, naming the child and showing its output, if any child has exited."""
        for child in self.children.values():
            child.check_running()

    def stop(self, child: Child) -> int:
        """SIGTERM its process group, SIGKILL after the grace period; returns its exit code."""
        return child.stop()

    def stop_all(self) -> None:
        """Stop every child, the last started first."""
        for child in reversed(list(self.children.values())):
            child.stop()

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.stop_all()


def _dies_with(parent: int) -> Callable[[], None] | None:
    """A pre-exec hook asking Linux to SIGTERM the child when ``parent`` dies."""
    if not sys.platform.startswith("linux"):
        return None
    prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here, not in the child

    def setup() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before the request took effect
            os.kill(os.getpid(), signal.SIGTERM)

    return setup


def _signal_group(pgid: int, sig: int) -> None:
    """Signal a child's process group (its id is the child's pid); gone is fine."""
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


@contextmanager
def signals_interrupt() -> Iterator[None]:
    """Turn SIGTERM (and SIGINT) into one ``KeyboardInterrupt`` in the main thread, so
    ``finally`` blocks run; later signals are ignored while cleaning up."""
    if sys.platform == "win32" or not _main_thread():
        yield
        return
    fired: list[int] = []

    def interrupt(signum: int, frame: FrameType | None) -> None:
        if not fired:
            fired.append(signum)
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
