"""The ``glosa`` baseline: the device parameters it writes, and SUMO's device acting with them.

Unit tests read the demand copy ``GlosaMethod.prepare_demand`` writes; the SUMO tests run the
bundled steady flows (``flows.rou.xml``: 500 veh/h per approach, MPR 0.5, 600 s) in real SUMO,
each simulation in its own process (libsumo: one simulation per process).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cloud_coordinator import Params
from controller.errors import ConfigError
from controller.methods import create_method
from controller.methods.glosa import ZONES_FILE, GlosaMethod

ROOT = Path(__file__).resolve().parent.parent
SCEN = ROOT / "sumo_scenarios" / "intersection"
FLOWS = SCEN / "flows.rou.xml"


def _work_dir(tmp_path: Path) -> Path:
    """A run work folder as the runner leaves it before prepare_demand: the zones copied in."""
    wd = tmp_path / "work"
    wd.mkdir()
    shutil.copyfile(SCEN / "intersection.zones.json", wd / ZONES_FILE)
    return wd


def _vtype_params(route_file: Path) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for vt in ET.parse(str(route_file)).getroot().iter("vType"):
        keys = [p.get("key") for p in vt.findall("param")]
        assert len(keys) == len(set(keys)), f"duplicate params in vType {vt.get('id')}: {keys}"
        out[vt.get("id")] = {p.get("key"): p.get("value") for p in vt.findall("param")}
    return out


def test_defaults_write_the_careful_settings_on_the_cav_vtype_only(tmp_path):
    method = GlosaMethod(Params())
    out = method.prepare_demand(FLOWS, _work_dir(tmp_path))
    params = _vtype_params(out)
    cav, hdv = params["CAV"], params["HDV"]
    assert cav["has.glosa.device"] == "true"
    zones = json.loads((SCEN / "intersection.zones.json").read_text())
    assert float(cav["device.glosa.range"]) == zones["oz_length_m"] + zones["cz_length_m"] == 800.0
    assert float(cav["device.glosa.max-speedfactor"]) == 1.0
    assert float(cav["device.glosa.min-speed"]) == 5.0
    assert float(cav["device.glosa.add-switchtime"]) == 1.0
    assert cav["device.glosa.ignore-cfmodel"] == "true"
    assert cav["device.glosa.use-queue"] == "false"
    assert "device.glosa.override-safety" not in cav
    assert not any(k.startswith(("has.glosa", "device.glosa")) for k in hdv)
    finish = method.on_finish()
    assert finish["glosa_equipped_vtypes"] == 1 and finish["range_m"] == 800.0
    assert "zones.json" in finish["glosa_range_source"]


def test_options_override_and_replace_params_already_in_the_demand(tmp_path):
    wd = _work_dir(tmp_path)
    text = FLOWS.read_text(encoding="utf-8").replace(
        '<param key="mixedPlatoon.kind" value="CAV"/>',
        '<param key="mixedPlatoon.kind" value="CAV"/><param key="device.glosa.range" value="42"/>', 1)
    demand = tmp_path / "d.rou.xml"
    demand.write_text(text, encoding="utf-8")
    method = create_method("glosa", Params(), {"range_m": 450, "add_switchtime_s": 0, "ignore_cfmodel": False})
    cav = _vtype_params(method.prepare_demand(demand, wd))["CAV"]
    assert float(cav["device.glosa.range"]) == 450.0
    assert float(cav["device.glosa.add-switchtime"]) == 0.0
    assert cav["device.glosa.ignore-cfmodel"] == "false"
    assert method.on_finish()["glosa_range_source"] == "option"


def test_null_range_without_the_zones_file_is_refused_in_one_line(tmp_path):
    with pytest.raises(ConfigError, match=r"^method 'glosa': option 'range_m' is null .*zones\.json.*") as err:
        GlosaMethod(Params()).prepare_demand(FLOWS, tmp_path)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("key,value", [
    ("range_m", 0), ("range_m", -5.0), ("range_m", "800"), ("range_m", float("inf")),
    ("min_speed_mps", 0), ("min_speed_mps", True), ("max_speedfactor", 0.9),
    ("max_speedfactor", float("nan")), ("add_switchtime_s", -1), ("ignore_cfmodel", 1),
    ("ignore_cfmodel", "true"), ("use_queue", True), ("override_safety", True),
])
def test_bad_values_are_refused_naming_the_option(key, value):
    with pytest.raises(ConfigError) as err:
        GlosaMethod(Params(), {key: value})
    msg = str(err.value)
    assert repr(key) in msg and "\n" not in msg


# --- real SUMO -------------------------------------------------------------------------------

SPEED_PROBE = r"""
import json, shutil, sys
from pathlib import Path
import libsumo as s
from cloud_coordinator import Params
from controller.methods.glosa import GlosaMethod
scen, work, variant = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
shutil.copyfile(scen / "intersection.zones.json", work / "zones.json")
options = {"none": None, "old": {"range_m": 300.0, "add_switchtime_s": 0.0, "ignore_cfmodel": False},
           "new": {}}[variant]
