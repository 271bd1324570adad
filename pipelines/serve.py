"""``forecaster serve``: the streaming forecaster process.

Binds three sockets (see ``forecaster/net/endpoints.py``) and runs one loop in one thread:
wait for input (blocking, or busy-polling around each stream's next frame when
``StreamConfig.spin_lead_s`` > 0: ``forecaster/net/spin.py``); read every waiting frame
(``ForecastService.ingest``); run one batched inference for all streams with a new frame
and publish it; publish the frames' echoes and error reports; answer every waiting
control request; drop silent streams; log lost input (dropped streams, skipped frames:
``forecaster/serving/notices.py``) on stderr, at most one line per reason every few
seconds. The logic lives in ``forecaster/serving/service.py``; this file owns sockets.

Only loopback addresses are bound unless CurveZMQ (``--curve-dir``) or ``--insecure`` is
given (``forecaster/net/security.py``). SIGINT and SIGTERM stop the loop: the sockets close,
a final ``stats`` line is printed and the exit code is 0.

``--shard K/N`` serves only the streams of shard K of N (``forecaster/serving/sharding.py``);
``--profile FILE`` writes a cProfile of the loop (``pstats`` format) to FILE at exit,
which ``forecaster bench --profile`` summarises.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import ExitStack, closing, contextmanager
from types import FrameType

import zmq

from forecaster.arguments import add_mirror_average_argument, command_parser
from forecaster.errors import ForecasterError, run_guarded
from forecaster.net.endpoints import (
    Endpoints,
    add_endpoint_arguments,
    add_server_security_arguments,
    endpoints_from,
    server_keys_from,
)
from forecaster.net.keys import ServerKeys
from forecaster.net.security import Authenticator, check_bind
from forecaster.net.server_sockets import ControlServer, FrameInput, PredictionOutput, SocketLimits
from forecaster.net.spin import SpinPlanner
from forecaster.serving.batching import gather_burst
from forecaster.serving.predictors import PREDICTORS, RUNTIMES, make_stream_predictor
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig, load_stream_config, service_endpoints
from forecaster.serving.sharding import Shard

PROG = "forecaster serve"


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster serve``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument(
        "--predictor",
        choices=PREDICTORS,
        default="model",
        help="the shipped AM-GAN model by default",
    )
    parser.add_argument(
        "--checkpoint",
        metavar="NAME_OR_PATH",
        help="model: a shipped name, a .pt checkpoint or an .onnx graph (default: default)",
    )
    parser.add_argument("--runtime", choices=RUNTIMES, default="onnx", help="model runtime")
    add_mirror_average_argument(parser, "for --predictor model, at twice the rows a call: ")
    parser.add_argument("--layout", help=f"skeleton layout (default {StreamConfig().layout})")
    parser.add_argument("--config", metavar="FILE", help="JSON object of StreamConfig fields")
    parser.add_argument(
        "--shard",
        type=Shard.parse,
        default=Shard(),
        metavar="K/N",
        help="serve only streams with crc32(id) %% N == K (default 0/1: all)",
    )
    parser.add_argument(
        "--profile", metavar="FILE", help="write a cProfile of the serve loop to FILE at exit"
    )
    add_endpoint_arguments(parser)
    add_server_security_arguments(parser)
    return parser


def _configure(args: argparse.Namespace) -> StreamConfig:
    config = load_stream_config(args.config) if args.config else StreamConfig()
    ends = endpoints_from(args, service_endpoints(config))
    for role, endpoint in (("frames", ends.frames), ("predictions", ends.predictions)):
        if "," in endpoint:
            raise ForecasterError(
                f"serve binds one {role} endpoint, got {endpoint!r}; run one serve per shard "
                "(--shard K/N) and give the list to the clients"
            )
    return dataclasses.replace(
        config,
        layout=args.layout or config.layout,
        frames_endpoint=ends.frames,
        predictions_endpoint=ends.predictions,
        control_endpoint=ends.control,
    )


@contextmanager
def _stop_on_signals(stopping: list[int]) -> Iterator[None]:
    """Turn SIGINT and SIGTERM into an entry in ``stopping`` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield  # Python sets signal handlers in the main thread only
        return

    def stop(signum: int, frame: FrameType | None) -> None:
        stopping.append(signum)

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _serve(args: argparse.Namespace) -> int:
    from forecaster.data.skeleton import LAYOUTS, check_layout, layout_size

    config = _configure(args)
    keys = server_keys_from(args)
    targets = (config.frames_endpoint, config.predictions_endpoint, config.control_endpoint)
    warning = check_bind(targets, curve=keys is not None, insecure=args.insecure)
    if warning:
        print(f"{PROG}: {warning}", file=sys.stderr, flush=True)
    check_layout(config.layout)
    predictor = make_stream_predictor(
        args.predictor, args.checkpoint, args.runtime, config.layout, args.mirror_average
    )
    sizes = {name: layout_size(name) for name in LAYOUTS}
    service = ForecastService(config, predictor, sizes, args.shard)
    stopping: list[int] = []
    limits = SocketLimits(config.socket_hwm, config.max_transport_bytes)
    context = zmq.Context()
    with ExitStack() as stack:
        stack.callback(context.term)
        stack.enter_context(_stop_on_signals(stopping))
        if keys is not None:  # the ZAP handler must be up before the first bind
            stack.enter_context(closing(Authenticator(context, keys)))
        frames = stack.enter_context(
            closing(FrameInput(context, config.frames_endpoint, limits, keys))
        )
        output = stack.enter_context(
            closing(PredictionOutput(context, config.predictions_endpoint, limits, keys))
        )
        control = stack.enter_context(
            closing(ControlServer(context, config.control_endpoint, limits, keys))
        )
        ends = Endpoints(frames.endpoint, output.endpoint, control.endpoint)
        runtime = predictor.runtime
        if getattr(predictor, "mirror_average", False):  # baselines have no such setting
            runtime += ", mirror-averaged"
        proportions = getattr(predictor, "normalize_proportions", "off")
        if proportions != "off":  # the model's own stage (model.normalize_proportions)
            runtime += f", limbs to the model's proportions ({proportions})"
        _announce(config, predictor.name, runtime, ends, keys)
        with _profiled(args.profile):
            planner = _loop(service, frames, output, control, stopping)
        final = {**_final_stats(service), "spun_s": round(planner.spun_s, 3)}
        print(f"{PROG}: final stats {json.dumps(final)}", flush=True)
    print(f"{PROG}: stopped", flush=True)
    return 0


