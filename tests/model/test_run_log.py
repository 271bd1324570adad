"""The run directory's record: one CSV row per step, a readable validation line, curves."""

import csv

from forecaster.model.config import RunConfig
from forecaster.model.run_log import RunLog, curves_figure, format_validation
from tests.tiny_model import CONFIG

METRICS = {
    "val_gt": 0.2879, "val_err_mean": 70.64, "val_err_80": 18.87, "val_err_160": 33.59,
    "val_err_1000": 102.1, "val_err_mean_nolabel": 71.17, "dense256_80": 19.9,
    "dense256_1000": 102.0,
}  # fmt: skip


class _Bar:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def write(self, line: str) -> None:
        self.lines.append(line)


def test_validation_line_names_units_horizons_and_the_protocol():
    line = format_validation(3, METRICS, "mm")
    assert line == (
        "step 3 val S11 (mm, model space): 80ms 18.87 160ms 33.59 1000ms 102.1, mean 70.64 "
        "(no action label 71.17) | dense256 (mm): 80ms 19.9 1000ms 102 | gt loss 0.2879"
    )
    assert "rad" in format_validation(3, {"val_err_80": 0.3}, "rad")


def test_a_validation_on_a_logging_step_shares_its_row(tmp_path):
    log = RunLog(tmp_path, RunConfig(model=CONFIG), ["loss"])
    bar = _Bar()
    log.validation(0, 0.0, METRICS, bar)
    log.start(0, 0.0)
    for step in (1, 2):
        log.add({"loss": float(step)})
        log.flush_train(step, float(step), 1e-4, hold=step == 2)
    log.validation(2, 2.0, METRICS, bar)
    with open(tmp_path / "metrics.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["step"]) for r in rows] == [0, 1, 2]
    assert rows[2]["loss"] == "2" and rows[2]["val_err_mean"] == "70.64"
    assert not rows[1]["val_err_mean"] and bar.lines[-1].startswith("step 2 val S11 (")
    assert (tmp_path / "curves.png").stat().st_size > 0


def test_curves_of_a_short_run_have_markers():
    rows = [
        {"step": "0", "val_err_80": "18.0", "loss": ""},
        {"step": "3", "val_err_80": "17.0", "loss": "2.0"},
    ]
    figure = curves_figure(rows, ["step", "loss", "val_err_80"])
    losses, _, validation, _ = figure.axes
    assert [line.get_marker() for line in losses.lines] == ["o"]
    assert [len(line.get_xdata()) for line in validation.lines] == [2]
    many = [{"step": str(s), "val_err_80": "1.0", "loss": "1.0"} for s in range(50)]
    long_run = curves_figure(many, ["step", "loss", "val_err_80"])
    assert long_run.axes[0].lines[0].get_marker() in ("None", None, "")
