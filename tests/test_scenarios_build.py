"""The bundled intersection: rebuilding reproduces the committed files; scenario_path; SUMO loads it."""
from __future__ import annotations

import sys
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import sumo_scenarios
from sumo_scenarios import ScenarioError, build, scenario_path
from sumo_scenarios.zones import load_zones

sys.path.insert(0, str(Path(__file__).resolve().parent))  # helpers beside this file
from test_scenarios_helpers import run_sumo, strip_comments  # noqa: E402

BUNDLED = Path(sumo_scenarios.__file__).resolve().parent / "intersection"


def test_rebuild_reproduces_committed_files(tmp_path):
    opts = build.BuildOptions.from_json_file(BUNDLED / "build.json")
    assert opts == build.BuildOptions()  # the bundle is built with the defaults
    out = tmp_path / "intersection"
    written = build.build_scenario(out, opts)
    names = sorted(p.name for p in written)
    assert names == sorted(build.SCENARIO_FILES("intersection"))
    for name in names:
        new = (out / name).read_text(encoding="utf-8")
        old = (BUNDLED / name).read_text(encoding="utf-8")
        assert new == old, f"{name} differs from the committed file"
        assert strip_comments(new) == strip_comments(old)
    # netconvert's dated header is gone
    assert "generated on" not in (out / "intersection.net.xml").read_text()


def test_rebuild_refuses_to_overwrite(tmp_path):
    out = tmp_path / "x"
    build.build_scenario(out, build.BuildOptions(platoon_cycles=1, flow_end_s=60))
    with pytest.raises(ScenarioError, match="exists"):
        build.build_scenario(out, build.BuildOptions())
    build.build_scenario(out, build.BuildOptions(platoon_cycles=1, flow_end_s=60), overwrite=True)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # temp dir cleaned


def test_bundled_contract_ids():
    root = ET.parse(BUNDLED / "intersection.net.xml").getroot()
    edges = {e.get("id") for e in root.iter("edge") if e.get("function") != "internal"}
    assert edges == {"N2C", "S2C", "E2C", "W2C", "C2N", "C2S", "C2E", "C2W"}
    tls = [t.get("id") for t in root.iter("tlLogic")]
    assert tls == ["C"]
    phases = [(float(p.get("duration")), p.get("state")) for p in root.iter("phase")]
    assert [d for d, _ in phases] == [30, 3, 2, 30, 3, 2]
    zs = load_zones(BUNDLED / "intersection.zones.json")
    assert zs.tls_id == "C" and zs.cz_length_m == 300 and zs.oz_length_m == 500
    assert sorted(z.lane for z in zs.zones) == ["E2C_0", "N2C_0", "S2C_0", "W2C_0"]
    for z in zs.zones:
        assert (z.oz_detector, z.cz_detector) == (f"OZ_{z.lane}", f"CZ_{z.lane}")
        assert not z.truncated and z.cz_length_m == 300 and z.oz_length_m == 500
        assert z.oz_end_pos_m == z.cz_pos_m and z.cz_end_pos_m == pytest.approx(1492.8)
    cfg = ET.parse(BUNDLED / "intersection.sumocfg").getroot()
    values = {e.tag: e.get("value") for e in cfg.iter() if e.get("value") is not None}
    assert values["net-file"] == "intersection.net.xml"
    assert values["additional-files"] == "intersection.zones.add.xml"
    assert values["route-files"] == "platoons.rou.xml"
    assert values["step-length"] == "0.1"
    assert json.loads((BUNDLED / "build.json").read_text())["approach_length_m"] == 1500


def test_scenario_path(tmp_path):
    cfg = scenario_path("intersection")
    assert cfg == BUNDLED / "intersection.sumocfg" and cfg.is_file()
    assert scenario_path(cfg) == cfg
    assert scenario_path(BUNDLED) == cfg
    with pytest.raises(ScenarioError, match="no such scenario"):
        scenario_path("nowhere")
    other = tmp_path / "a.txt"
    other.write_text("x")
    with pytest.raises(ScenarioError, match="sumocfg"):
        scenario_path(other)


def test_bundled_config_runs_in_sumo(tmp_path):
    """The sumocfg opens as-is; the first cycle's platoons insert without delay, no collisions."""
    stats = tmp_path / "stats.xml"
    run_sumo(["-c", str(scenario_path("intersection")), "--end", "60", "--statistic-output", str(stats)])
    root = ET.parse(stats).getroot()
    vehicles = root.find("vehicles")
    assert int(vehicles.get("inserted")) == 48 and int(vehicles.get("waiting")) == 0
    assert int(root.find("safety").get("collisions")) == 0


def test_build_cli_bad_options(tmp_path, capsys):
    assert build.main(["scenario", "--out", str(tmp_path / "o"), "--cz-length", "0"]) == 2
    err = capsys.readouterr().err
    assert "cz_length_m" in err and err.count("\n") == 1
    bad = tmp_path / "b.json"
    bad.write_text('{"nope": 1}')
    assert build.main(["scenario", "--out", str(tmp_path / "o"), "--options", str(bad)]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
