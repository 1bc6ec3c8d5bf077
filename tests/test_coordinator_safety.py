"""SUMO-consistent safety of the plans: the vehicle ahead of the lead (AheadTrajectory) and
SUMO's Krauss safe gap for the trailing CAV and the lead. Real CasADi/IPOPT solves."""

import numpy as np
import pytest

from cloud_coordinator import (
    AheadTrajectory, AheadTrajectoryError, Coordinator, CoordinatorError, CoordinatorOptions,
    Params, PlatoonSnapshot, SignalWindow, SolverOptions, PlanVehicle, krauss_required_gap,
)

PRM = Params()
SIGNAL = SignalWindow(next_green_start_s=25.0, next_red_start_s=55.0, cycle_s=90.0)
OPTS = CoordinatorOptions(time_budget_s=30.0, solver=SolverOptions(max_wall_time_s=30.0))
TOL_M = 0.02


def slow_then_fast_ahead(vehicle_id="ahead"):
    """A vehicle 25 m (front bumpers) ahead of the lead: 8 m/s for 8 s, then +2 m/s^2 to 14 m/s."""
    t = np.arange(0.0, 30.0001, 0.1)
    v = np.where(t < 8.0, 8.0, np.minimum(8.0 + 2.0 * (t - 8.0), 14.0))
    x = -265.0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)])
    return AheadTrajectory(vehicle_id, t, x, v)


def small_platoon():
    veh = [PlanVehicle("lead", "CAV", -290.0, 12.0), PlanVehicle("h1", "HDV", -311.0, 11.0),
           PlanVehicle("tail", "CAV", -331.0, 11.0)]
    return PlatoonSnapshot(veh[0], (veh[1],), veh[2])


def lead_margin(plan, ahead, params=PRM):
    """Bumper gap minus the Krauss required gap of the lead at nodes 1..N [m]."""
    xa, va = ahead.at(plan.t_grid)
    length = params.vehicle_length_m if ahead.length_m is None else ahead.length_m
    gap = xa - length - plan.lead_position
    return (gap - krauss_required_gap(plan.lead_speed, va, params))[1:], gap[1:]


def trailing_margin(plan, params=PRM):
    pred_x = plan.guided_positions[:, -1] if plan.guided_ids else plan.lead_position
    pred_v = plan.guided_speeds[:, -1] if plan.guided_ids else plan.lead_speed
    gap = pred_x - plan.trailing_position - params.vehicle_length_m
    return (gap - krauss_required_gap(plan.trailing_speed, pred_v, params))[1:]


@pytest.fixture(scope="module")
def coord():
    return Coordinator(PRM, "1+n+1", OPTS)


@pytest.fixture(scope="module")
def plans(coord):
    snap, ahead = small_platoon(), slow_then_fast_ahead()
    return snap, ahead, coord.plan(snap, SIGNAL, 0.0), coord.plan(snap, SIGNAL, 0.0, ahead=ahead)


# --- AheadTrajectory -------------------------------------------------------------------------

def test_ahead_interpolation_and_constant_speed_extrapolation():
    a = AheadTrajectory("a", [0.0, 10.0], [-100.0, -20.0], [8.0, 8.0], length_m=4.0)
    x, v = a.at([5.0, 12.0, -1.0])
    np.testing.assert_allclose(x, [-60.0, -4.0, -108.0])
    np.testing.assert_allclose(v, [8.0, 8.0, 8.0])
    one = AheadTrajectory.constant_speed("b", 3.0, -50.0, 10.0)
    x, v = one.at(np.array([3.0, 5.0]))
    np.testing.assert_allclose(x, [-50.0, -30.0])
    assert a.t_s.flags.writeable is False


@pytest.mark.parametrize("kwargs, field", [
    (dict(vehicle_id=""), "vehicle_id"),
    (dict(t_s=[0.0, 0.0]), "t_s"),
    (dict(position_m=[1.0]), "position_m"),
    (dict(speed_mps=[1.0, -1.0]), "speed_mps"),
    (dict(t_s=[0.0, np.nan]), "t_s"),
    (dict(length_m=0.0), "length_m"),
])
def test_ahead_validation_names_the_field(kwargs, field):
    args = dict(vehicle_id="a", t_s=[0.0, 1.0], position_m=[0.0, 1.0], speed_mps=[1.0, 1.0])
    args.update(kwargs)
    with pytest.raises(AheadTrajectoryError, match=field):
        AheadTrajectory(**args)


