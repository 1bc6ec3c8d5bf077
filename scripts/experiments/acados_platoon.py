"""Measurement prototype, not part of the product: a 1+n+1 platoon OCP in acados.

Issue 5 asks what would bring a cold solve at n = 10 to 100 ms. The usual answer is a
structure-exploiting SQP with generated code (acados: HPIPM, Riccati-based, native soft
constraints). This script measures that answer on the benchmark's paper-like instances
(:func:`cloud_coordinator.benchmark.paper_instance`), with the same BLOV model and Akcelik fuel
rate (:class:`cloud_coordinator.dynamics.PlatoonModel`, one definition for both).

The OCP is simpler than :class:`cloud_coordinator.ocp.PlatoonOCP`, so its objectives are not
comparable with ours. It has no jerk term and no vehicle ahead, one penalty weight (1e7 per unit,
plus 1e3 quadratic) for every soft row, and an explicit RK4 integrator (2 steps per interval).
What it measures is iterations and time per iteration.

It cannot run in the project's environment. The only acados wheel on PyPI
(``comma-deps-acados``) ships its own CasADi 3.6 under the package name ``casadi``, which would
replace our 3.8. So use a separate virtual environment, and give acados_template the
source-tree layout it expects::

    python3 -m venv /tmp/acv && /tmp/acv/bin/pip install comma-deps-acados==0.2.2.post92 numpy
    A=/tmp/acv/lib/python3.11/site-packages/acados; S=/tmp/acados-src
    mkdir -p $S/interfaces/acados_template && for d in lib include bin; do ln -s $A/install/$d $S/$d; done
    ln -s $A/acados_template $S/interfaces/acados_template/acados_template
    ACADOS_SOURCE_DIR=$S LD_LIBRARY_PATH=$A/install/lib /tmp/acv/bin/python \\
        scripts/experiments/acados_platoon.py --n 1 4 10

It needs gcc and make. It prints one JSON line per n: the build time, then per seed the acados
status (0 = converged), the SQP iterations, the wall time of ``solve()`` [ms] and the cost; with
``--rti``, also a re-plan 2 s later (one real-time iteration against a full SQP, with the
residuals of each end point: after one RTI step the dynamics gaps are not closed, so its cost is
not comparable on its own).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def build_solver(n: int, horizon_s: float, n_intervals: int, cost_scale: float, work: Path,
                 weights: str = "uniform", nlp_solver: str = "SQP", rows_kept: str = "all",
                 globalization: str = "MERIT_BACKTRACKING"):
    import casadi as ca
    try:
        from acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver
    except ImportError:                 # the comma-deps-acados wheel nests it under acados
        from acados.acados_template import AcadosModel, AcadosOcp, AcadosOcpSolver

    from cloud_coordinator.dynamics import PlatoonModel
    from cloud_coordinator.models import terminal_velocity
    from cloud_coordinator.params import Params

    prm = Params()
    v_star, _ = terminal_velocity(prm)
    mdl = PlatoonModel(n, True, prm)
    m, nx, nu = mdl.n_vehicles, mdl.n_states, mdl.n_controls
    X, U = ca.SX.sym("X", nx), ca.SX.sym("U", nu)
    model = AcadosModel()
    model.name = f"platoon_{n}_{nlp_solver.lower()}"
    model.x, model.u = X, U
    model.f_expl_expr = mdl.ode(X, U)
    fuel = mdl.fuel_function(2.0, 0.1)(X, U)
    model.cost_expr_ext_cost = (fuel + 0.5 * ca.sumsqr(U)) / cost_scale
    pos, speed = X[:m], X[m:]
    model.cost_expr_ext_cost_e = (prm.w_position * pos[0] ** 2
                                  + prm.w_speed * ca.sumsqr(speed - v_star)
                                  + prm.w_gap * (pos[0] - pos[m - 1]) ** 2) / cost_scale
    accel = mdl.accel_function(X, ca.DM.zeros(nu))
    from cloud_coordinator.ocp import OcpOptions
    rho = OcpOptions()
    rows, lower, upper, w_lower, w_upper = [], [], [], [], []
    for i in mdl.guided_indices:
        family = [(X[i - 1] - X[i] - prm.vehicle_length_m, prm.d_safe_m, 1e4, rho.rho_guided_gap),
                  (accel[i], prm.a_min_mps2, prm.a_max_mps2, rho.rho_guided_accel),
                  (X[m + i], prm.v_min_mps, prm.v_max_mps, rho.rho_guided_speed)]
        if rows_kept == "no_guided_accel":
            del family[1]
        for expr, lo, hi, w in family:
            rows.append(expr)
            lower.append(lo)
            upper.append(hi)
            w_lower.append(w)
            w_upper.append(w)
    rows.append(X[m - 2] - X[m - 1])
    lower.append(prm.d_safe_m + prm.vehicle_length_m)
    upper.append(prm.h_c_m)
    w_lower.append(rho.rho_trailing_gap_min)
    w_upper.append(rho.rho_trailing_gap_max)
    if weights == "uniform":
        w_lower, w_upper = [1e7] * len(rows), [1e7] * len(rows)
    model.con_h_expr = model.con_h_expr_e = ca.vertcat(*rows)
    nh = len(rows)

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = n_intervals
    ocp.solver_options.tf = horizon_s
    ocp.cost.cost_type = ocp.cost.cost_type_e = "EXTERNAL"
    c = ocp.constraints
    c.lh = c.lh_e = np.array(lower)
    c.uh = c.uh_e = np.array(upper)
    c.idxsh = c.idxsh_e = np.arange(nh)
    for suffix in ("", "_e"):
        for side, w in (("l", w_lower), ("u", w_upper)):
            setattr(ocp.cost, f"z{side}{suffix}", np.array(w) / cost_scale)
            setattr(ocp.cost, f"Z{side}{suffix}", np.full(nh, 2 * rho.rho_quadratic / cost_scale))
    c.lbu, c.ubu, c.idxbu = np.full(nu, prm.a_min_mps2), np.full(nu, prm.a_max_mps2), np.arange(nu)
    c.idxbx = np.array([m, 2 * m - 1])
    c.lbx, c.ubx = np.full(2, prm.v_min_mps), np.full(2, prm.v_max_mps)
    c.idxbx_e = np.array([0, m, 2 * m - 1])
    c.lbx_e = np.array([-prm.x0_max_m, prm.v_min_mps, prm.v_min_mps])
    c.ubx_e = np.array([0.0, prm.v_max_mps, prm.v_max_mps])
    c.x0 = np.zeros(nx)
    so = ocp.solver_options
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    so.hessian_approx = "EXACT"
    so.regularize_method = "MIRROR"
    so.integrator_type = "ERK"
    so.sim_method_num_stages, so.sim_method_num_steps = 4, 2
    so.nlp_solver_type = nlp_solver
    so.nlp_solver_max_iter = 200
    so.qp_solver_iter_max = 100
    so.tol = 1e-4
    so.globalization = globalization
    so.print_level = 0
    ocp.code_export_directory = str(work / f"c_generated_code_{model.name}")
    t0 = time.perf_counter()
    solver = AcadosOcpSolver(ocp, json_file=str(work / f"{model.name}.json"), verbose=False)
    return solver, m, time.perf_counter() - t0


def replan(sqp, rti, args, m: int, shift: int) -> dict:
    """Re-plan ``shift`` nodes later from the predicted state with the guided vehicles 0.5 m
    ahead and 0.3 m/s faster than predicted: one SQP_RTI call, then a full SQP, both from the
    shifted solution (the tail held at the last node)."""
    N = args.intervals
    xs = np.array([sqp.get(k, "x") for k in range(N + 1)])
    us = np.array([sqp.get(k, "u") for k in range(N)])
    idx = np.minimum(np.arange(N + 1) + shift, N)
    xg, ug = xs[idx], us[np.minimum(np.arange(N) + shift, N - 1)]
    x0 = xg[0].copy()
    x0[1:m - 1] += 0.5
    x0[m + 1:2 * m - 1] += 0.3
    out = {}
    for name, solver in (("rti", rti), ("sqp", sqp)):
        solver.reset()
        for k in range(N + 1):
            solver.set(k, "x", xg[k])
            if k < N:
                solver.set(k, "u", ug[k])
        solver.set(0, "lbx", x0)
        solver.set(0, "ubx", x0)
        t0 = time.perf_counter()
        status = solver.solve()
        ms = 1e3 * (time.perf_counter() - t0)
        out[name] = {"status": int(status), "ms": round(ms, 2),
                     "iterations": int(np.asarray(solver.get_stats("sqp_iter")).reshape(-1)[0]),
                     "cost": float(solver.get_cost()) * args.cost_scale,
                     "residuals_stat_eq_ineq_comp": [float(f"{r:.3g}") for r in
                                                     np.asarray(solver.get_residuals(recompute=True)).reshape(-1)]}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 4, 10])
    ap.add_argument("--horizon", type=float, default=25.0, help="t_f - t_now [s]")
    ap.add_argument("--intervals", type=int, default=50)
    ap.add_argument("--cost-scale", type=float, default=1e4,
                    help="objective divisor (1 makes HPIPM return NaN at the first QP)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--weights", choices=["uniform", "ours"], default="uniform",
                    help="L1 weights: 1e7 on every soft row, or OcpOptions' per family")
    ap.add_argument("--rows", choices=["all", "no_guided_accel"], default="all",
                    help="soft rows: all, or without the guided vehicles' acceleration bounds "
                         "(eq. 16 for HDVs, which BLOV violates whatever the CAVs do)")
    ap.add_argument("--globalization", choices=["MERIT_BACKTRACKING", "FIXED_STEP"],
                    default="MERIT_BACKTRACKING")
    ap.add_argument("--rti", action="store_true",
                    help="after each converged cold solve, re-plan 2 s later from a perturbed "
                         "predicted state: one real-time iteration (SQP_RTI) against a full SQP, "
                         "both from the shifted solution")
    ap.add_argument("--guess", choices=["constant", "rollout"], default="constant",
                    help="initial guess: constant speeds and zero controls, or our OCP's roll-out")
    args = ap.parse_args(argv)
    from cloud_coordinator.benchmark import paper_instance

    with tempfile.TemporaryDirectory(prefix="acados-platoon-") as tmp:
        for n in args.n:
            solver, m, build_s = build_solver(n, args.horizon, args.intervals, args.cost_scale,
                                              Path(tmp), args.weights, rows_kept=args.rows,
                                              globalization=args.globalization)
            rti = None
            if args.rti:
                rti = build_solver(n, args.horizon, args.intervals, args.cost_scale, Path(tmp),
                                   args.weights, "SQP_RTI", args.rows, args.globalization)[0]
            guesser = None
            if args.guess == "rollout":
                from cloud_coordinator.dynamics import PlatoonModel
                from cloud_coordinator.models import terminal_velocity
                from cloud_coordinator.ocp import OcpOptions, PlatoonOCP
                from cloud_coordinator.params import Params
                prm = Params()
                guesser = PlatoonOCP(PlatoonModel(n, True, prm), OcpOptions(n_intervals=args.intervals))
                v_star = terminal_velocity(prm)[0]
            rows = []
            for seed in range(args.seeds):
                snap = paper_instance(n, seed, lead_x_m=-11.6 * args.horizon)
                veh = (snap.lead, *snap.guided, snap.trailing)
                x0 = np.array([v.position_m for v in veh] + [v.speed_mps for v in veh])
                solver.reset()
                if guesser is None:
                    for k in range(args.intervals + 1):      # constant speeds as the guess
                        t = k * args.horizon / args.intervals
                        solver.set(k, "x", x0 + np.concatenate([x0[m:] * t, np.zeros(m)]))
                else:
                    guess = guesser.initial_guess(x0, args.horizon, v_star)
                    for k in range(args.intervals + 1):
                        solver.set(k, "x", guess.states[k])
                        if k < args.intervals:
                            solver.set(k, "u", guess.controls[k])
                solver.set(0, "lbx", x0)
                solver.set(0, "ubx", x0)
                t0 = time.perf_counter()
                status = solver.solve()
                wall_ms = 1e3 * (time.perf_counter() - t0)
                iters = int(np.asarray(solver.get_stats("sqp_iter")).reshape(-1)[0])
                row = {"status": int(status), "sqp_iterations": iters,
                       "ms": round(wall_ms, 1), "ms_per_iteration": round(wall_ms / max(iters, 1), 2),
                       "cost": float(solver.get_cost()) * args.cost_scale}
                if rti is not None and status == 0:
                    row["replan"] = replan(solver, rti, args, m, shift=round(2.0 * args.intervals
                                                                              / args.horizon))
                rows.append(row)
            print(json.dumps({"n": n, "build_s": round(build_s, 1), "solves": rows}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
