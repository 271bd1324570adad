"""The console script's dispatch and its error paths: one line, no traceback, non-zero."""

import json

import pytest

from forecaster import cli
from forecaster.reports import evaluate


def test_help_lists_commands(capsys):
    assert cli.main(["--help"]) == 0
    assert "evaluate" in capsys.readouterr().out


def test_unknown_command_is_one_line(capsys):
    assert cli.main(["fly"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown command 'fly'" in err


def test_subcommand_help_is_useful(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["evaluate", "--help"])
    assert info.value.code == 0
    assert "--protocol" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--data-dir", "/nonexistent"], "does not exist"),
        (["--actions", "flying"], "unknown action 'flying'"),
        (["--predictor", "model"], "needs --checkpoint"),
        (["--protocol", "dense256", "--save-predictions", "x.npz"], "for the srnn8"),
        (["--observed", "80"], "observed frames"),
        (["--metric", "mpjpe"], "does not go with srnn8"),
    ],
)
def test_evaluate_errors_are_one_line(argv, message, capsys, data_dir):
    assert evaluate.main(["--data-dir", str(data_dir), *argv]) == 1
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_evaluate_json_and_saved_predictions(tmp_path, capsys, data_dir):
    out = tmp_path / "pred.npz"
    argv = ["--data-dir", str(data_dir), "--actions", "walking", "eating", "--json",
            "--save-predictions", str(out)]  # fmt: skip
    assert cli.main(["evaluate", *argv]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["protocol"] == "srnn8" and result["metric"] == "euler"
    assert set(result["results"]) == {"walking", "eating"}
    assert list(result["average"]) == ["80", "160", "320", "400", "560", "1000"]
    import numpy as np

    saved = np.load(out)
    assert saved["walking"].shape == (8, 25, 99) and saved["walking"].dtype == np.float64
    assert list(saved["walking__subaction"]) == [1, 2] * 4


def test_evaluate_table_shows_average(capsys, data_dir):
    argv = ["--data-dir", str(data_dir), "--protocol", "dense256", "--actions", "walking"]
    assert evaluate.main(argv) == 0
    out = capsys.readouterr().out
    assert "average" in out and "mpjpe" in out
    argv += ["--predictor", "constant-velocity", "--metric", "bone-length"]
    assert evaluate.main(argv) == 0
    out = capsys.readouterr().out
    assert "bone-length (mm)" in out
    average = out.splitlines()[-1].split()
    assert average[0] == "average" and len(average[1].split(".")[1]) == 2  # two decimals
