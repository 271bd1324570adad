"""Batching across streams: frames captured together share one inference.

The serve loop reads frames in bursts: a burst of streams on one clock sends its frames
within a fraction of a millisecond, and predicting after the first would queue the
others behind it. :func:`gather_burst` keeps ingesting while ready streams still lack
this tick's frame (``StreamConfig.batch_gap_s``, ``batch_max_wait_s``).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from forecaster.serving.service import ForecastService

GATHER_NAP_S = 0.0001  # the burst gatherer's polling period


def gather_burst(
    service: ForecastService, drain: Callable[[int], list[tuple[list[bytes], float]]]
) -> list[list[bytes]]:
    """Ingest every waiting frame, ``drain(limit)`` giving ``[(parts, t_receive)]``.

    While ready streams still lack this tick's frame, keep ingesting what arrives within
    ``batch_gap_s`` (up to ``batch_max_wait_s``), so one batched inference answers the
    whole burst.

    Returns:
        The echoes and error reports to publish (after the predictions: they are not on
        the latency path).
    """
    config = service.config
    start = time.monotonic()
    quiet_since = start
    replies = []
    while True:
        messages = drain(config.max_drain_messages)
        for parts, t_receive in messages:
            replies.append(service.ingest(parts, t_receive, time.monotonic()))
        now = time.monotonic()
        if messages:
            quiet_since = now
        if (
            now - start >= config.batch_max_wait_s
            or now - quiet_since >= config.batch_gap_s
            or not service.waiting_for_frames()
        ):
            return replies
        time.sleep(GATHER_NAP_S)  # zmq_poll counts whole milliseconds: too coarse here
