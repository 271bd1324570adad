"""The soak run in its short CI form (~20 s): a real service, 16 streams at 25 Hz."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from forecaster.bench import soak


def test_synthetic_motion_is_smooth_h36m17() -> None:
    xyz = soak.synthetic_motion(250, 25.0, seed=1)
    assert xyz.shape == (250, 17, 3) and xyz.dtype == np.float32 and np.isfinite(xyz).all()
    assert np.ptp(xyz, axis=0).max() > 50  # it moves (mm)
    looped = np.concatenate([xyz, xyz[:1]])
    assert np.abs(np.diff(looped, axis=0)).max() < 80  # smoothly, also where it loops
    thigh = np.linalg.norm(xyz[:, 1] - xyz[:, 2], axis=-1)  # r_hip -> r_knee: rigid
    np.testing.assert_allclose(thigh, thigh[0], rtol=1e-4)


@pytest.mark.slow
def test_short_soak(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    png = tmp_path / "soak.png"
    argv = ["--streams", "16", "--rate", "25", "--duration", "15", "--window", "5"]
    argv += ["--sample-every", "1", "--warmup", "5", "--png", str(png), "--json"]
    argv += ["--min-rate", "0"]  # throughput is the benchmark's business, not a test's
    argv += ["--predictor", "zero-velocity"]  # the service's loop, without the model's start-up
    code = soak.main(argv)
    report = json.loads(capsys.readouterr().out)
    assert code == 0, report["checks"]
    assert report["ok"] and all(report["checks"].values())
    assert report["errors"] == {"service": 0, "reports": {}, "undecodable": 0}
    assert report["service_exit_code"] == 0 and report["service_final_stats"]["predictions"] > 0
    assert report["steady_predictions_per_s"] > 0
    assert report["rss"]["growth_mb"] <= 20 and len(report["rss"]["samples"]) >= 15
    assert [w["t_start_s"] for w in report["windows"]] == [0, 5, 10]
    for window in report["windows"]:
        assert window["end_to_end_ms"]["p50"] > 0 and window["service_ms"]["p99"] is not None
    assert png.stat().st_size > 10_000


def test_the_soak_holds_the_shipped_model_on_onnxruntime_by_default() -> None:
    config = soak.config_from(soak.build_parser().parse_args([]))
    assert (config.predictor, config.checkpoint, config.runtime) == ("model", "default", "onnx")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--streams", "0"], "argument --streams: must be >= 1, got 0"),
        (["--rate", "-1"], "argument --rate: must be > 0, got -1"),
        (["--predictor", "oracle"], "argument --predictor: invalid choice"),
    ],
)
def test_bad_arguments_are_refused_before_any_work(argv, message, capsys) -> None:
    with pytest.raises(SystemExit) as info:
        soak.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
