"""The evaluation's table and JSON: what they say besides the numbers."""

import json

from forecaster.evaluation import protocols
from forecaster.evaluation.scoring import Evaluation, format_table

ROW = {str(h): 0.5 for h in protocols.HORIZONS_MS}


def test_wrapped_cells_are_named_in_the_table_and_the_json():
    ev = Evaluation("srnn8", "S11", "model", "euler", {"posing": dict(ROW), "eating": dict(ROW)})
    ev.indices = {action: [[1, 100 + i] for i in range(8)] for action in ("posing", "eating")}
    assert "pi" not in format_table(ev)
    assert "euler_wraps" not in ev.to_json()
    ev.wraps = {"posing": {"160": 1, "320": 2}}
    table = format_table(ev)
    assert table.splitlines()[-1].endswith("posing 160 ms (1 of 8), posing 320 ms (2 of 8)")
    assert json.loads(json.dumps(ev.to_json()))["euler_wraps"] == {"posing": {"160": 1, "320": 2}}


def test_angle_metrics_print_radians_to_three_decimals():
    for metric in ("euler", "euler-wrapped"):
        table = format_table(Evaluation("srnn8", "S11", "model", metric, {"eating": dict(ROW)}))
        assert "(rad)" in table.splitlines()[0] and "0.500" in table
    table = format_table(Evaluation("dense256", "S11", "model", "mpjpe", {"eating": dict(ROW)}))
    assert "(mm)" in table.splitlines()[0] and " 0.5" in table and "0.500" not in table
