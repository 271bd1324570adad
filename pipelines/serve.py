"""``forecaster serve``: the streaming forecaster process.

Binds three sockets (see ``pipelines/endpoints.py``) and runs one loop in one thread:
wait for input; read every waiting frame (``ForecastService.ingest``); answer every
waiting control request; run one batched inference for all streams with a new frame;
drop silent streams. The logic lives in ``forecaster/service.py``; this file owns sockets.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
import traceback
from contextlib import ExitStack, closing
from types import FrameType

import zmq

from forecaster.controls import PREDICTORS, RUNTIMES, make_stream_predictor
from forecaster.errors import ForecasterError, run_guarded
from forecaster.service import ForecastService
from forecaster.streamconfig import StreamConfig, load_stream_config
from pipelines.endpoints import Endpoints, add_endpoint_arguments, endpoints_from

PROG = "forecaster serve"


def _bind(socket: zmq.Socket, endpoint: str, role: str) -> str:
    try:
        socket.bind(endpoint)
    except zmq.ZMQError as error:
        socket.close(linger=0)
        raise ForecasterError(f"cannot bind {role} endpoint {endpoint}: {error}") from None
    return socket.getsockopt_string(zmq.LAST_ENDPOINT)


class FrameInput:
    """The frame input: a bound SUB socket receiving every topic (bad ones get an error
    report too). Not thread-safe: the serve loop alone uses it."""

    def __init__(self, context: zmq.Context, endpoint: str, config: StreamConfig) -> None:
        self.socket = context.socket(zmq.SUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.RCVHWM, config.socket_hwm)
        self.socket.setsockopt(zmq.MAXMSGSIZE, config.max_transport_bytes)
        self.socket.setsockopt(zmq.SUBSCRIBE, b"")
        self.endpoint = _bind(self.socket, endpoint, "frames")

    def drain(self, limit: int) -> list[tuple[list[bytes], float]]:
        """Up to ``limit`` waiting messages, each with its wall-clock receive time."""
        messages = []
        while len(messages) < limit:
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                break
            messages.append((parts, time.time()))
        return messages

    def close(self) -> None:
        """Close the socket."""
        self.socket.close(linger=0)


class PredictionOutput:
    """The output: a bound PUB socket for ``pred.``, ``frame.`` and ``error.`` messages.
    Slow subscribers lose messages beyond the high-water mark, never slow the service.
    Not thread-safe: the serve loop alone uses it."""

    def __init__(self, context: zmq.Context, endpoint: str, config: StreamConfig) -> None:
        self.socket = context.socket(zmq.PUB)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.SNDHWM, config.socket_hwm)
        self.endpoint = _bind(self.socket, endpoint, "predictions")

    def send(self, parts: list[bytes]) -> None:
        """Publish one multipart message (already fully encoded)."""
        if parts:
            self.socket.send_multipart(parts)

    def close(self) -> None:
        """Close the socket."""
        self.socket.close(linger=0)


class ControlServer:
    """The control endpoint: a bound ROUTER socket; REQ clients (or DEALER clients that
    send the empty delimiter frame) connect. Every request is answered.
    Not thread-safe: the serve loop alone uses it."""

    def __init__(self, context: zmq.Context, endpoint: str, config: StreamConfig) -> None:
        self.socket = context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.MAXMSGSIZE, config.max_transport_bytes)
        self.endpoint = _bind(self.socket, endpoint, "control")

    def serve_waiting(self, service: ForecastService) -> None:
        """Answer every waiting request."""
        while True:
            try:
                parts = self.socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            split = 2 if len(parts) >= 2 and parts[1] == b"" else 1
            reply = service.control(parts[split:], time.monotonic())
            self.socket.send_multipart([*parts[:split], reply])

    def close(self) -> None:
        """Close the socket."""
        self.socket.close(linger=0)


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster serve``."""
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n")[0])
    parser.add_argument("--predictor", choices=PREDICTORS, default="zero-velocity")
    parser.add_argument("--checkpoint", metavar="NAME_OR_PATH", help="model checkpoint")
    parser.add_argument("--runtime", choices=RUNTIMES, default="torch", help="model runtime")
    parser.add_argument("--layout", help=f"skeleton layout (default {StreamConfig().layout})")
    parser.add_argument("--config", metavar="FILE", help="JSON object of StreamConfig fields")
    add_endpoint_arguments(parser)
    return parser


def _configure(args: argparse.Namespace) -> StreamConfig:
    config = load_stream_config(args.config) if args.config else StreamConfig()
    ends = endpoints_from(args, config)
    return dataclasses.replace(
        config,
        layout=args.layout or config.layout,
        frames_endpoint=ends.frames,
        predictions_endpoint=ends.predictions,
        control_endpoint=ends.control,
    )


def _serve(args: argparse.Namespace) -> int:
    from forecaster.skeleton import LAYOUTS, check_layout, layout_size

    config = _configure(args)
    check_layout(config.layout)
    predictor = make_stream_predictor(args.predictor, args.checkpoint, args.runtime, config.layout)
    service = ForecastService(config, predictor, {name: layout_size(name) for name in LAYOUTS})
    stopping = []

    def stop(signum: int, frame: FrameType | None) -> None:
        stopping.append(signum)

    signal.signal(signal.SIGTERM, stop)
    context = zmq.Context()
    with ExitStack() as stack:
        stack.callback(context.term)
        frames = stack.enter_context(closing(FrameInput(context, config.frames_endpoint, config)))
        output = stack.enter_context(
            closing(PredictionOutput(context, config.predictions_endpoint, config))
        )
        control = stack.enter_context(
            closing(ControlServer(context, config.control_endpoint, config))
        )
        ends = Endpoints(frames.endpoint, output.endpoint, control.endpoint)
        _announce(config, predictor.name, predictor.runtime, ends)
        _loop(service, frames, output, control, stopping)
    print(f"{PROG}: stopped", flush=True)
    return 0


def _announce(config: StreamConfig, model: str, runtime: str, ends: Endpoints) -> None:
    print(
        f"{PROG}: predictor {model} ({runtime}), layout {config.layout}, "
        f"{config.buffer_frames} frames at {config.rate_hz:g} Hz -> {config.horizon} frames\n"
        f"  frames       {ends.frames}  (SUB, bound: publishers connect)\n"
        f"  predictions  {ends.predictions}  (PUB, bound: subscribers connect)\n"
        f"  control      {ends.control}  (ROUTER, bound: REQ clients connect)\n"
        f"{PROG}: ready",
        flush=True,
    )


def _loop(
    service: ForecastService,
    frames: FrameInput,
    output: PredictionOutput,
    control: ControlServer,
    stopping: list[int],
) -> None:
    config = service.config
    poller = zmq.Poller()
    poller.register(frames.socket, zmq.POLLIN)
    poller.register(control.socket, zmq.POLLIN)
    next_expiry = time.monotonic()
    while not stopping:
        poller.poll(int(config.poll_interval_s * 1000))
        try:
            for parts, t_receive in frames.drain(config.max_drain_messages):
                output.send(service.ingest(parts, t_receive, time.monotonic()))
            control.serve_waiting(service)
            for parts in service.predict(time.monotonic()):
                output.send(parts)
            now = time.monotonic()
            if now >= next_expiry:
                service.expire(now)
                next_expiry = now + config.poll_interval_s
        except zmq.ZMQError:
            raise
        except Exception:  # a bug must not stop a live service; it is logged, loudly
            traceback.print_exc(file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster serve``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _serve(args))


if __name__ == "__main__":
    raise SystemExit(main())
