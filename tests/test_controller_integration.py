"""Integration: a few hundred simulated seconds of the bundled scenario through libsumo.

Each libsumo simulation runs in its own spawned process (libsumo holds one simulation per process).
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"
END_S = 300.0

pytestmark = [pytest.mark.sumo]


def _in_fresh_process(fn, *args):
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(fn, *args).result(timeout=300)


def _simulate_and_check(cfg: str, routes: str, zones: str, end_s: float) -> dict:
    """Run the plug-in in our own libsumo loop and check eq. 3 independently of the plug-in's code.

    For every HDV under BLOV with its leader and follower (if any) on its own lane, the BLOV
    acceleration is recomputed from the lane positions (front-bumper differences) and compared with
    the acceleration SUMO reports in the next step.
    """
    import numpy as np
    import libsumo as traci
    import sumo

    from cloud_coordinator.models import blov_acceleration
    from cloud_coordinator.params import Params
    from controller import ControllerListener
    from controller.signal import vehicle_green_windows

    params = Params()
    traci.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", cfg, "--route-files", routes, "--step-length", "0.1",
                 "--collision.action", "warn", "--collision.check-junctions", "true", "--no-step-log",
                 "--end", str(end_s)])
    listener = ControllerListener(traci, zones, method="none", params=params)
    traci.addStepListener(listener)
    expected: dict[str, tuple[float, float]] = {}   # vid -> (speed before, eq.3 accel)
    checked = intervened = collisions = arrived = small = 0
    max_err = 0.0
    headway_err = 0.0
    dt = 0.1
    timings = []           # (now, link, green start, red start) of CZ vehicles, checked later
    signal_checks = signal_bad = 0
    while traci.simulation.getTime() < end_s - 1e-6:
        traci.simulationStep()
        now = traci.simulation.getTime()
        if round(now * 10) % 97 == 0:
            for st in listener.snapshot.in_zone("CZ")[:3]:
                info = vehicle_green_windows(traci, st.id, "C", count=1)
                if info is not None:
                    green_start, red_start = info.windows[0]
                    assert info.now_s <= green_start <= red_start
                    timings.append((info.now_s, info.link_index, green_start, red_start))
        for asked_s, link, green_start, red_start in timings:
            state = traci.trafficlight.getRedYellowGreenState("C")[link]
            if green_start + 1e-6 < now < red_start - 1e-6:
                signal_checks += 1
                signal_bad += state not in "Gg"
            elif asked_s < now < green_start - 1e-6:
                signal_checks += 1
                signal_bad += state in "Gg"
        collisions += traci.simulation.getCollidingVehiclesNumber()
        snap = listener.snapshot
        arrived += len(snap.arrived)
        for vid, (v0, a) in expected.items():
            st = snap.vehicles.get(vid)
            if st is None:
                continue
            free = max(0.0, v0 + a * dt)
            if abs(st.speed_mps - free) > 1e-3:
                intervened += 1           # SUMO's checks (red light, safe speed, accel limits)
                continue
            if v0 + a * dt > 0:
                checked += 1
                err = abs(st.accel_mps2 - a)
                max_err = max(max_err, err)
                small += err > 1e-9
        expected = {}
        for vid in listener.blov.controlled:
            st = snap.vehicles[vid]
            ok = True
            hf = hb = math.inf
            if st.leader_id:
                lead = snap.vehicles.get(st.leader_id)
                ok = lead is not None and lead.lane == st.lane
                if ok:
                    hf = lead.lane_pos_m - st.lane_pos_m
                    headway_err = max(headway_err, abs(hf - st.headway_front_m))
            if ok and st.follower_id:
                fol = snap.vehicles.get(st.follower_id)
                ok = fol is not None and fol.lane == st.lane
                if ok:
                    hb = st.lane_pos_m - fol.lane_pos_m
                    headway_err = max(headway_err, abs(hb - st.headway_back_m))
            if ok:
                expected[vid] = (st.speed_mps, float(blov_acceleration(st.speed_mps, hf, hb, params)))
    summary = listener.summary()
    crossed = sum(1 for r in listener.recorder.records.values() if not math.isnan(r.cz_exit_s))
    traci.close()
    order_ok = all(
        [v.dist_to_stop_m for v in snap.approach_vehicles(lane)] ==
        sorted(v.dist_to_stop_m for v in snap.approach_vehicles(lane)) for lane in ("N2C_0", "E2C_0"))
    return {"signal_checks": signal_checks, "signal_bad": signal_bad, "order_ok": order_ok, "small": small, "checked": checked, "intervened": intervened, "max_err": max_err, "headway_err": headway_err,
            "collisions": collisions, "arrived": arrived, "crossed": crossed, "summary": summary}


@pytest.fixture(scope="module")
def sim_result():
    assert (SCENARIO / "intersection.sumocfg").is_file(), "the bundled scenario is committed"
    return _in_fresh_process(_simulate_and_check, str(SCENARIO / "intersection.sumocfg"),
                             str(SCENARIO / "platoons.rou.xml"), str(SCENARIO / "intersection.zones.json"),
                             END_S)


def test_vehicles_cross_without_collisions(sim_result):
    assert sim_result["collisions"] == 0
    assert sim_result["crossed"] > 100, sim_result
    assert sim_result["arrived"] > 50, sim_result


def test_hdv_accelerations_follow_eq3_where_sumo_did_not_intervene(sim_result):
    r = sim_result
    assert r["checked"] > 10_000, r
    # exact (to rounding) except where SUMO adjusted the speed by less than the override tolerance
    # (1e-3 m/s, i.e. 1e-2 m/s^2 at dt = 0.1 s): a handful of steps in tens of thousands
    assert r["max_err"] <= 1e-3 / 0.1 + 1e-9, r
    assert r["small"] <= 1e-3 * r["checked"], r
    # the BLOV law drives most HDV steps; SUMO's checks intervene at red lights and queues
    assert r["intervened"] < 0.3 * (r["checked"] + r["intervened"]), r
    # the plug-in's own override count agrees in size with the independent count
    assert r["summary"]["blov_overrides"] > 0
    assert r["summary"]["blov_commands"] >= r["checked"]


def test_signal_timing_walk_matches_sumo(sim_result):
    assert sim_result["signal_checks"] > 1000 and sim_result["signal_bad"] == 0, sim_result
    assert sim_result["order_ok"]


def test_headways_are_front_bumper_differences(sim_result):
    assert sim_result["headway_err"] < 1e-6, sim_result


def _run_to_folder(cfg: dict, out: str) -> str:
    from controller.runs.config import RunConfig
    from controller.runs.runner import RunSpec, run_one
    return str(run_one(RunSpec(RunConfig(**cfg), out, trace=True)))


def test_run_folder_outputs(tmp_path):
    assert (SCENARIO / "intersection.sumocfg").is_file(), "the bundled scenario is committed"
    folder = Path(_in_fresh_process(_run_to_folder, {"scenario": "intersection",
                                                     "demand": str(SCENARIO / "platoons.rou.xml"),
                                                     "end_s": 120.0, "seed": 2}, str(tmp_path)))
    assert folder.name == "platoons__none__seed2"
    for name in ("vehicles.csv", "metrics.json", "tripinfo.xml", "statistics.xml", "config.json",
                 "command.txt", "zones.json", "commands.csv"):
        assert (folder / name).is_file(), name
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
    m = json.loads((folder / "metrics.json").read_text())
    assert m["safety"]["collisions"] == 0 and m["seed"] == 2 and m["config"]["end_s"] == 120.0
    assert m["cz_passed"] > 0 and m["green"]["passed_per_green_max"] > 0
    rows = list(csv.DictReader(open(folder / "vehicles.csv")))
    passed = [r for r in rows if r["cz_exit_s"]]
    assert passed and all(float(r["cz_travel_time_s"]) > 0 for r in passed)
    assert all(float(r["fuel_akcelik_cz_ml"]) > 0 for r in passed)
    assert {r["kind"] for r in rows} == {"CAV", "HDV"}
    # overridden commands in commands.csv are exactly those whose speed differs from the command
    for row in csv.DictReader(open(folder / "commands.csv")):
        diff = abs(float(row["reached_mps"]) - float(row["commanded_mps"]))
        assert (row["overridden"] == "True") == (diff > 1e-3)
