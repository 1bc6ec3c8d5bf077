"""Alternative transcriptions and back-ends (multiple shooting, fatrop), the particle-swarm
baseline's evaluator, and scripts/benchmark.py's output guard. Real CasADi solves, small n."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cloud_coordinator import Coordinator, CoordinatorOptions, Params, SignalWindow, SolverOptions
from cloud_coordinator.benchmark import paper_instance
from cloud_coordinator.ocp import OcpOptions
from cloud_coordinator.pso import PenaltyObjective, particle_swarm

ROOT = Path(__file__).resolve().parent.parent
PRM = Params()
SIGNAL = SignalWindow(next_green_start_s=25.0, next_red_start_s=55.0, cycle_s=90.0)


def instance(n, seed=0):
    """Paper-like initial state (headways 19-25 m, speeds 9-11 m/s, lead 290 m before the line):
    the benchmark's instances."""
    return paper_instance(n, seed)


def coordinator(backend="ipopt", transcription="collocation"):
    # the paper's eq. 16 (no band above the safe gap): on this instance both transcriptions find
    # the same optimum; with the default band they stop at two local optima (J 148.6k by
    # collocation, 165.4k by multiple shooting, measured at the commit that added the band)
    return Coordinator(PRM, "1+n+1", CoordinatorOptions(
        ocp=OcpOptions(transcription=transcription, trailing_gap_band_m=None), time_budget_s=30.0,
        solver=SolverOptions(backend=backend, max_wall_time_s=30.0)))


@pytest.fixture(scope="module")
def reference():
    c = coordinator()
    snap = instance(1)
    return c, snap, c.plan(snap, SIGNAL, 0.0)


@pytest.mark.parametrize("backend, transcription", [("ipopt", "multiple_shooting"),
                                                     ("fatrop", "multiple_shooting")])
def test_shooting_backends_agree_with_collocation(reference, backend, transcription):
    _, snap, ref = reference
    plan = coordinator(backend, transcription).plan(snap, SIGNAL, 0.0)
    d = plan.diagnostics
    assert not plan.fallback, d.fallback_reason
    assert d.hard_violations["rollout_mismatch_m"] < 0.05     # RK4, 2 sub-steps vs 8
    j_ref = sum(ref.diagnostics.objective_terms.values())
    j = sum(d.objective_terms.values())
    assert j == pytest.approx(j_ref, rel=0.02)
    np.testing.assert_allclose(plan.lead_position, ref.lead_position, atol=0.5)
    assert max(d.violations.values()) <= max(ref.diagnostics.violations.values()) + 0.05


def test_options_validation():
    with pytest.raises(ValueError, match="backend"):
        SolverOptions(backend="snopt")
    with pytest.raises(ValueError, match="transcription"):
        OcpOptions(transcription="pseudospectral")
    with pytest.raises(ValueError, match="shooting_symbolic"):
        OcpOptions(shooting_symbolic="DM")


def test_penalty_objective_matches_the_ocp_on_a_plan(reference):
    c, snap, plan = reference
    backend, _ = c.solver_for(c.model_for(snap))
    x0 = np.concatenate([snap.positions_m, snap.speeds_mps])
    ev = PenaltyObjective(backend.ocp, x0, 25.0, c.v_star)
    U = np.stack([plan.lead_accel, plan.trailing_accel], axis=1)[None]
    terms = ev.terms(U)
    ocp_terms = plan.diagnostics.objective_terms
    for key in ("terminal_position", "terminal_speed", "terminal_gap", "fuel_ml", "regularisation"):
        assert terms[key][0] == pytest.approx(ocp_terms[key], rel=0.02, abs=1.0), key
    assert terms["hard"][0] == 0.0
    # the roll-out reproduces the plan's predicted states
    xs, vs, _ = ev.rollout(U)
    np.testing.assert_allclose(xs[0, :, 0], plan.lead_position, atol=1e-6)
    np.testing.assert_allclose(vs[0, :, -1], plan.trailing_speed, atol=1e-6)