def test_krauss_gap_matches_sumo_safe_speed():
    """gap = required gap  <=>  v_f equals SUMO's Krauss v_safe for that gap."""
    b, tau = -PRM.a_min_mps2, PRM.cav_time_gap_s
    for vf, vl in [(11.7, 11.7), (12.0, 8.0), (5.0, 14.0), (0.0, 3.0)]:
        g = krauss_required_gap(vf, vl, PRM) - PRM.d_safe_m
        v_safe = -b * tau + np.sqrt((b * tau) ** 2 + vl ** 2 + 2 * b * g)
        assert v_safe == pytest.approx(vf, abs=1e-9)
    # at v* the safe headway is about 19.2 m, inside band (16)'s upper side h_c = 20 m
    assert PRM.vehicle_length_m + krauss_required_gap(11.726, 11.726, PRM) == pytest.approx(19.226, abs=1e-3)
    assert Params().cav_time_gap_s == 1.0


# --- the lead behind a slower vehicle ------------------------------------------------------

def test_without_ahead_the_lead_would_run_into_it(plans):
    _, ahead, plain, _ = plans
    assert not plain.fallback and plain.ahead_id is None
    margin, gap = lead_margin(plain, ahead)
    assert margin.min() < -10.0 and gap.min() < 0.0          # the instance is a real test
    assert plain.diagnostics.violations["lead_ahead_gap"] == 0.0  # inactive without `ahead`


def test_lead_keeps_the_krauss_gap_to_the_vehicle_ahead(plans):
    _, ahead, _, plan = plans
    d = plan.diagnostics
    assert not plan.fallback, d.fallback_reason
    assert plan.ahead_id == "ahead"
    margin, gap = lead_margin(plan, ahead)
    assert margin.min() >= -TOL_M
    assert gap.min() >= PRM.d_safe_m - TOL_M
    assert d.violations["lead_ahead_gap"] <= TOL_M
    # still reaches the stop line window at t_f (hard, eq. 19)
    assert -PRM.x0_max_m - 1e-3 <= plan.lead_position[-1] <= 1e-3


def test_trailing_cav_keeps_the_krauss_gap(plans):
    _, _, plain, plan = plans
    for p in (plain, plan):
        d = p.diagnostics
        assert trailing_margin(p).min() >= -TOL_M
        assert d.violations["trailing_safe_gap"] <= TOL_M
        # the band's upper side (16) is reported beside it
        assert "trailing_gap_max" in d.violations and "trailing_gap_min" in d.violations


def test_trailing_krauss_gap_is_binding(coord, plans):
    """With tau = 0 the w3 gap term pulls the trailing CAV closer than the tau = 1 s gap."""
    snap, _, plan, _ = plans
    loose = Coordinator(PRM.replace(cav_time_gap_s=0.0), "1+n+1", OPTS).plan(snap, SIGNAL, 0.0)
    assert not loose.fallback
    assert trailing_margin(loose).min() < -1.0
    assert trailing_margin(plan).min() >= -TOL_M


def test_families_reported_for_1n_and_warm_start_with_ahead(coord, plans):
    snap, ahead, _, plan = plans
    assert {"lead_ahead_gap", "trailing_safe_gap", "trailing_gap_max"} <= set(plan.diagnostics.violations)
    again = coord.plan(snap, SIGNAL, 0.0, warm_start=plan.warm_start, ahead=ahead)
    assert not again.fallback and again.diagnostics.warm_started
    assert lead_margin(again, ahead)[0].min() >= -TOL_M
    c1n = Coordinator(PRM, "1+n", OPTS)
    p1n = c1n.plan(snap, SIGNAL, 0.0, ahead=ahead)
    assert not p1n.fallback, p1n.diagnostics.fallback_reason
    assert "lead_ahead_gap" in p1n.diagnostics.violations
    assert "trailing_safe_gap" not in p1n.diagnostics.violations
    assert lead_margin(p1n, ahead)[0].min() >= -TOL_M


def test_bad_ahead_type_raises(coord):
    with pytest.raises(CoordinatorError, match="ahead"):
        coord.plan(small_platoon(), SIGNAL, 0.0, ahead=(1.0, 2.0))


def test_fallback_lead_brakes_for_a_stopped_vehicle_ahead(coord):
    # horizon too short (20 m at the cap speed, 1.5 s) -> fallback; a stopped vehicle 10 m
    # ahead makes the lead brake harder than the stop-line law alone (1 m before the line)
    snap = PlatoonSnapshot(PlanVehicle("lead", "CAV", -20.0, 12.0), (),
                           PlanVehicle("tail", "CAV", -40.0, 12.0))
    window = SignalWindow(1.0, 31.0, 60.0)
    stopped = AheadTrajectory.constant_speed("stopped", 0.0, -5.0, 0.0)
    base = coord.plan(snap, window, 0.0)
    plan = coord.plan(snap, window, 0.0, ahead=stopped)
    assert base.fallback and plan.fallback and plan.ahead_id == "stopped"
    assert plan.diagnostics.fallback_reason == "horizon_too_short"
    assert plan.lead_accel[0] < base.lead_accel[0]
    assert np.all(plan.lead_speed >= -1e-9)
    assert np.all(np.diff(plan.lead_speed) <= 1e-9)
