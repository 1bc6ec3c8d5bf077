"""Whole-platoon timing (cloud_coordinator.timing.platoon_green_timing): which green a platoon uses and
how many of its members cross in it (pure; the closed loop is tested in test_platoon_split.py)."""

from __future__ import annotations

import math

import pytest

from cloud_coordinator import Params
from cloud_coordinator.models import terminal_velocity
from cloud_coordinator.timing import TerminalTimeError, platoon_green_timing

H = 2.0  # members cross 2 s apart in these examples


def test_whole_platoon_fits_its_green():
    t = platoon_green_timing([(10.0, 40.0), (80.0, 110.0)], 0.0, [5.0] * 6, H)
    assert t.window_index == 0 and t.members == 6
    assert t.lead_earliest_s == 10.0                        # not before the green
    assert t.lead_latest_s == pytest.approx(40.0 - 5 * H)   # the tail still crosses by the green's end
    assert t.tail_deadline_s == 40.0


def test_green_that_cannot_take_the_platoon_takes_what_fits():
    # lead can arrive at 30, green ends at 40: the lead and 5 more fit (30, 32, ..., 40)
    t = platoon_green_timing([(10.0, 40.0), (80.0, 110.0)], 0.0, [30.0] * 12, H)
    assert t.window_index == 0 and t.members == 6
    assert t.lead_latest_s == pytest.approx(30.0)


def test_unreachable_green_is_skipped_and_margins_apply():
    # the lead cannot reach the first green before it ends: the whole platoon takes the second
    t = platoon_green_timing([(10.0, 40.0), (80.0, 110.0)], 0.0, [41.0] * 12, H, start_margin_s=1.5,
                             end_margin_s=1.0)
    assert t.window_index == 1 and t.members == 12
    assert t.lead_earliest_s == pytest.approx(81.5)          # the green's start plus the start margin
    assert t.tail_deadline_s == pytest.approx(109.0)
    assert t.lead_latest_s == pytest.approx(109.0 - 11 * H)
    # a green running now has no start margin
    now = platoon_green_timing([(0.0, 30.0)], 0.0, [3.0, 3.0], H, start_margin_s=1.5)
    assert now.lead_earliest_s == 3.0


def test_a_member_that_cannot_reach_the_line_in_time_is_not_carried():
    # the third member is far behind: it cannot arrive before 41 s, after the green's end
    t = platoon_green_timing([(10.0, 40.0)], 0.0, [12.0, 14.0, 41.0, 15.0], H)
    assert t.members == 2
    # a straggler that can still make it delays the ones behind it by one headway each
    t = platoon_green_timing([(10.0, 40.0)], 0.0, [12.0, 14.0, 35.0, 15.0, 15.0, 15.0], H)
    assert t.members == 5                                   # 12, 14, 35, 37, 39; the sixth would cross at 41


def test_no_usable_window_and_bad_arguments():
    assert platoon_green_timing([(10.0, 20.0)], 0.0, [25.0] * 3, H) is None
    with pytest.raises(TerminalTimeError, match="earliest_s"):
        platoon_green_timing([(10.0, 20.0)], 0.0, [], H)
    with pytest.raises(TerminalTimeError, match="headway_time_s"):
        platoon_green_timing([(10.0, 20.0)], 0.0, [5.0] * 3, math.nan)


def test_equilibrium_headway_time_of_table1():
    # members cross d*/v* apart: 21.878 m / 11.726 m/s = 1.866 s at p = 0.9 (model notes)
    v_star, d_star = terminal_velocity(Params())
    assert d_star / v_star == pytest.approx(1.866, abs=2e-3)
    # a 12-vehicle platoon spans about 20.5 s: a 30 s green whose lead arrives 10 s in cannot take it
    t = platoon_green_timing([(0.0, 30.0)], 0.0, [10.0] * 12, d_star / v_star)
    assert t.members == 11


def test_one_plus_n_predicts_with_p1_unless_told_to_use_the_plants_p():
    from cloud_coordinator import Coordinator
    from cloud_coordinator.coordinator import CoordinatorOptions
    from cloud_coordinator.platoon import PlanVehicle, PlatoonSnapshot

    snap = PlatoonSnapshot(PlanVehicle("L", "CAV", -200.0, 10.0), (PlanVehicle("H", "HDV", -222.0, 10.0),))
    params = Params()
    assert Coordinator(params, "1+n").model_for(snap).params.p == 1.0
    ablation = Coordinator(params, "1+n", CoordinatorOptions(one_plus_n_uses_plant_p=True))
    assert ablation.model_for(snap).params.p == params.p == 0.9
    assert Coordinator(params, "1+n+1").model_for(snap).params.p == params.p
