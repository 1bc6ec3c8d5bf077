"""Solver benchmark of the 1+n+1 platoon OCP: IPOPT (ours) vs fatrop vs a particle swarm.

    mixed-platoon benchmark [--quick] [--out benchmark.json] [--overwrite]
        [--n 2 4 10 20] [--horizons 15 25 40] [--repeats 3] [--pso-budget 60]
        [--pso-particles 200] [--solvers ipopt fatrop] [--fatrop-max-n 10]

Instances (paper-like, seeded): lead CAV 11.6 m/s x horizon before the stop line, headways
U(19, 25) m, speeds U(9, 11) m/s, n HDVs and a trailing CAV; the signal turns green at
t = horizon (so t_f - t_0 = horizon). For each solver, n and horizon, over ``--repeats`` seeds:

* cold: ``Coordinator.plan`` from the roll-out guess (solver wall time, iterations);
* warm: the MPC re-solve one node later, from the state the plan predicted, with the cold
  plan's warm start (what the closed loop does every control step);
* objective: the OCP's J (paper units: eq. 9 terminal terms + fuel [mL] + L1/quadratic
  penalties + regularisation) and ``objective_common``, the same J evaluated by the particle
  swarm's roll-out evaluator on the plan's controls (one scale for all solvers);
* max_violation: the largest soft-constraint violation of the cold plan over all families.

Growth (IPOPT): the cold solve at the 25 s horizon (or the first horizon given) for
``--growth-n`` guided vehicles and each ``--intervals`` N (time steps; 25, 50, 100 by default),
and the exponents k of least-squares fits ``time ~ n^k`` (over the solver rows, ``--n``) and
``time ~ N^k`` (over the N rows), of the whole solve and of one iteration (the iteration count
varies with the instance); k <= 1 is the issue's "linear growth".

The particle swarm (the paper's solver family; own implementation, cloud_coordinator.pso)
optimises the same control sequence with penalties for ``--pso-budget`` seconds on the seed-0
instance of each n at the 25 s horizon (or the first horizon given).

Simulation (``controller.analysis.simbench``; skipped with ``--no-sim``): simulated seconds per wall
second of a four-approach steady flow (500 veh/h per approach, MPR 0.5; one hour, 120 s with
``--quick``) at 0.1 s steps for plain SUMO (same command line, no controller) and for ``none``,
``1+n``, ``1+n+1``, ``1+n+1`` with a 2 s receding horizon, and ``1+n+1`` with the 2 s check
re-planning only off the plan (1 m, 0.5 m/s tolerances), and ``1+n+1`` with ``plan_latency_s`` 1 s
and ``"measured"``, one after another, each in a fresh
process, with its ratio to plain SUMO (wall and CPU time), its peak resident memory and its per-step
profile (ms per step in SUMO, the snapshot read, the actuator, the recorder, BLOV, the method); the
two latency runs' traffic (mean CZ time, idling, fuel over the span, trip duration, fuel per km,
completed trips, SUMO's safety counts) against the instant coordinator's (``sim.plan_latency``); and
the wall time of the same batch at ``--jobs 1`` and ``--jobs 2``.

``--no-ocp`` skips the solver part, ``--sim-methods`` picks the throughput runs (e.g. the
one-hour runs without the hour-long receding-horizon run).

Writes a JSON file (``--out``, default ./benchmark.json; an existing file is kept unless
``--overwrite``): ``{"schema", "created_utc", "config", "machine", "ocp": [...], "pso": [...],
"growth": {...}, "sim": {...}, "batch": {...}, "targets": [...]}``; ``targets`` (also printed last) holds
issue 19's targets with the value this invocation measured and whether it is met (:func:`target_rows`). ``--quick`` (n = 2, 4; horizons 15, 25;
one seed; PSO 2 s; fatrop for n = 2 only; growth n = 2, N = 25, 50) finishes in well under a minute. Exit status 0 on success,
2 for bad options (each named in a one-line error), an unusable ``--out`` (missing parent folder, a
folder, an existing file without ``--overwrite``; all checked before any work) or a failed final
write (the temporary file is removed).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import platform
import statistics
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import casadi
import numpy as np

from cloud_coordinator import Coordinator, CoordinatorOptions, Params, SignalWindow, SolverOptions
from cloud_coordinator.benchmark import advance_snapshot, paper_instance
from cloud_coordinator.ocp import OcpOptions
from cloud_coordinator.pso import PenaltyObjective, particle_swarm
from controller.analysis.simbench import (SIM_METHODS, TRAFFIC_METRICS, batch_scaling,
                                          simulation_throughput)
from controller.plugin import STEP_PHASES

#: the repository (for the commit recorded with the results)
ROOT = Path(__file__).resolve().parents[2]

SCHEMA = 1


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmark.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small run (< 1 min)")
    p.add_argument("--out", default="benchmark.json", help="JSON output file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--n", type=int, nargs="+", default=None, help="platoon sizes n")
    p.add_argument("--horizons", type=float, nargs="+", default=None, help="t_f - t_0 [s]")
    p.add_argument("--repeats", type=int, default=None, help="seeds per (solver, n, horizon)")
    p.add_argument("--solvers", nargs="+", default=None, choices=["ipopt", "fatrop"])
    p.add_argument("--fatrop-max-n", type=int, default=None, help="largest n solved by fatrop")
    p.add_argument("--pso-budget", type=float, default=None, help="PSO wall-clock budget [s]")
    p.add_argument("--pso-particles", type=int, default=200)
    p.add_argument("--intervals", type=int, nargs="+", default=None,
                   help="numbers of time steps N of the growth rows (default 25 50 100)")
    p.add_argument("--growth-n", type=int, default=None,
                   help="guided vehicles of the growth rows (default 4, 2 with --quick)")
    p.add_argument("--time-budget", type=float, default=300.0,
                   help="per-solve limit [s] (a slower solve is reported as a fallback)")
    p.add_argument("--no-sim", action="store_true", help="skip the simulation benchmarks")
    p.add_argument("--no-ocp", action="store_true",
                   help="skip the solver benchmarks (OCP and particle swarm)")
    p.add_argument("--sim-methods", nargs="+", default=None,
                   choices=list(SIM_METHODS),
                   help="runs of the throughput benchmark (default: all)")
    p.add_argument("--sim-end", type=float, default=None,
                   help="simulated seconds of the throughput runs (default 3600, 120 with --quick)")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _config(args: argparse.Namespace) -> dict:
    quick = args.quick

    def pick(value, quick_default, default):
        # ``is None``, not ``or``: an explicit 0 must reach check_config, not become the default
        return (quick_default if quick else default) if value is None else value

    return {
        "quick": quick,
        "n": pick(args.n, [2, 4], [2, 4, 10, 20]),
        "horizons_s": pick(args.horizons, [15.0, 25.0], [15.0, 25.0, 40.0]),
        "repeats": pick(args.repeats, 1, 3),
        "solvers": pick(args.solvers, ["ipopt", "fatrop"], ["ipopt", "fatrop"]),
        "fatrop_max_n": pick(args.fatrop_max_n, 2, 10),
        "pso_budget_s": pick(args.pso_budget, 2.0, 60.0),
        "pso_particles": args.pso_particles,
        "intervals": pick(args.intervals, [25, 50], [25, 50, 100]),
        "growth_n": pick(args.growth_n, 2, 4),
        "time_budget_s": args.time_budget,
    }


#: (config key, command-line option, kind, lower bound, what): "int" values are integers >= lower,
#: "float" values finite numbers > lower
_CHECKS = (
    ("n", "--n", "int", 0, "platoon sizes must be integers >= 0"),
    ("horizons_s", "--horizons", "float", 0.0, "horizons must be finite numbers > 0 [s]"),
    ("repeats", "--repeats", "int", 1, "must be an integer >= 1"),
    ("fatrop_max_n", "--fatrop-max-n", "int", 0, "must be an integer >= 0"),
    ("pso_budget_s", "--pso-budget", "float", 0.0, "must be a finite number > 0 [s]"),
    ("pso_particles", "--pso-particles", "int", 2, "must be an integer >= 2"),
    ("intervals", "--intervals", "int", 2, "numbers of time steps must be integers >= 2"),
    ("growth_n", "--growth-n", "int", 0, "must be an integer >= 0"),
    ("time_budget_s", "--time-budget", "float", 0.0, "must be a finite number > 0 [s]"),
)


def _ok(value, kind: str, lower) -> bool:
    if isinstance(value, bool):
        return False
    if kind == "int":
        return isinstance(value, int) and value >= lower
    return isinstance(value, (int, float)) and np.isfinite(value) and value > lower


def check_config(cfg: dict, sim_end: float | None = None) -> str | None:
    """The one-line error of the first bad option (naming it), or None if all are usable."""
    for key, option, kind, lower, what in _CHECKS:
        value = cfg[key]
        values = value if isinstance(value, (list, tuple)) else [value]
        if not values:
            return f"{option}: give at least one value"
        for v in values:
            if not _ok(v, kind, lower):
                return f"{option}: {what}, got {v!r}"
    if sim_end is not None and not _ok(sim_end, "float", 0.0):
        return f"--sim-end: must be a finite number > 0 [s], got {sim_end!r}"
    return None


def check_out(out: Path, overwrite: bool) -> str | None:
    """The one-line error if ``--out`` cannot be written (checked before any work), else None."""
    parent = out.parent
    if out.is_dir():
        return f"--out: {out} is a folder (give the JSON file's name)"
    if not parent.exists():
        return f"--out: the folder {parent} of {out} does not exist"
    if not parent.is_dir():
        return f"--out: {parent} (the folder of {out}) is not a folder"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"--out: the folder {parent} of {out} is not writable"
    if out.exists() and not overwrite:
        return f"--out: {out} exists (use --overwrite to replace it)"
    return None


def write_result(out: Path, text: str) -> str | None:
    """Write ``text`` to ``out`` through a temporary sibling; on failure remove it and return the
    one-line error (else None)."""
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, out)
    except OSError as exc:
        try:
            if tmp.is_file() or tmp.is_symlink():
                tmp.unlink()
        except OSError:
            pass
        return f"--out: cannot write {out} ({exc.strerror or exc})"
    return None


def _machine() -> dict:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                                text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "platform": platform.platform(), "cpu": cpu, "cpu_count": os.cpu_count(),
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "python": platform.python_version(), "numpy": np.__version__,
        "casadi": casadi.__version__, "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "git_commit": commit,
    }


def _instance(n: int, seed: int, horizon: float):
    snap = paper_instance(n, seed, lead_x_m=-11.6 * horizon)
    return snap, SignalWindow(horizon, horizon + 30.0, 90.0)


def _controls(plan) -> np.ndarray:
    cols = [plan.lead_accel] + ([plan.trailing_accel] if plan.trailing_accel is not None else [])
    return np.stack(cols, axis=1)


def _coordinator(solver: str, time_budget: float, n_intervals: int | None = None):
    ocp = OcpOptions(transcription="multiple_shooting") if solver == "fatrop" else OcpOptions()
    if n_intervals is not None:
        ocp = dataclasses.replace(ocp, n_intervals=n_intervals)
    opts = CoordinatorOptions(ocp=ocp, time_budget_s=time_budget,
                              solver=SolverOptions(backend=solver, max_wall_time_s=time_budget))
    return Coordinator(Params(), "1+n+1", opts)


def run_ocp(cfg: dict, log: logging.Logger) -> list[dict]:
    rows = []
    for solver in cfg["solvers"]:
        coord = _coordinator(solver, cfg["time_budget_s"])
        for n in cfg["n"]:
            if solver == "fatrop" and n > cfg["fatrop_max_n"]:
                continue
            t0 = time.perf_counter()
            coord.prepare([n])
            build_s = time.perf_counter() - t0
            backend, _ = coord.solver_for(coord.model_for(_instance(n, 0, 25.0)[0]))
            for horizon in cfg["horizons_s"]:
                runs = []
                for seed in range(cfg["repeats"]):
                    snap, signal = _instance(n, seed, horizon)
                    cold = coord.plan(snap, signal, 0.0)
                    dc = cold.diagnostics
                    run = {"seed": seed, "cold_ms": 1e3 * dc.wall_time_s, "iterations": dc.iterations,
                           "status": dc.status, "fallback": cold.fallback,
                           "objective": float(sum(dc.objective_terms.values())) if dc.objective_terms else None,
                           "max_violation": max(dc.violations.values(), default=0.0) if dc.violations else None,
                           "violations": dict(dc.violations)}
                    x0 = np.concatenate([snap.positions_m, snap.speeds_mps])
                    evaluator = PenaltyObjective(backend.ocp, x0, horizon, coord.v_star)
                    run["objective_common"] = float(evaluator(_controls(cold)[None])[0])
                    if not cold.fallback:
                        warm = coord.plan(advance_snapshot(cold, snap, 1), signal, float(cold.t_grid[1]),
                                          warm_start=cold.warm_start)
                        dw = warm.diagnostics
                        run.update(warm_ms=1e3 * dw.wall_time_s, warm_iterations=dw.iterations,
                                   warm_status=dw.status, warm_fallback=warm.fallback)
                    runs.append(run)
                    log.info("%s n=%d H=%.0f seed=%d: cold %.0f ms (%d it, %s), warm %s ms",
                             solver, n, horizon, seed, run["cold_ms"], run["iterations"],
                             run["status"], f"{run.get('warm_ms', float('nan')):.0f}")

                def med(key):
                    vals = [r[key] for r in runs if r.get(key) is not None]
                    return float(statistics.median(vals)) if vals else None

                rows.append({
                    "solver": solver, "n": n, "horizon_s": horizon,
                    "n_intervals": backend.ocp.options.n_intervals,
                    "transcription": backend.ocp.options.transcription, "build_s": build_s,
                    "cold_ms_median": med("cold_ms"), "warm_ms_median": med("warm_ms"),
                    "iterations": med("iterations"), "warm_iterations": med("warm_iterations"),
                    "objective": med("objective"), "objective_common": med("objective_common"),
                    "max_violation": max((r["max_violation"] for r in runs
                                          if r["max_violation"] is not None), default=None),
                    "fallbacks": sum(bool(r["fallback"]) for r in runs), "runs": runs,
                })
    return rows


def growth_exponent(sizes, times) -> float | None:
    """Least-squares slope k of log(time) against log(size): time ~ size^k (None if < 2 sizes)."""
    pts = [(float(x), float(t)) for x, t in zip(sizes, times)
           if x is not None and x > 0 and t is not None and t > 0]
    if len({x for x, _ in pts}) < 2:
        return None
    x, t = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, t, 1)[0])


def _per_iteration(row: dict) -> float | None:
    if row.get("cold_ms_median") is None or not row.get("iterations"):
        return None
    return row["cold_ms_median"] / row["iterations"]


def run_growth(cfg: dict, ocp_rows: list[dict], log: logging.Logger) -> dict:
    """Cold solves over N (time steps) at one n, and the growth exponents in n and in N."""
    horizon = 25.0 if 25.0 in cfg["horizons_s"] else cfg["horizons_s"][0]
    n = cfg["growth_n"]
    rows = []
    for N in cfg["intervals"]:
        coord = _coordinator("ipopt", cfg["time_budget_s"], N)
        coord.prepare([n])
        runs = []
        for seed in range(cfg["repeats"]):
            snap, signal = _instance(n, seed, horizon)
            d = coord.plan(snap, signal, 0.0).diagnostics
            runs.append((1e3 * d.wall_time_s, d.iterations))
        row = {"n": n, "horizon_s": horizon, "n_intervals": N,
               "cold_ms_median": float(statistics.median(r[0] for r in runs)),
               "iterations": float(statistics.median(r[1] for r in runs))}
        row["ms_per_iteration"] = _per_iteration(row)
        rows.append(row)
        log.info("growth n=%d N=%d: cold %.0f ms, %.0f it", n, N, row["cold_ms_median"],
                 row["iterations"])
    by_n = [r for r in ocp_rows if r["solver"] == "ipopt" and r["horizon_s"] == horizon]

    def fit(sizes, cold_ms, per_iteration):
        return {"sizes": sizes, "exponent_solve": growth_exponent(sizes, cold_ms),
                "exponent_per_iteration": growth_exponent(sizes, per_iteration)}

    return {
        "horizon_s": horizon, "rows": rows,
        "n": fit([r["n"] for r in by_n], [r["cold_ms_median"] for r in by_n],
                 [_per_iteration(r) for r in by_n]),
        "intervals": fit([r["n_intervals"] for r in rows], [r["cold_ms_median"] for r in rows],
                         [r["ms_per_iteration"] for r in rows]),
    }


def print_growth(growth: dict) -> None:
    print()
    print(f"{'growth':<7} {'n':>3} {'H[s]':>5} {'N':>5} {'cold_ms':>9} {'it':>4} {'ms/it':>7}")
    for r in growth["rows"]:
        print(f"{'ipopt':<7} {r['n']:>3} {r['horizon_s']:>5.0f} {r['n_intervals']:>5} "
              f"{r['cold_ms_median']:>9.0f} {r['iterations']:>4.0f} "
              f"{_fmt(r['ms_per_iteration'], '.1f'):>7}")
    for key, label in (("n", "n"), ("intervals", "N")):
        g = growth[key]
        print(f"cold solve ~ {label}^{_fmt(g['exponent_solve'], '.2f')}, one iteration ~ "
              f"{label}^{_fmt(g['exponent_per_iteration'], '.2f')} (over {label} = "
              f"{', '.join(str(x) for x in g['sizes'])}; linear is 1)")


def run_pso(cfg: dict, ocp_rows: list[dict], log: logging.Logger) -> list[dict]:
    horizon = 25.0 if 25.0 in cfg["horizons_s"] else cfg["horizons_s"][0]
    coord = _coordinator("ipopt", cfg["time_budget_s"])
    out = []
    for n in cfg["n"]:
        snap, _ = _instance(n, 0, horizon)
        backend, _ = coord.solver_for(coord.model_for(snap))
        ocp, prm = backend.ocp, coord.params
        x0 = np.concatenate([snap.positions_m, snap.speeds_mps])
        evaluator = PenaltyObjective(ocp, x0, horizon, coord.v_star)
        guess = ocp.initial_guess(x0, horizon, coord.v_star).controls
        res = particle_swarm(evaluator, prm.a_min_mps2, prm.a_max_mps2, cfg["pso_budget_s"],
                             particles=cfg["pso_particles"], seed=0, init=guess)
        terms = evaluator.terms(res.controls[None])
        ref = next((r for r in ocp_rows if r["solver"] == "ipopt" and r["n"] == n
                    and r["horizon_s"] == horizon), None)
        ref_run = ref["runs"][0] if ref else None
        out.append({
            "n": n, "horizon_s": horizon, "budget_s": cfg["pso_budget_s"],
            "particles": cfg["pso_particles"], "objective": res.objective,
            "objective_terms": {k: float(v[0]) for k, v in terms.items()},
            "iterations": res.iterations, "evaluations": res.evaluations,
            "wall_s": res.wall_time_s, "guess_objective": float(evaluator(guess[None])[0]),
            "ipopt_objective_common": ref_run["objective_common"] if ref_run else None,
            "ipopt_cold_ms": ref_run["cold_ms"] if ref_run else None,
        })
        log.info("pso n=%d: %.6g after %d iterations (%.1f s)", n, res.objective, res.iterations,
                 res.wall_time_s)
    return out


def _fmt(v, spec=".0f"):
    return "-" if v is None else format(v, spec)


def print_tables(ocp_rows: list[dict], pso_rows: list[dict]) -> None:
    print(f"{'solver':<7} {'n':>3} {'H[s]':>5} {'build_s':>8} {'cold_ms':>9} {'it':>4} "
          f"{'warm_ms':>8} {'wit':>4} {'objective':>12} {'obj_common':>12} {'max_viol':>9} fb")
    for r in ocp_rows:
        print(f"{r['solver']:<7} {r['n']:>3} {r['horizon_s']:>5.0f} {r['build_s']:>8.2f} "
              f"{_fmt(r['cold_ms_median']):>9} {_fmt(r['iterations']):>4} "
              f"{_fmt(r['warm_ms_median']):>8} {_fmt(r['warm_iterations']):>4} "
              f"{_fmt(r['objective'], '.6g'):>12} {_fmt(r['objective_common'], '.6g'):>12} "
              f"{_fmt(r['max_violation'], '.3f'):>9} {r['fallbacks']}")
    print()
    print(f"{'PSO':<7} {'n':>3} {'H[s]':>5} {'budget_s':>8} {'iters':>6} {'objective':>12} "
          f"{'guess':>12} {'ipopt(common)':>14} {'ipopt_ms':>9}")
    for r in pso_rows:
        print(f"{'pso':<7} {r['n']:>3} {r['horizon_s']:>5.0f} {r['budget_s']:>8.1f} "
              f"{r['iterations']:>6} {r['objective']:>12.6g} {r['guess_objective']:>12.6g} "
              f"{_fmt(r['ipopt_objective_common'], '.6g'):>14} {_fmt(r['ipopt_cold_ms']):>9}")


def run_sim(args: argparse.Namespace, log: logging.Logger) -> tuple[dict, dict]:
    """Throughput against plain SUMO, peak memory and batch scaling (controller.analysis.simbench)."""
    end = args.sim_end if args.sim_end is not None else (120.0 if args.quick else 3600.0)
    log.info("simulation throughput, %.0f s of demand", end)
    sim = simulation_throughput(end_s=end, methods=tuple(args.sim_methods or SIM_METHODS))
    log.info("batch scaling")
    batch = batch_scaling(n_runs=2 if args.quick else 4, end_s=60.0 if args.quick else 300.0)
    return sim, batch


def print_sim(sim: dict, batch: dict) -> None:
    d = sim["demand"]
    print(f"\nsimulation: {d['kind']}, {d['veh_per_hour_per_approach']:.0f} veh/h per approach, "
          f"{d['end_s']:.0f} s at {d['step_s']} s steps")
    print(f"{'run':<16} {'wall_s':>8} {'sim_s/wall_s':>13} {'x plain':>8} {'peak_MB':>8} {'plans':>6} "
          f"{'fallbacks':>9} {'solves_s':>9} {'builds_s':>9}")
    for name, r in sim["runs"].items():
        ratio = 1.0 if name == "plain_sumo" else sim["ratio_to_plain"][name]
        print(f"{name:<16} {r['wall_s']:>8.1f} {r['sim_s_per_wall_s']:>13.1f} {ratio:>8.2f} "
              f"{r['peak_rss_mb']:>8.0f} {_fmt(r.get('plans')):>6} {_fmt(r.get('fallbacks')):>9} "
              f"{_fmt(r.get('solve_s_total'), '.1f'):>9} {_fmt(r.get('build_s_total'), '.1f'):>9}")
    cpu = sim.get("cpu_ratio_to_plain") or {}
    if cpu:
        print("CPU time (the processes' own, less sensitive to other load) x plain: "
              + ", ".join(f"{name} {ratio:.2f}" for name, ratio in cpu.items()))
    print("(snapshot_only: plain SUMO read every step by the controller's snapshot reader, no "
          "control; solves_s: all solver calls; builds_s: building OCPs and solvers, once per "
          "platoon structure; the rest of wall_s is SUMO, the snapshot, BLOV and the plan checks)")
    print_step_profile(sim.get("step_profile_ms") or {})
    print_latency(sim.get("plan_latency") or {})
    for name, r in sim["runs"].items():
        st = r.get("solve_times")
        if st and st["count"]:
            print(f"{name} per plan: median {st['median_ms']:.0f} ms, 95th percentile "
                  f"{st['p95_ms']:.0f} ms, max {st['max_ms']:.0f} ms; slower than 100 ms "
                  f"{100 * st['over_100ms']:.1f} %, than 1 s {100 * st['over_1000ms']:.1f} %")
    for name, r in sim["runs"].items():
        if r.get("fallback_reasons"):
            print(f"{name} fallbacks: " + ", ".join(f"{k} {v}" for k, v in r["fallback_reasons"].items()))
    print(f"batch of {batch['n_runs']} x {batch['end_s']:.0f} s ({batch['method']}): --jobs 1 "
          f"{batch['jobs1_wall_s']:.1f} s, --jobs 2 {batch['jobs2_wall_s']:.1f} s "
          f"(speed-up {batch['speedup_jobs2']:.2f})")


def print_step_profile(profile: dict) -> None:
    """The per-step profile table: ms per simulation step by phase (simbench.step_profile)."""
    if not profile:
        return
    phases = [p for p in ("sumo", *STEP_PHASES[1:], "other", "total")
              if any(p in row for row in profile.values())]
    print("\nper-step profile [ms per step]: sumo = SUMO's step (and the run loop), subscription_results = "
          "libsumo's result calls, snapshot = the reader's Python, method = on_step/on_control, "
          "other = start-up and output")
    print(f"{'run':<16} " + " ".join(f"{p[:13]:>13}" for p in phases))
    for name, row in profile.items():
        print(f"{name:<16} " + " ".join(f"{_fmt(row.get(p), '.3f'):>13}" for p in phases))


#: issue 19's targets: (name, what it is measured on, limit, unit)
TARGETS: tuple[tuple[str, str, float, str], ...] = (
    ("snapshot_only", "wall time x plain SUMO", 1.3, "x"),
    ("none", "wall time x plain SUMO", 1.6, "x"),
    ("1+n+1", "wall time x plain SUMO", 3.0, "x"),
    ("1+n+1_receding", "wall time x plain SUMO", 20.0, "x"),
    ("1+n+1 plans", "95th percentile of the closed-loop solve times", 50.0, "ms"),
    ("1+n+1 plans", "slowest closed-loop solve", 500.0, "ms"),
    ("n = 10, 25 s", "IPOPT cold solve (median of the seeds)", 1000.0, "ms"),
    ("plan_latency_s", "largest |change| of CZ time, idling, span fuel against latency 0", 2.0, "%"),
    ("plan_latency_s", "collisions, emergency braking and teleports added", 0.0, "events"),
)


def target_rows(ocp_rows: list[dict], sim: dict | None) -> list[dict]:
    """Each of :data:`TARGETS` with the value this invocation measured (None where it measured
    nothing for it: a part skipped, a run not chosen) and whether it is met (value <= limit)."""
    runs = (sim or {}).get("runs", {})
    ratio = (sim or {}).get("ratio_to_plain", {})
    solve = (runs.get("1+n+1") or {}).get("solve_times") or {}
    cold = [r["cold_ms_median"] for r in ocp_rows
            if r["solver"] == "ipopt" and r["n"] == 10 and r["horizon_s"] == 25.0]
    latency = list(((sim or {}).get("plan_latency") or {}).values())
    change = [abs(row["change_pct"][k]) for row in latency for k in ("cz_time_s", "idle_s", "span_fuel_ml")
              if row["change_pct"][k] is not None]
    values = [ratio.get("snapshot_only"), ratio.get("none"), ratio.get("1+n+1"), ratio.get("1+n+1_receding"),
              solve.get("p95_ms"), solve.get("max_ms"), cold[0] if cold and cold[0] is not None else None,
              max(change) if change else None,
              sum(max(0, e) for row in latency for e in row["added_safety_events"].values()) if latency else None]
    return [{"target": name, "measure": what, "limit": limit, "unit": unit, "value": value,
             "met": None if value is None else bool(value <= limit)}
            for (name, what, limit, unit), value in zip(TARGETS, values)]


def print_targets(rows: list[dict]) -> None:
    print("\nissue 19's targets (met: value <= limit; '-' not measured in this invocation):")
    for r in rows:
        met = "-" if r["met"] is None else ("met" if r["met"] else "NOT met")
        print(f"  {r['target']:<16} {r['measure']:<66} {_fmt(r['value'], '.2f'):>9} <= "
              f"{r['limit']:g} {r['unit']:<6} {met}")


def print_latency(comparison: dict) -> None:
    """The plan_latency_s table (simbench.latency_comparison): traffic against an instant coordinator."""
    if not comparison:
        return
    print("\nplan_latency_s against an instant coordinator (1+n+1), change in % of its per-vehicle means "
          "(issue 19's target: within 2 %, no added collision):")
    print(f"{'run':<24} {'latency med/max s':>18} " + " ".join(f"{k:>13}" for k in TRAFFIC_METRICS)
          + f" {'completed':>9} {'added events':>13}")
    for name, row in comparison.items():
        lat = f"{_fmt(row['plan_latency_median_s'], '.3f')}/{_fmt(row['plan_latency_max_s'], '.3f')}"
        print(f"{name:<24} {lat:>18} "
              + " ".join(f"{_fmt(row['change_pct'][k], '+.2f'):>13}" for k in TRAFFIC_METRICS)
              + f" {row['completed_change']:>+9d} {sum(row['added_safety_events'].values()):>+13d}")


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        stream=sys.stderr, format="%(message)s")
    log = logging.getLogger("benchmark")
    out = Path(args.out)
    cfg = _config(args)
    # every option and the output path are checked before any work
    error = check_config(cfg, args.sim_end) or check_out(out, args.overwrite)
    if error:
        print(f"benchmark.py: {error}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    machine = _machine()
    ocp_rows = [] if args.no_ocp else run_ocp(cfg, log)
    pso_rows = [] if args.no_ocp else run_pso(cfg, ocp_rows, log)
    growth = None if args.no_ocp else run_growth(cfg, ocp_rows, log)
    sim = batch = None
    if not args.no_sim:
        sim, batch = run_sim(args, log)
    machine["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    result = {"schema": SCHEMA, "created_utc": datetime.now(timezone.utc).isoformat(),
              "config": cfg, "machine": machine, "ocp": ocp_rows, "pso": pso_rows,
              "growth": growth, "total_s": time.perf_counter() - t0}
    if sim is not None:
        result["sim"], result["batch"] = sim, batch
    result["targets"] = target_rows(ocp_rows, sim)
    if ocp_rows or pso_rows:
        print_tables(ocp_rows, pso_rows)
    if growth is not None:
        print_growth(growth)
    if sim is not None:
        print_sim(sim, batch)
    print_targets(result["targets"])
    error = write_result(out, json.dumps(result, indent=1, default=float))
    if error:
        print(f"benchmark.py: {error}", file=sys.stderr)
        return 2
    print(f"\nwrote {out} ({result['total_s']:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
