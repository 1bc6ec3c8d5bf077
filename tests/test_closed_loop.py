"""Closed loop in real SUMO: none / 1+n / 1+n+1 / glosa, plans followed, leads inside their green.

Every run goes through ``scripts/run_batch.py`` in its own process (libsumo: one simulation per
process) with real CasADi solves; the checks read SUMO's statistic-output and the run folders.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from controller.methods.platoon import NO_TIME_BUDGET_S

ROOT = Path(__file__).resolve().parent.parent
NET = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"
METHODS = ("none", "1+n", "1+n+1", "glosa")
END_S = 190.0

pytestmark = pytest.mark.sumo


def _batch(args: list[str], cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--no-progress", *args],
                          cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Two cycles of 6-vehicle platoons on all four approaches, starting 100 m before the CZ."""
    from sumo_scenarios.demand import platoon_demand

    base = tmp_path_factory.mktemp("closed_loop")
    demand = platoon_demand(NET, base / "cl.rou.xml", size=6, mpr=0.5, seed=3, cycles=2, lead_offset_m=400.0)
    out = base / "runs"

    def one(method: str) -> subprocess.CompletedProcess:
        return _batch(["--scenario", "intersection", "--demand", str(demand), "--method", method,
                       "--end", str(END_S), "--out", str(out)])

    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = dict(zip(METHODS, pool.map(one, METHODS)))
    for method, proc in procs.items():
        assert proc.returncode == 0, f"{method}: {proc.stdout}\n{proc.stderr}"
    return {m: out / f"cl__{m}__seed1" for m in METHODS}


def _metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


@pytest.mark.parametrize("method", METHODS)
def test_each_method_completes_cycles_without_collisions(runs, method):
    m = _metrics(runs[method])
    assert m["method"] == method
    safety = m["safety"]
    assert safety["collisions"] == 0
    assert safety["teleports"] == 0
    assert safety["emergency_braking"] == 0
    assert m["completed"] >= 20          # vehicles of both cycles crossed and left
    assert m["green"]["green_phases_used"] >= 4


@pytest.mark.parametrize("method", ["1+n", "1+n+1"])
def test_platoons_are_planned_and_commanded(runs, method):
    mm = _metrics(runs[method])["method_metrics"]
    assert mm["platoons_formed"] >= 8          # at least one per approach and cycle
    assert mm["plans"] >= mm["platoons_formed"]
    ok_plans = mm["plans"] - mm["fallbacks"]
    assert ok_plans >= 0.8 * mm["plans"], mm["fallback_reasons"]
    control = _metrics(runs[method])["control"]
    assert control["commands"].get(method, 0) > 1000   # the CAVs were driven through setSpeed
    if method == "1+n+1":
        assert any(p["structure"] == "1+n+1" and p["trailing_id"] for p in mm["platoons"])
    else:
        assert all(p["trailing_id"] is None for p in mm["platoons"])


@pytest.mark.parametrize("method", ["1+n", "1+n+1"])
def test_cav_speeds_follow_plans_where_sumo_did_not_intervene(runs, method):
    """SUMO's speed at step k equals the plan's speed at step k whenever SUMO kept the command."""
    platoons = _metrics(runs[method])["method_metrics"]["platoons"]
    checked = [p for p in platoons if p["plan_speed_error_max_mps"] is not None]
    assert len(checked) >= 8
    for p in checked:
        assert p["plan_speed_error_max_mps"] < 0.02, p


@pytest.mark.parametrize("method", ["1+n", "1+n+1"])
def test_overrides_are_measured_by_how_much_sumo_slowed_the_plan(runs, method):
    """Every overridden step has a speed deficit above the actuator's tolerance (1e-3 m/s)."""
    mm = _metrics(runs[method])["method_metrics"]
    steps = 0
    for p in mm["platoons"]:
        n = p["lead_overrides"] + p["trailing_overrides"]
        steps += n
        if n == 0:
            assert p["override_deficit_max_mps"] is None and p["override_deficit_median_mps"] is None
        else:
            assert abs(p["override_deficit_max_mps"]) > 1e-3, p
            assert p["override_deficit_median_mps"] <= p["override_deficit_max_mps"]
    assert mm["override_steps"] == steps
    assert (mm["override_deficit_median_mps"] is None) == (steps == 0)


