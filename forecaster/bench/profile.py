"""What bounds the service's time: a cProfile of the serve loop, grouped by kind of work.

``forecaster serve --profile FILE`` dumps cProfile statistics of its loop;
:func:`profile_report` turns them into text for ``forecaster bench --profile``: the loop's
time split into

* ``waiting``: blocked in ``zmq.Poller.poll`` for input (idle, not work);
* ``model``: the network's arithmetic (onnxruntime's ``run``, torch operators,
  ``forecaster/model/network.py``);
* ``model I/O``: the numpy around it (normalising, canonical frames, control inputs:
  ``runtime.py``, ``stream_model.py``, ``canonical.py``, ``control.py``, ``controls.py``,
  ``features.py``, and the baselines of ``predictors.py``);
* ``messaging``: ZeroMQ send / receive;
* ``wire``: encoding and decoding messages (``forecaster/net/wire.py``, msgpack);
* ``service``: the Python of the service itself (``service.py``, ``stream.py``,
  ``commands.py``, ``pipelines/serve.py``), numpy resampling included;

then the top functions by own time and by cumulative time. Library helpers (numpy's
Python functions, builtins) count towards the kind of whatever called them. cProfile
makes Python calls several times slower, so the shares matter, not the absolute times.
"""

from __future__ import annotations

import io
import pstats
from collections import defaultdict
from pathlib import Path

KINDS = ("waiting", "model", "model I/O", "messaging", "wire", "service", "other")
_OWN = (  # (substring of "file:function", kind), first match wins
    ("zmq/sugar/poll.py:poll", "waiting"),
    ("zmq_poll", "waiting"),
    ("onnxruntime", "model"),
    ("torch", "model"),
    ("forecaster/model/network.py", "model"),
    ("forecaster/model/runtime.py", "model I/O"),
    ("forecaster/serving/model_predictor.py", "model I/O"),
    ("forecaster/data/canonical_frame.py", "model I/O"),
    ("forecaster/control/forecast.py", "model I/O"),
    ("forecaster/control/stream_controls.py", "model I/O"),
    ("forecaster/data/features.py", "model I/O"),
    ("forecaster/evaluation/baselines.py", "model I/O"),
    ("zmq", "messaging"),
    ("forecaster/net/wire.py", "wire"),
    ("msgpack", "wire"),
    ("forecaster/", "service"),
    ("pipelines/", "service"),
)
TOP = 25

Key = tuple[str, int, str]


def _own_kind(key: Key) -> str | None:
    name = f"{key[0]}:{key[2]}"
    return next((kind for pattern, kind in _OWN if pattern in name), None)


def classify(stats: dict) -> dict[str, float]:
    """Own time (s) per kind; a function of no kind of its own takes its callers' kinds.

    Args:
        stats: ``pstats.Stats(...).stats``: key -> (cc, nc, tt, ct, callers).
    """
    memo: dict[Key, dict[str, float]] = {}

    def shares(key: Key, visiting: frozenset) -> dict[str, float]:
        """Kind -> fraction of ``key``'s own time."""
        if key in memo:
            return memo[key]
        kind = _own_kind(key)
        if kind is not None or key not in stats or key in visiting:
            return {kind or "other": 1.0}
        callers = stats[key][4]
        weights = {caller: value[2] for caller, value in callers.items()}  # own time via each
        total = sum(weights.values())
        if not callers or total <= 0:
            weights = {caller: 1.0 for caller in callers}
            total = float(len(callers))
        result: dict[str, float] = defaultdict(float)
        for caller, weight in weights.items():
            for inner, fraction in shares(caller, visiting | {key}).items():
                result[inner] += fraction * weight / total
        memo[key] = dict(result) or {"other": 1.0}
        return memo[key]

    seconds: dict[str, float] = {kind: 0.0 for kind in KINDS}
    for key, (_, _, own, _, _) in stats.items():
        for kind, fraction in shares(key, frozenset()).items():
            seconds[kind] += own * fraction
    return seconds


def profile_report(path: str | Path, title: str = "") -> str:
    """The text report of a cProfile dump (see the module docstring)."""
    loaded = pstats.Stats(str(path))
    seconds = classify(loaded.stats)  # type: ignore[attr-defined]
    total = sum(seconds.values())
    busy = total - seconds["waiting"]
    lines = [f"serve loop profile{': ' + title if title else ''}", ""]
    lines.append(f"{'kind':<10} {'seconds':>9} {'% of loop':>10} {'% of busy':>10}")
    for kind in KINDS:
        share_busy = "" if kind == "waiting" else f"{100 * seconds[kind] / max(busy, 1e-12):9.1f}%"
        lines.append(
            f"{kind:<10} {seconds[kind]:9.3f} {100 * seconds[kind] / max(total, 1e-12):9.1f}% "
            f"{share_busy:>10}"
        )
    for order, label in (("tottime", "own"), ("cumulative", "cumulative")):
        buffer = io.StringIO()
        stats = pstats.Stats(str(path), stream=buffer)
        stats.strip_dirs().sort_stats(order).print_stats(TOP)
        text = buffer.getvalue()
        body = text[max(text.find("   ncalls"), 0) :]  # from the column header: no banner
        lines += ["", f"top {TOP} functions by {label} time", body.rstrip()]
    return "\n".join(lines) + "\n"
