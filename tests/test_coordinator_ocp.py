"""Optimal control (eq. 8-20) through the Coordinator: real CasADi/IPOPT solves on fixed instances."""

import numpy as np
import pytest

from cloud_coordinator import (
    Coordinator, CoordinatorOptions, Params, PlatoonSnapshot, SignalWindow, SolverOptions,
    PlanVehicle, blov_acceleration,
)
from cloud_coordinator.benchmark import paper_instance
from cloud_coordinator.dynamics import PlatoonModel
from cloud_coordinator.ocp import OcpOptions

PRM = Params()
SIGNAL = SignalWindow(next_green_start_s=25.0, next_red_start_s=55.0, cycle_s=90.0)
OPTS = CoordinatorOptions(time_budget_s=60.0, solver=SolverOptions(max_wall_time_s=60.0))


def instance(n, seed=0):
    """Paper-like initial state (headways 19-25 m, speeds 9-11 m/s, lead 290 m before the line):
    the benchmark's instances."""
    return paper_instance(n, seed)


def plant(plan, snap, p, dt=0.005, trailing_law="plan"):
    """Independent fine-step reference: explicit RK4 at dt on the BLOV model (numpy path), the
    CAVs' piecewise-constant accelerations from the plan. trailing_law: "plan" (controlled
    trailing CAV), "ov" (uncontrolled trailing vehicle following with OV, p = 1) or "none"."""
    veh = snap.vehicles if trailing_law != "none" else snap.vehicles[:-1]
    x = np.array([v.position_m for v in veh])
    v = np.array([v.speed_mps for v in veh])
    m = len(x)
    tg = plan.t_grid
    N = len(tg) - 1
    sub = int(round((tg[1] - tg[0]) / dt))
    h = (tg[1] - tg[0]) / sub
    p_ov = p.replace(p=1.0)

    def acc(x, v, k):
        a = np.empty(m)
        a[0] = plan.lead_accel[k]
        for i in range(1, m):
            hb = x[i] - x[i + 1] if i + 1 < m else np.inf
            a[i] = blov_acceleration(v[i], x[i - 1] - x[i], hb, p)
        if trailing_law == "plan":
            a[-1] = plan.trailing_accel[k]
        elif trailing_law == "ov":
            a[-1] = blov_acceleration(v[-1], x[-2] - x[-1], np.inf, p_ov)
        return a

    out = [np.concatenate([x, v])]
    for k in range(N):
        for _ in range(sub):
            k1x, k1v = v, acc(x, v, k)
            k2x, k2v = v + h / 2 * k1v, acc(x + h / 2 * k1x, v + h / 2 * k1v, k)
            k3x, k3v = v + h / 2 * k2v, acc(x + h / 2 * k2x, v + h / 2 * k2v, k)
            k4x, k4v = v + h * k3v, acc(x + h * k3x, v + h * k3v, k)
            x = x + h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            v = v + h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        out.append(np.concatenate([x, v]))
    return np.array(out)


def predicted(plan):
    cols_x = [plan.lead_position[:, None], plan.guided_positions]
    cols_v = [plan.lead_speed[:, None], plan.guided_speeds]
    if plan.trailing_id is not None:
        cols_x.append(plan.trailing_position[:, None])
        cols_v.append(plan.trailing_speed[:, None])
    return np.hstack(cols_x + cols_v)


def terminal_cost(states, v_star, p):
    """Eq. 9 on a full (n+2)-vehicle state at t_f."""
    m = states.shape[0] // 2
    x, v = states[:m], states[m:]
    return (p.w_position * x[0] ** 2 + p.w_speed * np.sum((v - v_star) ** 2)
            + p.w_gap * (x[0] - x[-1]) ** 2)


@pytest.fixture(scope="module")
def coord():
    return Coordinator(PRM, "1+n+1", OPTS)


@pytest.fixture(scope="module")
def coord_1n():
    return Coordinator(PRM, "1+n", OPTS)


@pytest.fixture(scope="module")
def plans(coord):
    return {n: (instance(n), coord.plan(instance(n), SIGNAL, 0.0)) for n in (0, 4, 10)}


