"""Zones for a user's network (a T-junction whose approaches differ), their detectors in SUMO, bad input."""
from __future__ import annotations

import sys
from pathlib import Path
import json
import logging

import pytest

from sumo_scenarios import ScenarioError, build
from sumo_scenarios.zones import derive_zones, load_zones, write_zones, zones_json_path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # helpers beside this file
from test_scenarios_helpers import build_t_junction, traci_session  # noqa: E402


@pytest.fixture(scope="module")
def tnet(tmp_path_factory):
    return build_t_junction(tmp_path_factory.mktemp("tnet"))


def test_derive_zones_spans_edges_and_truncates(tnet, caplog):
    with caplog.at_level(logging.WARNING, logger="sumo_scenarios.zones"):
        zs = derive_zones(tnet, "J")
    zones = zs.by_lane()
    assert set(zones) == {"w2_0", "e_in_0", "s_in_0"}
    west = zones["w2_0"]  # w1 (600 m) + w2 (~391 m)
    assert west.approach_edge == "w2" and not west.truncated
    assert west.cz_lanes == ("w2_0",) and west.oz_lanes == ("w1_0", "w2_0")
    assert west.cz_length_m == 300 and west.oz_length_m == 500
    assert west.oz_end_pos_m == pytest.approx(91.3) and west.cz_pos_m == pytest.approx(91.3)
    south = zones["s_in_0"]
    assert south.oz_lanes == ("s_in_0",) and not south.truncated
    east = zones["e_in_0"]  # 250 m arm: CZ truncated, no room for an OZ
    assert east.truncated and east.cz_length_m == pytest.approx(242.8) and east.cz_pos_m == 0
    assert east.oz_detector is None and east.oz_lanes == () and east.oz_length_m == 0
    assert east.cz_truncated and east.controlled and east.cz_requested_m == 300
    assert not west.cz_truncated and west.controlled and not south.cz_truncated
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "e_in_0" in warnings[0] and "truncated" in warnings[0]

    # a shorter CZ/OZ: the OZ of the east arm exists but is truncated
    zs2 = derive_zones(tnet, "J", cz_length_m=100, oz_length_m=500)
    east2 = zs2.by_lane()["e_in_0"]
    assert east2.truncated and east2.cz_length_m == 100 and east2.oz_length_m == pytest.approx(142.8)


def test_write_load_roundtrip(tnet, tmp_path):
    zs = derive_zones(tnet, "J")
    add, js = write_zones(zs, tmp_path / "t.zones.add.xml")
    assert js == tmp_path / "t.zones.json" == zones_json_path(add)
    assert load_zones(js) == zs
    data = json.loads(js.read_text())
    assert set(data) == {"tls_id", "cz_length_m", "oz_length_m", "zones", "min_cz_length_m"}
    assert {"lane", "approach_edge", "oz_detector", "cz_detector", "oz_lanes", "cz_lanes", "oz_length_m",
            "cz_length_m", "truncated", "cz_requested_m", "cz_truncated", "controlled"} <= set(data["zones"][0])
    with pytest.raises(ScenarioError, match="exists"):
        write_zones(zs, add, overwrite=False)


def test_detectors_see_vehicle_in_oz_then_cz(tnet, tmp_path):
    add, _ = write_zones(derive_zones(tnet, "J"), tmp_path / "t.zones.add.xml")
    routes = tmp_path / "r.rou.xml"
    routes.write_text('<routes><vehicle id="v" depart="0" departSpeed="max"><route edges="w1 w2 e_out"/>'
                      '</vehicle></routes>')
    conn = traci_session(["-n", str(tnet), "-a", str(add), "-r", str(routes), "--step-length", "0.5"])
    try:
        assert set(conn.lanearea.getIDList()) == {"OZ_w2_0", "CZ_w2_0", "OZ_s_in_0", "CZ_s_in_0", "CZ_e_in_0"}
        assert conn.lanearea.getLength("CZ_w2_0") == pytest.approx(300, abs=0.1)
        seen = []
        for _ in range(400):
            conn.simulationStep()
            for det in ("OZ_w2_0", "CZ_w2_0"):
                if "v" in conn.lanearea.getLastStepVehicleIDs(det) and (not seen or seen[-1] != det):
                    seen.append(det)
            if conn.simulation.getMinExpectedNumber() == 0:
                break
    finally:
        conn.close()
    assert seen == ["OZ_w2_0", "CZ_w2_0"]


