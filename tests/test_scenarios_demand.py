"""Demand: platoons insert at once in SUMO with the seeded kinds, flows, seeds, mark_vehicle_kinds, errors."""
from __future__ import annotations

import sys
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import sumo_scenarios
from sumo_scenarios import ScenarioError, demand

sys.path.insert(0, str(Path(__file__).resolve().parent))  # helpers beside this file
from test_scenarios_helpers import build_t_junction, run_sumo  # noqa: E402

NET = Path(sumo_scenarios.__file__).resolve().parent / "intersection" / "intersection.net.xml"


def _vehicles(path):
    return {v.get("id"): v.attrib for v in ET.parse(path).getroot().iter("vehicle")}


def _tripinfos(path):
    return {t.get("id"): t.attrib for t in ET.parse(path).getroot().iter("tripinfo")}


def test_platoons_insert_at_once_with_seeded_kinds(tmp_path):
    routes = demand.platoon_demand(NET, tmp_path / "p.rou.xml", size=20, mpr=0.5, seed=3, cycles=2,
                                   approaches=["N", "E2C"])
    vehicles = _vehicles(routes)
    assert len(vehicles) == 80
    first = {vid: v for vid, v in vehicles.items() if vid.startswith("p0_")}
    assert sorted(first)[:3] == ["p0_E_00", "p0_E_01", "p0_E_02"]
    for label in ("N", "E"):
        ids = [f"p0_{label}_{i:02d}" for i in range(20)]
        kinds = [vehicles[i]["type"] for i in ids]
        assert kinds[0] == kinds[-1] == "CAV" and set(kinds[1:-1]) == {"CAV", "HDV"}
        positions = [float(vehicles[i]["departPos"]) for i in ids]
        headways = [a - b for a, b in zip(positions, positions[1:])]
        assert all(19 - 0.01 <= h <= 25 + 0.01 for h in headways)
        assert positions[0] < 692.8 and positions[-1] >= 5  # upstream of the OZ, on the first edge
        assert all(9 <= float(vehicles[i]["departSpeed"]) <= 11 for i in ids)
        assert {vehicles[i]["depart"] for i in ids} == {"0.00"}
    assert {v["depart"] for vid, v in vehicles.items() if vid.startswith("p1_")} == {"70.00"}
    trip = tmp_path / "trip.xml"
    run_sumo(["-n", str(NET), "-r", str(routes), "--step-length", "0.1", "--end", "75",
              "--tripinfo-output", str(trip), "--tripinfo-output.write-unfinished", "true"])
    infos = _tripinfos(trip)
    assert set(infos) == set(vehicles)
    for vid, info in infos.items():
        assert float(info["departDelay"]) == 0.0, vid
        assert info["vType"] == vehicles[vid]["type"]
        assert float(info["depart"]) == float(vehicles[vid]["depart"])


def test_platoons_on_user_net_with_short_room(tmp_path, caplog):
    net = build_t_junction(tmp_path)
    with caplog.at_level(logging.WARNING):
        routes = demand.platoon_demand(net, tmp_path / "p.rou.xml", size=12, cycles=1, seed=1)
    vehicles = _vehicles(routes)
    routes_by_id = {r.get("id"): r.get("edges") for r in ET.parse(routes).getroot().iter("route")}
    assert routes_by_id["r_w2"] == "w1 w2 e_out"  # starts upstream of the OZ on the approach's first edge
    assert routes_by_id["r_s_in"] == "s_in w_out" or routes_by_id["r_s_in"].startswith("s_in ")
    assert any("inside the OZ" in r.getMessage() for r in caplog.records)
    trip = tmp_path / "trip.xml"
    run_sumo(["-n", str(net), "-r", str(routes), "--end", "5", "--tripinfo-output", str(trip),
              "--tripinfo-output.write-unfinished", "true"])
    assert all(float(i["departDelay"]) == 0.0 for i in _tripinfos(trip).values())
    assert len(_tripinfos(trip)) == len(vehicles)


