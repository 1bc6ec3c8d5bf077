"""Approach advice in the OZ (method option ``oz_advice``) in real SUMO, through the batch runner:
CAVs that would meet a red are slowed before the CZ, so they stop less, with SUMO's safety
counts zero; and the terminal speed of platoons without guided vehicles, the prediction of a
vehicle ahead that drives faster than v*. Bundled flows (500 veh/h per approach, MPR 0.5, 600 s),
real IPOPT plans."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from cloud_coordinator import Params
from controller.errors import ConfigError
from controller.methods import create_method

ROOT = Path(__file__).resolve().parent.parent
FLOWS = ROOT / "sumo_scenarios" / "intersection" / "flows.rou.xml"


def _run(tmp_path: Path, name: str, options: dict) -> Path:
    cfg = tmp_path / f"{name}.json"
    cfg.write_text(json.dumps({"method_options": options}))
    out = tmp_path / name
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--no-progress",
                           "--scenario", "intersection", "--demand", str(FLOWS), "--method", "1+n+1",
                           "--config", str(cfg), "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    (folder,) = [p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")]
    return folder


def _cav_stops_per_trip(folder: Path) -> float:
    trips = [t for t in ET.parse(str(folder / "tripinfo.xml")).getroot().iter("tripinfo")
             if t.get("vType") == "CAV" and float(t.get("arrival")) >= 0]
    assert len(trips) > 100
    return sum(float(t.get("waitingCount")) for t in trips) / len(trips)


@pytest.mark.sumo
def test_advised_cavs_stop_less_and_nothing_unsafe_is_added(tmp_path):
    plain = _run(tmp_path, "plain", {"oz_advice": False})
    advised = _run(tmp_path, "advised", {})                  # the default: advice, coasting
    m = json.loads((advised / "metrics.json").read_text())
    mm = m["method_metrics"]
    assert mm["oz_advice"] is True and mm["oz_advised_vehicles"] > 20
    assert mm["oz_advice_commands"] > 0 and mm["oz_advice_decel_mps2"] == "coast"
    assert json.loads((plain / "metrics.json").read_text())["method_metrics"]["oz_advice"] is False
    for folder in (plain, advised):
        stats = ET.parse(str(folder / "statistics.xml")).getroot()
        safety = stats.find("safety")
        assert int(safety.get("collisions")) == 0 and int(safety.get("emergencyBraking")) == 0
        assert int(stats.find("teleports").get("total")) == 0
    assert _cav_stops_per_trip(advised) < 0.8 * _cav_stops_per_trip(plain)
    # option unguided_terminal_speed "own" (default): a platoon with no guided vehicle is planned
    # to its lead's speed at formation (at least v*, at most v_max); one with guided ones to v*
    prm = Params()
    v_star = create_method("1+n+1", prm).coordinator.v_star
    rows = json.loads((plain / "metrics.json").read_text())["method_metrics"]["platoons"]
    lone = [r for r in rows if not r["guided_ids"] and r["plans"]]
    guided = [r for r in rows if r["guided_ids"] and r["plans"]]
    assert len(lone) > 20 and guided
    for r in lone:
        assert r["v_star_mps"] == pytest.approx(min(max(v_star, r["lead_speed_mps"]), prm.v_max_mps))
    assert any(r["v_star_mps"] > v_star + 0.5 for r in lone)
    assert all(r["v_star_mps"] == pytest.approx(v_star) for r in guided)


@pytest.mark.parametrize("key, value", [("oz_advice", "yes"), ("oz_advice_min_speed_mps", 0.0),
                                        ("oz_advice_min_speed_mps", float("nan")),
                                        ("oz_advice_decel_mps2", 0.0), ("oz_advice_decel_mps2", "glide"),
                                        ("oz_advice_decel_mps2", True), ("fuel_model", "hbefa3"),
                                        ("ahead_keeps_speed", 1), ("unguided_terminal_speed", "fast")])
def test_bad_advice_options_are_refused_naming_the_option(key, value):
    with pytest.raises(ConfigError, match=key):
        create_method("1+n+1", Params(), {key: value})


def test_a_vehicle_ahead_faster_than_v_star_is_predicted_to_keep_its_speed():
    from types import SimpleNamespace
    ahead = SimpleNamespace(id="a", dist_to_stop_m=250.0, speed_mps=14.0, min_gap_m=2.5, length_m=5.0)
    snap = SimpleNamespace(time_s=100.0)
    speeds = {}
    for keep in (True, False):
        method = create_method("1+n+1", Params(), {"ahead_keeps_speed": keep})
        traj = method.predictor.vehicle(snap, ahead, None, None)     # no signal known: green now
        speeds[keep] = float(traj.at(110.0)[1])
    v_star = create_method("1+n+1", Params()).coordinator.v_star
    assert speeds[True] == pytest.approx(14.0, abs=0.05)
    assert speeds[False] == pytest.approx(v_star, abs=0.3) and v_star < 13.0


def test_a_queued_vehicle_ahead_is_predicted_to_leave_at_the_measured_acceleration():
    from types import SimpleNamespace
    queued = SimpleNamespace(id="q", dist_to_stop_m=5.0, speed_mps=0.0, min_gap_m=2.5, length_m=5.0)
    snap = SimpleNamespace(time_s=0.0)
    x = {}
    for accel in (1.0, 2.5):
        method = create_method("1+n+1", Params(), {"ahead_accel_mps2": accel})
        x[accel] = float(method.predictor.vehicle(snap, queued, None, None).at(4.0)[0])
    # x = -5 + a t^2 / 2 (both still below v* at 4 s)
    assert x[2.5] == pytest.approx(-5.0 + 0.5 * 2.5 * 16.0, abs=0.6)
    assert x[1.0] == pytest.approx(-5.0 + 0.5 * 1.0 * 16.0, abs=0.6)
    assert create_method("1+n+1", Params()).opts["ahead_accel_mps2"] == 2.5
    with pytest.raises(ConfigError, match="ahead_accel_mps2"):
        create_method("1+n+1", Params(), {"ahead_accel_mps2": 0.0})
