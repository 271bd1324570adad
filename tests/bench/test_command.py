"""``forecaster bench``: report shapes and files from tiny runs (no timing is asserted)."""

from __future__ import annotations

import cProfile
import json
import os

import numpy as np
import pytest

from forecaster.bench import command as bench
from forecaster.bench.end_to_end import cpu_seconds, rss_mb
from forecaster.bench.profile import KINDS, classify, profile_report
from forecaster.bench.tables import table_lines, targets
from forecaster.data.features import Normalizer, feature_chains, used_chains
from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import save_checkpoint
from forecaster.model.config import RunConfig
from forecaster.model.network import AMGAN
from tests.tiny_model import CONFIG as TINY

E2E_KEYS = {"p50_ms", "p90_ms", "p99_ms", "max_ms", "pred_per_s", "skipped", "rss_mb", "cpu_pct"}


@pytest.fixture
def checkpoint(tmp_path):
    """A tiny untrained xyz h36m17 checkpoint."""
    rng = np.random.RandomState(0)
    frames = rng.normal(0, 100, (2, 40, 51)) + rng.uniform(-300, 300, 51)
    frames[..., :3] = 0.0
    normalizer = Normalizer.fit(list(frames))
    chains = used_chains(feature_chains("xyz", "h36m17"), normalizer.used)
    model = AMGAN(TINY, normalizer.n_used, chains)
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, model, RunConfig(model=TINY), 1, normalizer.to_dict())
    return str(path)