@pytest.mark.parametrize("method", ["1+n", "1+n+1"])
def test_sumo_keeps_the_commands_of_planned_cavs(runs, method):
    """With the failsafes (safe follow, accel limits) SUMO overrides under 5 % of the planned CAVs'
    commands (a third of them without: docs/methods.md); every failsafe action is counted."""
    m = _metrics(runs[method])
    mm, control = m["method_metrics"], m["control"]
    assert control["override_share"][method] < 0.05, control["override_causes"]
    assert mm["planned_commands"] == control["commands"][method]
    per_platoon = sum(p["lead_failsafe_steps"] + p["trailing_failsafe_steps"] for p in mm["platoons"])
    assert sum(mm["failsafes"].values()) == per_platoon
    assert mm["failsafe_share"] == pytest.approx(per_platoon / mm["planned_commands"])


def test_the_green_start_margin_keeps_sumo_from_braking_leads_for_the_red(runs, tmp_path):
    """green_start_margin_s "red_light" (the default): a lead planned into a green that has not
    started crosses late enough that SUMO's red-light check never brakes it. Planned to cross at the
    green's start (margin 0, the rule before), SUMO brakes it in the last second before the switch."""
    causes = _metrics(runs["1+n+1"])["control"]["override_causes"].get("1+n+1") or {}
    assert causes.get("red_light", 0) == 0, causes
    config = tmp_path / "margin0.json"
    config.write_text(json.dumps({"method_options": {"green_start_margin_s": 0}}))
    demand = runs["none"].parent.parent / "cl.rou.xml"
    proc = _batch(["--scenario", "intersection", "--demand", str(demand), "--method", "1+n+1",
                   "--end", str(END_S), "--out", str(tmp_path / "runs"), "--config", str(config)])
    assert proc.returncode == 0, proc.stderr
    m0 = _metrics(tmp_path / "runs" / "cl__1+n+1__seed1")
    assert m0["control"]["override_causes"]["1+n+1"].get("red_light", 0) > 0
    assert m0["method_metrics"]["plans"] > 0


def test_the_green_start_margin_follows_the_cav_vtypes_decel(runs, tmp_path):
    """A user's CAV vType that brakes at SUMO's default 4.5 m/s^2 (not the model's |a_min| = 6) needs
    a longer margin (v/2b): the default margin is computed with the lead's own vType decel, and SUMO
    never brakes a planned lead for the red. A fixed margin computed with 6 m/s^2 is too short there."""
    import re

    from cloud_coordinator.params import Params
    from cloud_coordinator.timing import red_light_margin_s
    from controller.methods import create_method

    demand = (runs["none"].parent.parent / "cl.rou.xml").read_text(encoding="utf-8")
    soft, n = re.subn(r'(<vType id="CAV"[^>]*?)decel="[0-9.]+"', r'\1decel="4.50"', demand)
    assert n == 1
    (tmp_path / "soft.rou.xml").write_text(soft, encoding="utf-8")
    v_star = create_method("1+n+1", Params()).coordinator.v_star
    too_short = red_light_margin_s(v_star, Params(), 0.1)          # 1.16 s, for decel 6
    (tmp_path / "fixed.json").write_text(json.dumps({"method_options": {"green_start_margin_s": too_short}}))
    causes = {}
    for label, extra in (("default", []), ("fixed", ["--config", str(tmp_path / "fixed.json")])):
        proc = _batch(["--scenario", "intersection", "--demand", str(tmp_path / "soft.rou.xml"), "--method",
                       "1+n+1", "--end", str(END_S), "--out", str(tmp_path / label), *extra])
        assert proc.returncode == 0, proc.stderr
        m = _metrics(tmp_path / label / "soft__1+n+1__seed1")
        assert m["method_metrics"]["plans"] > 0
        causes[label] = m["control"]["override_causes"].get("1+n+1") or {}
    assert causes["default"].get("red_light", 0) == 0, causes
    assert causes["fixed"].get("red_light", 0) > 0, causes