def test_flows_load_in_sumo(tmp_path):
    routes = demand.flow_demand(NET, tmp_path / "f.rou.xml", veh_per_hour=720, mpr=0.3, seed=2, end_s=300)
    vehicles = _vehicles(routes)
    assert 4 * 60 * 0.7 < len(vehicles) < 4 * 60 * 1.3
    departs = [float(v["depart"]) for v in vehicles.values()]
    assert departs == sorted(departs) and max(departs) < 300
    cav = sum(v["type"] == "CAV" for v in vehicles.values()) / len(vehicles)
    assert 0.2 < cav < 0.4
    uniform = _vehicles(demand.flow_demand(NET, tmp_path / "u.rou.xml", veh_per_hour=720, end_s=300,
                                           arrivals="uniform", approaches=["S"]))
    assert len(uniform) == 60 and all(k.startswith("f_S_") for k in uniform)
    stats = tmp_path / "stats.xml"
    run_sumo(["-n", str(NET), "-r", str(routes), "--end", "300", "--statistic-output", str(stats)])
    assert int(ET.parse(stats).getroot().find("vehicles").get("loaded")) == len(vehicles)


def test_seeds(tmp_path):
    def text(fn, seed, name, **kw):
        return fn(NET, tmp_path / f"{name}{seed}.rou.xml", seed=seed, **kw).read_text()

    for fn, kw in ((demand.platoon_demand, dict(size=12, cycles=2)), (demand.flow_demand, dict(end_s=200))):
        a = text(fn, 5, fn.__name__ + "a", **kw)
        assert a == text(fn, 5, fn.__name__ + "b", **kw)
        assert a != text(fn, 6, fn.__name__ + "c", **kw)


USER_ROUTES = """<routes>
    <!-- a user's own demand -->
    <vType id="truck" length="12" accel="1.5" vClass="truck"/>
    <vType id="robo" length="4.5"><param key="mixedPlatoon.kind" value="CAV"/></vType>
    <vType id="hdv" length="5"/>
    <route id="r" edges="N2C C2S"/>
    <vehicle id="t0" type="truck" route="r" depart="0"/>
    <vehicle id="k0" type="robo" route="r" depart="1"/>
    <vehicle id="h0" type="hdv" route="r" depart="2"/>
    %s
    <trip id="trip0" from="E2C" to="C2W" depart="3"/>
    <flow id="fl" route="r" begin="10" end="200" vehsPerHour="360"/>
    <flow id="fn" type="truck" route="r" begin="10" end="200" number="20"/>
    <flow id="fk" type="robo" route="r" begin="10" end="200" period="exp(0.1)"/>
</routes>
"""