@pytest.mark.parametrize("n", [0, 4, 10])
def test_1n1_solves_and_meets_terminal_conditions(plans, n):
    snap, plan = plans[n]
    d = plan.diagnostics
    assert not plan.fallback, d.fallback_reason
    assert d.success and d.iterations > 0 and d.wall_time_s > 0
    assert plan.t_f == pytest.approx(25.0) and plan.t_grid[-1] == pytest.approx(25.0)
    assert plan.trailing_id == snap.trailing.vehicle_id and len(plan.guided_ids) == n
    # lead ends between x_star - x0_max and x_star (eq. 19)
    assert -PRM.x0_max_m - 1e-3 <= plan.lead_position[-1] <= 1e-3
    # terminal speeds near v*
    assert abs(plan.lead_speed[-1] - plan.v_star) < 0.5
    assert abs(plan.trailing_speed[-1] - plan.v_star) < 0.5
    if n:
        assert np.max(np.abs(plan.guided_speeds[-1] - plan.v_star)) < 1.5
    # hard CAV bounds
    for a in (plan.lead_accel, plan.trailing_accel):
        assert a.min() >= PRM.a_min_mps2 - 1e-6 and a.max() <= PRM.a_max_mps2 + 1e-6
    for v in (plan.lead_speed, plan.trailing_speed):
        assert v.min() >= -1e-6 and v.max() <= PRM.v_max_mps + 1e-6
    # safety gap (15) along the predicted trajectory, every vehicle behind the lead
    xs = predicted(plan)[:, : n + 2]
    gaps = xs[1:, :-1] - xs[1:, 1:] - PRM.vehicle_length_m
    assert gaps.min() >= PRM.d_safe_m - 1e-3
    # diagnostics report every soft family and the objective terms
    assert set(d.objective_terms) >= {"terminal_position", "terminal_speed", "terminal_gap",
                                      "fuel_ml", "penalty"}
    assert "trailing_gap_max" in d.violations
    assert d.fuel_smoothing_error_ml >= 0


@pytest.mark.parametrize("n", [0, 4, 10])
def test_prediction_matches_fine_step_resimulation(plans, n):
    snap, plan = plans[n]
    ref = plant(plan, snap, PRM)
    pred = predicted(plan)
    m = n + 2
    assert np.max(np.abs(ref[:, :m] - pred[:, :m])) < 0.1      # positions [m]
    assert np.max(np.abs(ref[:, m:] - pred[:, m:])) < 0.1      # speeds [m/s]


def test_1n1_terminal_cost_not_worse_than_1n(coord, coord_1n, plans):
    snap, plan_a = plans[4]
    plan_b = coord_1n.plan(snap, SIGNAL, 0.0)
    assert not plan_b.fallback, plan_b.diagnostics.fallback_reason
    assert plan_b.trailing_id is None and plan_b.trailing_accel is None
    assert -PRM.x0_max_m - 1e-3 <= plan_b.lead_position[-1] <= 1e-3
    # 1+n predicts with p = 1 (no backward-looking effect): its own re-simulation agrees ...
    ref_b_model = plant(plan_b, snap, PRM.replace(p=1.0), trailing_law="none")
    assert np.max(np.abs(ref_b_model - predicted(plan_b))) < 0.1
    # ... and both plans are judged on the same plant (BLOV p = 0.9, all n + 2 vehicles; the
    # 1+n trailing vehicle is uncontrolled and follows with OV)
    j_a = terminal_cost(plant(plan_a, snap, PRM)[-1], plan_a.v_star, PRM)
    j_b = terminal_cost(plant(plan_b, snap, PRM, trailing_law="ov")[-1], plan_b.v_star, PRM)
    assert j_a <= j_b


def test_warm_start_resolve(coord, plans):
    snap, plan = plans[10]
    again = coord.plan(snap, SIGNAL, 0.0, warm_start=plan.warm_start)
    d = again.diagnostics
    # the first warm solve of a structure builds its warm-start instance (and reports it)
    assert not again.fallback and d.warm_started and d.build_time_s > 0.0
    assert d.iterations < plan.diagnostics.iterations
    np.testing.assert_allclose(again.lead_speed, plan.lead_speed, atol=0.05)
    # half a step later, from the predicted state (shrinking horizon, new grid)
    k = 1
    veh = snap.vehicles
    pred = predicted(plan)
    m = len(veh)
    moved = [PlanVehicle(v.vehicle_id, v.kind, float(pred[k, i]), float(max(pred[k, m + i], 0.0)))
             for i, v in enumerate(veh)]
    snap2 = PlatoonSnapshot(moved[0], tuple(moved[1:-1]), moved[-1])
    t_now = float(plan.t_grid[k])
    later = coord.plan(snap2, SIGNAL, t_now, warm_start=plan.warm_start)
    assert not later.fallback and later.diagnostics.warm_started
    assert later.diagnostics.build_time_s == 0.0
    assert later.t_f == pytest.approx(25.0, abs=1e-6)


