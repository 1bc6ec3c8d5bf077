"""The pure part of the OZ approach advice (cloud_coordinator/approach.py): point-queue crossing
times on green windows and the advised constant speed."""

from __future__ import annotations

import math

import pytest

from cloud_coordinator.approach import advised_approach_speed, earliest_arrival_s, queue_crossing_times


def test_earliest_arrival_cruises_or_accelerates():
    assert earliest_arrival_s(300.0, 15.0, 15.0, 3.0) == pytest.approx(20.0)
    # from a stop: 2.5 s at 3 m/s^2 to 7.5 m/s covers 9.375 m, then cruise
    assert earliest_arrival_s(100.0, 0.0, 7.5, 3.0) == pytest.approx(2.5 + (100 - 9.375) / 7.5)
    # too short to reach the cruise speed: d = v0 t + a t^2 / 2
    t = earliest_arrival_s(6.0, 0.0, 15.0, 3.0)
    assert 1.5 * t * t == pytest.approx(6.0)
    assert earliest_arrival_s(0.0, 10.0, 15.0, 3.0) == 0.0


def test_a_lone_vehicle_crosses_free_in_a_green_and_at_its_start_in_a_red():
    free = queue_crossing_times(0.0, [300.0], [15.0], [(0.0, 40.0)], 2.0, 15.0, 3.0)
    assert free == [pytest.approx(20.0)]
    red = queue_crossing_times(0.0, [300.0], [15.0], [(35.0, 65.0)], 2.0, 15.0, 3.0)
    assert red == [pytest.approx(35.0)]


def test_a_queue_discharges_one_headway_apart_and_the_rest_waits_for_the_next_green():
    d = [10.0, 20.0, 30.0, 40.0]
    times = queue_crossing_times(0.0, d, [0.0] * 4, [(10.0, 14.5), (50.0, 80.0)], 2.0, 15.0, 3.0)
    assert times[0] == pytest.approx(10.0)
    assert times[1] == pytest.approx(12.0) and times[2] == pytest.approx(14.0)
    assert times[3] == pytest.approx(50.0)              # 16 s is past the green's end
    # a negative end margin lets a vehicle cross that long into the yellow
    late = queue_crossing_times(0.0, d, [0.0] * 4, [(10.0, 14.5), (50.0, 80.0)], 2.0, 15.0, 3.0,
                                end_margin_s=-2.0)
    assert late[3] == pytest.approx(16.0)


def test_per_vehicle_cruise_speeds_and_past_the_last_window():
    times = queue_crossing_times(0.0, [120.0, 150.0], [12.0, 15.0], [(0.0, 100.0)], 1.0,
                                 [12.0, 15.0], 3.0)
    assert times == [pytest.approx(10.0), pytest.approx(11.0)]   # held one headway behind
    beyond = queue_crossing_times(0.0, [300.0], [15.0], [(0.0, 5.0)], 2.0, 15.0, 3.0)
    assert beyond == [pytest.approx(20.0)]                # no later green known: unconstrained
    with pytest.raises(ValueError, match="headway_s"):
        queue_crossing_times(0.0, [1.0], [1.0], [(0.0, 5.0)], 0.0, 15.0, 3.0)
    with pytest.raises(ValueError, match="v_cruise_mps"):
        queue_crossing_times(0.0, [1.0, 2.0], [1.0, 1.0], [(0.0, 5.0)], 1.0, [15.0], 3.0)


def test_the_advised_speed_reaches_the_line_at_the_crossing_time():
    assert advised_approach_speed(600.0, 0.0, 60.0, 15.0, 5.0) == pytest.approx(10.0)
    assert advised_approach_speed(600.0, 0.0, 40.5, 15.0, 5.0) is None    # within 0.5 m/s of free
    assert advised_approach_speed(600.0, 0.0, 200.0, 15.0, 5.0) == 5.0    # never crawls
    assert advised_approach_speed(600.0, 10.0, 10.0, 15.0, 5.0) is None   # late already
    assert advised_approach_speed(0.0, 0.0, 10.0, 15.0, 5.0) is None
    assert not math.isnan(advised_approach_speed(1e4, 0.0, 1e4, 15.0, 0.5))


