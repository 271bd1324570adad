"""forecaster paper-table: the published numbers match the paper, the counts, the table."""

from __future__ import annotations

import re

import pytest

from forecaster.reports import paper_table
from tests.conftest import SHARED_DATA

PAPER = SHARED_DATA.parent / "papers" / "amgan-aaai2021.txt"


def _paper_rows() -> list[list[float]]:
    if not PAPER.is_file():
        pytest.skip(f"the paper's text is not at {PAPER}")
    rows = []
    for line in PAPER.read_text().splitlines():
        if line.startswith(("AM-GAN (Ours) ", "Ours ")):
            rows.append([float(x) for x in re.findall(r"\d+\.\d+", line)])
    return rows


def test_published_numbers_are_the_papers_tables_1_and_2():
    rows = _paper_rows()
    table1 = [rows[0][:5], rows[0][5:], rows[1][:5], rows[1][5:]]
    for action, values in zip(("walking", "eating", "smoking", "discussion"), table1, strict=True):
        assert list(paper_table.PUBLISHED[action].values()) == values, action
    table2 = [row[i : i + 4] for row in rows[2:] for i in range(0, 16, 4)]
    names = ["directions", "greeting", "phoning", "posing", "purchases", "sitting",
             "sittingdown", "takingphoto", "waiting", "walkingdog", "walkingtogether"]  # fmt: skip
    for action, values in zip(names, table2, strict=False):  # the 12th block is the average
        assert list(paper_table.PUBLISHED[action].values()) == values, action


def _row(*values: float, horizons=paper_table.HORIZONS) -> dict[str, float]:
    return dict(zip(horizons, values, strict=True))


def test_counts_compare_at_two_decimals_and_only_where_the_paper_has_a_number():
    model = {
        "walking": _row(0.231, 0.60, 0.62, 0.70, 0.80),  # 0.23 <= 0.23; 0.60 > 0.51; ...
        "directions": _row(0.30, 0.60, 0.90, 0.95, 1.40),  # no 320 in the paper
    }
    zero = {"walking": _row(0.5, 0.5, 0.5, 0.5, 0.5), "directions": _row(2, 2, 2, 2, 2)}
    counts = paper_table.count_cells(model, zero)
    assert counts["paper_cells"] == 9  # 5 + 4
    # walking: 0.23<=0.23, 0.60>0.51, 0.62<=0.62, 0.70>0.66, 0.80<=0.84 -> 3
    # directions: 0.30<=0.36, 0.60>0.57, 0.95>0.89, 1.40<=1.41 -> 2
    assert counts["at_or_below_paper"] == 5
    assert counts["cells"] == 10
    assert counts["worse_than_zero"] == 4  # walking 160, 320, 400, 1000


def test_table_has_three_rows_per_action_and_the_counts():
    model = {"walking": _row(0.2, 0.4, 0.6, 0.6, 0.8)}
    zero = {"walking": _row(0.5, 0.7, 1.1, 1.2, 1.4)}
    text = paper_table.format_table(model, zero, "S11")
    lines = text.splitlines()
    assert lines[2] == "| walking | **ours, S11** | 0.20 | 0.40 | 0.60 | 0.60 | 0.80 |"
    assert lines[4] == "| | AM-GAN paper, S5 | 0.23 | 0.51 | 0.62 | 0.66 | 0.84 |"
    assert "5 of 5" in lines[-1] and "0 of 5" in lines[-1]
    wrapped = paper_table.format_table(model, zero, "S11", wraps={"walking": {"160": 1, "560": 1}})
    assert wrapped.splitlines()[:-1] == lines
    assert wrapped.splitlines()[-1].endswith(
        "scored across the wrap, about +0.8 rad on an 8-window cell): walking 160."
    )


def test_an_xyz_model_is_refused_in_one_line(capsys):
    code = paper_table.main(["--checkpoint", "default"])
    assert code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an expmap model" in err[0]
