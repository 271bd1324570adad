"""The viewer's feed: one thread receiving the service's output into a :class:`StreamTable`.

It subscribes to predictions, echoed input frames and error reports of every stream
(``PredictionSubscriber``, which connects, so it carries on by itself when the service
restarts: ZeroMQ reconnects). The subscriber's socket is created, used and closed in the
feed's thread alone, as ZeroMQ requires.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

from forecaster.errors import ForecasterError
from forecaster.net.client import PredictionSubscriber
from forecaster.net.keys import ClientKeys
from forecaster.net.wire import ERROR, FRAME, PRED
from forecaster.viewer.state import StreamTable

POLL_S = 0.1  # longest wait for a message before the thread checks whether to stop


class Feed:
    """Runs a subscriber thread that fills ``table``; ``start()`` it, ``close()`` it.

    Thread-safe: ``start``, ``close`` and the counters may be used from any one thread.

    Args:
        table: where the messages go.
        endpoints: the service's prediction endpoints (several for a sharded service).
        curve: CurveZMQ client keys, for a service run with ``--curve-dir``.
    """

    def __init__(
        self, table: StreamTable, endpoints: Sequence[str], curve: ClientKeys | None = None
    ) -> None:
        self.table = table
        self.endpoints = list(endpoints)
        self._curve = curve
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viewer-feed", daemon=True)
        self.rejected = 0  # messages that failed to decode
        self.failure: str | None = None  # why the thread stopped early, if it did

    def start(self) -> None:
        """Start the thread; returns once its socket is connected.

        Raises:
            ForecasterError: the subscriber could not be made (e.g. a malformed endpoint).
        """
        self._thread.start()
        self._ready.wait()
        if self.failure is not None:
            raise ForecasterError(self.failure)

    def _run(self) -> None:
        try:
            subscriber = PredictionSubscriber(
                self.endpoints, kinds=(PRED, FRAME, ERROR), curve=self._curve
            )
        except Exception as error:  # shown to the caller of start()
            self.failure = f"cannot subscribe to {', '.join(self.endpoints)}: {error}"
            self._ready.set()
            return
        self._ready.set()
        with subscriber:
            while not self._stop.is_set():
                message = subscriber.receive(POLL_S)
                if message is not None:
                    self.table.observe(message, time.time(), time.monotonic())
                self.rejected = subscriber.rejected

    def close(self) -> None:
        """Stop the thread and close its socket."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