def test_lead_cav_reaches_stop_line_inside_its_planned_green(runs):
    m = _metrics(runs["1+n+1"])
    platoons = [p for p in m["method_metrics"]["platoons"] if p["lead_cross_s"] is not None]
    assert len(platoons) >= 8
    for p in platoons:
        if p["fallbacks"]:
            continue
        assert p["window_start_s"] - 0.5 <= p["lead_cross_s"] <= p["window_end_s"], p
        if p["lead_overrides"] == 0 and p["lead_failsafe_steps"] == 0:   # nothing held it up
            assert abs(p["lead_cross_s"] - p["t_f_s"]) < 1.0, p
    assert sum(p["lead_overrides"] == 0 for p in platoons) >= 4


def test_glosa_equips_cav_vtypes_only(runs):
    """The GLOSA device is on the CAVs (SUMO answers its parameter) and not on the HDVs."""
    folder = runs["glosa"]
    assert _metrics(folder)["method_metrics"]["glosa_equipped_vtypes"] >= 1
    code = f"""
import libsumo as s, sys
s.start(["sumo", "-c", {str(ROOT / 'sumo_scenarios/intersection/intersection.sumocfg')!r},
         "-r", {str(folder / 'demand.glosa.rou.xml')!r}, "--no-step-log", "-W"])
for _ in range(20):
    s.simulationStep()
res = {{"CAV": [], "HDV": []}}
for v in s.vehicle.getIDList():
    try:
        s.vehicle.getParameter(v, "device.glosa.minSpeed"); ok = True
    except Exception:
        ok = False
    res[s.vehicle.getTypeID(v)].append(ok)
s.close()
print(sum(res["CAV"]), len(res["CAV"]), sum(res["HDV"]), len(res["HDV"]))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    cav_ok, cav_n, hdv_ok, hdv_n = map(int, proc.stdout.split())
    assert cav_n > 0 and hdv_n > 0
    assert cav_ok == cav_n
    assert hdv_ok == 0


def test_controlled_platoons_idle_less_than_uncontrolled(runs):
    """The point of the method: planned arrival in the green removes most stops at the red."""
    idle = {m: _metrics(runs[m])["idle_time_s"]["mean"] for m in ("none", "1+n+1")}
    assert idle["1+n+1"] < idle["none"], idle


RECEDING = {"periodic": {"replan_period_s": 2.0, "record_problems": True},
            "triggered": {"replan_period_s": 2.0, "replan_tolerance_m": 1.0,
                          "replan_tolerance_mps": 0.5}}


@pytest.fixture(scope="module")
def receding_runs(tmp_path_factory) -> dict[str, Path]:
    """The same demand with the periodic and the event-triggered receding horizon."""
    from sumo_scenarios.demand import platoon_demand

    base = tmp_path_factory.mktemp("receding")
    demand = platoon_demand(NET, base / "rh.rou.xml", size=5, mpr=0.5, seed=5, cycles=1,
                            approaches=["N", "E"], lead_offset_m=400.0)

    def one(mode: str) -> subprocess.CompletedProcess:
        cfg = base / f"{mode}.json"
        cfg.write_text(json.dumps({"method_options": RECEDING[mode]}))
        return _batch(["--scenario", "intersection", "--demand", str(demand), "--method", "1+n+1",
                       "--config", str(cfg), "--end", "120", "--out", str(base / mode)])

    with ThreadPoolExecutor(max_workers=2) as pool:
        procs = dict(zip(RECEDING, pool.map(one, RECEDING)))
    for mode, proc in procs.items():
        assert proc.returncode == 0, f"{mode}: {proc.stdout}\n{proc.stderr}"
    return {mode: base / mode / "rh__1+n+1__seed1" for mode in RECEDING}


def test_receding_horizon_replans_with_warm_start(receding_runs):
    """Receding horizon with warm starts; the recorded plan problems replay to the same solves."""
    from cloud_coordinator.problems import coordinator_for, read_problems, replay

    folder = receding_runs["periodic"]
    m = _metrics(folder)
    mm = m["method_metrics"]
    assert mm["replan_period_s"] == 2.0
    assert mm["replans"] >= 5
    assert m["safety"]["collisions"] == 0
    assert any(p["plans"] >= 3 for p in mm["platoons"])
    assert all(p["plan_speed_error_max_mps"] is None or p["plan_speed_error_max_mps"] < 0.02
               for p in mm["platoons"])
    # every coordinator call was recorded, the replans with the plan that gave their warm start
    header, problems = read_problems(folder / "plan_problems.jsonl")
    assert header["method"] == "1+n+1" and header["options"]["time_budget_s"] == NO_TIME_BUDGET_S
    assert len(problems) == mm["plan_problems"] == mm["plans"]
    # a re-plan re-forms the platoon from its own members (none leave in this run), and a
    # platoon whose members are unchanged is re-solved warm
    replans = [p for p in problems if p.warm_from is not None]
    assert replans
    for p in replans:
        before = problems[p.warm_from].snapshot.vehicle_ids
        assert set(before) <= set(p.snapshot.vehicle_ids), (p.index, before, p.snapshot.vehicle_ids)
        if before == p.snapshot.vehicle_ids:
            assert p.recorded["warm_started"], p.index
    # replayed offline (no SUMO), the same inputs give the same solver runs (reproducibility)
    results = replay(problems, coordinator_for(header))
    assert [(r.status, r.iterations) for r in results] == \
        [(p.recorded["status"], p.recorded["iterations"]) for p in problems]
    assert [r.warm for r in results] == [p.recorded["warm_started"] for p in problems]
    assert sum(r.warm for r in results) >= 3


def test_event_triggered_receding_replans_only_when_the_platoon_leaves_its_plan(receding_runs):
    """With tolerances, the periodic check keeps a plan the platoon still follows: fewer
    re-plans than the periodic receding horizon on the same demand, each with a cause, and the
    same safety."""
    periodic = _metrics(receding_runs["periodic"])["method_metrics"]
    m = _metrics(receding_runs["triggered"])
    mm = m["method_metrics"]
    assert (mm["replan_tolerance_m"], mm["replan_tolerance_mps"]) == (1.0, 0.5)
    assert mm["replans_skipped"] > 0
    assert mm["plans"] < periodic["plans"], (mm["plans"], periodic["plans"])
    triggers = mm["replan_triggers"]
    assert set(triggers) <= {"members", "position", "speed"}
    # every periodic check either re-planned for a cause or was skipped; retries after a
    # fallback and missed-window re-plans are the only other re-plans
    assert sum(triggers.values()) + mm["fallbacks"] + mm["missed_window_replans"] >= mm["replans"]
    assert periodic["replans_skipped"] == 0 and periodic["replan_triggers"] == {}
    safety = m["safety"]
    assert safety["collisions"] == 0 and safety["emergency_braking"] == 0 and safety["teleports"] == 0
    assert mm["leads_arrived"] > 0
    assert all(p["plan_speed_error_max_mps"] is None or p["plan_speed_error_max_mps"] < 0.02
               for p in mm["platoons"])


def test_users_own_network_with_mpr_runs_with_the_same_command(tmp_path):
    """A T-junction of the user's: zones derived by the builder, CAVs marked by --mpr."""
    from tests.test_scenarios_helpers import build_t_junction

    net = build_t_junction(tmp_path)
    (tmp_path / "t.sumocfg").write_text(
        '<configuration><input><net-file value="t.net.xml"/></input>'
        '<time><step-length value="0.1"/></time></configuration>')
    routes = ['<routes>', '<vType id="car" length="5" accel="3" decel="6"/>']
    for i in range(24):
        src, dst = [("s_in", "w_out"), ("w1", "e_out")][i % 2]
        routes.append(f'<trip id="t{i}" type="car" depart="{i * 4}" from="{src}" to="{dst}" departSpeed="10"/>')
    routes.append("</routes>")
    (tmp_path / "user.rou.xml").write_text("\n".join(routes))
    proc = _batch(["--scenario", str(tmp_path / "t.sumocfg"), "--demand", str(tmp_path / "user.rou.xml"),
                   "--method", "1+n+1", "--mpr", "0.5", "--seed", "2", "--end", "200",
                   "--out", str(tmp_path / "out")])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    folder = tmp_path / "out" / "user__1+n+1__seed2"
    m = _metrics(folder)
    assert (folder / "zones.add.xml").is_file()
    assert m["tls_id"] == "J"
    assert m["safety"]["collisions"] == 0
    assert m["by_kind"]["CAV"]["vehicles"] > 0 and m["by_kind"]["HDV"]["vehicles"] > 0
    assert m["method_metrics"]["platoons_formed"] >= 1
    assert math.isfinite(m["cz_travel_time_s"]["mean"])
