"""``forecaster bench``: how fast the model and the whole streaming pipeline are.

Three parts, each optional (``--skip model`` / ``--skip transport`` / ``--skip e2e``):

* model only (``forecaster/bench/model_latency.py``): the bare predictor call of the checkpoint
  (``--checkpoint``, default the shipped ``default``; further names or paths are tried in
  order when one is missing) on torch eager and onnxruntime, per batch size and thread
  count: p50 / p90 / p99 over ``--iterations`` timed calls after ``--warmup`` calls;
* end to end (``forecaster/bench/end_to_end.py``): replay -> serve -> subscriber, one process
  each, over TCP loopback, for each ``--streams`` count of 25 Hz streams during
  ``--duration`` seconds: capture-to-arrival latency percentiles, predictions per second,
  skipped frames, the service's CPU and peak RSS, its per-batch inference time and the
  pipeline overhead over it (e2e p50 minus inference p50);
* transport floor (``forecaster/bench/transport.py``): the same two ZeroMQ hops with
  nothing else in three processes, the part of the overhead no Python change removes.

It prints a table (or ``--json``), and with ``--out DIR`` writes ``bench.json`` and
``bench.png`` (latency histograms). ``--profile`` adds one profiled run of the service at
the largest stream count and reports what bounds its time (``forecaster/bench/profile.py``).
``forecaster bench --soak ...`` runs the long soak test instead (``forecaster/bench/soak.py``).

Figures depend on the machine and on what else runs on it: ``machine`` in the JSON
records the cores, the CPU and the load average when the bench started.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

from forecaster.arguments import add_mirror_average_argument, at_least, command_parser, more_than
from forecaster.bench.end_to_end import E2EConfig, E2EResult, run_e2e
from forecaster.bench.model_latency import ModelBenchConfig, run_model_bench
from forecaster.bench.transport import TransportConfig, run_transport
from forecaster.errors import ForecasterError, run_guarded
from forecaster.serving.predictors import PREDICTORS, RUNTIMES

PROG = "forecaster bench"
PARTS = ("model", "transport", "e2e")
PROFILE_MAX_S = 10.0  # the profiled run is capped: cProfile slows the loop anyway


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface of ``forecaster bench``."""
    parser = command_parser(PROG, __doc__.split("\n")[0])
    parser.add_argument(
        "--checkpoint",
        nargs="+",
        default=["default"],
        metavar="NAME_OR_PATH",
        help="model to bench; later ones are fallbacks when one is missing (default: default)",
    )
    parser.add_argument("--skip", action="append", choices=PARTS, default=[], help="skip a part")
    add_mirror_average_argument(parser, "model only and e2e (the service's --mirror-average): ")
    model = parser.add_argument_group("model only")
    model.add_argument(
        "--runtimes",
        nargs="+",
        choices=RUNTIMES,
        default=["torch", "onnx"],
        help="runtimes to time the bare model call on",
    )
    model.add_argument(
        "--batches",
        nargs="+",
        type=at_least(1),
        default=[1, 8, 32],
        metavar="B",
        help="batch sizes (streams forecast in one call)",
    )
    model.add_argument(
        "--threads",
        nargs="+",
        type=at_least(1),
        default=[1, 2],
        metavar="N",
        help="intra-op thread counts",
    )
    model.add_argument(
        "--iterations", type=at_least(1), default=200, help="timed calls per setting"
    )
    model.add_argument("--warmup", type=at_least(0), default=20, help="untimed calls first")
    model.add_argument(
        "--paced-calls",
        type=at_least(0),
        default=50,
        metavar="N",
        help="calls one frame period (40 ms) apart, per runtime (0 = none)",
    )
    parser.add_argument(
        "--transport-messages",
        type=at_least(1),
        default=TransportConfig.messages,
        metavar="N",
        help="messages through the bare two-hop transport floor (25 Hz)",
    )
    e2e = parser.add_argument_group("end to end")
    e2e.add_argument(
        "--streams",
        nargs="+",
        type=at_least(1),
        default=[1, 8, 32],
        metavar="N",
        help="stream counts, one end-to-end run each",
    )
    e2e.add_argument(
        "--duration", type=more_than(0), default=20.0, metavar="S", help="per stream count"
    )
    e2e.add_argument("--predictor", choices=PREDICTORS, default="model", help="service predictor")
    e2e.add_argument("--runtime", choices=RUNTIMES, default="onnx", help="service runtime")
    e2e.add_argument("--motion", nargs="+", default=[], metavar="FILE", help="replayed files")
    e2e.add_argument("--profile", action="store_true", help="profile the service once")
    e2e.add_argument(
        "--serve-config",
        metavar="FILE",
        help="JSON StreamConfig fields for the service (forecaster serve --config), e.g. "
        '{"spin_lead_s": 0.0015} to bench it busy-polling',
    )
    e2e.add_argument(
        "--subscriber-spin",
        action="store_true",
        help="the subscriber busy-polls for each next prediction instead of blocking",
    )
    parser.add_argument("--out", metavar="DIR", help="write bench.json and bench.png here")
    parser.add_argument("--json", action="store_true", help="print JSON (the table to stderr)")
    return parser


def resolve_checkpoint(candidates: list[str]) -> str:
    """The first of ``candidates`` (shipped names or paths) that exists, checked.

    Raises:
        ForecasterError: none exists; the message names each and why.
    """
    from forecaster.model.shipped import resolve

    reasons = []
    for candidate in candidates:
        try:
            resolve(candidate, ".pt")
        except ForecasterError as error:
            reasons.append(str(error))
            continue
        if reasons:
            _say(f"{'; '.join(reasons)}; falling back to {candidate}")
        return candidate
    raise ForecasterError(
        f"no model to bench: {'; '.join(reasons)} (give --checkpoint PATH, or --skip model "
        "with a baseline --predictor)"
    )


