"""A plan's computing time as simulated time (method option ``plan_latency_s``), in real SUMO with real
IPOPT solves: a plan requested at t is computed for the state predicted at t + latency and applied from
then on; until then the CAVs keep their previous plan or SUMO's model. Fixed and measured latency."""

from __future__ import annotations

import csv
import json
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from controller.errors import ConfigError
from controller.methods.platoon_options import PLATOON_DEFAULTS, check_platoon_options

ROOT = Path(__file__).resolve().parent.parent
NET = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"
END_S = 130.0


def _run(demand: str, out: str, latency) -> str:
    from controller.runs.config import RunConfig
    from controller.runs.runner import RunSpec, run_one

    cfg = RunConfig(scenario=str(ROOT / "sumo_scenarios" / "intersection" / "intersection.sumocfg"),
                    demand=demand, method="1+n+1", method_options={"plan_latency_s": latency},
                    end_s=END_S)
    return str(run_one(RunSpec(config=cfg, out_dir=out, trace=True, quiet=True)))


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict:
    from sumo_scenarios.demand import platoon_demand

    base = tmp_path_factory.mktemp("latency")
    demand = platoon_demand(NET, base / "lat.rou.xml", size=6, mpr=0.5, seed=3, cycles=1,
                            approaches=["N", "E"], lead_offset_m=400.0)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx, max_tasks_per_child=1) as ex:
        futures = {name: ex.submit(_run, str(demand), str(base / name), latency)
                   for name, latency in (("fixed", 1.0), ("measured", "measured"))}
        folders = {name: Path(f.result(timeout=600)) for name, f in futures.items()}
    out = {}
    for name, folder in folders.items():
        with open(folder / "commands.csv", newline="") as fh:
            commands = [r for r in csv.DictReader(fh) if r["source"] == "1+n+1"]
        out[name] = (json.loads((folder / "metrics.json").read_text()), commands)
    return out


def _first_command_s(commands: list[dict], vid: str) -> float:
    return min(float(r["time_s"]) for r in commands if r["vehicle_id"] == vid)


pytestmark = [pytest.mark.sumo]


def test_fixed_latency_delays_every_first_command_by_the_latency(runs):
    metrics, commands = runs["fixed"]
    mm = metrics["method_metrics"]
    assert mm["plan_latency_s"] == 1.0 and mm["plan_latency_max_s"] == 1.0
    platoons = [p for p in mm["platoons"] if p["plans"] and not p["fallbacks"]]
    assert len(platoons) >= 2
    for p in platoons:
        assert p["plan_latency_s"] == [1.0] * p["plans"], p
        # a command issued after step t is in force in the step ending at t + dt: the first planned
        # command of the lead comes one latency after the platoon was formed
        first = _first_command_s(commands, p["lead_id"])
        assert first >= p["formed_s"] + 1.0 - 1e-6, (p["lead_id"], first, p["formed_s"])
        assert first <= p["formed_s"] + 1.0 + 0.1 + 1e-6, (p["lead_id"], first, p["formed_s"])
    assert metrics["safety"]["collisions"] == 0 and metrics["safety"]["emergency_braking"] == 0
    # no plan is asked for a state past the stop line (a stale plan extrapolated over the latency)
    assert not [r for r in mm["fallback_reasons"] if r.startswith("exception:")], mm["fallback_reasons"]


def test_measured_latency_is_the_solvers_wall_time(runs):
    metrics, commands = runs["measured"]
    mm = metrics["method_metrics"]
    assert mm["plan_latency_s"] == "measured"
    checked = 0
    for p in mm["platoons"]:
        if not p["solve_ms"] or p["fallbacks"]:
            continue
        assert p["plan_latency_s"] == pytest.approx([ms / 1000.0 for ms in p["solve_ms"]], abs=2e-6), p
        first = _first_command_s(commands, p["lead_id"])
        assert first >= p["formed_s"] + p["plan_latency_s"][0] - 1e-6
        checked += 1
    assert checked >= 2
    assert mm["plan_latency_max_s"] > 0
    assert metrics["safety"]["collisions"] == 0


@pytest.mark.parametrize("bad", [-1.0, 10.5, "fast", True, None, float("nan")])
def test_bad_latency_is_refused_naming_the_option(bad):
    with pytest.raises(ConfigError, match="plan_latency_s"):
        check_platoon_options("1+n+1", {**PLATOON_DEFAULTS, "plan_latency_s": bad})


def test_bad_latency_scale_is_refused():
    with pytest.raises(ConfigError, match="plan_latency_scale"):
        check_platoon_options("1+n+1", {**PLATOON_DEFAULTS, "plan_latency_scale": 0})