demand = scen / "flows.rou.xml"
if options is not None:
    demand = GlosaMethod(Params(), options).prepare_demand(demand, work)
s.start(["sumo", "-n", str(scen / "intersection.net.xml"), "-r", str(demand), "--step-length", "0.1",
         "--no-step-log", "-W", "--end", "400", "--collision.check-junctions", "true",
         "--statistic-output", str(work / "stats.xml")])
slow = {}
while s.simulation.getTime() < 400:
    s.simulationStep()
    for v in s.vehicle.getIDList():
        lane = s.vehicle.getLaneID(v)
        if s.vehicle.getTypeID(v) != "CAV" or not lane.endswith("2C_0"):
            continue
        dist = s.lane.getLength(lane) - s.vehicle.getLanePosition(v)
        lead = s.vehicle.getLeader(v, 200.0)
        # free-driving CAV between 350 m and 800 m before the stop line, well past its insertion
        if 350.0 < dist < 790.0 and (not lead or lead[1] > 150.0) and s.vehicle.getSpeed(v) < 12.0:
            slow[v] = min(slow.get(v, 99.0), s.vehicle.getSpeed(v))
s.close()
print(json.dumps({"slow": slow}))
"""


def _probe(variant: str, tmp_path: Path) -> dict:
    work = tmp_path / variant
    work.mkdir()
    proc = subprocess.run([sys.executable, "-c", SPEED_PROBE, str(SCEN), str(work), variant],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    safety = ET.parse(str(work / "stats.xml")).getroot().find("safety")
    result["collisions"] = int(safety.get("collisions"))
    result["emergency"] = int(safety.get("emergencyStops")) + int(safety.get("emergencyBraking"))
    return result


@pytest.mark.sumo
def test_device_slows_free_cavs_on_the_whole_approach_only_with_the_new_range(tmp_path):
    """Free CAVs coast (< 12 m/s, limit 15) 350-790 m before a red only with range = OZ + CZ."""
    res = {v: _probe(v, tmp_path) for v in ("none", "old", "new")}
    assert res["none"]["slow"] == {} and res["old"]["slow"] == {}, res
    assert len(res["new"]["slow"]) >= 5, res["new"]
    assert all(v >= 5.0 - 0.5 for v in res["new"]["slow"].values()), res["new"]   # min-speed holds
    for r in res.values():
        assert r["collisions"] == 0 and r["emergency"] == 0, r


def _cav_trips(folder: Path) -> list[ET.Element]:
    demand = folder / "demand.glosa.rou.xml"
    kinds = {v.get("id"): v.get("type")
             for v in ET.parse(str(demand if demand.exists() else FLOWS)).getroot().iter("vehicle")}
    return [t for t in ET.parse(str(folder / "tripinfo.xml")).getroot().iter("tripinfo")
            if kinds.get(t.get("id")) == "CAV"]


@pytest.mark.sumo
def test_glosa_run_stops_cavs_less_than_none_with_zero_collisions(tmp_path):
    """Through the batch runner: fewer stops per CAV trip than with ``none``, and SUMO's safety zero."""
    folders = {}
    for method in ("none", "glosa"):
        out = tmp_path / method
        proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--no-progress",
                               "--scenario", "intersection", "--demand", str(FLOWS), "--method", method,
                               "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        (folders[method],) = [p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")]
    stops = {}
    for method, folder in folders.items():
        trips = _cav_trips(folder)
        assert len(trips) > 100 and all(float(t.get("arrival")) >= 0 for t in trips)
        stops[method] = sum(float(t.get("waitingCount")) for t in trips) / len(trips)
        stats = ET.parse(str(folder / "statistics.xml")).getroot()
        safety = stats.find("safety")
        assert int(safety.get("collisions")) == 0 and int(safety.get("emergencyBraking")) == 0
        assert int(stats.find("teleports").get("total")) == 0
    assert stops["glosa"] < 0.6 * stops["none"], stops
    metrics = json.loads((folders["glosa"] / "metrics.json").read_text())
    assert metrics["method_metrics"]["range_m"] == 800.0