def test_particle_swarm_improves_on_its_guess(reference):
    c, snap, _ = reference
    backend, _ = c.solver_for(c.model_for(snap))
    x0 = np.concatenate([snap.positions_m, snap.speeds_mps])
    ev = PenaltyObjective(backend.ocp, x0, 25.0, c.v_star)
    guess = backend.ocp.initial_guess(x0, 25.0, c.v_star).controls
    res = particle_swarm(ev, PRM.a_min_mps2, PRM.a_max_mps2, budget_s=30.0, particles=20,
                         seed=1, init=guess, max_iterations=15)
    assert res.iterations == 15 and res.controls.shape == guess.shape
    assert res.objective <= float(ev(guess[None])[0])
    assert np.all(res.controls >= PRM.a_min_mps2) and np.all(res.controls <= PRM.a_max_mps2)


def test_benchmark_script_refuses_to_overwrite(tmp_path):
    out = tmp_path / "benchmark.json"
    out.write_text(json.dumps({"keep": True}))
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick",
                           "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "exists" in proc.stderr
    assert json.loads(out.read_text()) == {"keep": True}


def test_solver_cache_bound_drops_the_least_recently_used_structure():
    coord = Coordinator(PRM, "1+n+1", CoordinatorOptions(max_cached_solvers=2))
    coord.prepare([0, 1, 2])
    assert coord.cached_structures == (("1+n+1", 1, True), ("1+n+1", 2, True))
    assert coord.solvers_dropped == 1
    # a hit makes a structure the most recently used
    _, build_s = coord.solver_for(coord.model_for(instance(1)))
    assert build_s == 0.0
    assert coord.cached_structures == (("1+n+1", 2, True), ("1+n+1", 1, True))
    # the dropped structure is rebuilt, and it plans like a never-dropped one
    plan = coord.plan(instance(0), SIGNAL, 0.0)
    assert plan.diagnostics.build_time_s > 0.0 and not plan.fallback
    assert coord.cached_structures == (("1+n+1", 1, True), ("1+n+1", 0, True))
    reference = Coordinator(PRM, "1+n+1").plan(instance(0), SIGNAL, 0.0)
    assert np.array_equal(plan.lead_speed, reference.lead_speed)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "4"])
def test_solver_cache_bound_must_be_a_positive_integer(bad):
    from cloud_coordinator.coordinator import CoordinatorError

    with pytest.raises(CoordinatorError, match="max_cached_solvers"):
        CoordinatorOptions(max_cached_solvers=bad)


@pytest.mark.parametrize("x0_m, v0_mps, green_s", [(-290.0, 10.0, 25.0), (-280.0, 8.0, 20.0)])
def test_smaller_cost_scale_converges_a_lone_cav_plan(x0_m, v0_mps, green_s):
    """IPOPT's tolerances apply to J / cost_scale: with cost_scale = 10 a lone CAV's plan is within
    0.1 % of a tol = 1e-9 re-solve (the L1 slack penalty, which only holds interior-point slacks of
    about 1e-7, is left out of the comparison)."""
    from cloud_coordinator.platoon import PlatoonSnapshot, PlanVehicle

    snap = PlatoonSnapshot(PlanVehicle("cav", "CAV", x0_m, v0_mps), (), None)
    signal = SignalWindow(green_s, green_s + 30.0, 90.0)

    def cost(cost_scale, tol):
        c = Coordinator(PRM, "1+n+1", CoordinatorOptions(
            ocp=OcpOptions(cost_scale=cost_scale), solver=SolverOptions(tol=tol, acceptable_tol=tol)))
        plan = c.plan(snap, signal, 0.0)
        assert not plan.fallback, plan.diagnostics.fallback_reason
        return sum(v for k, v in plan.diagnostics.objective_terms.items() if k != "penalty")

    reference = cost(1e4, 1e-9)
    assert cost(10.0, 1e-4) == pytest.approx(reference, rel=1e-3)
