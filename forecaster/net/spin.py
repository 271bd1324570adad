"""Predictive busy-polling: sleep until just before the next frame is due, then poll
without sleeping until it comes.

A process blocked in ``poll`` is woken by the kernel when a message arrives; on a small
VM that wake-up costs about 0.3 ms per hop, a large part of a 1 ms pipeline budget
(two bare PUB/SUB hops at 25 Hz in a throwaway test: ~0.9 ms with blocking receivers
against ~0.2 ms with polling ones; in the whole pipeline on 2 cores the gain was within
the noise, README). Frames of a stream come at a steady rate, so a receiver knows when the
next one is due.
:class:`SpinPlanner` turns that into a schedule: block until ``lead_s`` before the
earliest due frame, then spin (non-blocking polls) until a message comes or ``late_s``
after it was due, then block again. A budget caps the share of wall-clock time spent
spinning, so many streams with scattered phases (whose spin windows would cover the whole
period) cannot turn the receiver into a busy loop: past the budget it only blocks, as
without spinning.

This is the polling pattern of low-latency network stacks (Linux ``SO_BUSY_POLL``,
DPDK's poll-mode drivers), bounded in time.
"""

from __future__ import annotations

import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from forecaster.errors import ForecasterError

POLL_RESOLUTION_S = 0.001  # zmq_poll waits whole milliseconds
PERIOD_WINDOW = 7  # a stream's period is the median of its last capture intervals
TRANSIT_RELAX_S = 1e-5  # a stream's smallest transit time may grow this much per message
TRANSIT_JUMP_S = 0.05  # a transit this much (or 3 periods) above the smallest: a clock step


@dataclass(frozen=True)
class SpinConfig:
    """When a receiver spins instead of blocking.

    Attributes:
        lead_s: how long before a frame is due the receiver stops blocking (0: never spin).
        late_s: how long after it was due the receiver keeps spinning for it.
        budget: most spinning as a share of wall-clock time, per ``window_s``.
        window_s: the accounting window of ``budget``.
    """

    lead_s: float = 0.0015
    late_s: float = 0.002
    budget: float = 0.1
    window_s: float = 1.0

    def __post_init__(self) -> None:
        if self.lead_s < 0 or self.late_s < 0:
            raise ForecasterError("spin lead_s and late_s must be >= 0")
        if not 0 <= self.budget <= 1 or not self.window_s > 0:
            raise ForecasterError("spin budget must be in [0, 1] and window_s > 0")

    @property
    def enabled(self) -> bool:
        return self.lead_s > 0 and self.budget > 0


@dataclass
class _Cadence:
    t_capture: float  # newest capture time (sender's wall clock)
    period_s: float = 0.0  # median of the recent capture intervals (0: unknown yet)
    intervals: deque = field(default_factory=lambda: deque(maxlen=PERIOD_WINDOW))
    transit_s: float = 0.0  # smallest capture-to-receive time seen (relaxed slowly)
    due: float | None = None  # monotonic time the next message is due (None: unknown)


class ArrivalClock:
    """When the next message of each stream should arrive.

    A stream's next message is due at its capture clock's next tick (the median of its
    recent capture intervals after its newest capture time) plus the smallest transit seen
    (capture to receive), converted to monotonic time. The smallest transit, not the
    newest: one late wake-up must not shift every later window. It relaxes upward slowly,
    so drift between the sender's clock and this one is followed.
    """

    def __init__(self) -> None:
        self._streams: dict[str, _Cadence] = {}

    def observe(self, stream: str, t_capture: float, t_receive: float, now: float) -> None:
        """A message of ``stream`` captured at ``t_capture`` (sender's ``time.time()``)
        was received at ``t_receive`` (``time.time()``); ``now`` is ``time.monotonic()``."""
        transit = t_receive - t_capture
        cadence = self._streams.get(stream)
        if cadence is None or transit - cadence.transit_s >= max(
            TRANSIT_JUMP_S, 3 * cadence.period_s
        ):  # the first message, or a clock stepped: anchor afresh
            cadence = self._streams[stream] = _Cadence(t_capture, transit_s=transit)
        else:
            self._learn_period(cadence, t_capture - cadence.t_capture)
            cadence.t_capture = t_capture
            cadence.transit_s = min(cadence.transit_s + TRANSIT_RELAX_S, transit)
        if cadence.period_s:
            cadence.due = now + (t_capture + cadence.period_s + cadence.transit_s - t_receive)

    @staticmethod
    def _learn_period(cadence: _Cadence, interval: float) -> None:
        """Fold one capture interval into the period: the median of the recent ones, so
        a dropped frame or a pause (one long interval) does not move it, while a stream
        that changes its rate is followed within a few messages."""
        if 0 < interval <= 1.0:
            cadence.intervals.append(interval)
            cadence.period_s = statistics.median(cadence.intervals)

    def next_due(self, after: float) -> float | None:
        """The earliest due time not before ``after`` (earlier ones are overdue: that
        stream may have stopped); None when no message is expected."""
        due = [c.due for c in self._streams.values() if c.due is not None and c.due >= after]
        return min(due) if due else None

    def forget(self, stream: str) -> None:
        self._streams.pop(stream, None)


