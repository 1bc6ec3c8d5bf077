"""Solve-time benchmark of the Coordinator on paper-like instances.

Run: ``python -m cloud_coordinator.benchmark --n 4 10 20 --horizon 25 --repeats 3``

or, on the problems a closed-loop run recorded (method option ``record_problems: true``):
``python -m cloud_coordinator.benchmark --replay RUN/plan_problems.jsonl [--ipopt KEY=VALUE ...]``
prints, per platoon structure, the solve times and iterations of the replay next to the
recording's (see :mod:`.problems`).

For each n: one "1+n+1" platoon (lead 11.6 m/s x horizon before the stop line,
headways U(19, 25) m, speeds U(9, 11) m/s, seeded), the signal's green starting at
``t_now + horizon``. Reports the solver build time (once per n), and the median over
``--repeats`` seeds of the cold solve (roll-out guess) and of a warm re-solve of the same
instance from the cold plan's warm start. Logs go to stderr; the table to stdout.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import time
from dataclasses import replace

import numpy as np

from .coordinator import Coordinator, CoordinatorOptions
from .params import Params
from .platoon import PlatoonSnapshot, PlanVehicle
from .problems import ProblemFileError, coordinator_for, read_problems, replay, summarise
from .solvers import SolverOptions
from .timing import SignalWindow


def paper_instance(n: int, seed: int, lead_x_m: float = -290.0) -> PlatoonSnapshot:
    """Headways U(19, 25) m, speeds U(9, 11) m/s, lead and trailing CAVs, n HDVs between."""
    rng = np.random.default_rng(seed)
    m = n + 2
    x = lead_x_m - np.concatenate([[0.0], np.cumsum(rng.uniform(19.0, 25.0, m - 1))])
    v = rng.uniform(9.0, 11.0, m)
    veh = [PlanVehicle(f"veh{i}", "CAV" if i in (0, m - 1) else "HDV", float(x[i]), float(v[i]))
           for i in range(m)]
    return PlatoonSnapshot(veh[0], tuple(veh[1:-1]), veh[-1])


def advance_snapshot(plan, snap: PlatoonSnapshot, k: int) -> PlatoonSnapshot:
    """The snapshot at node k of a plan's prediction (as if the plant followed it exactly)."""
    xs = [plan.lead_position[k], *plan.guided_positions[k], plan.trailing_position[k]]
    vs = [plan.lead_speed[k], *plan.guided_speeds[k], plan.trailing_speed[k]]
    veh = [PlanVehicle(v.vehicle_id, v.kind, float(x), float(max(s, 0.0)))
           for v, x, s in zip(snap.vehicles, xs, vs)]
    return PlatoonSnapshot(veh[0], tuple(veh[1:-1]), veh[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[4, 10, 20])
    ap.add_argument("--horizon", type=float, default=25.0, help="t_f - t_now [s]")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--method", default="1+n+1", choices=["1+n+1", "1+n"])
    ap.add_argument("--budget", type=float, default=120.0, help="time budget per solve [s]")
    ap.add_argument("--replay", metavar="FILE", help="replay a recorded plan_problems.jsonl instead")
    ap.add_argument("--cold-only", action="store_true",
                    help="with --replay: skip the problems recorded with a warm start")
    ap.add_argument("--ipopt", metavar="KEY=VALUE", nargs="+", default=[],
                    help="with --replay: extra IPOPT options (numbers are parsed as numbers)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    if args.replay:
        try:
            return replay_main(args.replay, args.cold_only, _parse_options(args.ipopt))
        except (ProblemFileError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    opts = CoordinatorOptions(time_budget_s=args.budget,
                              solver=SolverOptions(max_wall_time_s=args.budget))
    coord = Coordinator(Params(), args.method, opts)
    signal = SignalWindow(args.horizon, args.horizon + 30.0, args.horizon + 60.0)
    print(f"method {args.method}, horizon {args.horizon} s, N = {opts.ocp.n_intervals}, "
          f"Radau degree {opts.ocp.collocation_degree}")
    print("n  build_s | cold: status iters wall_s (median) | warm, same instance | "
          "warm, one node later from the predicted state")
    for n in args.n:
        t0 = time.perf_counter()
        coord.prepare([n])
        build = time.perf_counter() - t0
        cold, warm, shifted = [], [], []
        for seed in range(args.repeats):
            snap = paper_instance(n, seed, lead_x_m=-11.6 * args.horizon)
            p1 = coord.plan(snap, signal, 0.0)
            p2 = coord.plan(snap, signal, 0.0, warm_start=p1.warm_start)
            cold.append(p1.diagnostics)
            warm.append(p2.diagnostics)
            if not p1.fallback:
                p3 = coord.plan(advance_snapshot(p1, snap, 1), signal, float(p1.t_grid[1]),
                                warm_start=p1.warm_start)
                shifted.append(p3.diagnostics)
        def summary(ds):
            statuses = ",".join(sorted({d.status for d in ds}))
            return (f"{statuses} {statistics.median(d.iterations for d in ds):.0f} "
                    f"{statistics.median(d.wall_time_s for d in ds):.3f}"
                    f" (fallbacks {sum(d.fallback_reason is not None for d in ds)})")
        print(f"{n:<3d} {build:6.2f} | {summary(cold)} | {summary(warm)} | "
              f"{summary(shifted) if shifted else '-'}", flush=True)
        for d in cold:
            print(f"      cold iters {d.iterations} wall {d.wall_time_s:.3f} s, max violations "
                  + ", ".join(f"{k} {v:.2f}" for k, v in d.violations.items()), flush=True)
    return 0


def _parse_options(items: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--ipopt: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = int(value)
        except ValueError:
            try:
                out[key] = float(value)
            except ValueError:
                out[key] = value
    return out


def replay_main(path: str, cold_only: bool = False, ipopt: dict | None = None) -> int:
    """Replay a problem file and print the per-structure table (recorded vs replayed)."""
    header, problems = read_problems(path)
    coord = coordinator_for(header, source=path)
    if ipopt:
        solver = replace(coord.options.solver, extra={**coord.options.solver.extra, **ipopt})
        coord = Coordinator(coord.params, coord.method, replace(coord.options, solver=solver))
    results = replay(problems, coord, include_warm=not cold_only)
    summary = summarise(results)
    recorded = {r.index: p.recorded for p, r in ((problems[r.index], r) for r in results)}
    print(f"{path}: {len(problems)} problems ({header['method']}), replayed {len(results)}"
          f"{' (cold only)' if cold_only else ''}; IPOPT extra options: {ipopt or {}}")
    print("structure  count warm | replay: total_ms median_ms max_ms iters(med/max) fallbacks "
          "| recorded: total_ms fallbacks")
    for key, fig in [*summary["by_structure"].items(), ("all", summary["total"])]:
        idx = [r.index for r in results
               if key == "all" or f"{r.n_guided}{'+T' if r.has_trailing else ''}" == key]
        rec_ms = sum(float(recorded[i].get("wall_time_ms", 0.0)) for i in idx)
        rec_fb = sum(bool(recorded[i].get("fallback", False)) for i in idx)
        print(f"{key:<10s} {fig['count']:5d} {fig['warm']:4d} | {fig['solve_ms_total']:9.0f} "
              f"{fig['solve_ms_median']:8.1f} {fig['solve_ms_max']:7.0f} "
              f"{fig['iterations_median']:5.0f}/{fig['iterations_max']:<4d} {fig['fallbacks']:4d} "
              f"| {rec_ms:9.0f} {rec_fb:4d}")
    print(f"solver builds: {summary['total']['build_ms_total'] / 1e3:.2f} s (not in the solve times)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
