"""Fuel over the same work (issue 18 item 6): Akcelik fuel from CZ entry to FUEL_EXIT_DISTANCE_M past the
stop line, with real SUMO, and the recorder's rules on its own.

The SUMO tests run libsumo in spawned processes (one simulation per process): one loop reads a few
vehicles' speed, acceleration, lane and odometer straight from SUMO every step, next to the plug-in, and
recomputes their span fuel with ``akcelik_fuel_ml``; a second loop runs with the span switched off to
show that nothing else changes; a batch run and the report show the new columns and keys.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from cloud_coordinator.models import akcelik_fuel_ml
from cloud_coordinator.params import Params
from controller.recorder import Recorder
from controller.snapshot import CZ, MZ, OZ, Snapshot, SnapshotVehicle, SpanSample

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "sumo_scenarios" / "intersection"
DEMAND = SCENARIO / "platoons.rou.xml"
END_S = 200.0
#: first platoon, north (stops at the red) and east (passes on green) approaches
TRACED = ("p0_N_00", "p0_N_03", "p0_E_00", "p0_E_05")


def _in_fresh_process(fn, *args):
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx, max_tasks_per_child=1) as ex:
        return ex.submit(fn, *args).result(timeout=600)


def _simulate(exit_span_m: float | None, end_s: float) -> dict:
    """The plug-in (method none) in our own libsumo loop; per traced vehicle, SUMO's own per-step values."""
    import libsumo as traci
    import sumo

    from controller import ControllerListener
    from controller.snapshot import SnapshotReader

    traci.start([f"{sumo.SUMO_HOME}/bin/sumo", "-c", str(SCENARIO / "intersection.sumocfg"), "--route-files",
                 str(DEMAND), "--step-length", "0.1", "--no-step-log", "--end", str(end_s)])
    listener = ControllerListener(traci, SCENARIO / "intersection.zones.json", method="none")
    if exit_span_m is not None:
        listener.reader = SnapshotReader(traci, listener.layout, 150.0, exit_span_m)
    traci.addStepListener(listener)
    trace: dict[str, list[tuple[float, float, float, str, float, float]]] = {v: [] for v in TRACED}
    lane_length: dict[str, float] = {}
    veh_rows: list[str] = []         # everything the methods see (repr: NaN-safe), to compare with the span off
    while traci.simulation.getTime() < end_s - 1e-6:
        traci.simulationStep()
        t = traci.simulation.getTime()
        live = set(traci.vehicle.getIDList())
        for vid in TRACED:
            if vid in live:
                lane = traci.vehicle.getLaneID(vid)
                if lane not in lane_length:
                    lane_length[lane] = traci.lane.getLength(lane)
                trace[vid].append((t, traci.vehicle.getSpeed(vid), traci.vehicle.getAcceleration(vid), lane,
                                   traci.vehicle.getLanePosition(vid), traci.vehicle.getDistance(vid)))
        snap = listener.snapshot
        veh_rows.extend(repr((t, *v)) for v in sorted(snap.vehicles.values(), key=lambda v: v.id))
    listener.finish()
    oz_start = {z.lane: traci.lanearea.getPosition(z.oz_detector) for z in listener.layout.zones if z.oz_detector}
    traci.close()
    rec = listener.recorder
    records = {vid: {"cz_entry_s": r.cz_entry_s, "cz_exit_s": r.cz_exit_s, "approach": r.approach,
                     "fuel_cz_ml": r.fuel_cz_ml if r.cz_steps else math.nan, "fuel_span_ml": r.fuel_span_ml,
                     "span_travel_time_s": r.span_travel_time_s, "idle_s": r.idle_s,
                     "fuel_approach_ml": r.fuel_approach_ml, "approach_travel_time_s": r.approach_travel_time_s}
               for vid, r in rec.records.items()}
    return {"trace": trace, "oz_start": oz_start, "lane_length": lane_length, "records": records, "veh_rows": veh_rows,
            "exit_span_m": rec.exit_span_m, "commands": listener.actuator.commands_by_vehicle}


@pytest.fixture(scope="module")
def span_run() -> dict:
    return _in_fresh_process(_simulate, None, END_S)


