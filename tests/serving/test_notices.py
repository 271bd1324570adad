"""Notices: lost input becomes at most one log line per reason and interval, with counts."""

from __future__ import annotations

from forecaster.serving.notices import MAX_NAMED, Notices

VALUES = {"timeout": 2.0, "max_streams": 64}


def test_first_event_at_once_then_one_summed_line_per_interval() -> None:
    notices = Notices(VALUES, interval_s=5.0)
    assert notices.lines(0.0) == []
    notices.note("skipped", "cam0", 3)
    (line,) = notices.lines(0.0)
    assert line.startswith("skipped 3 frames of stream 'cam0': ") and "capture pace" in line
    for _ in range(1000):  # a flood within the interval: no line
        notices.note("skipped", "cam0", 2)
        notices.note("skipped", "cam1", 1)
    assert notices.lines(4.9) == []
    (line,) = notices.lines(5.0)
    assert line.startswith("skipped 3000 frames of streams 'cam0' (2000), 'cam1' (1000): ")
    assert notices.lines(20.0) == []  # nothing new: nothing said


def test_each_reason_has_its_own_line_and_words() -> None:
    notices = Notices(VALUES)
    notices.note("silent", "cam0")
    notices.note("too_many_streams", "x", 4)
    notices.note("skipped", "cam0")
    lines = notices.lines(0.0)
    assert lines[0] == (
        "dropped stream 'cam0' (no accepted frame for 2 s; the next frame starts a stream afresh)"
    )
    assert lines[1] == "rejected 4 frames of stream 'x' beyond max_streams (64): too_many_streams"
    assert lines[2].startswith("skipped 1 frame of stream 'cam0'")


def test_a_flood_of_stream_ids_is_counted_not_remembered() -> None:
    notices = Notices(VALUES)
    for index in range(10_000):
        notices.note("too_many_streams", f"s{index}")
    (line,) = notices.lines(0.0)
    assert line.startswith("rejected 10000 frames of streams 's0' (1), 's1' (1), ")
    assert f"more ({10_000 - MAX_NAMED})" in line and len(line) < 300