def test_solver_built_once_per_structure(coord, plans):
    keys = [k for k in coord._cache if k[0] == "1+n+1"]
    assert sorted(k[1] for k in keys) == [0, 4, 10]
    again = coord.plan(instance(4, seed=3), SIGNAL, 0.0)
    assert again.diagnostics.build_time_s == 0.0


def test_commanded_speed(plans):
    _, plan = plans[4]
    t = 0.5 * (plan.t_grid[3] + plan.t_grid[4])
    assert plan.commanded_speed(plan.lead_id, t) == pytest.approx(
        0.5 * (plan.lead_speed[3] + plan.lead_speed[4]))
    assert plan.commanded_speed(plan.trailing_id, 1e9) == pytest.approx(plan.trailing_speed[-1])
    assert plan.commanded_accel(plan.lead_id, t) == pytest.approx(plan.lead_accel[3])
    with pytest.raises(KeyError):
        plan.commanded_speed(plan.guided_ids[0], t)


def test_infeasible_instance_gives_flagged_fallback():
    # 10 m before a red line at 15 m/s: with a_min = -6 it cannot stop before the line (19).
    veh = [PlanVehicle("lead", "CAV", -10.0, 15.0), PlanVehicle("h1", "HDV", -32.0, 14.0),
           PlanVehicle("tail", "CAV", -54.0, 14.0)]
    snap = PlatoonSnapshot(veh[0], (veh[1],), veh[2])
    c = Coordinator(PRM, "1+n+1", CoordinatorOptions(time_budget_s=5.0,
                                                     solver=SolverOptions(max_iter=100)))
    plan = c.plan(snap, SignalWindow(20.0, 50.0, 90.0), 0.0)
    assert plan.fallback
    assert plan.diagnostics.fallback_reason
    assert plan.diagnostics.status != "Solve_Succeeded"
    # fallback: the lead brakes (within the hard bound), the trailing CAV keeps its bounds
    assert np.all(plan.lead_accel <= 1e-9) and np.all(plan.lead_accel >= PRM.a_min_mps2 - 1e-9)
    assert np.all(np.diff(plan.lead_speed) <= 1e-9)
    assert np.all(plan.trailing_speed >= -1e-9)
    assert plan.commanded_speed("lead", 1.0) < 15.0


def test_bad_timing_never_raises(coord):
    snap = instance(0)
    plan = coord.plan(snap, SignalWindow(10.0, 12.0), 0.0)   # unreachable window, no cycle
    assert plan.fallback and "cycle_s" in plan.diagnostics.fallback_reason
    past = PlatoonSnapshot(PlanVehicle("a", "CAV", 2.0, 10.0), (), PlanVehicle("b", "CAV", -20.0, 10.0))
    plan = coord.plan(past, SIGNAL, 0.0)
    assert plan.fallback and plan.diagnostics.fallback_reason


def test_model_rk4_step_matches_fine_reference():
    """The roll-out integrator (RK4, a few sub-steps) is stable and accurate at dt = 0.5 s."""
    model = PlatoonModel(3, True, PRM)
    step = model.integrator(8, None)
    rng = np.random.default_rng(1)
    x = -100 - np.concatenate([[0], np.cumsum(rng.uniform(19, 25, 4))])
    s = np.concatenate([x, rng.uniform(9, 11, 5)])
    fine = model.integrator(200, None)
    u = np.array([0.5, -0.5])
    a, b = s.copy(), s.copy()
    for _ in range(50):
        a = np.asarray(step(a, u, 0.5)[0]).ravel()
        b = np.asarray(fine(b, u, 0.5)[0]).ravel()
    assert np.max(np.abs(a - b)) < 1e-2


@pytest.mark.parametrize("n, trailing, eps", [(0, False, None), (3, True, 2.0)])
def test_fuel_function_is_the_models_fuel_rate(n, trailing, eps):
    """The SX Function the OCP builders call is the numpy/CasADi fuel_rate, value for value."""
    mdl = PlatoonModel(n, trailing, Params())
    rng = np.random.default_rng(4)
    fn = mdl.fuel_function(eps, None if eps is None else 0.1)
    assert fn is mdl.fuel_function(eps, None if eps is None else 0.1)   # cached
    for _ in range(5):
        m = mdl.n_vehicles
        x = np.concatenate([-50.0 - 21.0 * np.arange(m) + rng.uniform(-3.0, 3.0, m),
                            rng.uniform(0.0, 15.0, m)])
        u = rng.uniform(-3.0, 2.0, mdl.n_controls)
        want = float(mdl.fuel_rate(x, u, eps, None if eps is None else 0.1))
        assert float(fn(x, u)) == pytest.approx(want, rel=1e-12, abs=1e-12)