class SpinPlanner:
    """Decides, before each wait, whether to block (and how long) or spin (and until when).

    Not thread-safe; one per receive loop. Times are ``time.monotonic()`` seconds.
    """

    def __init__(self, config: SpinConfig) -> None:
        self.config = config
        self.spun_s = 0.0  # total spinning, for statistics
        self._window_start = 0.0
        self._window_spun = 0.0

    def plan(self, due: float | None, now: float, longest: float) -> tuple[float, float]:
        """``(block_s, spin_until)``: block for ``block_s`` (at most ``longest``; at least
        1 ms, so a whole-millisecond poll rounding it down wakes up to 1 ms early, into the
        spin window), or, when ``block_s`` is 0, spin until ``spin_until``.

        Args:
            due: when the earliest expected frame is due (None: none expected).
            now: the current time.
            longest: the longest block (the loop's housekeeping period).
        """
        cfg = self.config
        if not cfg.enabled or due is None or now > due + cfg.late_s:
            return longest, now
        ahead = due - cfg.lead_s - now
        if ahead >= POLL_RESOLUTION_S:  # block (the caller rounds down to whole ms)
            return min(longest, ahead), now
        if now - self._window_start >= cfg.window_s:
            self._window_start, self._window_spun = now, 0.0
        left = cfg.budget * cfg.window_s - self._window_spun
        if left <= 0:  # over budget: block through this frame's window, as without spinning
            return min(longest, max(due + cfg.late_s - now, POLL_RESOLUTION_S)), now
        return 0.0, min(due + cfg.late_s, now + left)

    def spent(self, seconds: float) -> None:
        """Account ``seconds`` of spinning against the budget."""
        self._window_spun += seconds
        self.spun_s += seconds

    def wait(
        self,
        poll: Callable[[int], object],
        due: float | None,
        longest: float,
        deadline: float | None = None,
    ) -> bool:
        """Block or spin once, as :meth:`plan` says; whether a message is ready.

        Args:
            poll: the socket's or poller's ``poll(timeout_ms)`` (truthy: ready).
            due: when the earliest expected message is due (None: none expected).
            longest: the longest block.
            deadline: spinning stops here too (monotonic; None: no deadline).
        """
        now = time.monotonic()
        block_s, until = self.plan(due, now, longest)
        if block_s > 0:  # whole ms, rounded down (wake early, then spin), at least one
            return bool(poll(max(1, int(block_s * 1000))))
        until = until if deadline is None else min(until, deadline)
        while not (ready := bool(poll(0))) and time.monotonic() < until:
            pass
        self.spent(time.monotonic() - now)
        return ready


SLEEP_SPIN_S = 0.001  # the last stretch of a precise wait is spun, not slept


def sleep_until(deadline: float, spin_s: float = SLEEP_SPIN_S) -> None:
    """Wait until ``time.monotonic()`` reaches ``deadline``: sleep, then spin the last
    ``spin_s``. ``time.sleep`` alone overshoots by ~0.2-0.3 ms here (timer slack and the
    wake-up), which a replay would add to every frame's latency."""
    rest = deadline - spin_s - time.monotonic()
    if rest > 0:
        time.sleep(rest)
    while time.monotonic() < deadline:
        pass
