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
    assert set(data) == {"tls_id", "cz_length_m", "oz_length_m", "zones"}
    assert {"lane", "approach_edge", "oz_detector", "cz_detector", "oz_lanes", "cz_lanes", "oz_length_m",
            "cz_length_m", "truncated"} <= set(data["zones"][0])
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