@pytest.mark.sumo
def test_span_fuel_recomputed_from_sumo_speeds(span_run):
    """The span figure is the rectangle rule of akcelik_fuel_ml over SUMO's own speeds and accelerations
    from CZ entry to the first step 200 m past the stop line (the line found from SUMO's lane positions)."""
    params = Params()
    recs = span_run["records"]
    assert span_run["exit_span_m"] == 200.0
    checked = 0
    for vid in TRACED:
        rec = recs[vid]
        track = span_run["trace"][vid]
        approach = rec["approach"]
        # odometer at the stop line: on the approach lane, odometer + rest of the lane
        at_line = [odo + span_run["lane_length"][lane] - pos for (_t, _v, _a, lane, pos, odo) in track
                   if lane == approach][-1]
        end = next(t for (t, _v, _a, _l, _p, odo) in track if odo - at_line >= 200.0)
        samples = [(v, a) for (t, v, a, _l, _p, _o) in track if rec["cz_entry_s"] - 1e-6 <= t < end - 1e-6]
        expected = akcelik_fuel_ml(np.array([s[0] for s in samples]), np.array([s[1] for s in samples]), 0.1,
                                   params)
        assert rec["fuel_span_ml"] == pytest.approx(expected, rel=1e-9), vid
        assert rec["span_travel_time_s"] == pytest.approx(end - rec["cz_entry_s"], abs=1e-6), vid
        cz = [(v, a) for (t, v, a, _l, _p, _o) in track if rec["cz_entry_s"] - 1e-6 <= t < rec["cz_exit_s"] - 1e-6]
        assert rec["fuel_cz_ml"] == pytest.approx(
            akcelik_fuel_ml(np.array([s[0] for s in cz]), np.array([s[1] for s in cz]), 0.1, params), rel=1e-9)
        # from the OZ entry (the OZ detector's start on the approach lane, or the departure inside it) on
        oz_pos = span_run["oz_start"][approach]
        start = next(t for (t, _v, _a, lane, pos, _o) in track if lane == approach and pos >= oz_pos)
        samples = [(v, a) for (t, v, a, _l, _p, _o) in track if start - 1e-6 <= t < end - 1e-6]
        assert start < rec["cz_entry_s"] - 1.0, vid
        assert rec["fuel_approach_ml"] == pytest.approx(
            akcelik_fuel_ml(np.array([s[0] for s in samples]), np.array([s[1] for s in samples]), 0.1, params),
            rel=1e-9), vid
        assert rec["approach_travel_time_s"] == pytest.approx(end - start, abs=1e-6), vid
        checked += 1
    assert checked == len(TRACED)
    # one of them stopped at the red: its re-acceleration after the line is what the CZ figure misses
    assert max(recs[v]["idle_s"] for v in TRACED) > 5.0


@pytest.mark.sumo
def test_span_exceeds_cz_for_every_vehicle_that_drove_it(span_run):
    recs = span_run["records"]
    spanned = [r for r in recs.values() if not math.isnan(r["fuel_span_ml"])]
    passed = [r for r in recs.values() if not math.isnan(r["cz_exit_s"]) and not math.isnan(r["cz_entry_s"])]
    assert len(spanned) >= 20
    for r in spanned:
        assert r["fuel_span_ml"] > r["fuel_cz_ml"] > 0
        assert r["span_travel_time_s"] > r["cz_exit_s"] - r["cz_entry_s"]
    # whoever crossed the line in time to drive 200 m more (at least 8 s before the end) has a span figure
    early = [r for r in passed if r["cz_exit_s"] < END_S - 30.0]
    assert early and all(not math.isnan(r["fuel_span_ml"]) for r in early)
    # vehicles without a CZ passage have no span
    assert all(math.isnan(r["fuel_span_ml"]) for r in recs.values() if math.isnan(r["cz_entry_s"]))


@pytest.mark.sumo
def test_span_observation_changes_nothing_else(span_run):
    """With the span switched off (exit_span_m 0) the methods' snapshots, the commands, the CZ figures
    and idling are the same: keeping vehicles subscribed past the line is invisible to the control."""
    off = _in_fresh_process(_simulate, 0.0, END_S)
    assert off["exit_span_m"] == 0.0
    assert off["veh_rows"] == span_run["veh_rows"]
    assert off["commands"] == span_run["commands"]
    for vid, r in span_run["records"].items():
        o = off["records"][vid]
        for key in ("cz_entry_s", "cz_exit_s", "fuel_cz_ml", "idle_s"):
            assert o[key] == r[key] or (math.isnan(o[key]) and math.isnan(r[key])), (vid, key)
        assert math.isnan(o["fuel_span_ml"])


# --- the recorder's rules on hand-made snapshots (pure logic) ------------------------------------------

def _veh(vid: str, zone: str, dist: float, speed: float, accel: float) -> SnapshotVehicle:
    on_approach = zone in (CZ, OZ)
    return SnapshotVehicle(vid, "HDV", "in_0" if on_approach else ":C_0_0", 0.0, dist, speed, accel, zone,
                           "in_0" if on_approach else "", "", math.inf, "", math.inf, 5.0, 2.5, "HDV")


