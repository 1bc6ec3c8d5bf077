"""Networks this project did not hand-write (issue 18 item 7): SUMO's netgenerate and randomTrips.py.

The networks are built in tmp_path at test time: a 3 x 3 grid of traffic lights with 2-lane edges and a
turn lane, 130 m edges west-east (approaches of about 98 m: a truncated CZ) and 45 m edges south-north
(approaches of 13 m: too short to plan on, left to SUMO), and randomTrips demand near saturation. The
runs use the command line a user would type, with no config: ``run_batch.py --scenario <cfg> --tls B1
--mpr 0.5``.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import sumo

from controller.errors import InputError
from controller.runs.config import RunConfig
from controller.runs.scenario import check_scenario
from sumo_scenarios.zones import MIN_CZ_LENGTH_M, derive_zones, write_zones

ROOT = Path(__file__).resolve().parent.parent
NETGENERATE = str(Path(sumo.SUMO_HOME) / "bin" / "netgenerate")
RANDOM_TRIPS = str(Path(sumo.SUMO_HOME) / "tools" / "randomTrips.py")
SUMO = str(Path(sumo.SUMO_HOME) / "bin" / "sumo")
TLS = "B1"
METHODS = ("none", "1+n", "1+n+1", "glosa")
END_S = 480


def _run(cmd: list[str], cwd: Path) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"{cmd[0]}: {proc.stderr[-2000:]}"


def _cfg(folder: Path, net: str) -> Path:
    cfg = folder / net.replace(".net.xml", ".sumocfg")
    cfg.write_text(f'<configuration><input><net-file value="{net}"/></input></configuration>')
    return cfg


@pytest.fixture(scope="module")
def grid(tmp_path_factory):
    """(sumocfg, net, demand) of a generated 3 x 3 traffic-light grid with short approaches."""
    d = tmp_path_factory.mktemp("gengrid")
    _run([NETGENERATE, "--grid", "--grid.x-number", "3", "--grid.y-number", "3", "--grid.x-length", "130",
          "--grid.y-length", "45", "--grid.attach-length", "120", "-L", "2", "--turn-lanes", "1",
          "--default-junction-type", "traffic_light", "--tls.guess", "true", "--seed", "1",
          "-o", "grid.net.xml"], d)
    _run([sys.executable, RANDOM_TRIPS, "-n", "grid.net.xml", "-o", "trips.rou.xml", "--period", "1.5",
          "--seed", "1", "--end", str(END_S), "--fringe-factor", "10", "--validate"], d)
    return _cfg(d, "grid.net.xml"), d / "grid.net.xml", d / "trips.rou.xml"


def test_generated_grid_zones_truncated_and_uncontrolled(grid, caplog):
    _cfg_path, net, _demand = grid
    with caplog.at_level("WARNING", logger="sumo_scenarios.zones"):
        zs = derive_zones(net, TLS)
    by_edge: dict[str, set[tuple[bool, bool]]] = {}
    for z in zs.zones:
        by_edge.setdefault(z.approach_edge.split(".")[0], set()).add((z.controlled, z.cz_truncated))
        assert z.cz_truncated and z.cz_requested_m == 300 and z.oz_detector is None
        assert z.controlled == (z.cz_length_m >= MIN_CZ_LENGTH_M)
        assert (z.cz_detector is not None) == z.controlled
    # west-east approaches (about 98 m) are controlled, south-north ones (13 m) are not
    assert by_edge == {"A1B1": {(True, True)}, "C1B1": {(True, True)}, "B0B1": {(False, True)},
                       "B2B1": {(False, True)}}
    assert all(90 < z.cz_length_m < 110 for z in zs.zones if z.controlled)
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "CZ truncated" in messages and "left to SUMO" in messages and "B0B1" in messages


def test_several_traffic_lights_need_tls(grid):
    cfg, _net, demand = grid
    with pytest.raises(InputError, match="choose one with --tls"):
        check_scenario(RunConfig(str(cfg), str(demand)))
    check_scenario(RunConfig(str(cfg), str(demand), tls_id=TLS))
    with pytest.raises(InputError, match="unknown traffic light 'Z9'"):
        check_scenario(RunConfig(str(cfg), str(demand), tls_id="Z9"))


@pytest.mark.parametrize("kind", ["spider", "rand"])
def test_zones_of_every_traffic_light_of_generated_networks(tmp_path, kind):
    """Every traffic light of a spider and a random network: each zone is controlled exactly when its CZ
    reaches the minimum, has detectors exactly then, and SUMO loads them."""
    common = ["-L", "2", "--turn-lanes", "1", "--tls.guess", "true", "--seed", "3", "-o", "g.net.xml"]
    if kind == "spider":
        args = ["--spider", "--spider.arm-number", "4", "--spider.circle-number", "2",
                "--spider.space-radius", "90", "--default-junction-type", "traffic_light"]
    else:
        args = ["--rand", "--rand.iterations", "30", "--rand.min-distance", "40", "--rand.max-distance", "150",
                "--default-junction-type", "traffic_light"]
    _run([NETGENERATE, *args, *common], tmp_path)
    import sumolib
    tls_ids = sorted(t.getID() for t in sumolib.net.readNet(str(tmp_path / "g.net.xml")).getTrafficLights())
    assert len(tls_ids) >= 3
    tls_ids = tls_ids[:8]                   # each derivation reads the net again
    adds, seen = [], {"controlled": 0, "uncontrolled": 0, "truncated": 0}
    for tls in tls_ids:
        zs = derive_zones(tmp_path / "g.net.xml", tls)
        for z in zs.zones:
            assert z.controlled == (z.cz_length_m >= MIN_CZ_LENGTH_M - 1e-6), z
            assert (z.cz_detector is not None) == z.controlled and (z.oz_detector is None or z.controlled)
            assert z.cz_truncated == (z.cz_length_m < 300 - 1e-6)
            seen["controlled" if z.controlled else "uncontrolled"] += 1
            seen["truncated"] += z.cz_truncated and z.controlled
        add, _js = write_zones(zs, tmp_path / f"{tls}.zones.add.xml")
        adds.append(str(add))
    assert seen["controlled"] and seen["truncated"], seen
    # the detectors of all these traffic lights load in SUMO together (ids are unique per incoming lane)
    _run([SUMO, "-n", "g.net.xml", "-a", ",".join(adds), "--end", "1", "--no-step-log", "true"], tmp_path)


# --- runs ---------------------------------------------------------------------------------

_LANE = re.compile(r"lane[= ]'([^']+)'")


def _events_at(log: Path, lanes: set[str], internal_prefix: str) -> dict[str, int]:
    """Collisions, emergency braking and teleports that SUMO logged on ``lanes`` or inside the junction."""
    counts = {"collisions": 0, "emergency_braking": 0, "teleports": 0}
    for line in log.read_text(encoding="utf-8", errors="replace").splitlines():
        if "collision" in line and "Teleporting" not in line:
            kind = "collisions"
        elif "emergency braking" in line:
            kind = "emergency_braking"
        elif line.startswith("Warning: Teleporting vehicle"):
            kind = "teleports"
        else:
            continue
        m = _LANE.search(line)
        if m and (m.group(1) in lanes or m.group(1).startswith(internal_prefix)):
            counts[kind] += 1
    return counts


def _batch(cfg: Path, demand: Path, method: str, out: Path, *extra: str) -> Path:
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--scenario", str(cfg),
                           "--demand", str(demand), "--tls", TLS, "--mpr", "0.5", "--method", method,
                           "--out", str(out), "--no-progress", *extra],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"{method}: {proc.stdout[-1500:]} {proc.stderr[-1500:]}"
    return out / f"{demand.name.split('.')[0]}__{method}__seed1"


@pytest.fixture(scope="module")
def runs(grid, tmp_path_factory):
    """One run per method, through the command line a user types (no config file)."""
    cfg, _net, demand = grid
    out = tmp_path_factory.mktemp("genruns")
    return {method: _batch(cfg, demand, method, out) for method in METHODS}


def _stopped_at_approach_start(run: Path, within_m: float = 15.0) -> int:
    """Vehicle-steps (fcd) standing within ``within_m`` of the start of a controlled approach: the
    column of the approach reaching back to its upstream junction."""
    import xml.etree.ElementTree as ET
    zones = json.loads((run / "zones.json").read_text())["zones"]
    starts = {z["cz_lanes"][0] for z in zones if z["controlled"]}
    count = 0
    for _ev, el in ET.iterparse(run / "fcd.xml"):
        if el.tag == "vehicle" and el.get("lane") in starts and float(el.get("speed")) < 0.1 \
                and float(el.get("pos")) < within_m:
            count += 1
        elif el.tag == "timestep":
            el.clear()
    return count


@pytest.mark.slow
def test_the_storage_guard_keeps_slow_columns_off_the_upstream_junction(grid, tmp_path):
    """Without the guard, slow leads on the 98 m approaches make the column behind them stand at the
    approach's start (the upstream junction's exit); with it (the default) plans that would are
    refused or ended, and less of that happens (measured: 492 against 14 vehicle-steps)."""
    cfg, net, _demand = grid
    # denser demand than the other runs (a trip a second): the approaches fill within a cycle
    demand = tmp_path / "dense.rou.xml"
    _run([sys.executable, RANDOM_TRIPS, "-n", str(net), "-o", str(demand), "--period", "1.0", "--seed", "1",
          "--end", str(END_S), "--fringe-factor", "10", "--validate"], tmp_path)
    folders = {}
    for guard in (True, False):
        config = tmp_path / f"guard_{guard}.json"
        # rule 3 off: with it, the slow plans the guard is about are mostly not made at all (the
        # lead would stop at the line anyway), and the guard is left with nothing to refuse
        config.write_text(json.dumps({"method_options": {"storage_guard": guard,
                                                         "no_oz_min_plan_speed_mps": None}}))
        folders[guard] = _batch(cfg, demand, "1+n+1", tmp_path / f"out_{guard}", "--fcd", "--config", str(config))
    guarded, unguarded = folders[True], folders[False]
    mm = json.loads((guarded / "metrics.json").read_text())["method_metrics"]
    mm_off = json.loads((unguarded / "metrics.json").read_text())["method_metrics"]
    assert mm["storage_guard"] is True and mm_off["storage_guard"] is False
    assert len(mm["storage_guarded_approaches"]) == 6       # the controlled, truncated lanes
    assert mm["storage_refusals"] + mm["storage_ended"] > 0
    assert mm_off["storage_refusals"] == mm_off["storage_ended"] == 0
    stopped_off, stopped_on = _stopped_at_approach_start(unguarded), _stopped_at_approach_start(guarded)
    assert stopped_off > 0, "the scenario no longer shows the spillback this test is about"
    assert stopped_on < stopped_off, (stopped_on, stopped_off)


@pytest.mark.slow
def test_every_method_completes_without_added_safety_events(runs, grid):
    import xml.etree.ElementTree as ET
    metrics = {m: json.loads((f / "metrics.json").read_text()) for m, f in runs.items()}
    # randomTrips' trips have no route: SUMO routes each as it enters, so routes depend on the method
    trips = sum(1 for el in ET.parse(grid[2]).getroot() if el.tag == "trip")
    assert trips > 250 and all(m["demand_routed_at_insertion"] == trips for m in metrics.values())
    zones = json.loads((runs["none"] / "zones.json").read_text())["zones"]
    area = {lane for z in zones for lane in (z["lane"], *z["cz_lanes"], *z["oz_lanes"])}
    events = {m: _events_at(f / "sumo.log", area, f":{TLS}_") for m, f in runs.items()}
    for method, m in metrics.items():
        summary = m["zones"]
        assert summary["tls_id"] == TLS and summary["cz_length_m"] == 300
        assert len(summary["cz_truncated"]) == 6 and len(summary["uncontrolled"]) == 6, summary
        assert {u["approach_edge"].split(".")[0] for u in summary["uncontrolled"]} == {"B0B1", "B2B1"}
        assert m["vehicles"] > 250 and m["completed"] > 200 and m["cz_passed"] > 0, method
        # at the controlled junction and on its approaches: no collision and no emergency braking for any
        # method, and no more teleports than without control
        ev = events[method]
        assert ev["collisions"] == 0 and ev["emergency_braking"] == 0, (method, ev)
        assert ev["teleports"] <= events["none"]["teleports"], (method, events)
        assert m["safety"]["emergency_braking"] <= metrics["none"]["safety"]["emergency_braking"], method
    # no OZ on these approaches (docs/methods.md, "Approaches without an OZ"): a lone CAV or a CAV pair
    # stays with SUMO (rule 2), and so does a lead that would stop at the line anyway (rule 3)
    for method in ("1+n", "1+n+1"):
        mm = metrics[method]["method_metrics"]
        assert mm["lone_cav_plans"] == "with_oz" and mm["lone_cavs_unplanned"] > 0
        assert mm["no_oz_min_plan_speed_mps"] == 5.0 and mm["stop_anyway_unplanned"] > 0
        assert all(p["guided_ids"] for p in mm["platoons"]), [p for p in mm["platoons"] if not p["guided_ids"]]
        assert not _crawling_first_plans(mm, 5.0), method


def _crawling_first_plans(mm: dict, speed_mps: float) -> list[dict]:
    """Platoons planned once whose lead had to average less than ``speed_mps`` to reach its green."""
    return [p for p in mm["platoons"] if p["plans"] == 1
            and p["lead_distance_m"] < speed_mps * (p["window_start_s"] - p["formed_s"]) - 1e-6]


@pytest.fixture(scope="module")
def planned_runs(grid, tmp_path_factory):
    """1+n and 1+n+1 with rule 3 off (``no_oz_min_plan_speed_mps: null``): every platoon with guided
    vehicles is planned, so that the control on the truncated CZ is exercised."""
    cfg, _net, demand = grid
    out = tmp_path_factory.mktemp("genruns_planned")
    config = out / "always.json"
    config.write_text(json.dumps({"method_options": {"no_oz_min_plan_speed_mps": None}}))
    return {m: _batch(cfg, demand, m, out / "runs", "--config", str(config)) for m in ("1+n", "1+n+1")}


@pytest.mark.slow
def test_control_works_on_the_truncated_cz(planned_runs):
    """Platoons are formed once their lead is the guidance range into the 98 m CZ, planned, and their
    leads arrive in their window; without rule 3 some are planned to crawl to a far green."""
    for method, folder in planned_runs.items():
        m = json.loads((folder / "metrics.json").read_text())
        mm = m["method_metrics"]
        assert m["zones"]["cz_truncated"], m["zones"]
        assert mm["no_oz_min_plan_speed_mps"] is None and mm["stop_anyway_unplanned"] == 0
        assert mm["platoons_formed"] > 0 and mm["plans"] >= mm["platoons_formed"], (method, mm)
        assert all(p["approach"].split(".")[0] in ("A1B1", "C1B1") for p in mm["platoons"])
        assert all(p["lead_distance_m"] <= 98.0 - 30.0 + 1e-6 for p in mm["platoons"]), mm["platoons"]
        assert all(p["guided_ids"] for p in mm["platoons"])
        assert mm["leads_arrived_in_window"] >= 1
        assert m["control"]["commands"].get(method, 0) > 0
        assert _crawling_first_plans(mm, 5.0), "rule 3 would change nothing in this run"
        zones = json.loads((folder / "zones.json").read_text())["zones"]
        area = {lane for z in zones for lane in (z["lane"], *z["cz_lanes"], *z["oz_lanes"])}
        ev = _events_at(folder / "sumo.log", area, f":{TLS}_")
        assert ev["collisions"] == 0 and ev["emergency_braking"] == 0, (method, ev)


_ENDERS = """<routes>
    <vType id="CAV" length="5.00" accel="3.00" decel="6.00" minGap="2.50" tau="1.00" sigma="0.00">
        <param key="mixedPlatoon.kind" value="CAV"/>
    </vType>
    <vType id="HDV" length="5.00" accel="3.00" decel="6.00" minGap="2.50" tau="1.00" sigma="0.50">
        <param key="mixedPlatoon.kind" value="HDV"/>
    </vType>
    <route id="through" edges="A1B1 A1B1.110.00 B1C1 B1C1.110.00"/>
    <route id="ends_upstream" edges="A1B1"/>
    <route id="ends_at_line" edges="A1B1 A1B1.110.00"/>
    <vehicle id="lead" type="CAV" route="through" depart="40" departLane="0" departPos="40" departSpeed="6"/>
    <vehicle id="hdv" type="HDV" route="through" depart="40" departLane="0" departPos="26" departSpeed="6"/>
    <vehicle id="ender" type="CAV" route="{route}" depart="40" departLane="0" departPos="12" departSpeed="6"/>