def test_interp_scalar_is_numpy_interp_bit_for_bit():
    """Plan.commanded_speed's scalar interpolation: numpy's interp on the same nodes, at nodes,
    between them, before and after the grid, with repeated values."""
    from cloud_coordinator.coordinator import interp_scalar
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(2, 60))
        t0 = rng.uniform(0.0, 3000.0)
        xp = t0 + np.linspace(0.0, rng.uniform(1.0, 60.0), n)
        fp = rng.uniform(0.0, 15.0, n)
        fp[rng.integers(0, n)] = fp[0]
        xs = np.concatenate([rng.uniform(xp[0] - 5.0, xp[-1] + 5.0, 40), xp,
                             t0 + np.round(rng.uniform(-1.0, 70.0, 20), 1)])
        got = [interp_scalar(float(x), xp.tolist(), fp.tolist()) for x in xs]
        np.testing.assert_array_equal(got, np.interp(xs, xp, fp))


def test_short_platoon_intervals_apply_by_structure():
    """short_platoon_intervals: N for platoons of at most short_platoon_max_guided guided vehicles,
    the default N for larger ones; real solves, one solver per structure as before."""
    from cloud_coordinator import CoordinatorError
    opts = CoordinatorOptions(time_budget_s=60.0, solver=SolverOptions(max_wall_time_s=60.0),
                              short_platoon_intervals=25, short_platoon_max_guided=1)
    c = Coordinator(PRM, "1+n+1", opts)
    short, longer = c.plan(instance(1), SIGNAL, 0.0), c.plan(instance(2), SIGNAL, 0.0)
    assert not short.fallback and not longer.fallback
    assert len(short.t_grid) == 26 and len(longer.t_grid) == 51
    assert short.t_f == pytest.approx(25.0, abs=1e-6) and longer.t_f == pytest.approx(25.0, abs=1e-6)
    assert -short.lead_position[-1] == pytest.approx(0.0, abs=1e-3)
    again = c.plan(instance(1, seed=2), SIGNAL, 0.0)
    assert again.diagnostics.build_time_s == 0.0 and len(again.t_grid) == 26
    for bad in ({"short_platoon_intervals": 1}, {"short_platoon_intervals": True},
                {"short_platoon_max_guided": -1}):
        with pytest.raises(CoordinatorError, match=next(iter(bad))):
            CoordinatorOptions(**bad)


def _coordinator(n_intervals, rescue, max_iter=300, rescue_max_iter=None):
    return Coordinator(PRM, "1+n+1", CoordinatorOptions(
        ocp=OcpOptions(n_intervals=n_intervals), time_budget_s=60.0,
        solver=SolverOptions(max_wall_time_s=60.0, max_iter=max_iter),
        short_platoon_intervals=None, rescue_intervals=rescue, rescue_max_iter=rescue_max_iter))


def test_rescue_solve_on_the_coarser_grid_after_a_failed_solve():
    """rescue_intervals: a solve that runs out of iterations is solved once more, cold, at the
    rescue N; the plan is the one a direct solve at that N gives, and the diagnostics add up both."""
    snap = instance(1)
    # which grid needs more iterations on this instance (measured, not assumed)
    direct = {N: _coordinator(N, None).plan(snap, SIGNAL, 0.0) for N in (25, 50)}
    iters = {N: p.diagnostics.iterations for N, p in direct.items()}
    assert not any(p.fallback for p in direct.values()) and iters[25] != iters[50]
    main_n, rescue_n = (25, 50) if iters[25] > iters[50] else (50, 25)
    cap = iters[main_n] - 1                 # the main grid fails, the rescue grid converges
    plan = _coordinator(main_n, rescue_n, max_iter=cap).plan(snap, SIGNAL, 0.0)
    d = plan.diagnostics
    assert not plan.fallback and len(plan.t_grid) == rescue_n + 1
    assert d.rescued_from == f"Maximum_Iterations_Exceeded after {cap} iterations"
    assert d.iterations == cap + iters[rescue_n]
    np.testing.assert_allclose(plan.lead_speed, direct[rescue_n].lead_speed, atol=1e-6)
    np.testing.assert_allclose(plan.trailing_speed, direct[rescue_n].trailing_speed, atol=1e-6)
    assert plan.warm_start is not None and plan.warm_start.key[-1] == "rescue"
    # without a rescue the same cap gives the fallback plan
    plain = _coordinator(main_n, None, max_iter=cap).plan(snap, SIGNAL, 0.0)
    assert plain.fallback and plain.diagnostics.rescued_from is None
    assert plain.diagnostics.fallback_reason == "solver:Maximum_Iterations_Exceeded"