def _snap(t: float, vehicles=(), span=(), arrived=(), span_m: float = 20.0) -> Snapshot:
    vs = {v.id: v for v in vehicles}
    members = {(CZ, "in_0"): tuple(v.id for v in vehicles if v.zone == CZ),
               (OZ, "in_0"): tuple(v.id for v in vehicles if v.zone == OZ)}
    return Snapshot(t, 1.0, vs, (), tuple(arrived), "C", "G", members, {s.id: s for s in span}, span_m)


def _drive(arrive_at: int | None = None, gap_at: int | None = None, oz_steps: int = 0,
           oz_gap_at: int | None = None) -> tuple[Recorder, list[tuple[float, float]]]:
    """A vehicle ``oz_steps`` steps in the OZ (times -oz_steps+1 .. 0, one missing at ``oz_gap_at``), 3 steps
    in the CZ, 1 step in the junction, then 10 m per step on the exit lane. ``used``: the (v, a) samples of
    the span; the OZ samples are in ``rec.oz_used``."""
    params = Params()
    rec = Recorder(params, {"in_0": (0,)})
    used = []
    rec.oz_used = []
    for k in range(-oz_steps + 1, 1):
        if k == oz_gap_at:
            continue
        rec.update(_snap(float(k), [_veh("a", OZ, 60.0 - 5 * k, 7.0 + k, 0.3)]))
        rec.oz_used.append((7.0 + k, 0.3))
    for k in range(3):
        rec.update(_snap(k + 1.0, [_veh("a", CZ, 30.0 - 10 * k, 10.0, 0.5 * k)]))
        used.append((10.0, 0.5 * k))
    rec.update(_snap(4.0, [_veh("a", MZ, -2.0, 10.0, 1.0)], [SpanSample("a", 10.0, 1.0, 2.0)]))
    used.append((10.0, 1.0))
    for k in range(5, 9):
        if k == arrive_at:
            rec.update(_snap(float(k), arrived=["a"]))
            break
        if k == gap_at:
            continue
        past = 2.0 + 10.0 * (k - 4)
        rec.update(_snap(float(k), span=[SpanSample("a", 11.0, 0.2, past)]))
        if past < 20.0:
            used.append((11.0, 0.2))
    rec.flush()
    return rec, used


def test_recorder_span_is_the_cz_sum_plus_the_steps_after_the_line():
    rec, used = _drive()
    r = rec.records["a"]
    params = Params()
    v, a = np.array([u[0] for u in used]), np.array([u[1] for u in used])
    assert r.fuel_span_ml == pytest.approx(akcelik_fuel_ml(v, a, 1.0, params), rel=1e-12)
    assert r.fuel_cz_ml == pytest.approx(akcelik_fuel_ml(v[:3], a[:3], 1.0, params), rel=1e-12)
    assert r.span_travel_time_s == 6.0 - 1.0        # 22 m past the line at t = 6 (span 20 m)
    assert rec.exit_span_m == 20.0


def test_recorder_approach_adds_the_oz_steps_before_the_cz_entry():
    params = Params()
    rec, used = _drive(oz_steps=4)
    r = rec.records["a"]
    oz = rec.oz_used
    assert len(oz) == 4
    v = np.array([u[0] for u in oz + used])
    a = np.array([u[1] for u in oz + used])
    assert r.fuel_approach_ml == pytest.approx(akcelik_fuel_ml(v, a, 1.0, params), rel=1e-12)
    assert r.fuel_approach_ml > r.fuel_span_ml
    assert r.approach_entry_s == -3.0 and r.cz_entry_s == 1.0
    assert r.approach_travel_time_s == 6.0 - (-3.0)
    # the span itself does not change with the OZ steps before it
    assert r.fuel_span_ml == pytest.approx(_drive()[0].records["a"].fuel_span_ml, rel=1e-12)


def test_recorder_approach_equals_the_span_for_a_vehicle_first_seen_in_the_cz():
    rec, _ = _drive()
    r = rec.records["a"]
    assert r.oz_leg is None
    assert r.fuel_approach_ml == r.fuel_span_ml and r.approach_travel_time_s == r.span_travel_time_s


def test_recorder_approach_is_nan_when_an_oz_step_is_missing_or_the_span_is():
    rec, _ = _drive(oz_steps=4, oz_gap_at=-1)
    r = rec.records["a"]
    assert not math.isnan(r.fuel_span_ml)
    assert math.isnan(r.fuel_approach_ml) and math.isnan(r.approach_travel_time_s)
    rec, _ = _drive(oz_steps=4, oz_gap_at=0)           # the gap right before the CZ entry
    assert math.isnan(rec.records["a"].fuel_approach_ml)
    rec, _ = _drive(oz_steps=4, arrive_at=5)
    assert math.isnan(rec.records["a"].fuel_approach_ml)


