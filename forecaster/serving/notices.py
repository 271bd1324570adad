"""Rate-limited notices: the lines ``forecaster serve`` logs when it loses input.

Dropping a silent stream, refusing a stream beyond ``max_streams`` and skipping frames
that arrived while inference was busy are normal under load, but a user must learn of
them without reading ``status``. The service counts each event here (a dict update: the
hot path stays cheap) and the serve loop prints :meth:`Notices.lines` on stderr. Each
reason yields at most one line per ``interval_s``: its first event is reported at the
next flush, later ones are summed into one line when the interval has passed, so a
flood of bad input cannot flood the log. Memory is bounded: at most ``MAX_NAMED``
streams are remembered per reason and line.
"""

from __future__ import annotations

from collections import Counter

NOTICE_INTERVAL_S = 5.0  # at most one line per reason this often
MAX_NAMED = 8  # streams named per line; the rest are counted

# reason -> its line: what was lost, why, and what to do ({frames}: the count of events)
REASONS: dict[str, str] = {
    "silent": "dropped {streams} (no accepted frame for {timeout:g} s; "
    "the next frame starts a stream afresh)",
    "too_many_streams": "rejected {frames} of {streams} beyond max_streams "
    "({max_streams}): too_many_streams",
    "skipped": "skipped {frames} of {streams}: they arrived while inference was busy "
    "(frames sent faster than capture pace, or more than the predictor keeps up with)",
}


class Notices:
    """Counts of lost input per reason and stream, turned into rate-limited log lines.

    Not thread-safe: the serve loop's thread records and flushes.

    Args:
        values: numbers the line templates name (``timeout``, ``max_streams``).
        interval_s: the shortest time between two lines of one reason.
    """

    def __init__(self, values: dict[str, float], interval_s: float = NOTICE_INTERVAL_S) -> None:
        self._values = values
        self._interval_s = interval_s
        self._pending: dict[str, Counter] = {reason: Counter() for reason in REASONS}
        self._last: dict[str, float] = {}  # reason -> monotonic time of its last line

    def note(self, reason: str, stream: str, count: int = 1) -> None:
        """Record ``count`` events of ``reason`` for ``stream``."""
        pending = self._pending[reason]
        if stream in pending or len(pending) < MAX_NAMED:
            pending[stream] += count
        else:  # a flood of new stream ids: count them without remembering each
            pending["..."] += count

    def lines(self, now: float) -> list[str]:
        """The lines due at monotonic time ``now`` (each reason at most once per interval)."""
        out = []
        for reason, pending in self._pending.items():
            if not pending or now - self._last.get(reason, -self._interval_s) < self._interval_s:
                continue
            out.append(self._line(reason, pending))
            pending.clear()
            self._last[reason] = now
        return out

    def _line(self, reason: str, pending: Counter) -> str:
        named = [name for name in pending if name != "..."]
        per_stream = reason != "silent" and len(pending) > 1
        shown = [f"{name!r}" + (f" ({pending[name]})" if per_stream else "") for name in named]
        if "..." in pending:
            shown.append(f"more ({pending['...']})")
        noun = "stream" if len(shown) == 1 and "..." not in pending else "streams"
        streams = f"{noun} {', '.join(shown)}"
        count = sum(pending.values())
        frames = f"{count} frame" + ("" if count == 1 else "s")
        return REASONS[reason].format(frames=frames, streams=streams, **self._values)