def test_zones_cli_and_bad_input(tnet, tmp_path, capsys):
    out = tmp_path / "my.zones.add.xml"
    args = ["zones", "--net", str(tnet), "--tls", "J", "--out", str(out)]
    assert build.main(args) == 0
    assert out.is_file() and (tmp_path / "my.zones.json").is_file()
    capsys.readouterr()
    before = out.read_text()

    def fails(argv, *words):
        assert build.main(argv) != 0
        err = capsys.readouterr().err.strip()
        assert "\n" not in err, err
        for word in words:
            assert word in err, err

    fails(args, "exists", "--overwrite")  # no overwrite without --overwrite
    assert out.read_text() == before
    assert build.main(args + ["--overwrite", "--cz-length", "100"]) == 0
    capsys.readouterr()
    new = tmp_path / "new.zones.add.xml"
    fails(["zones", "--net", str(tnet), "--tls", "X9", "--out", str(new)], str(tnet), "tls", "X9")
    fails(["zones", "--net", str(tmp_path / "missing.net.xml"), "--tls", "J", "--out", str(new)], "missing.net.xml",
          "net")
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='a'></net>")
    fails(["zones", "--net", str(bad), "--tls", "J", "--out", str(new)], "bad.net.xml", "malformed")
    plain = build_t_junction(tmp_path, with_tls=False)
    fails(["zones", "--net", str(plain), "--tls", "J", "--out", str(new)], "t.net.xml", "no traffic lights")
    fails(args[:-1] + [str(new), "--cz-length", "0"], "cz_length_m", "> 0")
    fails(args[:-1] + [str(new), "--oz-length", "-5"], "oz_length_m")
    assert not new.exists() and not (tmp_path / "new.zones.json").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files left


def test_too_short_approach_is_uncontrolled_and_skipped(tnet, tmp_path, caplog):
    """A CZ under the minimum gets no detectors, is marked uncontrolled and left out of the layout."""
    from controller.snapshot import ZoneLayout
    from sumo_scenarios.zones import MIN_CZ_LENGTH_M

    assert MIN_CZ_LENGTH_M == 50.0    # documented in zones.py and docs/outputs.md
    with caplog.at_level(logging.WARNING, logger="sumo_scenarios.zones"):
        zs = derive_zones(tnet, "J", min_cz_length_m=245)    # east arm: 242.8 m < 245 m
    east = zs.by_lane()["e_in_0"]
    assert not east.controlled and east.cz_detector is None and east.oz_detector is None
    assert east.cz_truncated and east.cz_length_m == pytest.approx(242.8)
    assert zs.by_lane()["w2_0"].controlled and zs.min_cz_length_m == 245
    assert "CZ_e_in_0" not in zs.detector_ids() and "CZ_w2_0" in zs.detector_ids()
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any("e_in_0" in w and "left to SUMO" in w for w in warnings), warnings
    add, js = write_zones(zs, tmp_path / "t.zones.add.xml")
    assert "e_in_0" not in add.read_text()
    assert load_zones(js) == zs
    data = json.loads(js.read_text())
    assert [z["controlled"] for z in data["zones"] if z["lane"] == "e_in_0"] == [False]

    layout = ZoneLayout.from_json(js)
    assert [z.lane for z in layout.uncontrolled] == ["e_in_0"]
    assert "e_in_0" not in {z.lane for z in layout.zones}
    assert all(det != "CZ_e_in_0" for det, _zone, _lane in layout.detectors())
    summary = layout.summary()
    assert summary["uncontrolled"] == [{"lane": "e_in_0", "approach_edge": "e_in", "cz_length_m": 242.8}]
    assert summary["cz_truncated"] == [] and summary["min_cz_length_m"] == 245
    assert ZoneLayout.from_zoneset(zs).summary()["uncontrolled"] == summary["uncontrolled"]

    # SUMO loads the detectors without the uncontrolled approach
    conn = traci_session(["-n", str(tnet), "-a", str(add), "--end", "1"])
    try:
        assert set(conn.lanearea.getIDList()) == {"OZ_w2_0", "CZ_w2_0", "OZ_s_in_0", "CZ_s_in_0"}
    finally:
        conn.close()

    # a requested CZ shorter than the minimum is the user's choice: controlled
    short = derive_zones(tnet, "J", cz_length_m=30, oz_length_m=100)
    assert all(z.controlled and not z.cz_truncated for z in short.zones)


def test_zone_layout_reads_flags_and_refuses_bad_ones(tnet, tmp_path):
    from controller.errors import InputError
    from controller.snapshot import ZoneLayout

    _add, js = write_zones(derive_zones(tnet, "J"), tmp_path / "t.zones.add.xml")
    layout = ZoneLayout.from_json(js)
    assert [z.lane for z in layout.zones if z.cz_truncated] == ["e_in_0"]
    assert layout.summary()["cz_truncated"] == [{"lane": "e_in_0", "approach_edge": "e_in",
                                                 "cz_length_m": 242.8}]
    data = json.loads(js.read_text())
    for z in data["zones"]:                  # a zones file of before issue 18: the flag is derived
        for key in ("cz_truncated", "controlled", "cz_requested_m"):
            del z[key]
    old = tmp_path / "old.zones.json"
    old.write_text(json.dumps(data))
    assert ZoneLayout.from_json(old).summary()["cz_truncated"] == layout.summary()["cz_truncated"]
    data["zones"][0]["controlled"] = "no"
    old.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"old.zones.json: field 'zones\[0\].controlled' must be true or false"):
        ZoneLayout.from_json(old)
