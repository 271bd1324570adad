"""Transport part of ``forecaster bench``: the floor under the pipeline's overhead.

The end-to-end path has two ZeroMQ hops between three processes (replay -> serve ->
subscriber). This measures the same two hops with nothing else: a sender publishes a
small message every 40 ms (on time: ``forecaster.net.spin.sleep_until``), a forwarder
process receives it (blocking, as ``serve`` does) and republishes it with its receive
time, and a receiver process (blocking, as a subscriber does) records its arrival. No
msgpack, no validation, no model: what is left of the end-to-end overhead above this
floor is the pipeline's own Python. Latency is send time to arrival, all on one host.
"""

from __future__ import annotations

import argparse
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zmq

from forecaster.bench.end_to_end import START_TIMEOUT_S, round_ms
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.processes import Child, free_endpoint, start_child
from forecaster.net.spin import sleep_until
from forecaster.percentiles import summarize

PERIOD_S = 0.04
IDLE_S = 2.0  # the receiver gives up this long after the last message (some were lost)
PAYLOAD = b"\0" * 5100  # a prediction's array part (25 x 17 x 3 float32)
_STAMP = struct.Struct("<dd")  # send time, forwarder receive time (time.time())


@dataclass(frozen=True)
class TransportConfig:
    """One transport measurement: ``messages`` at 25 Hz after ``warmup`` unrecorded."""

    messages: int = 250
    warmup: int = 25

    def __post_init__(self) -> None:
        if self.messages < 1 or self.warmup < 0:
            raise ForecasterError("bench: transport messages must be >= 1 and warmup >= 0")


def run_transport(
    config: TransportConfig, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """Measure the two bare hops; returns p50 / p90 / p99 of each hop and of both (ms)."""
    say = progress or (lambda line: print(f"bench: {line}", file=sys.stderr, flush=True))
    total = config.messages + config.warmup
    with tempfile.TemporaryDirectory(prefix="bench-transport-") as tmp:
        folder = Path(tmp)
        first, second = free_endpoint(), free_endpoint()
        out = folder / "arrivals.npy"
        me = "forecaster.bench.transport"
        forward = start_child("forwarder", me, ["forward", first, second], folder / "fwd.log")
        receive = start_child(
            "receiver", me, ["receive", second, str(out), str(total)], folder / "recv.log"
        )
        context = zmq.Context()
        sender = context.socket(zmq.PUB)
        sender.setsockopt(zmq.LINGER, 0)
        try:
            forward.wait_for("ready", START_TIMEOUT_S)
            receive.wait_for("ready", START_TIMEOUT_S)
            sender.connect(first)
            _until_through(sender, out.with_suffix(".probe"), receive)
            say(f"transport: {total} messages at 25 Hz through two bare hops")
            start = time.monotonic()
            for index in range(total):
                sleep_until(start + index * PERIOD_S)
                sender.send_multipart([b"m", _STAMP.pack(time.time(), 0.0), PAYLOAD])
            try:  # the receiver stops at the last message, or after IDLE_S without one
                receive.process.wait(timeout=IDLE_S + 10)
            except subprocess.TimeoutExpired:
                raise ForecasterError("transport bench: the receiver did not finish") from None
        finally:
            sender.close()
            context.term()
            forward.stop()
            receive.stop()
        rows = np.load(out) if out.is_file() else np.empty((0, 3))
    lost = total - len(rows)
    rows = rows[rows[:, 0] >= rows[0, 0] + config.warmup * PERIOD_S - 1e-3] if len(rows) else rows
    if not len(rows):
        raise ForecasterError("transport bench: no message came through the two bare hops")
    sent, forwarded, arrived = rows.T * 1e3
    return {
        "messages": int(len(rows)),
        "lost": int(lost),
        "hop1_p50_ms": round_ms(np.median(forwarded - sent)),
        "hop2_p50_ms": round_ms(np.median(arrived - forwarded)),
        **summarize(arrived - sent, suffix="_ms", with_max=False),
    }


def _until_through(sender: zmq.Socket, probe: Path, receive: Child) -> None:
    """Send probes until the receiver has one: both subscriptions are then up."""
    deadline = time.monotonic() + 10
    while not probe.exists():
        if receive.process.poll() is not None or time.monotonic() > deadline:
            raise ForecasterError(f"transport bench: no probe came through\n{receive.tail()}")
        sender.send_multipart([b"p", _STAMP.pack(0.0, 0.0), b""])
        time.sleep(0.05)
    time.sleep(0.1)  # let the last probes drain


# -- the child processes -------------------------------------------------------------------


def _forward(source: str, target: str) -> int:
    context = zmq.Context()
    inbox, outbox = context.socket(zmq.SUB), context.socket(zmq.PUB)
    inbox.setsockopt(zmq.SUBSCRIBE, b"")
    inbox.bind(source)
    outbox.bind(target)
    print("forwarder: ready", flush=True)
    while True:  # until the bench stops it
        topic, stamp, payload = inbox.recv_multipart()
        t_receive = time.time()
        outbox.send_multipart([topic, _STAMP.pack(_STAMP.unpack(stamp)[0], t_receive), payload])


def _receive(source: str, out: str, count: int) -> int:
    context = zmq.Context()
    inbox = context.socket(zmq.SUB)
    inbox.setsockopt(zmq.SUBSCRIBE, b"")
    inbox.connect(source)
    print("receiver: ready", flush=True)
    rows = []
    while len(rows) < count and inbox.poll(int(IDLE_S * 1000)):
        topic, stamp, _ = inbox.recv_multipart()
        arrival = time.time()
        if topic == b"p":
            Path(out).with_suffix(".probe").touch()
            continue
        rows.append((*_STAMP.unpack(stamp), arrival))
    with open(out, "wb") as handle:
        np.save(handle, np.asarray(rows))
    return 0


def main(argv: list[str] | None = None) -> int:
    """The transport bench's child processes (``forward`` and ``receive``)."""
    parser = argparse.ArgumentParser(prog="forecaster.bench.transport", description=main.__doc__)
    roles = parser.add_subparsers(dest="role", required=True)
    forward = roles.add_parser("forward")
    forward.add_argument("source")
    forward.add_argument("target")
    receive = roles.add_parser("receive")
    receive.add_argument("source")
    receive.add_argument("out")
    receive.add_argument("count", type=int)
    args = parser.parse_args(argv)
    if args.role == "forward":
        return run_guarded("bench forwarder", lambda: _forward(args.source, args.target))
    return run_guarded("bench receiver", lambda: _receive(args.source, args.out, args.count))


if __name__ == "__main__":
    raise SystemExit(main())
