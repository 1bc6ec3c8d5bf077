"""Simulation-side benchmarks: throughput against plain SUMO, batch scaling and peak memory.

Every measurement runs in a fresh Python process (libsumo holds one simulation per process, and a
fresh process gives an honest peak resident memory); figures are wall-clock seconds on whatever
machine runs them, so the ratios to plain SUMO measured in the same invocation are the numbers to
compare across machines.

- *plain SUMO*: the same SUMO command line (outputs, collision checks, step length) stepped through
  libsumo with no listener, no BLOV and no method;
- *snapshot only*: plain SUMO plus the controller's :class:`~controller.snapshot.SnapshotReader`
  read every step (its subscriptions, no BLOV, no recorder, no method): what reading the state
  costs before any control, the floor under every controlled run;
- *none / 1+n / 1+n+1 / 1+n+1_receding / 1+n+1_triggered* (event-triggered receding horizon): :func:`controller.runs.runner.run_one` on the same demand
  (snapshot, BLOV for HDVs, method, metrics and run folder included);
- *1+n+1_latency_1s / 1+n+1_latency_measured*: ``1+n+1`` with the method option ``plan_latency_s`` 1 s
  and ``"measured"`` (each plan applied a computing time later, in simulated time), whose traffic
  metrics and safety counts :func:`latency_comparison` sets against the instant coordinator's.

Each run also reports its CPU time (``cpu_s``, the process's own: less sensitive than the wall time to
other work on a shared machine, with ``cpu_ratio_to_plain``) and a per-step profile
(:func:`step_profile`: ms per step in SUMO, the snapshot read, the actuator, the recorder, BLOV, the
method, ...; from :attr:`controller.plugin.ControllerListener.step_profile_s`).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from controller.runs.config import RunConfig
from controller.runs.runner import sumo_command
from controller.runs.scenario import prepare_scenario
from sumo_scenarios.demand import flow_demand

log = logging.getLogger(__name__)

#: the repository: the bundled scenario, scripts/run_batch.py, and sys.path of the child processes
ROOT = Path(__file__).resolve().parents[2]

#: the methods measured, with their method options
SIM_METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "none": ("none", {}),
    "1+n": ("1+n", {}),
    "1+n+1": ("1+n+1", {}),
    "1+n+1_receding": ("1+n+1", {"replan_period_s": 2.0}),
    "1+n+1_triggered": ("1+n+1", {"replan_period_s": 2.0, "replan_tolerance_m": 1.0,
                                  "replan_tolerance_mps": 0.5}),
    "1+n+1_latency_1s": ("1+n+1", {"plan_latency_s": 1.0}),
    "1+n+1_latency_measured": ("1+n+1", {"plan_latency_s": "measured"}),
}

#: the runs of :func:`latency_comparison`, each compared with ``1+n+1`` (an instant coordinator)
LATENCY_RUNS: tuple[str, ...] = ("1+n+1_latency_1s", "1+n+1_latency_measured")

#: the traffic metrics of a run (``traffic`` of a run's result) that :func:`latency_comparison`
#: compares: per-vehicle means over the same vehicles' CZ, span and trips (metrics.json)
TRAFFIC_METRICS: tuple[str, ...] = ("cz_time_s", "idle_s", "span_fuel_ml", "trip_s", "fuel_g_per_km")

#: SUMO's safety counts (metrics.json ``safety``) a latency must not add to
SAFETY_COUNTS: tuple[str, ...] = ("collisions", "emergency_braking", "teleports")

_CHILD = r"""
import json, sys, time
sys.path.insert(0, {root!r})
spec = json.loads({spec!r})
t0 = time.perf_counter()
c0 = time.process_time()
if spec["kind"] == "plain":
    import libsumo
    libsumo.start(spec["cmd"])
    end = spec["end_s"]
    while libsumo.simulation.getTime() < end - 1e-6 and libsumo.simulation.getMinExpectedNumber() > 0:
        libsumo.simulationStep()
    sim_s = libsumo.simulation.getTime()
    libsumo.close()
    extra = {{}}