def test_an_advised_cav_slows_at_the_advice_deceleration():
    """``oz_advice_decel_mps2``: the command steps down by decel * dt per step towards the advice;
    "coast" (None here) decelerates just past the fitted HBEFA4 fuel cut-off, at every speed."""
    from types import SimpleNamespace

    from cloud_coordinator import Params
    from cloud_coordinator.models import coasting_decel_mps2, hbefa4_fuel_rate
    from controller.methods.approach_advice import ADVICE_DECEL_MPS2, ApproachAdvisor
    from controller.snapshot import CAV, OZ

    cav = SimpleNamespace(id="c", kind=CAV, zone=OZ, speed_mps=14.0, dist_to_stop_m=700.0,
                          approach="north")
    snap = SimpleNamespace(time_s=10.0, step_length_s=0.1, vehicles={"c": cav}, ends_before_line=frozenset(),
                           approach_vehicles=lambda approach: [cav])
    info = SimpleNamespace(windows=((80.0, 110.0), (150.0, 180.0)))   # red until 80 s
    sent = {}
    actuator = SimpleNamespace(command_speed=lambda vid, speed, source: sent.__setitem__(vid, speed),
                               release=lambda vid: None)
    for decel, expected in ((ADVICE_DECEL_MPS2, 1.5), (0.3, 0.3), (None, coasting_decel_mps2(14.0))):
        advisor = ApproachAdvisor(Params(), 1.87, 13.0, 5.0, -0.98, 0.5, failsafes=False,
                                  decel_mps2=decel)
        advisor.step(snap, lambda vid: info, actuator, busy=())
        assert sent["c"] == pytest.approx(14.0 - expected * 0.1)
        assert advisor.advised["c"] == pytest.approx(700.0 / 70.0)   # reaches the line at 80 s

    for v in (3.0, 8.0, 14.0, 20.0):
        d = coasting_decel_mps2(v)
        assert hbefa4_fuel_rate(v, -d) == 0.0 and hbefa4_fuel_rate(v, -d + 0.03) > 0.0
    assert 0.25 < coasting_decel_mps2(14.0) < 0.35


def test_a_cav_that_needs_no_advice_is_checked_again_only_every_advice_period():
    """The advice is computed once per ADVICE_PERIOD_S for every OZ CAV, advised or not (the
    signal queries behind it are the per-step cost of the option); a CAV that the next check finds
    in front of a red is then advised."""
    from types import SimpleNamespace

    from cloud_coordinator import Params
    from controller.methods.approach_advice import ADVICE_PERIOD_S, ApproachAdvisor
    from controller.snapshot import CAV, OZ

    cav = SimpleNamespace(id="c", kind=CAV, zone=OZ, speed_mps=14.0, dist_to_stop_m=700.0,
                          approach="north")
    snap = SimpleNamespace(time_s=0.0, step_length_s=0.1, vehicles={"c": cav}, ends_before_line=frozenset(),
                           approach_vehicles=lambda approach: [cav])
    calls = []
    green_now = SimpleNamespace(windows=((0.0, 200.0),))     # crosses free at 50 s: no advice
    info = {"now": green_now}
    actuator = SimpleNamespace(command_speed=lambda vid, speed, source: None,
                               release=lambda vid: None)

    def windows(vid):
        calls.append(snap.time_s)
        return info["now"]

    advisor = ApproachAdvisor(Params(), 1.87, 13.0, 5.0, -0.98, 0.5, failsafes=False)
    steps = int(round(2.5 * ADVICE_PERIOD_S / 0.1))
    for k in range(steps):
        snap.time_s = round(0.1 * k, 6)
        if snap.time_s >= ADVICE_PERIOD_S + 0.05:
            info["now"] = SimpleNamespace(windows=((80.0, 110.0),))   # now a red until 80 s
        advisor.step(snap, windows, actuator, busy=())
    assert calls[:2] == [0.0, pytest.approx(ADVICE_PERIOD_S)]
    # advised at the check at 2 s (the red appeared at 1.1 s): it reaches the line at 80 s
    assert "c" in advisor.advised and advisor.advised["c"] == pytest.approx(700.0 / 78.0)
    assert len(calls) == 3                                   # 0, 1 and 2 s: not every 0.1 s step
    cav.zone = "CZ"                                          # left the OZ: forgotten
    advisor.step(snap, windows, actuator, busy=())
    assert "c" not in advisor.advised and "c" not in advisor.next_check_s