def _say(line: str) -> None:
    print(f"{PROG}: {line}", file=sys.stderr, flush=True)


def machine() -> dict[str, Any]:
    """Where the figures were taken."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cores": os.cpu_count(),
        "cpu": cpu,
        "load_avg_1m": round(os.getloadavg()[0], 2),
        "python": platform.python_version(),
    }


def check_inputs(args: argparse.Namespace) -> None:
    """Refuse missing input files before any work (numbers are checked while parsing).

    Raises:
        ForecasterError: naming the first file that cannot be used.
    """
    for path in args.motion:
        if not Path(path).is_file():
            raise ForecasterError(f"--motion file not found: {path}")
    if args.serve_config:
        from forecaster.serving.settings import load_stream_config

        load_stream_config(args.serve_config)
    if args.mirror_average != "model" and args.predictor != "model" and "e2e" not in args.skip:
        raise ForecasterError(
            f"--mirror-average is for the model; the e2e part serves --predictor {args.predictor}"
        )


def _bench(args: argparse.Namespace) -> int:
    check_inputs(args)
    report: dict[str, Any] = {"model": None, "e2e": {}, "machine": machine()}
    checkpoint = None
    if "model" not in args.skip or args.predictor == "model":
        checkpoint = resolve_checkpoint(args.checkpoint)
    timings: list = []
    if "model" not in args.skip:
        config = ModelBenchConfig(
            checkpoint,
            tuple(args.runtimes),
            tuple(args.batches),
            tuple(args.threads),
            args.iterations,
            args.warmup,
            paced_calls=args.paced_calls,
            mirror_average=args.mirror_average,
        )
        model = run_model_bench(config, _say)
        timings = model.pop("timings")
        report["model"] = model
    if "transport" not in args.skip:
        report["transport"] = run_transport(TransportConfig(args.transport_messages), _say)
    results: dict[str, E2EResult] = {}
    if "e2e" not in args.skip:
        for streams in args.streams:
            _say(f"e2e: {streams} streams for {args.duration:g} s ...")
            results[str(streams)] = run_e2e(_e2e_config(args, streams, checkpoint), _say)
            report["e2e"][str(streams)] = results[str(streams)].summary
    profile = _profile(args, checkpoint) if args.profile and "e2e" not in args.skip else None
    _write(args, report, timings, results, profile)
    return 0


def _e2e_config(args: argparse.Namespace, streams: int, checkpoint: str | None) -> E2EConfig:
    return E2EConfig(
        streams=streams,
        duration_s=args.duration,
        predictor=args.predictor,
        checkpoint=checkpoint if args.predictor == "model" else None,
        runtime=args.runtime,
        motion=tuple(args.motion),
        serve_config=args.serve_config,
        subscriber_spin=args.subscriber_spin,
        mirror_average=args.mirror_average,
    )


def _profile(args: argparse.Namespace, checkpoint: str | None) -> str:
    from dataclasses import replace

    from forecaster.bench.profile import profile_report

    streams = max(args.streams)
    duration = min(args.duration, PROFILE_MAX_S)
    _say(f"profiling the service: {streams} streams for {duration:g} s ...")
    with tempfile.TemporaryDirectory(prefix="bench-profile-") as folder:
        path = str(Path(folder) / "serve.prof")
        config = replace(_e2e_config(args, streams, checkpoint), duration_s=duration, profile=path)
        result = run_e2e(config, _say)
        s = result.summary
        title = (
            f"{streams} streams, {s['model']} ({s['runtime']}), {s['frames']} frames and "
            f"{s['predictions']} predictions in {s['duration_s']:g} s measured"
        )
        return profile_report(path, title)


def _write(
    args: argparse.Namespace,
    report: dict[str, Any],
    timings: list,
    results: dict[str, E2EResult],
    profile: str | None,
) -> None:
    from forecaster.bench.tables import table_lines, write_histograms

    table = "\n".join(table_lines(report))
    if args.json:
        print(json.dumps(report, indent=1))
        print(table, file=sys.stderr, flush=True)
    else:
        print(table, flush=True)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench.json").write_text(json.dumps(report, indent=1) + "\n")
        write_histograms(out / "bench.png", timings, results)
        written = ["bench.json", "bench.png"]
        if profile is not None:
            (out / "profile.txt").write_text(profile)
            written.append("profile.txt")
        _say(f"wrote {', '.join(str(out / name) for name in written)}")
    elif profile is not None:
        print(profile, file=sys.stderr if args.json else sys.stdout, flush=True)


def _soak(argv: list[str]) -> int:
    try:
        from forecaster.bench import soak
    except ImportError:
        raise ForecasterError("soak not available (forecaster/bench/soak.py is missing)") from None
    if not callable(getattr(soak, "main", None)):
        raise ForecasterError("soak not available (forecaster.bench.soak has no main)")
    return int(soak.main(argv))


def main(argv: list[str] | None = None) -> int:
    """Run ``forecaster bench``; returns the exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    if "--soak" in args_list:
        args_list.remove("--soak")
        return run_guarded(f"{PROG} --soak", lambda: _soak(args_list))
    args = build_parser().parse_args(args_list)
    return run_guarded(PROG, lambda: _bench(args))


if __name__ == "__main__":
    raise SystemExit(main())
