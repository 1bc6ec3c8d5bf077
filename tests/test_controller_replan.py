"""Event-triggered re-planning: the plan's state at any time, and the method's options.

The closed-loop behaviour (fewer re-plans than the periodic receding horizon, no collisions) is
tested in real SUMO in ``tests/test_closed_loop.py``.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloud_coordinator import Params
from cloud_coordinator.coordinator import Plan
from controller.errors import ConfigError
from controller.methods import create_method
from controller.methods.prediction import plan_state_at


def _plan(accel_mps2: float = 0.8) -> Plan:
    """A lead CAV with constant acceleration from 10 m/s at x = -200 m; a guided vehicle predicted
    at 9 m/s from x = -225 m."""
    t = np.linspace(100.0, 110.0, 11)
    tau = t - t[0]
    x = -200.0 + 10.0 * tau + 0.5 * accel_mps2 * tau**2
    v = 10.0 + accel_mps2 * tau
    gx = np.column_stack([-225.0 + 9.0 * tau])
    gv = np.column_stack([np.full_like(t, 9.0)])
    return Plan("1+n", "lead", None, ("hdv",), t, np.full(10, accel_mps2), v, x, None, None, None,
                gx, gv, 11.0, float(t[-1]), None, False)


def test_plan_state_is_exact_between_nodes_for_constant_acceleration():
    plan = _plan(0.8)
    for t_abs in (100.0, 100.37, 104.5, 109.99):
        tau = t_abs - 100.0
        x, v = plan_state_at(plan, "lead", t_abs)
        assert x == pytest.approx(-200.0 + 10.0 * tau + 0.4 * tau**2, abs=1e-9)
        assert v == pytest.approx(10.0 + 0.8 * tau, abs=1e-9)
    # linear interpolation of the positions would be off by a dt^2 / 8 = 0.1 m here
    x_mid, _ = plan_state_at(plan, "lead", 100.5)
    assert abs(x_mid - (-200.0 + 5.0 + 0.4 * 0.25)) < 1e-9


def test_plan_state_outside_the_grid_and_for_other_vehicles():
    plan = _plan(0.8)
    x_end, v_end = float(plan.lead_position[-1]), float(plan.lead_speed[-1])
    assert plan_state_at(plan, "lead", 113.0) == pytest.approx((x_end + 3.0 * v_end, v_end))
    assert plan_state_at(plan, "lead", 90.0) == pytest.approx((-200.0, 10.0))
    # a guided vehicle's state is its prediction
    assert plan_state_at(plan, "hdv", 105.0) == pytest.approx((-225.0 + 9.0 * 5.0, 9.0))
    assert plan_state_at(plan, "someone_else", 105.0) is None


@pytest.mark.parametrize("options, match", [
    ({"replan_tolerance_m": 1.0}, "needs 'replan_period_s'"),
    ({"replan_period_s": 2.0, "replan_tolerance_m": -1.0}, "'replan_tolerance_m' must be a number > 0"),
    ({"replan_period_s": 2.0, "replan_tolerance_mps": "fast"}, "'replan_tolerance_mps' must be a number"),
    ({"replan_period_s": 2.0, "replan_tolerance_mps": True}, "'replan_tolerance_mps' must be a number"),
    ({"replan_period_s": 2.0, "replan_tolerance_m": float("nan")}, "'replan_tolerance_m' must be"),
])
def test_bad_tolerances_are_refused_naming_the_option(options, match):
    with pytest.raises(ConfigError, match=match):
        create_method("1+n+1", Params(), options)


def test_tolerances_switch_the_event_triggered_mode_on():
    assert not create_method("1+n+1", Params(), {"replan_period_s": 2.0}).event_triggered
    assert create_method("1+n", Params(), {"replan_period_s": 2.0,
                                           "replan_tolerance_mps": 0.5}).event_triggered


@pytest.mark.parametrize("bad", [0, 2.5, True, "many"])
def test_bad_solver_cache_bound_is_refused_naming_the_option(bad):
    with pytest.raises(ConfigError, match="'max_cached_solvers' must be an integer >= 1 or null"):
        create_method("1+n+1", Params(), {"max_cached_solvers": bad})


@pytest.mark.parametrize("bad", [0, -1.0, float("inf"), True, "big"])
def test_bad_cost_scale_is_refused_naming_the_option(bad):
    with pytest.raises(ConfigError, match="'cost_scale' must be a number > 0 or null"):
        create_method("1+n+1", Params(), {"cost_scale": bad})


def test_cost_scale_and_intervals_reach_the_coordinator():
    default = create_method("1+n+1", Params(), {}).coordinator.options.ocp
    method = create_method("1+n", Params(), {"cost_scale": 10, "n_intervals": 30})
    ocp = method.coordinator.options.ocp
    assert (ocp.cost_scale, ocp.n_intervals) == (10.0, 30)
    assert default.cost_scale != 10.0 and default.n_intervals != 30


@pytest.mark.parametrize("key", ["exact_cav_states", "record_problems", "members_lead_again"])
@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_bool_options_are_refused_naming_the_option(key, bad):
    with pytest.raises(ConfigError, match=f"'{key}' must be true or false"):
        create_method("1+n+1", Params(), {key: bad})


def test_short_platoon_intervals_reach_the_coordinator():
    method = create_method("1+n+1", Params(), {"short_platoon_intervals": 20, "short_platoon_max_guided": 3,
                                                "n_intervals": 40})
    c = method.coordinator
    assert (c.options.short_platoon_intervals, c.options.short_platoon_max_guided) == (20, 3)
    from cloud_coordinator.dynamics import PlatoonModel
    assert c.ocp_options_for(PlatoonModel(3, True, Params())).n_intervals == 20
    assert c.ocp_options_for(PlatoonModel(4, True, Params())).n_intervals == 40
    default = create_method("1+n+1", Params(), {}).coordinator
    assert default.ocp_options_for(PlatoonModel(1, True, Params())).n_intervals == 25
    assert default.ocp_options_for(PlatoonModel(2, True, Params())).n_intervals == 50
    off = create_method("1+n", Params(), {"short_platoon_intervals": None}).coordinator
    assert off.ocp_options_for(PlatoonModel(0, False, Params())).n_intervals == 50


def test_exact_cav_states_reaches_the_coordinator():
    assert create_method("1+n+1", Params(), {}).coordinator.options.ocp.exact_cav_states is True
    method = create_method("1+n", Params(), {"exact_cav_states": False})
    assert method.coordinator.options.ocp.exact_cav_states is False


@pytest.mark.parametrize("key, bad, want", [
    ("n_intervals", 1, "an integer >= 2 or null"),
    ("n_intervals", 2.7, "an integer >= 2 or null"),
    ("n_intervals", "abc", "an integer >= 2 or null"),
    ("short_platoon_intervals", 1, "an integer >= 2 or null"),
    ("short_platoon_intervals", True, "an integer >= 2 or null"),
    ("short_platoon_max_guided", -1, "an integer >= 0,"),
    ("short_platoon_max_guided", None, "an integer >= 0,"),
    ("ahead_gap_time_s", -5, "a number >= 0 or null"),
    ("ahead_gap_time_s", "long", "a number >= 0 or null"),
    ("max_guided", True, "an integer >= 0,"),
    ("min_guided", 1.5, "an integer >= 0,"),
    ("max_retries", -1, "an integer >= 0,"),
    ("time_budget_s", True, "a number > 0 or null"),
    ("replan_period_s", True, "a number > 0 or null"),
    ("missed_window_s", float("inf"), "a number > 0,"),
    ("max_iter", -1, "an integer >= 0 or null"),
])
def test_bad_numeric_options_are_refused_naming_the_option(key, bad, want):
    # each of these was once accepted silently (a bool as a number, 2.7 cut to 2, a negative
    # gap time) or reached the solver as a traceback
    with pytest.raises(ConfigError, match=f"method '1\\+n\\+1': option '{key}' must be {want}"):
        create_method("1+n+1", Params(), {key: bad})


def test_min_guided_above_max_guided_is_refused_at_start():
    with pytest.raises(ConfigError, match="'min_guided' \\(25\\) must not exceed 'max_guided' \\(20\\)"):
        create_method("1+n", Params(), {"min_guided": 25})
    assert create_method("1+n", Params(), {"min_guided": 20}).opts["min_guided"] == 20


def test_gap_time_zero_is_allowed_and_reaches_the_method():
    assert create_method("1+n+1", Params(), {"ahead_gap_time_s": 0}).timing.ahead_gap_time_s == 0.0
    # null: no fixed gap time, SUMO's safe gap at v* behind the vehicle ahead
    assert create_method("1+n+1", Params()).timing.ahead_gap_time_s is None


def test_default_guidance_range_follows_h_c():
    # the range is where BLOV's forward term stops responding (h_c + 10 m), so it moves with h_c
    assert create_method("1+n+1", Params(), {}).max_gap_m == 30.0
    assert create_method("1+n+1", Params(h_c_m=25.0), {}).max_gap_m == 35.0
    assert create_method("1+n", Params(h_c_m=25.0), {"max_gap_m": 50}).max_gap_m == 50.0
