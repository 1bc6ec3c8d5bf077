"""Bad input is refused cleanly: one line naming the file and the field or value, a non-zero exit, no
half-written run folder; a batch goes on with the other runs and lists the failures at the end.

Per-run inputs (scenario, network, demand, zones) are checked by :func:`controller.runs.runner.run_one`
before SUMO starts (called in-process here: no simulation runs); options and config files by
``controller.runs.cli`` (scripts/run_batch.py; exit 2). One batch with a good run among bad ones
runs real SUMO.
(Existing coverage not repeated: tests/test_controller_config.py, test_batch_cli.py, test_scenarios_*.)
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controller.errors import ConfigError, ControllerError, OutputError
from controller.runs import cli
from controller.runs.config import RunConfig
from controller.runs.runner import RunSpec, run_one

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "sumo_scenarios" / "intersection"
SCRIPT = ROOT / "scripts" / "run_batch.py"

VTYPES = ('<vType id="CAV" length="5" minGap="2.5"><param key="mixedPlatoon.kind" value="CAV"/></vType>'
          '<vType id="HDV" length="5" minGap="2.5"><param key="mixedPlatoon.kind" value="HDV"/></vType>'
          '<route id="r_N" edges="N2C C2S"/>')


def _routes(path: Path, body: str) -> Path:
    path.write_text(f"<routes>{VTYPES}{body}</routes>")
    return path


def _good(path: Path, n: int = 4) -> Path:
    return _routes(path, "".join(f'<vehicle id="v{i}" type="HDV" route="r_N" depart="{i * 2}" '
                                 f'departSpeed="max"/>' for i in range(n)))


def _scenario_copy(tmp: Path, net_edit=None) -> Path:
    """The bundled scenario copied into ``tmp`` (net optionally edited); returns the .sumocfg."""
    dst = tmp / "scen"
    dst.mkdir()
    for name in ("intersection.net.xml", "intersection.zones.add.xml", "intersection.zones.json",
                 "intersection.sumocfg", "platoons.rou.xml"):
        shutil.copy(BUNDLED / name, dst / name)
    if net_edit is not None:
        net = dst / "intersection.net.xml"
        net.write_text(net_edit(net.read_text()))
    return dst / "intersection.sumocfg"


def _refused(tmp: Path, config: RunConfig, *words: str, error=ControllerError) -> str:
    out = tmp / "out"
    with pytest.raises(error) as exc:
        run_one(RunSpec(config, str(out)))
    msg = str(exc.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, msg
    assert not out.exists() or not any(out.iterdir()), list(out.iterdir())   # no (partial) run folder
    return msg


@pytest.fixture()
def good(tmp_path) -> Path:
    return _good(tmp_path / "good.rou.xml")


# --- per-run inputs -----------------------------------------------------------------------------

def test_malformed_xml_demand_net_and_cfg(tmp_path, good):
    bad = tmp_path / "bad.rou.xml"
    bad.write_text("<routes><vehicle id='a' route='r_N' depart='0'></routes>")
    _refused(tmp_path, RunConfig("intersection", str(bad)), "bad.rou.xml", "malformed XML")
    cfg = _scenario_copy(tmp_path, lambda t: t.replace("</net>", ""))
    _refused(tmp_path, RunConfig(str(cfg), str(good)), "intersection.net.xml", "malformed XML")
    cfg.write_text("<configuration><input>")
    _refused(tmp_path, RunConfig(str(cfg), str(good)), "intersection.sumocfg", "malformed XML")


def test_route_over_missing_edge_and_unknown_route(tmp_path):
    d = _routes(tmp_path / "edge.rou.xml", '<vehicle id="a" depart="0"><route edges="N2C Q9"/></vehicle>')
    _refused(tmp_path, RunConfig("intersection", str(d)), "edge.rou.xml", "'Q9'", "field 'edges'")
    d = _routes(tmp_path / "trip.rou.xml", '<trip id="t" from="N2C" to="NOPE" depart="0"/>')
    _refused(tmp_path, RunConfig("intersection", str(d)), "trip.rou.xml", "'NOPE'")


def test_demand_without_vehicles_and_duplicate_ids(tmp_path):
    d = _routes(tmp_path / "empty.rou.xml", "")
    _refused(tmp_path, RunConfig("intersection", str(d)), "empty.rou.xml", "no vehicles")
    d = _routes(tmp_path / "dup.rou.xml", '<vehicle id="a" route="r_N" depart="0"/>'
                                          '<flow id="a" route="r_N" begin="0" end="9" number="2"/>')
    _refused(tmp_path, RunConfig("intersection", str(d)), "dup.rou.xml", "duplicate vehicle id 'a'",
             "field 'id'")


def test_network_without_traffic_light_and_unknown_tls(tmp_path, good):
    from tests.test_scenarios_helpers import build_t_junction

    plain = build_t_junction(tmp_path, with_tls=False)
    (tmp_path / "t.sumocfg").write_text('<configuration><input><net-file value="t.net.xml"/></input>'
                                        '</configuration>')
    trips = tmp_path / "t.rou.xml"
    trips.write_text('<routes><trip id="a" depart="0" from="s_in" to="w_out"/></routes>')
    _refused(tmp_path, RunConfig(str(tmp_path / "t.sumocfg"), str(trips)), plain.name, "no traffic light",
             "field 'tls'")
    _refused(tmp_path, RunConfig("intersection", str(good), tls_id="X9"), "intersection.net.xml",
             "unknown traffic light 'X9'", "field 'tls'")


def test_approach_shorter_than_the_cz_is_accepted_with_a_truncated_cz(tmp_path, caplog):
    """No longer refused (issue 18 item 7): the approach gets a truncated CZ, recorded in zones.json."""
    from controller.runs.scenario import prepare_scenario
    from tests.test_scenarios_helpers import build_t_junction

    build_t_junction(tmp_path)
    (tmp_path / "t.sumocfg").write_text('<configuration><input><net-file value="t.net.xml"/></input>'
                                        '</configuration>')
    east = tmp_path / "east.rou.xml"        # e_in has 242.8 m before the stop line, the CZ wants 300
    east.write_text('<routes><trip id="a" depart="0" from="e_in" to="w_out"/></routes>')
    work = tmp_path / "work"
    work.mkdir()
    with caplog.at_level("WARNING", logger="sumo_scenarios.zones"):
        prep = prepare_scenario(RunConfig(str(tmp_path / "t.sumocfg"), str(east)), work)
    zones = {z["lane"]: z for z in json.loads(prep.zones_json.read_text())["zones"]}
    assert zones["e_in_0"]["cz_truncated"] and zones["e_in_0"]["controlled"]
    assert zones["e_in_0"]["cz_length_m"] == pytest.approx(242.8) and zones["e_in_0"]["cz_requested_m"] == 300
    assert any("e_in_0" in r.getMessage() and "truncated" in r.getMessage() for r in caplog.records)


def test_green_time_zero_in_the_network(tmp_path, good):
    cfg = _scenario_copy(tmp_path, lambda t: t.replace('duration="30" state="GGgrrrGGgrrr"',
                                                       'duration="0" state="GGgrrrGGgrrr"'))
    _refused(tmp_path, RunConfig(str(cfg), str(good)), "intersection.net.xml", "phase 0", "'0'",
             "field 'duration'")
    shutil.rmtree(tmp_path / "scen")

    def no_green(text: str) -> str:
        return re.sub(r'state="([^"]*)"', lambda m: 'state="' + re.sub("[Gg]", "r", m.group(1)) + '"', text)

    cfg = _scenario_copy(tmp_path, no_green)
    _refused(tmp_path, RunConfig(str(cfg), str(good)), "intersection.net.xml", "no green phase")


def test_green_time_zero_in_the_builder(tmp_path, capsys):
    from sumo_scenarios import build
    assert build.main(["scenario", "--out", str(tmp_path / "o"), "--green", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "green_s" in err and "\n" not in err
    assert not (tmp_path / "o").exists()


def test_missing_files(tmp_path, good):
    _refused(tmp_path, RunConfig("intersection", str(tmp_path / "nope.rou.xml")), "nope.rou.xml",
             "no such demand file")
    _refused(tmp_path, RunConfig(str(tmp_path / "nope.sumocfg"), str(good)), "nope.sumocfg")
    cfg = _scenario_copy(tmp_path)
    (cfg.parent / "intersection.net.xml").unlink()
    _refused(tmp_path, RunConfig(str(cfg), str(good)), "intersection.net.xml", "net-file")
    shutil.rmtree(cfg.parent)
    cfg = _scenario_copy(tmp_path)
    (cfg.parent / "intersection.zones.add.xml").unlink()
    _refused(tmp_path, RunConfig(str(cfg), str(good)), "intersection.zones.add.xml", "additional-files")


def test_unwritable_and_occupied_output(tmp_path, good):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OutputError, match="cannot create the run folder") as exc:
        run_one(RunSpec(RunConfig("intersection", str(good)), str(blocker / "sub")))
    assert str(blocker) in str(exc.value)
    out = tmp_path / "out"
    (out / "good__none__seed1").mkdir(parents=True)
    (out / "good__none__seed1" / "metrics.json").write_text("{}")
    with pytest.raises(OutputError, match="already holds results"):
        run_one(RunSpec(RunConfig("intersection", str(good)), str(out)))
    assert (out / "good__none__seed1" / "metrics.json").read_text() == "{}"
    assert sorted(p.name for p in out.iterdir()) == ["good__none__seed1"]


@pytest.mark.parametrize("field, value", [("cz_length_m", 0.0), ("oz_length_m", -5.0),
                                          ("step_length_s", float("nan")), ("end_s", -1.0)])
def test_run_config_lengths_and_nan(field, value):
    with pytest.raises(ConfigError, match=f"RunConfig.{field}"):
        RunConfig("intersection", "d.rou.xml", **{field: value})


@pytest.mark.parametrize("faults, word", [({"nope": 1}, "unknown key 'nope'"),
                                          ({"state_loss_fraction": 1.0}, "state_loss_fraction"),
                                          ({"state_latency_s": -0.1}, "state_latency_s"),
                                          ({"stop_cav_at_s": float("nan")}, "stop_cav_at_s")])
def test_fault_settings_are_checked(faults, word):
    with pytest.raises(ConfigError, match=word):
        RunConfig("intersection", "d.rou.xml", faults=faults)


# --- the command line: exit 2 for options and config files ---------------------------------------

@pytest.mark.parametrize("config, extra, words", [
    ({"cz_length_m": 0}, [], ["cfg.json", "cz_length_m"]),
    ({"oz_length_m": -1}, [], ["cfg.json", "oz_length_m"]),
    ({"params": {"p": 0.5}}, [], ["cfg.json", "Params.p", "(0.5, 1]"]),
    ({}, ["--param", "p=1.2"], ["--param", "Params.p"]),
    ({}, ["--param", "a_max_mps2=nan"], ["Params.a_max_mps2", "finite"]),
    ({"params": {"h_c_m": -3}}, [], ["cfg.json", "Params.h_c_m"]),
    ({"end_s": -10}, [], ["cfg.json", "end_s"]),
    ({"colour": "red"}, [], ["cfg.json", "unknown key 'colour'"]),
    ({"faults": {"lossy": 0.1}}, [], ["cfg.json", "unknown key 'lossy'"]),
    ({"method": "1+n+1", "method_options": {"time_budget_s": -1}}, [], ["cfg.json", "time_budget_s"]),
    ({"method": "1+n+1", "method_options": {"max_iter": -1}}, [], ["cfg.json", "max_iter"]),
    ({"method": "1+n", "method_options": {"record_problems": "yes"}}, [],
     ["cfg.json", "record_problems", "true or false"]),
    ({"method": "1+n+1", "method_options": {"horizon": 3}}, [], ["cfg.json", "unknown option 'horizon'"]),
    # the bundled scenario brings its zones: a CZ length asked for would be silently ignored
    ({"cz_length_m": 500}, [], ["intersection.zones.json", "'cz_length_m'", "300 m", "no effect"]),
    ({"oz_length_m": 300}, [], ["intersection.zones.json", "'oz_length_m'", "500 m", "no effect"]),
])
def test_cli_refuses_bad_options(tmp_path, capsys, good, config, extra, words):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps(config))
    out = tmp_path / "o"
    rc = cli.main(["--scenario", "intersection", "--demand", str(good), "--out", str(out),
                   "--config", str(cfg), "--no-progress", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and "\n" not in err, err
    for w in words:
        assert w in err, err
    assert not out.exists() or not any(out.iterdir())


def test_cli_missing_config_and_unwritable_out(tmp_path, capsys, good):
    rc = cli.main(["--scenario", "intersection", "--demand", str(good), "--out", str(tmp_path / "o"),
                   "--config", str(tmp_path / "none.json"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "none.json" in err and "\n" not in err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = cli.main(["--scenario", "intersection", "--demand", str(good), "--out", str(blocker / "sub"),
                   "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "not writable" in err and "--out" in err and "\n" not in err
    rc = cli.main(["--scenario", "intersection", "--demand", str(good), "--out", str(tmp_path / "a:b"),
                   "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "':'" in err and "--out" in err and "\n" not in err, err
    assert not (tmp_path / "a:b").exists()
    rc = cli.main(["--scenario", str(tmp_path / "gone.sumocfg"), "--demand", str(good), "--out",
                   str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "gone.sumocfg" in err


@pytest.mark.sumo
def test_batch_goes_on_and_lists_every_failure(tmp_path):
    good = _good(tmp_path / "good.rou.xml")
    dup = _routes(tmp_path / "dup.rou.xml", '<vehicle id="a" route="r_N" depart="0"/>' * 2)
    empty = _routes(tmp_path / "empty.rou.xml", "")
    missing = tmp_path / "missing.rou.xml"
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--scenario", "intersection", "--demand", str(dup),
                           str(good), str(empty), str(missing), "--end", "30", "--jobs", "2", "--out", str(out),
                           "--no-progress"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert "1 of 4 runs completed, 3 failed" in proc.stdout
    failed = [ln for ln in lines if ln.startswith("FAILED ")]
    assert len(failed) == 3 and lines[-3:] == failed               # listed at the end
    assert any("dup.rou.xml: duplicate vehicle id 'a'" in ln for ln in failed)
    assert any("empty.rou.xml: the demand has no vehicles" in ln for ln in failed)
    assert any("missing.rou.xml: no such demand file" in ln for ln in failed)
    assert sorted(p.name for p in out.iterdir()) == ["good__none__seed1"]