def test_mark_vehicle_kinds(tmp_path):
    src = tmp_path / "user.rou.xml"
    plain = "\n    ".join(f'<vehicle id="d{i}" route="r" depart="{3 + i}"/>' for i in range(40))
    src.write_text(USER_ROUTES % plain)
    out = demand.mark_vehicle_kinds(src, tmp_path / "marked.rou.xml", mpr=0.5, seed=4)
    root = ET.parse(out).getroot()
    types = {t.get("id"): t for t in root.iter("vType")}
    kind = {tid: demand.vtype_kind(t) for tid, t in types.items()}
    veh = {v.get("id"): v.get("type") for v in root if v.tag in ("vehicle", "trip")}
    assert veh["k0"] == "robo" and veh["h0"] == "hdv"  # already say CAV / HDV: kept
    assert veh["t0"] in ("truck_CAV", "truck_HDV")
    assert types[veh["t0"]].get("length") == "12" and types[veh["t0"]].get("vClass") == "truck"
    assert kind[veh["t0"]] == veh["t0"].split("_")[1]
    drawn = [veh[f"d{i}"] for i in range(40)] + [veh["trip0"]]
    assert set(drawn) == {"CAV", "HDV"} and kind["CAV"] == "CAV" and kind["HDV"] == "HDV"
    assert types["CAV"].get("sigma") == "0.00" and types["CAV"].get("length") == "5.00"
    flows = {f.get("id"): f.attrib for f in root.iter("flow")}
    assert flows["fl_CAV"]["vehsPerHour"] == "180.0" and flows["fl_HDV"]["vehsPerHour"] == "180.0"
    assert int(flows["fn_CAV"]["number"]) + int(flows["fn_HDV"]["number"]) == 20
    assert flows["fn_CAV"]["type"] == "truck_CAV" and flows["fn_HDV"]["type"] == "truck_HDV"
    assert "fk" in flows and flows["fk"]["type"] == "robo"  # already CAV: not split
    # deterministic and seeded
    again = demand.mark_vehicle_kinds(src, tmp_path / "again.rou.xml", mpr=0.5, seed=4)
    assert again.read_text() == out.read_text()
    other = demand.mark_vehicle_kinds(src, tmp_path / "other.rou.xml", mpr=0.5, seed=5)
    assert other.read_text() != out.read_text()
    # all-CAV / all-HDV
    all_cav = ET.parse(demand.mark_vehicle_kinds(src, tmp_path / "c.rou.xml", mpr=1.0, seed=1)).getroot()
    assert {v.get("type") for v in all_cav.iter("vehicle") if v.get("id").startswith("d")} == {"CAV"}
    assert "fl_HDV" not in {f.get("id") for f in all_cav.iter("flow")}
    # SUMO accepts the marked file
    stats = tmp_path / "stats.xml"
    run_sumo(["-n", str(NET), "-r", str(out), "--end", "60", "--statistic-output", str(stats)])
    loaded = ET.parse(stats).getroot().find("vehicles")
    assert int(loaded.get("loaded")) > 40 and int(loaded.get("inserted")) > 20


def test_demand_bad_input(tmp_path, capsys):
    with pytest.raises(ScenarioError, match="mpr"):
        demand.platoon_demand(NET, tmp_path / "x.rou.xml", mpr=1.5)
    with pytest.raises(ScenarioError, match="size"):
        demand.platoon_demand(NET, tmp_path / "x.rou.xml", size=1)
    with pytest.raises(ScenarioError, match="approaches"):
        demand.platoon_demand(NET, tmp_path / "x.rou.xml", approaches=["Q"])
    with pytest.raises(ScenarioError, match="too short"):
        demand.platoon_demand(NET, tmp_path / "x.rou.xml", size=80)
    with pytest.raises(ScenarioError, match="no such route file"):
        demand.mark_vehicle_kinds(tmp_path / "none.rou.xml", tmp_path / "y.rou.xml", 0.5, 1)
    bad = tmp_path / "bad.rou.xml"
    bad.write_text("<routes><vehicle id='a'></routes>")
    with pytest.raises(ScenarioError, match="malformed"):
        demand.mark_vehicle_kinds(bad, tmp_path / "y.rou.xml", 0.5, 1)
    assert not list(tmp_path.glob("x.rou.xml")) and not list(tmp_path.glob("y.rou.xml"))
    out = tmp_path / "p.rou.xml"
    argv = ["platoons", "--net", str(NET), "--out", str(out), "--size", "4", "--cycles", "1"]
    assert demand.main(argv) == 0 and out.is_file()
    capsys.readouterr()
    assert demand.main(argv) == 2  # exists, no --overwrite
    err = capsys.readouterr().err
    assert "exists" in err and err.count("\n") == 1
    assert demand.main(argv + ["--overwrite"]) == 0
    assert demand.main(["flows", "--net", str(tmp_path / "no.net.xml"), "--out", str(tmp_path / "f.xml")]) == 2
    assert "no.net.xml" in capsys.readouterr().err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]