elif spec["kind"] == "snapshot":
    import libsumo
    from controller.snapshot import SnapshotReader, ZoneLayout
    libsumo.start(spec["cmd"])
    reader = SnapshotReader(libsumo, ZoneLayout.from_json(spec["zones"]))
    end = spec["end_s"]
    read_s = 0.0
    clock = time.perf_counter
    while libsumo.simulation.getTime() < end - 1e-6 and libsumo.simulation.getMinExpectedNumber() > 0:
        libsumo.simulationStep()
        r0 = clock()
        reader.read()
        read_s += clock() - r0
    sim_s = libsumo.simulation.getTime()
    libsumo.close()
    extra = {{"step_profile_s": {{"subscription_results": reader.results_s,
                                  "snapshot": read_s - reader.results_s}}}}
else:
    from controller.runs.config import RunConfig
    from controller.runs.runner import RunSpec, run_one
    from controller.analysis.simbench import SAFETY_COUNTS
    cfg = RunConfig(scenario=spec["scenario"], demand=spec["demand"], method=spec["method"],
                    method_options=spec["options"], end_s=spec["end_s"], step_length_s=spec["step_s"],
                    seed=spec["seed"])
    folder = run_one(RunSpec(cfg, spec["out"], overwrite=True, quiet=True))
    m = json.loads((folder / "metrics.json").read_text())
    sim_s = m["sim_end_s"]
    mm = m.get("method_metrics") or {{}}
    extra = {{"collisions": m["safety"]["collisions"], "plans": mm.get("plans"),
              "fallbacks": mm.get("fallbacks"), "fallback_reasons": mm.get("fallback_reasons"),
              "solve_ms_median": mm.get("solve_ms_median"),
              "solve_s_total": (mm["solve_ms_total"] / 1e3) if "solve_ms_total" in mm else None,
              "build_s_total": (mm["build_ms_total"] / 1e3) if "build_ms_total" in mm else None,
              "step_profile_s": m["timing"].get("step_profile_s"),
              "traffic": {{"cz_time_s": m["cz_travel_time_s"]["mean"], "idle_s": m["idle_time_s"]["mean"],
                          "span_fuel_ml": m["fuel_akcelik_span_ml"]["mean"],
                          "trip_s": m["safety"]["mean_trip_duration_s"],
                          "fuel_g_per_km": m["fuel_sumo_g_per_km"], "completed": m["completed"]}},
              "safety": {{k: m["safety"][k] for k in SAFETY_COUNTS}},
              "plan_latency_median_s": mm.get("plan_latency_median_s"),
              "plan_latency_max_s": mm.get("plan_latency_max_s")}}
    if "platoons" in mm:
        from controller.analysis.simbench import solve_time_summary
        extra["solve_times"] = solve_time_summary(
            [ms for row in mm["platoons"] for ms in row.get("solve_ms", [])])
