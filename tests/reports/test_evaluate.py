"""``forecaster evaluate``: the protocol follows the predictor, and --help shows defaults."""

import json

import pytest

from forecaster.evaluation.baselines import make_baseline
from forecaster.evaluation.scoring import protocol_for
from forecaster.reports import evaluate


class _XyzModel:
    name = "xyz model"
    representation = "xyz"
    layout = "h36m17"


def test_protocol_fits_the_predictor():
    assert protocol_for(make_baseline("zero-velocity")) == "srnn8"
    assert protocol_for(_XyzModel()) == "dense256"


def test_the_shipped_default_model_is_scored_with_dense256_without_being_told(capsys, data_dir):
    argv = ["--data-dir", str(data_dir), "--predictor", "model", "--checkpoint", "default"]
    assert evaluate.main([*argv, "--actions", "walking", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["protocol"] == "dense256" and result["metric"] == "mpjpe"


def test_help_shows_the_defaults(capsys):
    with pytest.raises(SystemExit):
        evaluate.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: zero-velocity)" in text and "(default: torch)" in text
    assert "(default: 25)" in text and "srnn8 for baselines" in text


def test_mirror_average_is_for_models_only(capsys):
    assert evaluate.main(["--predictor", "zero-velocity", "--mirror-average", "on"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["forecaster evaluate: error: --mirror-average is for --predictor model"]


def test_normalize_proportions_wraps_the_forecast_call_and_needs_dense256(capsys, data_dir):
    argv = ["--data-dir", str(data_dir), "--predictor", "zero-velocity", "--layout", "h36m17"]
    argv += ["--protocol", "dense256", "--actions", "walking", "--bone-scale", "0.1", "--json"]
    results = {}
    for mode in ("off", "model"):
        assert evaluate.main([*argv, "--normalize-proportions", mode]) == 0
        results[mode] = json.loads(capsys.readouterr().out)["average"]["80"]
    assert (
        evaluate.main([*argv[:6], "--protocol", "dense256", "--actions", "walking", "--json"]) == 0
    )
    clean = json.loads(capsys.readouterr().out)["average"]["80"]
    assert results["model"] == pytest.approx(clean, abs=0.05) and results["off"] > clean + 5
    code = evaluate.main(["--data-dir", str(data_dir), "--normalize-proportions", "model"])
    assert code != 0 and "dense256" in capsys.readouterr().err


def test_several_checkpoints_are_scored_as_the_mean_of_their_forecasts(capsys, data_dir):
    argv = ["--data-dir", str(data_dir), "--predictor", "model", "--actions", "walking"]
    scores = []
    for checkpoints in (["default"], ["default", "default"]):
        assert evaluate.main([*argv, "--checkpoint", *checkpoints, "--json"]) == 0
        scores.append(json.loads(capsys.readouterr().out)["average"])
    assert scores[1] == pytest.approx(scores[0], abs=1e-6)  # the mean of one model twice
    code = evaluate.main([*argv, "--checkpoint", "default", "benchmark"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and len(err) == 1 and "different features" in err[0]


def test_action_labels_give_the_model_each_windows_own_action(capsys, data_dir):
    from forecaster.evaluation.scoring import evaluate_predictor, format_table

    class Recorder:  # a zero-velocity forecast that keeps the labels it is given
        name, representation, layout = "recorder", "expmap", "h36m32"

        def __init__(self):
            self.seen: list = []

        def predict(self, observed, horizon, actions=None):
            self.seen.append((len(observed), actions))
            return make_baseline("zero-velocity").predict(observed, horizon)

    for labelled in (False, True):
        recorder = Recorder()
        ev = evaluate_predictor(recorder, "srnn8", data_dir, "S11", ["walking", "eating"],
                                action_labels=labelled)  # fmt: skip
        expected = ["walking", "eating"] if labelled else [None, None]
        assert recorder.seen == [(8, label) for label in expected]
        assert ev.to_json().get("action_labels", False) is labelled
        assert ("action label" in format_table(ev).splitlines()[0]) is labelled
    # the shipped benchmark reads them: its labelled forecast differs from its label-free one
    argv = ["--data-dir", str(data_dir), "--predictor", "model", "--checkpoint", "benchmark",
            "--actions", "walking", "--json"]  # fmt: skip
    averages = []
    for extra in ([], ["--action-labels"]):
        assert evaluate.main([*argv, *extra]) == 0
        averages.append(json.loads(capsys.readouterr().out)["average"]["1000"])
    assert averages[0] != pytest.approx(averages[1], abs=1e-4)
    assert evaluate.main(["--predictor", "zero-velocity", "--action-labels"]) != 0
    assert capsys.readouterr().err.strip().splitlines() == [
        "forecaster evaluate: error: --action-labels is for --predictor model"
    ]


def test_normalize_proportions_sets_a_models_own_stage(capsys, data_dir, monkeypatch):
    from forecaster.model import runtime

    modes = []
    real = runtime.set_normalize_proportions
    monkeypatch.setattr(evaluate, "set_normalize_proportions",
                        lambda p, mode: (modes.append(mode), real(p, mode)))  # fmt: skip
    argv = ["--data-dir", str(data_dir), "--predictor", "model", "--checkpoint", "default"]
    argv += ["--actions", "walking", "--bone-scale", "0.1", "--json"]
    scores = {}
    for mode in ("off", "model"):
        assert evaluate.main([*argv, "--normalize-proportions", mode]) == 0
        scores[mode] = json.loads(capsys.readouterr().out)["average"]["80"]
    assert modes == ["off", "model"] and scores["model"] < scores["off"]
    assert evaluate.main(argv) == 0  # without the flag: as shipped, nothing set
    capsys.readouterr()
    assert modes == ["off", "model"]
