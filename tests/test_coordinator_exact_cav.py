"""OcpOptions.exact_cav_states: the CAVs' inner collocation states as closed-form expressions.

The CAVs are double integrators under a piecewise-constant acceleration, so Radau collocation of
degree >= 2 reproduces their states exactly; eliminating those states must leave the same NLP
(same optimum) with fewer variables and rows. Real CasADi/IPOPT solves."""

import numpy as np
import pytest

from cloud_coordinator import Coordinator, CoordinatorOptions, Params, SignalWindow, SolverOptions
from cloud_coordinator.benchmark import paper_instance
from cloud_coordinator.dynamics import PlatoonModel
from cloud_coordinator.ocp import OcpOptions, PlatoonOCP
from cloud_coordinator.params import TABLE1_W_GAP
from cloud_coordinator.platoon import PlatoonSnapshot

# Table 1's omega_3: the two formulations are one NLP, and on these instances they reach the same
# optimum with it; with the default w_gap 0 the full one stopped at a worse local optimum (J 1609,
# a terminal speed error, against 82) on the n = 2 instance
PRM = Params(w_gap=TABLE1_W_GAP)
SIGNAL = SignalWindow(next_green_start_s=25.0, next_red_start_s=55.0, cycle_s=90.0)


@pytest.mark.parametrize("n, trailing", [(0, False), (0, True), (2, True), (3, False)])
def test_elimination_removes_exactly_the_cav_inner_variables_and_rows(n, trailing):
    N, d = 20, 3
    model = PlatoonModel(n, trailing, PRM)
    full = PlatoonOCP(model, OcpOptions(n_intervals=N, exact_cav_states=False))
    exact = PlatoonOCP(model, OcpOptions(n_intervals=N))
    cav_states = 2 * len(model.controlled_indices)
    assert exact.eliminates_cav_states and not full.eliminates_cav_states
    assert full.layout.n_w - exact.layout.n_w == N * (d - 1) * cav_states
    # d collocation rows per CAV state and interval become one gap row
    assert full.layout.n_g - exact.layout.n_g == N * (d - 1) * cav_states


def test_degree_one_keeps_every_state_a_variable():
    model = PlatoonModel(1, True, PRM)
    ocp = PlatoonOCP(model, OcpOptions(n_intervals=10, collocation_degree=1))
    assert not ocp.eliminates_cav_states
    full = PlatoonOCP(model, OcpOptions(n_intervals=10, collocation_degree=1, exact_cav_states=False))
    assert ocp.layout.n_w == full.layout.n_w


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_exact_cav_states_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="OcpOptions.exact_cav_states"):
        OcpOptions(exact_cav_states=bad)


@pytest.mark.parametrize("n, trailing", [(0, True), (2, True)])
def test_pack_and_unpack_rebuild_the_cav_inner_states(n, trailing):
    """The roll-out guess (RK4: exact for a double integrator) survives pack/unpack, although
    only the guided vehicles' inner states are NLP variables."""
    snap = paper_instance(n, 1)
    model = PlatoonModel(n, trailing, PRM)
    ocp = PlatoonOCP(model, OcpOptions(n_intervals=25))
    members = (snap.lead, *snap.guided, snap.trailing)
    x0 = np.array([v.position_m for v in members] + [v.speed_mps for v in members])
    guess = ocp.initial_guess(x0, 25.0, 10.0)
    back = ocp.unpack(ocp.pack(guess))
    np.testing.assert_allclose(back.states, guess.states, atol=1e-12)
    np.testing.assert_allclose(back.controls, guess.controls, atol=1e-12)
    np.testing.assert_allclose(back.inner, guess.inner, atol=1e-9)


def _plan(snap, exact, method="1+n+1"):
    c = Coordinator(PRM, method, CoordinatorOptions(
        ocp=OcpOptions(exact_cav_states=exact, cost_scale=10.0), time_budget_s=60.0,
        solver=SolverOptions(max_wall_time_s=60.0)))
    plan = c.plan(snap, SIGNAL, 0.0)
    assert not plan.fallback, plan.diagnostics.fallback_reason
    return plan


@pytest.mark.parametrize("n, method", [(0, "1+n+1"), (2, "1+n+1"), (2, "1+n")])
def test_elimination_gives_the_same_plan(n, method):
    """Both formulations converged (cost_scale 10): the same objective and trajectories."""
    snap = paper_instance(n, 0)
    if method == "1+n":
        snap = PlatoonSnapshot(snap.lead, snap.guided, None)
    ref, new = _plan(snap, False, method), _plan(snap, True, method)
    j_ref = sum(ref.diagnostics.objective_terms.values())
    j_new = sum(new.diagnostics.objective_terms.values())
    assert j_new == pytest.approx(j_ref, rel=2e-3)
    np.testing.assert_allclose(new.lead_speed, ref.lead_speed, atol=0.1)
    np.testing.assert_allclose(new.guided_speeds, ref.guided_speeds, atol=0.1)
    if method == "1+n+1":
        np.testing.assert_allclose(new.trailing_speed, ref.trailing_speed, atol=0.1)


def test_eliminated_plan_integrates_the_cavs_exactly():
    """The CAV gap rows are the exact double-integrator step: x' = x + v dt + u dt^2 / 2."""
    plan = _plan(paper_instance(2, 2), True)
    dt = np.diff(plan.t_grid)
    for x, v, u in ((plan.lead_position, plan.lead_speed, plan.lead_accel),
                    (plan.trailing_position, plan.trailing_speed, plan.trailing_accel)):
        np.testing.assert_allclose(v[1:], v[:-1] + u * dt, atol=1e-6)
        np.testing.assert_allclose(x[1:], x[:-1] + v[:-1] * dt + 0.5 * u * dt ** 2, atol=1e-6)


@pytest.mark.parametrize("trailing", [False, True])
def test_guess_without_guided_vehicles_is_the_rk4_roll_out(trailing):
    """Without guided vehicles the guess integrates the CAVs in closed form; the RK4 roll-out
    to the collocation points gives the same states."""
    snap = paper_instance(0, 3)
    model = PlatoonModel(0, trailing, PRM)
    ocp = PlatoonOCP(model, OcpOptions(n_intervals=30))
    members = (snap.lead, snap.trailing) if trailing else (snap.lead,)
    x0 = np.array([v.position_m for v in members] + [v.speed_mps for v in members])
    ahead = (np.linspace(-200.0, 60.0, 31), np.full(31, 9.0))
    guess = ocp.initial_guess(x0, 28.0, 10.0, ahead)
    dt = 28.0 / 30
    for k in range(30):
        rk4 = np.asarray(ocp._interval_points(guess.states[k], guess.controls[k], dt))
        np.testing.assert_allclose(rk4[:, -1], guess.states[k + 1], rtol=0, atol=1e-9)
        np.testing.assert_allclose(rk4[:, :-1].T, guess.inner[k], rtol=0, atol=1e-9)