wall = time.perf_counter() - t0
cpu = time.process_time() - c0
# VmHWM (this process image's peak resident set): ru_maxrss would carry the parent's peak over exec
peak_kb = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:"))
print("RESULT " + json.dumps({{"wall_s": wall, "cpu_s": cpu, "sim_s": sim_s, "peak_rss_mb": peak_kb / 1024.0, **extra}}))
"""


#: planning deadlines [ms] of :func:`solve_time_summary`: what a coordinator that must answer
#: within a control period would miss
DEADLINES_MS = (100.0, 1000.0)


def solve_time_summary(solve_ms: Sequence[float],
                       deadlines_ms: Sequence[float] = DEADLINES_MS) -> dict[str, Any]:
    """Per-plan solve times [ms] as a real-time coordinator sees them: count, median, 95th
    percentile, max, and the share of plans slower than each deadline (``over_<d>ms``).
    Empty input gives a count of 0 and None elsewhere."""
    values = np.asarray(list(solve_ms), float)
    if values.size and not np.all(np.isfinite(values) & (values >= 0)):
        raise ValueError("solve_ms: expected finite times >= 0")
    out: dict[str, Any] = {"count": int(values.size)}
    have = values.size > 0
    out["median_ms"] = float(np.median(values)) if have else None
    out["p95_ms"] = float(np.percentile(values, 95)) if have else None
    out["max_ms"] = float(values.max()) if have else None
    for d in deadlines_ms:
        out[f"over_{d:g}ms"] = float(np.mean(values > d)) if have else None
    return out


def _child(spec: dict[str, Any], timeout_s: float = 3600.0) -> dict[str, Any]:
    code = _CHILD.format(root=str(ROOT), spec=json.dumps(spec))
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s,
                          env=env)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):])
    raise RuntimeError(f"benchmark child failed (exit {proc.returncode}): "
                       f"{(proc.stderr.strip().splitlines() or ['no output'])[-1]}")


def make_demand(work: Path, end_s: float, veh_per_hour: float = 500.0, seed: int = 1,
                name: str = "bench") -> Path:
    """A four-approach steady flow (MPR 0.5) of ``end_s`` seconds on the bundled intersection."""
    net = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"
    return flow_demand(net, work / f"{name}.rou.xml", veh_per_hour=veh_per_hour, mpr=0.5, seed=seed,
                       end_s=end_s)


def _reference_run(demand: Path, out: Path, end_s: float, step_s: float,
                   seed: int) -> tuple[list[str], str]:
    """(SUMO command line of run_one, the prepared zones file) for the reference runs."""
    cfg = RunConfig(scenario="intersection", demand=str(demand), method="none", end_s=end_s,
                    step_length_s=step_s, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    prep = prepare_scenario(cfg, out)
    return sumo_command(cfg, prep, out), str(prep.zones_json)


def simulation_throughput(end_s: float = 3600.0, step_s: float = 0.1, seed: int = 1,
                          methods: Sequence[str] = tuple(SIM_METHODS)) -> dict[str, Any]:
    """Simulated seconds per wall second of plain SUMO and each method, one after another."""
    with tempfile.TemporaryDirectory(prefix="simbench-") as tmp:
        work = Path(tmp)
        demand = make_demand(work, end_s, seed=seed)
        results: dict[str, dict[str, Any]] = {}
        cmd, zones = _reference_run(demand, work / "plain", end_s, step_s, seed)
        log.info("plain SUMO, %.0f s at %.2f s steps", end_s, step_s)
        results["plain_sumo"] = _child({"kind": "plain", "cmd": cmd, "end_s": end_s})
        cmd, zones = _reference_run(demand, work / "snapshot", end_s, step_s, seed)
        log.info("plain SUMO read by the snapshot reader, %.0f s", end_s)
        results["snapshot_only"] = _child({"kind": "snapshot", "cmd": cmd, "zones": zones,
                                           "end_s": end_s})
        for name in methods:
            method, options = SIM_METHODS[name]
            log.info("%s, %.0f s at %.2f s steps", name, end_s, step_s)
            results[name] = _child({"kind": "run", "scenario": "intersection", "demand": str(demand),
                                    "method": method, "options": options, "end_s": end_s,
                                    "step_s": step_s, "seed": seed, "out": str(work / "runs" / name)})
    plain = results["plain_sumo"]
    plain_rate = plain["sim_s"] / plain["wall_s"]
    for r in results.values():
        r["sim_s_per_wall_s"] = r["sim_s"] / r["wall_s"]
    return {
        "demand": {"kind": "flows, 4 approaches", "veh_per_hour_per_approach": 500.0, "mpr": 0.5,
                   "end_s": end_s, "step_s": step_s, "seed": seed},
        "plain_sumo_sim_s_per_wall_s": plain_rate,
        "runs": results,
        "ratio_to_plain": {name: results[name]["wall_s"] / plain["wall_s"]
                           for name in ("snapshot_only", *methods)},
        "cpu_ratio_to_plain": {name: results[name]["cpu_s"] / plain["cpu_s"]
                               for name in ("snapshot_only", *methods)},
        "step_profile_ms": step_profile(results, step_s),
        "plan_latency": latency_comparison(results),
        "peak_rss_mb": {name: results[name]["peak_rss_mb"] for name in results},
    }


def step_profile(results: dict[str, dict[str, Any]], step_s: float) -> dict[str, dict[str, float]]:
    """Per-step profile [ms per simulation step] of each run: the controller's phases
    (``controller.plugin.STEP_PHASES``: ``sumo`` is SUMO's step and the run loop between two controller
    steps), ``other`` the rest of the run's wall time (start-up, SUMO's start and close, writing the run
    folder; for plain SUMO all of it is ``sumo``) and ``total`` the wall time, all divided by the
    number of steps simulated."""
    out: dict[str, dict[str, float]] = {}
    for name, r in results.items():
        steps = r["sim_s"] / step_s
        if not steps:
            continue
        phases = dict(r.get("step_profile_s") or {})
        if name == "plain_sumo":
            phases = {"sumo": r["wall_s"]}
        elif name == "snapshot_only":
            phases = {"sumo": r["wall_s"] - sum(phases.values()), **phases}
        row = {k: 1e3 * v / steps for k, v in phases.items()}
        row["other"] = 1e3 * (r["wall_s"] - sum(phases.values())) / steps
        row["total"] = 1e3 * r["wall_s"] / steps
        out[name] = row
    return out


def latency_comparison(results: dict[str, dict[str, Any]], reference: str = "1+n+1",
                       runs: Sequence[str] = LATENCY_RUNS) -> dict[str, dict[str, Any]]:
    """Each ``plan_latency_s`` run against the instant coordinator (``reference``): its traffic
    metrics (:data:`TRAFFIC_METRICS`), their change in % of the reference's, the change in completed
    trips, the safety counts it adds (:data:`SAFETY_COUNTS`; SUMO's own, collision checks on) and the
    plans' simulated latency. Runs missing from ``results`` (not measured) are left out; so is
    everything when the reference is missing."""
    ref = results.get(reference)
    if not ref or "traffic" not in ref:
        return {}
    out: dict[str, dict[str, Any]] = {}
    for name in runs:
        r = results.get(name)
        if not r or "traffic" not in r:
            continue
        change = {}
        for key in TRAFFIC_METRICS:
            base, value = ref["traffic"][key], r["traffic"][key]
            change[key] = 100.0 * (value - base) / base if base else None
        out[name] = {
            "traffic": dict(r["traffic"]),
            "change_pct": change,
            "completed_change": r["traffic"]["completed"] - ref["traffic"]["completed"],
            "added_safety_events": {k: r["safety"][k] - ref["safety"][k] for k in SAFETY_COUNTS},
            "plan_latency_median_s": r.get("plan_latency_median_s"),
            "plan_latency_max_s": r.get("plan_latency_max_s"),
        }
    return out


def batch_scaling(n_runs: int = 4, end_s: float = 300.0, method: str = "1+n+1") -> dict[str, Any]:
    """Wall time of the same batch at ``--jobs 1`` and ``--jobs 2`` (scripts/run_batch.py)."""
    out: dict[str, Any] = {"n_runs": n_runs, "end_s": end_s, "method": method}
    with tempfile.TemporaryDirectory(prefix="batchbench-") as tmp:
        work = Path(tmp)
        demands = [make_demand(work, end_s, seed=i + 1, name=f"bench{i}") for i in range(n_runs)]
        for jobs in (1, 2):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--scenario",
                                   "intersection", "--demand", *map(str, demands), "--method", method,
                                   "--end", str(end_s), "--jobs", str(jobs), "--no-progress",
                                   "--out", str(work / f"jobs{jobs}")], capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"batch at --jobs {jobs} failed: {proc.stdout[-500:]} {proc.stderr[-500:]}")
            out[f"jobs{jobs}_wall_s"] = wall
    out["speedup_jobs2"] = out["jobs1_wall_s"] / out["jobs2_wall_s"]
    return out
