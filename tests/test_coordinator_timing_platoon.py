"""Terminal time (eq. 21-22) and platoon formation."""

import pytest

from cloud_coordinator import (
    Params, PlatoonFormationError, PlatoonSnapshot, SignalWindow, TerminalTimeError,
    PlanVehicle, form_platoons, terminal_time,
)
from cloud_coordinator.models import ov_forward
from cloud_coordinator.platoon import GUIDANCE_RANGE_M

P = Params()
V_STAR = 11.72574874916329
CAP = (15.0 + V_STAR) / 2.0


# --- terminal time -------------------------------------------------------------------------

def test_red_now_cap_limits():
    tt = terminal_time(200.0, 0.0, SignalWindow(10.0, 40.0), V_STAR, P)
    assert tt.v_target_mps == pytest.approx(CAP)
    assert tt.t_f_s == pytest.approx(200.0 / CAP)
    assert tt.v_low_mps == pytest.approx(5.0)
    assert tt.cycles_waited == 0


def test_red_now_green_start_limits():
    tt = terminal_time(100.0, 5.0, SignalWindow(25.0, 55.0), V_STAR, P)
    assert tt.v_target_mps == pytest.approx(5.0)     # D / (g - t) = 100 / 20
    assert tt.t_f_s == pytest.approx(25.0)           # arrive exactly at green


def test_green_now_arrives_in_current_green():
    tt = terminal_time(200.0, 0.0, SignalWindow(60.0, 30.0, cycle_s=60.0), V_STAR, P)
    assert tt.t_f_s == pytest.approx(200.0 / CAP) and tt.cycles_waited == 0
    assert tt.green_start_s == 0.0 and tt.red_start_s == 30.0


def test_green_now_must_wait_for_next_green():
    # 500 m before the red at t=20 needs 25 m/s: wait for the green [50, 80]
    tt = terminal_time(500.0, 0.0, SignalWindow(50.0, 20.0, cycle_s=60.0), V_STAR, P)
    assert tt.cycles_waited == 1
    assert tt.v_target_mps == pytest.approx(10.0)
    assert tt.t_f_s == pytest.approx(50.0)
    assert (tt.green_start_s, tt.red_start_s) == (50.0, 80.0)


def test_red_now_empty_window_next_cycle():
    # green [10, 30] needs >= 20 m/s for 600 m: next cycle's green [70, 90]
    tt = terminal_time(600.0, 0.0, SignalWindow(10.0, 30.0, cycle_s=60.0), V_STAR, P)
    assert tt.cycles_waited == 1
    assert tt.v_target_mps == pytest.approx(600.0 / 70.0)
    assert tt.t_f_s == pytest.approx(70.0)


def test_empty_window_without_cycle_is_an_error_naming_cycle():
    with pytest.raises(TerminalTimeError, match="cycle_s"):
        terminal_time(600.0, 0.0, SignalWindow(10.0, 30.0), V_STAR, P)


@pytest.mark.parametrize("dist", [0.0, -3.0, float("nan")])
def test_bad_distance(dist):
    with pytest.raises(TerminalTimeError, match="distance_m"):
        terminal_time(dist, 0.0, SignalWindow(10.0, 30.0), V_STAR, P)


def test_signal_window_validation():
    with pytest.raises(TerminalTimeError, match="next_red_start_s"):
        SignalWindow(10.0, 10.0)
    with pytest.raises(TerminalTimeError, match="cycle_s"):
        SignalWindow(10.0, 40.0, cycle_s=20.0)
    with pytest.raises(TerminalTimeError, match="next_green_start_s"):
        SignalWindow(float("inf"), 40.0)


# --- platoon formation -------------------------------------------------------------------

def lane(spec, start=-10.0, headway=22.0):
    """'HCHHC' -> vehicles front to back, ids H0, C1, ... (kind letter + index)."""
    return [PlanVehicle(f"{k}{i}", "CAV" if k == "C" else "HDV", start - i * headway, 10.0)
            for i, k in enumerate(spec)]


def ids(platoon):
    return ([platoon.lead.vehicle_id], [v.vehicle_id for v in platoon.guided],
            platoon.trailing.vehicle_id if platoon.trailing else None)


def test_1n1_mixed_lane():
    pls = form_platoons(lane("HCHHCHCCH"))
    assert [ids(p) for p in pls] == [(["C1"], ["H2", "H3"], "C4"), (["C6"], [], "C7")]
    assert pls[0].structure == "1+n+1" and pls[0].n == 2 and pls[1].n == 0