@contextmanager
def _profiled(path: str | None) -> Iterator[None]:
    """Profile the body with cProfile and dump the stats to ``path`` (nothing if None)."""
    if path is None:
        yield
        return
    import cProfile

    profiler = cProfile.Profile()
    profiler.enable()
    try:
        yield
    finally:
        profiler.disable()
        profiler.dump_stats(path)


def _final_stats(service: ForecastService) -> dict:
    """Totals and latency percentiles at shutdown."""
    stats = service.stats()
    return {
        **{key: service.totals[key] for key in ("frames", "predictions", "skipped")},
        "batches": service.batches,
        "errors": dict(service.errors),
        "control_errors": dict(service.control_errors),
        "latency_ms": stats["latency_ms"],
        "inference_ms": stats["inference_ms"],
    }


def _announce(
    config: StreamConfig, model: str, runtime: str, ends: Endpoints, keys: ServerKeys | None
) -> None:
    security = "plaintext" if keys is None else f"CurveZMQ, client keys from {keys.authorized}"
    print(
        f"{PROG}: predictor {model} ({runtime}), layout {config.layout}, "
        f"{config.buffer_frames} frames at {config.rate_hz:g} Hz -> {config.horizon} frames\n"
        f"  frames       {ends.frames}  (SUB, bound: publishers connect)\n"
        f"  predictions  {ends.predictions}  (PUB, bound: subscribers connect)\n"
        f"  control      {ends.control}  (ROUTER, bound: REQ clients connect)\n"
        f"  security     {security}\n"
        f"{PROG}: ready",
        flush=True,
    )


def _loop(
    service: ForecastService,
    frames: FrameInput,
    output: PredictionOutput,
    control: ControlServer,
    stopping: list[int],
) -> SpinPlanner:
    config = service.config
    poller = zmq.Poller()
    poller.register(frames.socket, zmq.POLLIN)
    poller.register(control.socket, zmq.POLLIN)
    planner = SpinPlanner(config.spin)
    next_expiry = time.monotonic()
    arrivals = service.arrivals  # None unless the loop spins
    while not stopping:
        late = time.monotonic() - config.spin_late_s
        due = arrivals.next_due(late) if arrivals is not None else None
        planner.wait(poller.poll, due, config.poll_interval_s)
        try:
            replies = gather_burst(service, frames.drain)
            try:
                for parts in service.predict(time.monotonic()):
                    output.send(parts)
            finally:  # echoes and error reports go out even if a prediction failed
                for parts in replies:
                    output.send(parts)
            control.serve_waiting(service.control)
            now = time.monotonic()
            if now >= next_expiry:
                service.expire(now)
                for line in service.notices.lines(now):
                    print(f"{PROG}: {line}", file=sys.stderr, flush=True)
                next_expiry = now + config.poll_interval_s
        except zmq.ZMQError:
            raise
        except Exception:  # a bug must not stop a live service; it is logged, loudly
            traceback.print_exc(file=sys.stderr)
    return planner


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster serve``; returns the exit code."""
    args = build_parser().parse_args(argv)
    return run_guarded(PROG, lambda: _serve(args))


if __name__ == "__main__":
    raise SystemExit(main())
