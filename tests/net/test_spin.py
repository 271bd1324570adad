"""Predictive busy-polling: when the next frame is due, and when to block or spin."""

from __future__ import annotations

import time

import pytest

from forecaster.errors import ForecasterError
from forecaster.net.spin import ArrivalClock, SpinConfig, SpinPlanner, sleep_until

PERIOD = 0.04


def test_the_next_frame_is_due_one_period_after_the_last_plus_the_smallest_transit():
    clock = ArrivalClock()
    assert clock.next_due(0.0) is None
    # frames captured every 40 ms; transits 2 ms, then 7 ms (a late wake-up), then 3 ms
    for k, transit in enumerate([0.002, 0.007, 0.003]):
        t_capture = 100.0 + k * PERIOD
        t_receive = t_capture + transit
        now = 5.0 + k * PERIOD + transit  # monotonic clock, another origin
        clock.observe("cam", t_capture, t_receive, now)
    # due = next capture tick (100.12) + smallest transit (2 ms, relaxed by 2 x 1e-5),
    # in the monotonic clock (origin 5.0)
    assert clock.next_due(0.0) == pytest.approx(5.0 + 3 * PERIOD + 0.002, abs=5e-5)


def test_overdue_and_forgotten_streams_are_not_expected():
    clock = ArrivalClock()
    for k in range(3):
        clock.observe("a", k * PERIOD, k * PERIOD + 0.001, k * PERIOD + 0.001)
        clock.observe("b", k * PERIOD + 0.01, k * PERIOD + 0.011, k * PERIOD + 0.011)
    due_a = clock.next_due(0.0)
    assert due_a == pytest.approx(3 * PERIOD + 0.001, abs=1e-4)
    assert clock.next_due(due_a + 1e-3) == pytest.approx(due_a + 0.01, abs=1e-4)  # a overdue
    clock.forget("b")
    assert clock.next_due(due_a + 1e-3) is None


def test_a_step_of_the_receiver_clock_anchors_afresh():
    clock = ArrivalClock()
    clock.observe("a", 0.0, 0.001, 0.001)
    clock.observe("a", PERIOD, PERIOD + 0.001, PERIOD + 0.001)
    # the receiver's wall clock steps 0.2 s forward (say NTP): every transit grows by 0.2 s;
    # a lone message after the step gives no period yet, the next one does
    clock.observe("a", PERIOD * 2, PERIOD * 2 + 0.201, PERIOD * 2 + 0.001)
    assert clock.next_due(0.0) is None
    clock.observe("a", PERIOD * 3, PERIOD * 3 + 0.201, PERIOD * 3 + 0.001)
    assert clock.next_due(0.0) == pytest.approx(PERIOD * 4 + 0.001, abs=1e-4)


def test_a_dropped_frame_is_not_a_new_rate_but_a_slower_stream_is():
    clock = ArrivalClock()
    t = 0.0
    for interval in [PERIOD] * 4 + [2 * PERIOD]:  # steady, then one frame lost
        t += interval
        clock.observe("a", t, t + 0.001, t + 0.001)
    assert clock.next_due(0.0) == pytest.approx(t + PERIOD + 0.001, abs=1e-4)
    for _ in range(3):  # three long intervals in a row: the stream now runs at 12.5 Hz
        t += 2 * PERIOD
        clock.observe("a", t, t + 0.001, t + 0.001)
    assert clock.next_due(0.0) == pytest.approx(t + 2 * PERIOD + 0.001, abs=1e-4)


def test_the_planner_blocks_until_the_lead_then_spins_until_late():
    cfg = SpinConfig(lead_s=0.0015, late_s=0.002, budget=1.0)
    planner = SpinPlanner(cfg)
    due = 10.0
    assert planner.plan(None, 9.0, 0.05) == (0.05, 9.0)  # nothing expected: housekeeping
    block, _ = planner.plan(due, 9.97, 0.05)
    assert block == pytest.approx(due - cfg.lead_s - 9.97)  # block until the lead
    assert planner.plan(due, 9.0, 0.05)[0] == 0.05  # never longer than the housekeeping period
    block, until = planner.plan(due, due - 0.001, 0.05)
    assert block == 0.0 and until == pytest.approx(due + cfg.late_s)
    # past the late end the frame is overdue: block again
    assert planner.plan(due, due + 0.003, 0.05)[0] == 0.05


def test_blocks_shorter_than_the_poll_resolution_become_spins():
    planner = SpinPlanner(SpinConfig(lead_s=0.001, late_s=0.002, budget=1.0))
    block, until = planner.plan(10.0, 10.0 - 0.0015, 0.05)  # 0.5 ms before the lead
    assert block == 0.0 and until == pytest.approx(10.002)


def test_the_budget_caps_spinning_and_refills_each_window():
    planner = SpinPlanner(SpinConfig(lead_s=0.002, late_s=0.002, budget=0.01, window_s=1.0))
    block, until = planner.plan(10.0, 9.999, 0.05)
    assert block == 0.0 and until == pytest.approx(10.002)  # 10 ms left: the whole window
    planner.spent(0.01)
    block, _ = planner.plan(10.04, 10.039, 0.05)
    assert block > 0  # budget spent: block through the frame's window
    assert planner.spun_s == pytest.approx(0.01)
    block, _ = planner.plan(11.5, 11.499, 0.05)  # a new window
    assert block == 0.0


def test_spinning_can_be_switched_off_and_bad_settings_are_refused():
    assert SpinPlanner(SpinConfig(lead_s=0.0)).plan(10.0, 9.9995, 0.05) == (0.05, 9.9995)
    with pytest.raises(ForecasterError, match="lead_s"):
        SpinConfig(lead_s=-1.0)
    with pytest.raises(ForecasterError, match="budget"):
        SpinConfig(budget=2.0)


def test_sleep_until_never_returns_early():
    for delay in (0.0, 0.0005, 0.003):
        deadline = time.monotonic() + delay
        sleep_until(deadline)
        assert time.monotonic() >= deadline


def test_a_spinning_service_answers_every_frame_and_reports_its_spinning(tmp_path):
    import json

    import numpy as np

    from forecaster.net.spin import sleep_until
    from forecaster.net.wire import Prediction
    from tests.pipeline_harness import (
        clients,
        running_service,
        send_and_wait,
        stop_service,
        tcp_endpoints,
    )

    endpoints = tcp_endpoints()
    config = {"spin_lead_s": 0.003, "spin_late_s": 0.005, "spin_budget": 0.5}
    with running_service(tmp_path, endpoints, config) as service:
        with clients(endpoints, ["cam"]) as bundle:
            start, t0 = time.monotonic(), time.time()
            answers = []
            for seq in range(40):  # a steady 25 Hz stream
                sleep_until(start + seq * PERIOD)
                joints = np.full((17, 3), float(seq), np.float32)
                t = t0 + seq * PERIOD
                if seq < 24:  # filling the 25-frame buffer: no prediction yet
                    bundle.publisher.publish("cam", joints, t, seq=seq)
                else:
                    answers.append(send_and_wait(bundle, "cam", seq, joints, t, Prediction))
        assert [a.input_seq for a in answers] == list(range(24, 40))
        stop_service(service)
        stats = [line for line in service.output().splitlines() if "final stats" in line]
        final = json.loads(stats[-1].split("final stats ", 1)[1])
    assert final["predictions"] == 16 and final["spun_s"] > 0
