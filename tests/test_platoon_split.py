"""Whole-platoon timing in closed loop (real SUMO, real IPOPT): a platoon that enters the CZ too late
for its whole length to clear the green is cut where the green ends; the carried part crosses in it,
the first CAV of the rest leads it to the next green; the paper's lead-only timing does neither."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from sumo_scenarios.demand import platoon_demand
from sumo_scenarios.zones import load_zones

ROOT = Path(__file__).resolve().parent.parent
NET = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"

pytestmark = [pytest.mark.sumo]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("split")
    zones = load_zones(NET.with_name("intersection.zones.json"))
    # one 9-vehicle platoon entering the CZ as the N green starts (green 0-30 s): its lead cannot reach
    # the line before about 22 s, so only a few members fit before the green ends at 30 s
    demand = base / "late.rou.xml"
    platoon_demand(NET, demand, size=9, mpr=0.5, seed=3, cycles=1, approaches=["N"], begin_s=0.0,
                   cycle_s=70.0, lead_offset_m=zones.oz_length_m, zones=zones)
    out = {}
    for timing in ("whole", "lead"):
        cfg = base / f"{timing}.json"
        cfg.write_text(json.dumps({"method_options": {"min_guided": 7, "max_guided": 7, "max_gap_m": 100.0,
                                                      "platoon_timing": timing}}))
        res = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--scenario", "intersection",
                              "--demand", str(demand), "--method", "1+n+1", "--seed", "1", "--end", "200",
                              "--config", str(cfg), "--no-progress", "--out", str(base / timing)],
                             capture_output=True, text=True, timeout=600, cwd=ROOT)
        assert res.returncode == 0, res.stdout + res.stderr
        folder = base / timing / "late__1+n+1__seed1"
        with open(folder / "vehicles.csv", newline="") as fh:
            rows = {r["id"]: r for r in csv.DictReader(fh)}
        out[timing] = (json.loads((folder / "metrics.json").read_text()), rows)
    return out


def test_late_platoon_is_cut_and_the_carried_part_crosses_in_its_green(runs):
    metrics, rows = runs["whole"]
    mm = metrics["method_metrics"]
    assert mm["platoon_timing"] == "whole" and mm["platoons_cut"] >= 1, mm
    first = mm["platoons"][0]
    assert first["members_cut"] > 0
    carried = [first["lead_id"], *first["guided_ids"]] + ([first["trailing_id"]] if first["trailing_id"] else [])
    assert first["tail_id"] == carried[-1]
    # every carried member crossed before the green it was planned for ended (30 s, yellow 30-33 s)
    for vid in carried:
        assert float(rows[vid]["cz_exit_s"]) <= 33.0, (vid, rows[vid]["cz_exit_s"])
    assert first["tail_in_green"] is True
    # the rest waits for the next green (70 s), led by a CAV of its own that arrives at speed
    rest = [v for v in rows if v not in carried]
    assert rest and all(float(rows[v]["cz_exit_s"]) >= 70.0 for v in rest)
    leads = [p["lead_id"] for p in mm["platoons"][1:]]
    assert any(lead in rest for lead in leads), leads
    for p in mm["platoons"][1:]:
        if p["lead_id"] in rest:
            assert float(rows[p["lead_id"]]["idle_time_s"]) < 1.0


def test_lead_only_timing_does_not_cut(runs):
    mm = runs["lead"][0]["method_metrics"]
    assert mm["platoon_timing"] == "lead" and mm["platoons_cut"] == 0


@pytest.mark.parametrize("timing", ["whole", "lead"])
def test_no_collisions_teleports_or_emergency_braking(runs, timing):
    s = runs[timing][0]["safety"]
    assert s["collisions"] == 0 and s["teleports"] == 0 and s["emergency_braking"] == 0, s