def test_recorder_approach_is_nan_after_leaving_the_oz_and_coming_back():
    """A vehicle that leaves the OZ lanes (not into the CZ) and returns later has no approach figure; a
    vehicle that left for good leaves no OZ leg behind (memory stays bounded)."""
    rec = Recorder(Params(), {"in_0": (0,)})
    rec.update(_snap(0.0, [_veh("a", OZ, 80.0, 8.0, 0.0), _veh("b", OZ, 90.0, 8.0, 0.0)]))
    rec.update(_snap(1.0, [_veh("a", OZ, 72.0, 8.0, 0.0)]))
    for t in (2.0, 3.0, 4.0):
        rec.update(_snap(t))
    assert set(rec._oz_legs) == set()
    rec.update(_snap(5.0, [_veh("a", OZ, 40.0, 8.0, 0.0)]))
    rec.update(_snap(6.0, [_veh("a", CZ, 30.0, 8.0, 0.0)]))
    r = rec.records["a"]
    assert r.oz_leg is not None and r.oz_leg.broken and math.isnan(r.fuel_approach_ml)


def test_recorder_span_is_nan_when_the_route_ends_first_or_a_step_is_missing():
    rec, _ = _drive(arrive_at=5)
    r = rec.records["a"]
    assert math.isnan(r.fuel_span_ml) and math.isnan(r.span_travel_time_s)
    assert not math.isnan(r.fuel_cz_ml)
    rec, _ = _drive(gap_at=5)
    assert math.isnan(rec.records["a"].fuel_span_ml)


@pytest.mark.sumo
def test_batch_run_columns_metrics_and_report(tmp_path):
    """vehicles.csv holds the span columns, metrics.json their stats, HBEFA per km and the distance, and
    the report shows the span figure next to the CZ-only one and HBEFA per trip and per km."""
    from controller.analysis.report import write_report
    from controller.runs.config import RunConfig
    from controller.runs.runner import RunSpec, run_one

    cfg = RunConfig(scenario="intersection", demand=str(DEMAND), method="none", seed=1, end_s=END_S)
    folder = _in_fresh_process(run_one, RunSpec(cfg, str(tmp_path / "runs"), quiet=True))
    with open(folder / "vehicles.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[-4:] == ["fuel_akcelik_span_ml", "span_travel_time_s", "fuel_akcelik_approach_ml",
                                  "approach_travel_time_s"]
    span = [float(r["fuel_akcelik_span_ml"]) for r in rows if r["fuel_akcelik_span_ml"]]
    assert span
    m = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    assert m["fuel_exit_distance_m"] == 200.0
    assert m["fuel_akcelik_span_ml"]["n"] == len(span)
    assert m["fuel_akcelik_span_ml"]["mean"] == pytest.approx(sum(span) / len(span), rel=1e-5)
    assert m["fuel_akcelik_span_ml"]["mean"] > m["fuel_akcelik_cz_ml"]["mean"]
    appr = [float(r["fuel_akcelik_approach_ml"]) for r in rows if r["fuel_akcelik_approach_ml"]]
    assert m["fuel_akcelik_approach_ml"]["n"] == len(appr) > 0
    assert m["fuel_akcelik_approach_ml"]["mean"] > m["fuel_akcelik_span_ml"]["mean"]
    done = [r for r in rows if r["completed"] == "1"]
    assert done
    g_per_km = sum(float(r["fuel_sumo_mg"]) for r in done) / sum(float(r["route_length_m"]) for r in done)
    assert m["fuel_sumo_g_per_km"] == pytest.approx(g_per_km, rel=1e-5)
    assert set(m["by_kind"]["HDV"]) >= {"fuel_akcelik_span_ml", "span_travel_time_s", "fuel_sumo_g_per_km"}

    report = write_report([folder], tmp_path / "report")
    text = report.read_text(encoding="utf-8")
    assert "Fuel over the same work" in text and "200 m past the line" in text
    line = next(ln for ln in text.splitlines() if ln.startswith("| none |") and "HBEFA" not in ln
                and ln.count("|") == 12)
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert float(cells[2]) == pytest.approx(sum(span) / len(span), abs=0.006)     # span, all vehicles
    assert float(cells[8]) == pytest.approx(sum(appr) / len(appr), abs=0.006)    # approach, common (one run)
    assert float(cells[10]) == pytest.approx(g_per_km, abs=0.006)                 # HBEFA g/km
    with open(tmp_path / "report" / "summary.csv", newline="", encoding="utf-8") as fh:
        summary = next(csv.DictReader(fh))
    assert float(summary["fuel_akcelik_span_ml_mean"]) == pytest.approx(sum(span) / len(span), abs=1e-6)