def test_1n_mode_every_cav_leads():
    pls = form_platoons(lane("HCHHCHCCH"), method="1+n")
    assert [ids(p) for p in pls] == [(["C1"], ["H2", "H3"], None), (["C4"], ["H5"], None),
                                     (["C6"], [], None), (["C7"], ["H8"], None)]


def test_no_cav_behind_gives_1n():
    pls = form_platoons(lane("CHHH"))
    assert [ids(p) for p in pls] == [(["C0"], ["H1", "H2", "H3"], None)]
    assert pls[0].structure == "1+n"


def test_lone_cav_and_no_cav():
    assert [ids(p) for p in form_platoons(lane("C"))] == [(["C0"], [], None)]
    assert form_platoons(lane("HHH")) == []
    assert form_platoons([]) == []


def test_min_guided_turns_cav_into_guided():
    pls = form_platoons(lane("CCHC"), min_guided=1)
    assert [ids(p) for p in pls] == [(["C0"], ["C1", "H2"], "C3")]
    assert pls[0].guided[0].is_cav  # a guided CAV is modelled as an HDV


def test_max_guided_cuts_platoon():
    pls = form_platoons(lane("CHHHCH"), max_guided=2)
    assert [ids(p) for p in pls] == [(["C0"], ["H1", "H2"], None), (["C4"], ["H5"], None)]


def test_max_guided_cav_right_after_cut_still_trails():
    pls = form_platoons(lane("CHHC"), max_guided=2)
    assert [ids(p) for p in pls] == [(["C0"], ["H1", "H2"], "C3")]


def test_gap_out_of_range_ends_platoon():
    veh = lane("CH") + [PlanVehicle("C9", "CAV", -400.0, 10.0)]
    pls = form_platoons(veh, max_gap_m=100.0)
    assert [ids(p) for p in pls] == [(["C0"], ["H1"], None), (["C9"], [], None)]


def test_vehicles_past_stop_line_ignored():
    veh = [PlanVehicle("C0", "CAV", 3.0, 10.0)] + lane("HCH", start=-5.0)
    pls = form_platoons(veh)
    assert [ids(p) for p in pls] == [(["C1"], ["H2"], None)]


def test_bad_lane_orders():
    veh = lane("CHC")
    with pytest.raises(PlatoonFormationError, match="front to back"):
        form_platoons([veh[1], veh[0], veh[2]])
    with pytest.raises(PlatoonFormationError, match="duplicate"):
        form_platoons([veh[0], veh[0]])
    with pytest.raises(PlatoonFormationError, match="method"):
        form_platoons(veh, method="2+n")


def test_vehicle_state_validation():
    with pytest.raises(PlatoonFormationError, match="speed_mps"):
        PlanVehicle("a", "HDV", -5.0, -1.0)
    with pytest.raises(PlatoonFormationError, match="position_m"):
        PlanVehicle("a", "HDV", float("nan"), 1.0)
    with pytest.raises(PlatoonFormationError, match="kind"):
        PlanVehicle("a", "truck", -5.0, 1.0)
    with pytest.raises(PlatoonFormationError, match="lead"):
        PlatoonSnapshot(PlanVehicle("a", "HDV", -5.0, 1.0))


def test_default_guidance_range_ends_platoon_between_25_and_35_m():
    # headways 25 m (BLOV-coupled side of the range) and 35 m (beyond it)
    veh = [PlanVehicle("C0", "CAV", -10.0, 10.0), PlanVehicle("H1", "HDV", -35.0, 10.0),
           PlanVehicle("H2", "HDV", -70.0, 10.0), PlanVehicle("C3", "CAV", -90.0, 10.0)]
    pls = form_platoons(veh)
    assert [ids(p) for p in pls] == [(["C0"], ["H1"], None), (["C3"], [], None)]
    assert [ids(p) for p in form_platoons(veh, max_gap_m=100.0)] == [(["C0"], ["H1", "H2"], "C3")]


def test_guidance_range_lies_where_blov_no_longer_couples_follower_to_leader():
    # the default range must not cut platoons where V_F (eq. 4) still responds to the headway:
    # its slope 5 m inside the range is below 1e-3 of the peak slope (at h_c)
    prm = Params()

    def slope(x):
        return (ov_forward(x + 1e-4, prm) - ov_forward(x - 1e-4, prm)) / 2e-4

    peak = slope(prm.h_c_m)
    assert peak > 1.0
    assert abs(slope(GUIDANCE_RANGE_M - 5.0)) < 1e-3 * peak
    assert GUIDANCE_RANGE_M > prm.h_c_m
