"""A vehicle whose trip ends on its approach's stop-line edge never crosses the line (SUMO lets it
arrive at the lane's end, whatever the light): the controller must not plan it to a green. Real
SUMO, real IPOPT: the snapshot marks it, no platoon takes it, the OZ advice does not slow it, and
the platoon in front of it ends in front of it."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = [pytest.mark.sumo]

ROUTES = """<routes>
    <vType id="CAV" length="5.00" accel="3.00" decel="6.00" minGap="2.50" tau="1.00" sigma="0.00" speedFactor="1.00" speedDev="0">
        <param key="mixedPlatoon.kind" value="CAV"/>
    </vType>
    <vType id="HDV" length="5.00" accel="3.00" decel="6.00" minGap="2.50" tau="1.00" sigma="0.50" speedFactor="1.00" speedDev="0">
        <param key="mixedPlatoon.kind" value="HDV"/>
    </vType>
    <route id="through" edges="N2C C2S"/>
    <route id="ends_here" edges="N2C"/>
    <vehicle id="lead" type="CAV" route="through" depart="20.00" departLane="0" departPos="1000" departSpeed="12"/>
    <vehicle id="ender" type="CAV" route="ends_here" depart="20.00" departLane="0" departPos="980" departSpeed="12"/>
    <vehicle id="hdv" type="HDV" route="through" depart="20.00" departLane="0" departPos="960" departSpeed="12"/>
    <vehicle id="last" type="CAV" route="through" depart="20.00" departLane="0" departPos="940" departSpeed="12"/>
</routes>
"""


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("ends")
    demand = base / "ends.rou.xml"
    demand.write_text(ROUTES)
    cfg = base / "c.json"
    cfg.write_text(json.dumps({"method_options": {"max_gap_m": 100.0}}))
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--scenario", "intersection",
                          "--demand", str(demand), "--method", "1+n+1", "--seed", "1", "--end", "240",
                          "--config", str(cfg), "--no-progress", "--out", str(base / "out")],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    folder = base / "out" / "ends__1+n+1__seed1"
    with open(folder / "vehicles.csv", newline="") as fh:
        rows = {r["id"]: r for r in csv.DictReader(fh)}
    return json.loads((folder / "metrics.json").read_text()), rows


def test_the_vehicle_that_ends_before_the_line_is_never_planned_or_advised(run):
    metrics, rows = run
    mm = metrics["method_metrics"]
    platoons = mm["platoons"]
    assert platoons, mm
    for p in platoons:
        assert "ender" not in (p["lead_id"], p["trailing_id"], *p["guided_ids"]), p
    first = next(p for p in platoons if p["lead_id"] == "lead")
    # the platoon ends in front of it: no guided vehicle, no trailing CAV behind it
    assert first["guided_ids"] == [] and first["trailing_id"] is None, first
    assert int(rows["ender"]["commanded_steps"]) == 0          # neither a plan nor the OZ advice
    assert rows["ender"]["completed"] == "1"
    # the vehicles behind it are still controlled: the last CAV leads a platoon of its own
    assert any(p["lead_id"] == "last" for p in platoons), [p["lead_id"] for p in platoons]


def test_no_collisions_teleports_or_emergency_braking(run):
    s = run[0]["safety"]
    assert s["collisions"] == 0 and s["teleports"] == 0 and s["emergency_braking"] == 0, s


def test_the_snapshot_marks_only_the_vehicle_that_ends_before_the_line(tmp_path):
    import libsumo
    import sumo  # noqa: F401  (importing it sets SUMO_HOME for libsumo, as the runs do)

    from controller.snapshot import SnapshotReader, ZoneLayout
    from sumo_scenarios.zones import load_zones

    net = ROOT / "sumo_scenarios" / "intersection" / "intersection.net.xml"
    demand = tmp_path / "ends.rou.xml"
    demand.write_text(ROUTES)
    zones = load_zones(net.with_name("intersection.zones.json"))
    additional = net.with_name("intersection.zones.add.xml")
    assert additional.exists(), "bundled zones detectors"
    libsumo.start(["sumo", "-n", str(net), "-r", str(demand), "-a", str(additional),
                   "--no-step-log", "true", "--no-warnings", "true"])
    try:
        reader = SnapshotReader(libsumo, ZoneLayout.from_zoneset(zones))
        seen: dict[str, set[str]] = {"marked": set(), "observed": set()}
        for _ in range(400):
            libsumo.simulationStep()
            snap = reader.read()
            seen["observed"] |= set(snap.vehicles)
            seen["marked"] |= set(snap.ends_before_line)
            assert snap.ends_before_line <= set(snap.vehicles) | set(snap.span)
    finally:
        libsumo.close()
    assert seen["observed"] >= {"lead", "ender", "hdv", "last"}
    assert seen["marked"] == {"ender"}
