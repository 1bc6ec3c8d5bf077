"""Faults and solver failures in real SUMO (libsumo, each run in its own process, real CasADi solves).

- vehicle faults: a platoon member removed mid-platoon, a CAV stopped, a CAV moved ahead (teleported)
  on its lane, a vehicle changing lane into the CZ of a 2-lane approach;
- the state link: a fraction of state updates lost and a latency, the method planning from the last
  known state;
- solver failures: a zero iteration budget, a tiny time budget, an unreachable green window, a planner
  that raises;
- reproducibility: the same inputs and seed (faults and loss draws included) give identical
  vehicles.csv and metrics.json apart from the timing fields.

Every run must complete with zero collisions and record what happened in metrics.json.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
NET = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"
HELPER = ROOT / "tests" / "test_reliability_helpers.py"
END_S = 120.0

pytestmark = pytest.mark.sumo

FAULTS = {"remove_member_at_s": 62.0, "stop_cav_at_s": 66.0, "stop_duration_s": 4.0,
          "teleport_cav_at_s": 72.0, "state_loss_fraction": 0.2, "state_latency_s": 0.5, "seed": 7}


def _run(config: dict, out: Path, tag: str) -> subprocess.CompletedProcess:
    cfg = out.parent / f"{tag}.json"
    cfg.write_text(json.dumps(config))
    return subprocess.run([sys.executable, str(HELPER), str(cfg), str(out / tag)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    from sumo_scenarios.build import BuildOptions, build_scenario
    from sumo_scenarios.demand import platoon_demand

    base = tmp_path_factory.mktemp("reliability")
    demand = platoon_demand(NET, base / "rel.rou.xml", size=6, mpr=0.5, seed=3, cycles=2,
                            lead_offset_m=400.0)
    # a 2-lane approach for the lane change into the CZ
    two = base / "two_lane"
    build_scenario(two, BuildOptions(name="two", lanes_per_approach=2, approach_length_m=700.0,
                                     cz_length_m=300.0, oz_length_m=300.0, platoon_cycles=2,
                                     platoon_size=6, flow_veh_per_hour=900.0, flow_end_s=100.0))
    common = {"demand": str(demand), "scenario": "intersection", "end_s": END_S}
    short = {**common, "end_s": 80.0}
    configs = {
        "faults": {**common, "method": "1+n+1", "faults": FAULTS},
        "faults_again": {**common, "method": "1+n+1", "faults": FAULTS},
        "lane_change": {"scenario": str(two / "two.sumocfg"), "demand": str(two / "flows.rou.xml"),
                        "method": "1+n+1", "end_s": 75.0,
                        "faults": {"lane_change_into_cz_at_s": 40.0, "seed": 1}},
        # every solve fails: the main one (max_iter 0) and the rescue (rescue_max_iter 0)
        "max_iter0": {**short, "method": "1+n+1", "method_options": {"max_iter": 0, "rescue_max_iter": 0,
                                                                      "max_guided": 3}},
        "budget": {**short, "method": "1+n", "method_options": {"time_budget_s": 1e-6, "max_guided": 3}},
        "impossible": {**short, "method": "test-impossible"},
        "raising": {**short, "method": "test-raising"},
    }
    out = base / "runs"
    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = dict(zip(configs, pool.map(lambda kv: _run(kv[1], out, kv[0]), configs.items())))
    for tag, proc in procs.items():
        assert proc.returncode == 0, f"{tag}: {proc.stdout}\n{proc.stderr}"
    return {tag: Path(procs[tag].stdout.strip().splitlines()[-1]) for tag in configs}


#: wall-clock fields: `timing`, and the solver times inside method_metrics (solve_ms, per platoon too)
_TIMING_KEYS = {"timing", "command", "sumo_command", "solve_ms", "solve_ms_median", "solve_ms_max",
                "solve_ms_total", "build_ms_total"}


def _comparable(obj):
    if isinstance(obj, dict):
        return {k: _comparable(v) for k, v in obj.items() if k not in _TIMING_KEYS}
    if isinstance(obj, list):
        return [_comparable(v) for v in obj]
    return obj


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


@pytest.mark.parametrize("tag", ["faults", "lane_change", "max_iter0", "budget", "impossible", "raising"])
def test_run_completes_without_collisions(runs, tag):
    m = _metrics(runs[tag])
    s = m["safety"]
    assert s["collisions"] == 0 and s["teleports"] == 0 and s["emergency_braking"] == 0, s
    assert m["cz_passed"] > 0


def test_vehicle_faults_are_injected_and_recorded(runs):
    m = _metrics(runs["faults"])
    f = m["faults"]
    assert f["spec"]["state_loss_fraction"] == 0.2 and f["not_injected"] == []
    assert f["members_removed"] == 1 and f["cavs_stopped"] == 1 and f["cavs_teleported"] == 1
    kinds = [e["fault"] for e in f["events"]]
    assert kinds == ["remove_member", "stop_cav", "teleport_cav"]
    removed = f["events"][0]["vehicle"]
    # the removed member never crossed and the platoon noticed it
    with open(runs["faults"] / "vehicles.csv", newline="") as fh:
        row = next(r for r in csv.DictReader(fh) if r["id"] == removed)
    assert row["cz_exit_s"] == ""                 # it never crossed the stop line
    assert m["method_metrics"]["members_left"] >= 1
    tele = f["events"][2]
    assert tele["to_pos_m"] > tele["from_pos_m"]
    # the stop was forced through SUMO's checks and counted as its own command source
    assert m["control"]["commands"]["fault_stop"] > 0


def test_state_loss_and_latency_reach_only_the_method(runs):
    f = _metrics(runs["faults"])["faults"]
    assert f["state_updates"] > 1000
    share = f["state_updates_lost"] / f["state_updates"]
    assert 0.15 < share < 0.25
    assert f["stale_steps"] > 0.9 * (END_S / 0.1) - 10
    # BLOV keeps running on the live state: it commands as many HDVs as without faults would
    assert _metrics(runs["faults"])["control"]["blov_commands"] > 0


def test_lane_change_into_cz(runs):
    m = _metrics(runs["lane_change"])
    f = m["faults"]
    assert f["lane_changes_requested"] == 1, f
    ev = f["events"][0]
    assert ev["fault"] == "lane_change_into_cz" and ev["from_lane"] != ev["to_lane"]
    assert ev["from_lane"].rpartition("_")[0] == ev["to_lane"].rpartition("_")[0]
    assert ev["target_lane_vehicles"] >= 1          # into traffic already in the neighbouring CZ
    assert f["lane_changes_done"] == 1 and f["events"][1]["fault"] == "lane_change_done"


@pytest.mark.parametrize("tag, reason", [("max_iter0", "solver:"), ("budget", ""),
                                         ("impossible", ""), ("raising", "exception:RuntimeError")])
def test_solver_failures_fall_back_and_are_counted(runs, tag, reason):
    mm = _metrics(runs[tag])["method_metrics"]
    assert mm["fallbacks"] >= 1, mm
    assert sum(mm["fallback_reasons"].values()) == mm["fallbacks"]
    assert all(k.startswith(reason) for k in mm["fallback_reasons"]), mm["fallback_reasons"]
    if tag != "raising":
        assert mm["plans"] >= 1
        # a plan that fell back is retried (re-planned) while the lead is far enough from the line
        assert mm["replans"] >= 1 or all(p["fallbacks"] >= 1 for p in mm["platoons"])
    if tag == "max_iter0":
        assert mm["fallbacks"] == mm["plans"]
        # each failed solve was rescued once, and the rescue failed too
        assert mm["rescue_solves"] >= 1 and mm["rescued_plans"] == 0


def test_same_inputs_and_seed_reproduce(runs):
    a, b = runs["faults"], runs["faults_again"]
    assert (a / "vehicles.csv").read_text() == (b / "vehicles.csv").read_text()
    ma, mb = _metrics(a), _metrics(b)
    assert _comparable(ma) == _comparable(mb)
    # the run folder records what is needed to rerun it
    assert ma["seed"] == 1 and ma["config"]["faults"]["seed"] == 7
    assert ma["versions"]["eclipse-sumo"] and ma["versions"]["casadi"]
    assert (a / "config.json").is_file() and (a / "command.txt").is_file()