def test_a_failed_rescue_gives_the_fallback_and_reports_both_solves():
    plan = _coordinator(50, 25, max_iter=3).plan(instance(2), SIGNAL, 0.0)
    d = plan.diagnostics
    assert plan.fallback and d.fallback_reason == "solver:Maximum_Iterations_Exceeded"
    assert d.rescued_from == "Maximum_Iterations_Exceeded after 3 iterations" and d.iterations == 6
    # no rescue where it would repeat the first solve: the same N, a cold first solve, the same limit
    same = _coordinator(25, 25, max_iter=3).plan(instance(2), SIGNAL, 0.0)
    assert same.fallback and same.diagnostics.rescued_from is None and same.diagnostics.iterations == 3


def test_a_rescue_on_the_same_grid_runs_with_its_own_limit():
    """A platoon whose N already is the rescue's (e.g. a short platoon at N = 25) is solved once more,
    cold, on that grid with rescue_max_iter, and converges where the first solve ran out."""
    direct = _coordinator(25, None).plan(instance(2), SIGNAL, 0.0)
    assert not direct.fallback and direct.diagnostics.iterations > 3
    plan = _coordinator(25, 25, max_iter=3, rescue_max_iter=300).plan(instance(2), SIGNAL, 0.0)
    d = plan.diagnostics
    assert not plan.fallback and d.rescued_from == "Maximum_Iterations_Exceeded after 3 iterations"
    assert d.iterations == 3 + direct.diagnostics.iterations and len(plan.t_grid) == 26
    np.testing.assert_allclose(plan.lead_speed, direct.lead_speed, atol=1e-6)


def test_rescue_intervals_is_checked():
    from cloud_coordinator import CoordinatorError
    for bad in (1, True, 2.5, "25"):
        with pytest.raises(CoordinatorError, match="rescue_intervals"):
            CoordinatorOptions(rescue_intervals=bad)


def test_no_rescue_after_a_solve_that_used_up_the_time_budget():
    """A real-time deadline (time_budget_s) holds for both solves together: a first solve stopped by
    the wall-clock limit is not solved again."""
    c = Coordinator(PRM, "1+n+1", CoordinatorOptions(
        ocp=OcpOptions(n_intervals=50), time_budget_s=1e-4,
        solver=SolverOptions(max_wall_time_s=1e-4), short_platoon_intervals=None, rescue_intervals=25))
    c.solver_for(c.model_for(instance(2)))             # built before, so the solve alone is timed
    plan = c.plan(instance(2), SIGNAL, 0.0)
    assert plan.fallback and plan.diagnostics.rescued_from is None
    assert "walltime" in plan.diagnostics.status.lower() or plan.diagnostics.fallback_reason == "time_budget"


def test_the_rescue_has_its_own_iteration_limit():
    """rescue_max_iter: the rescue solve may run longer than the main one (default 1000; None: the
    main limit). With the main limit too low for both grids, the larger rescue limit converges."""
    capped = _coordinator(50, 25, max_iter=3).plan(instance(2), SIGNAL, 0.0)
    assert capped.fallback and capped.diagnostics.iterations == 6
    longer = _coordinator(50, 25, max_iter=3, rescue_max_iter=300).plan(instance(2), SIGNAL, 0.0)
    d = longer.diagnostics
    assert not longer.fallback and d.rescued_from == "Maximum_Iterations_Exceeded after 3 iterations"
    assert 3 < d.iterations <= 303 and len(longer.t_grid) == 26
    assert CoordinatorOptions().rescue_max_iter == 1000
    from cloud_coordinator import CoordinatorError
    for bad in (-1, True, 2.5):
        with pytest.raises(CoordinatorError, match="rescue_max_iter"):
            CoordinatorOptions(rescue_max_iter=bad)