def test_model_bench_writes_json_and_png(tmp_path, checkpoint, capsys):
    out = tmp_path / "out"
    missing = str(tmp_path / "missing.pt")
    args = ["--checkpoint", missing, checkpoint, "--skip", "e2e", "--skip", "transport"]
    args += ["--iterations", "3"]
    args += ["--warmup", "1", "--batches", "1", "2", "--threads", "1", "--out", str(out)]
    args += ["--paced-calls", "3"]
    assert bench.main([*args, "--json"]) == 0
    captured = capsys.readouterr()
    assert f"falling back to {checkpoint}" in captured.err and "missing.pt" in captured.err
    report = json.loads((out / "bench.json").read_text())
    assert json.loads(captured.out) == report
    assert set(report) == {"model", "e2e", "machine"} and report["e2e"] == {}
    assert report["machine"]["cores"] == os.cpu_count() and report["machine"]["cpu"]
    torch_runs = [run for run in report["model"]["runs"] if run["runtime"] == "torch"]
    assert [(run["threads"], run["batch"]) for run in torch_runs] == [(1, 1), (1, 2)]
    for run in torch_runs:
        assert run["iterations"] == 3 and 0 < run["p50_ms"] <= run["p99_ms"]
    paced = report["model"]["paced"]
    assert [(row["runtime"], row["batch"], row["iterations"]) for row in paced][0] == (
        "torch", 1, 3
    )  # fmt: skip
    assert "paced: a call per frame" in captured.err
    assert (out / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_model_bench_times_the_mirror_averaged_call_when_asked(checkpoint, monkeypatch, capsys):
    from forecaster.bench import model_latency
    from forecaster.bench.end_to_end import E2EConfig, _serve_args

    rows: list[int] = []
    load = model_latency.load_runtime

    def counting_rows(*args):
        predictor = load(*args)
        generate = predictor._generate

        def counted(window, *rest):
            rows.append(window.shape[0])
            return generate(window, *rest)

        predictor._generate = counted
        return predictor

    monkeypatch.setattr(model_latency, "load_runtime", counting_rows)
    args = ["--checkpoint", checkpoint, "--skip", "e2e", "--skip", "transport", "--json"]
    args += ["--runtimes", "onnx", "--iterations", "2", "--warmup", "0", "--batches", "3"]
    args += ["--threads", "1", "--paced-calls", "0"]
    for choice, rows_per_window in (("off", 1), ("on", 2)):
        rows.clear()
        assert bench.main([*args, "--mirror-average", choice]) == 0
        assert json.loads(capsys.readouterr().out)["model"]["mirror_average"] == choice
        assert rows and set(rows) == {3 * rows_per_window}  # every call: the mirrored rows too
    # the end-to-end part starts the service with the same setting
    parsed = bench.build_parser().parse_args(["--mirror-average", "on"])
    assert bench._e2e_config(parsed, 1, checkpoint).mirror_average == "on"
    served = _serve_args(E2EConfig(streams=1, mirror_average="on"), {})
    assert served[served.index("--mirror-average") + 1] == "on"
    assert "--mirror-average" not in _serve_args(E2EConfig(streams=1), {})


def test_a_mirror_average_without_a_model_is_refused_before_any_work(capsys):
    from forecaster.bench.model_latency import ModelBenchConfig

    argv = ["--predictor", "zero-velocity", "--mirror-average", "on", "--skip", "model"]
    assert bench.main([*argv, "--skip", "transport"]) == 1
    assert "--mirror-average is for the model" in capsys.readouterr().err
    with pytest.raises(ForecasterError, match="mirror averaging is model, on, off"):
        ModelBenchConfig("default", mirror_average="yes")


def test_transport_settings_are_checked():
    from forecaster.bench.transport import TransportConfig

    with pytest.raises(ForecasterError, match="transport messages"):
        TransportConfig(messages=0)


def test_missing_models_are_named(tmp_path, capsys):
    missing = str(tmp_path / "nope.pt")
    assert bench.main(["--checkpoint", missing, "--skip", "e2e"]) == 1
    assert "no model to bench" in capsys.readouterr().err
    with pytest.raises(ForecasterError, match="nope.pt"):
        bench.resolve_checkpoint([missing])


@pytest.mark.slow
def test_e2e_bench_one_stream(tmp_path, capsys):
    out = tmp_path / "out"
    args = ["--skip", "model", "--predictor", "zero-velocity", "--streams", "1"]
    args += ["--transport-messages", "10"]
    assert bench.main([*args, "--duration", "3", "--out", str(out)]) == 0
    report = json.loads((out / "bench.json").read_text())
    assert report["model"] is None and set(report["e2e"]) == {"1"}
    floor = report["transport"]  # the two bare hops, every message through
    assert floor["messages"] == 10 and 0 < floor["p50_ms"] <= floor["p99_ms"]
    assert 0 < floor["hop1_p50_ms"] and 0 < floor["hop2_p50_ms"]
    row = report["e2e"]["1"]
    assert E2E_KEYS <= set(row)
    assert row["predictions"] > 0 and row["pred_per_s"] > 0 and row["rss_mb"] > 0
    assert row["service_exit_code"] == 0 and row["errors"] == {}
    served = (row["model"], row["runtime"], row["mirror_average"])
    assert served == ("zero-velocity", "numpy", False)
    assert row["inference_p50_ms"] is not None and row["overhead_p50_ms"] is not None
    legs = row["to_service_p50_ms"] + row["service_p50_ms"] + row["to_subscriber_p50_ms"]
    assert 0 < row["to_service_p50_ms"] and 0 < row["to_subscriber_p50_ms"]
    assert legs == pytest.approx(row["p50_ms"], rel=0.5)  # medians of parts ~ the whole's
    assert (out / "bench.png").stat().st_size > 0
    printed = capsys.readouterr().out
    assert "end to end" in printed and "transport floor" in printed
    assert "served: zero-velocity (numpy)" in printed


def test_soak_is_delegated(monkeypatch):
    from forecaster.bench import soak

    calls = []
    monkeypatch.setattr(soak, "main", lambda argv: calls.append(argv) or 0)
    assert bench.main(["--soak", "--streams", "2"]) == 0
    assert calls == [["--streams", "2"]]


def test_process_probes_read_proc():
    assert cpu_seconds(os.getpid()) > 0 and rss_mb(os.getpid()) > 10
    with pytest.raises(ForecasterError, match="gone"):
        rss_mb(2**22 + 12345)


def test_profile_groups_own_time(tmp_path):
    import zmq

    profiler = cProfile.Profile()
    profiler.enable()
    with zmq.Context() as context, context.socket(zmq.PULL) as pull:
        poller = zmq.Poller()
        poller.register(pull, zmq.POLLIN)
        poller.poll(20)
        sum(np.arange(1000.0))
    profiler.disable()
    path = tmp_path / "p.prof"
    profiler.dump_stats(path)
    import pstats

    seconds = classify(pstats.Stats(str(path)).stats)
    assert set(seconds) == set(KINDS) and seconds["waiting"] > 0.01
    text = profile_report(path, "unit")
    assert "waiting" in text and "top 25 functions by own time" in text


def test_targets_are_reported_not_asserted():
    row = {"p50_ms": 2.0, "p99_ms": 5.0, "overhead_p50_ms": 0.5, "skipped": 0, "rss_mb": 100.0}
    report = {
        "model": {"runs": [{"runtime": "onnx", "threads": 1, "batch": 1, "p50_ms": 1.0}]},
        "e2e": {"1": row},
        "machine": {"cores": 2, "cpu": "x", "load_avg_1m": 0.1},
    }
    met = dict(targets(report))
    assert met["onnxruntime 1 thread batch 1 p50 <= 3 ms"] is True
    assert met["1 stream p99 <= 10 ms"] is True
    assert met["32 streams RSS <= 500 MB"] is None
    report["model"] = None
    assert "targets" in "\n".join(table_lines(report))
    assert "served:" not in "\n".join(table_lines(report))  # a row without the service's word
    row.update(model="default", runtime="onnx", mirror_average=True)
    assert "served: default (onnx, mirror-averaged)" in "\n".join(table_lines(report))


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--streams", "0"], "argument --streams: must be >= 1, got 0"),
        (["--batches", "8", "-1"], "argument --batches: must be >= 1, got -1"),
        (["--duration", "0"], "argument --duration: must be > 0, got 0"),
        (["--iterations", "many"], "argument --iterations: expected int, got 'many'"),
    ],
)
def test_bad_numbers_are_refused_while_parsing(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        bench.main(argv)
    assert info.value.code == 2 and message in capsys.readouterr().err


def test_missing_input_files_are_refused_before_any_work(tmp_path, capsys):
    assert bench.main(["--motion", str(tmp_path / "nope.npz")]) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [f"forecaster bench: error: --motion file not found: {tmp_path / 'nope.npz'}"]