</routes>
"""


@pytest.mark.parametrize("route", ["ends_upstream", "ends_at_line"])
def test_a_cav_whose_trip_ends_on_the_approach_is_never_planned(grid, tmp_path, route):
    """A trip that ends on B1's approach (upstream of the turn-lane split, or on the stop-line edge)
    never crosses the line, and SUMO lets it drive to its arrival whatever the light. The CAV that
    would be the platoon's trailing CAV ends its trip there: the platoon (lead and guided HDV) is
    planned without it, and it gets no command."""
    import csv
    cfg, _net, _demand = grid
    demand = tmp_path / "enders.rou.xml"
    demand.write_text(_ENDERS.format(route=route))
    folder = _batch(cfg, demand, "1+n+1", tmp_path / "out", "--end", "150")
    mm = json.loads((folder / "metrics.json").read_text())["method_metrics"]
    with open(folder / "vehicles.csv", newline="") as fh:
        rows = {r["id"]: r for r in csv.DictReader(fh)}
    assert rows["ender"]["approach_edge"] and rows["ender"]["completed"] == "1"
    platoons = [(p["lead_id"], tuple(p["guided_ids"]), p["trailing_id"]) for p in mm["platoons"]]
    assert platoons == [("lead", ("hdv",), None)], platoons
    assert int(rows["ender"]["commanded_steps"] or 0) == 0
    s = json.loads((folder / "metrics.json").read_text())["safety"]
    assert s["collisions"] == 0 and s["teleports"] == 0 and s["emergency_braking"] == 0, s

