"""The batch command end to end: two demand files with --jobs 2, refusal without --overwrite,
reproducibility, and a batch that goes on past bad runs; the mixed-platoon command's dispatch."""

from __future__ import annotations

import csv
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "run_batch.py"
SCENARIO = ROOT / "sumo_scenarios" / "intersection" / "intersection.sumocfg"

pytestmark = [pytest.mark.sumo]

VTYPES = ('<vType id="CAV" length="5" accel="3" decel="6" minGap="2.5" sigma="0">'
          '<param key="mixedPlatoon.kind" value="CAV"/></vType>'
          '<vType id="HDV" length="5" accel="3" decel="6" minGap="2.5">'
          '<param key="mixedPlatoon.kind" value="HDV"/></vType>'
          '<route id="r_N" edges="N2C C2S"/><route id="r_E" edges="E2C C2W"/>')


def _demand(path: Path, n: int, spacing_s: float, route: str = "r_N") -> Path:
    vehicles = "".join(
        f'<vehicle id="v{i:03d}" type="{"CAV" if i % 3 == 0 else "HDV"}" route="{route}" '
        f'depart="{i * spacing_s:.2f}" departSpeed="max" departLane="best"/>' for i in range(n))
    path.write_text(f'<routes>{VTYPES}{vehicles}</routes>')
    return path


def _batch(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--scenario", "intersection", "--no-progress", *args],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)


@pytest.fixture(scope="module")
def demands(tmp_path_factory):
    assert SCENARIO.is_file(), f"the bundled scenario is committed: {SCENARIO} is missing"
    d = tmp_path_factory.mktemp("demand")
    return _demand(d / "north.rou.xml", 20, 2.0), _demand(d / "east.rou.xml", 15, 3.0, "r_E")


def _comparable(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in ("timing", "command", "sumo_command")}


def test_batch_two_demands_jobs2_and_overwrite(demands, tmp_path):
    north, east = demands
    out = tmp_path / "out"
    common = ("--method", "none", "--seed", "3", "--end", "150", "--out", str(out))
    res = _batch("--demand", str(north), str(east), "--jobs", "2", *common)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "2 of 2 runs completed, 0 failed" in res.stdout
    folders = sorted(p.name for p in out.iterdir())
    assert folders == ["east__none__seed3", "north__none__seed3"]
    for name in folders:
        run = out / name
        for f in ("vehicles.csv", "metrics.json", "tripinfo.xml", "statistics.xml", "config.json",
                  "command.txt"):
            assert (run / f).is_file(), (name, f)
        m = json.loads((run / "metrics.json").read_text())
        assert m["safety"]["collisions"] == 0 and m["seed"] == 3 and m["method"] == "none"
        assert m["cz_passed"] > 0 and m["versions"]["eclipse-sumo"]
        rows = list(csv.DictReader(open(run / "vehicles.csv")))
        assert len(rows) == m["vehicles"] and rows[0]["fuel_sumo_mg"]
    first = (out / "north__none__seed3" / "vehicles.csv").read_text()
    first_m = json.loads((out / "north__none__seed3" / "metrics.json").read_text())

    # existing results are refused without --overwrite, and left alone
    res = _batch("--demand", str(north), "--jobs", "1", *common)
    assert res.returncode == 2 and "already holds results" in res.stderr and "--overwrite" in res.stderr
    assert (out / "north__none__seed3" / "vehicles.csv").read_text() == first

    # with --overwrite the run is redone: identical results apart from timing fields
    res = _batch("--demand", str(north), "--jobs", "1", "--overwrite", *common)
    assert res.returncode == 0, res.stdout + res.stderr
    assert (out / "north__none__seed3" / "vehicles.csv").read_text() == first
    again = json.loads((out / "north__none__seed3" / "metrics.json").read_text())
    assert _comparable(again) == _comparable(first_m)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_batch_goes_on_past_bad_runs(demands, tmp_path):
    north, _ = demands
    bad_xml = tmp_path / "broken.rou.xml"
    bad_xml.write_text("<routes><vehicle id='a' route='r_N' depart='0'></routes>")
    bad_edge = tmp_path / "noedge.rou.xml"
    bad_edge.write_text(f'<routes>{VTYPES}<vehicle id="a" depart="0"><route edges="N2C ZZZ"/></vehicle></routes>')
    out = tmp_path / "out"
    res = _batch("--demand", str(bad_xml), str(north), str(bad_edge), "--jobs", "2", "--end", "60",
                 "--out", str(out))
    assert res.returncode == 1, res.stdout + res.stderr
    assert "1 of 3 runs completed, 2 failed" in res.stdout
    assert "FAILED broken__none__seed1:" in res.stdout and "broken.rou.xml: malformed XML" in res.stdout
    assert "noedge.rou.xml" in res.stdout and "'ZZZ'" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == ["north__none__seed1"]


def test_bad_options_exit_2(demands, tmp_path):
    north, _ = demands
    cfg = tmp_path / "c.json"
    cfg.write_text('{"stepLength": 0.1}')
    res = _batch("--demand", str(north), "--out", str(tmp_path / "o"), "--config", str(cfg))
    assert res.returncode == 2 and "c.json: unknown key 'stepLength'" in res.stderr
    res = _batch("--demand", str(north), "--out", str(tmp_path / "o"), "--method", "magic")
    assert res.returncode == 2 and "unknown method 'magic'" in res.stderr
    res = _batch("--demand", str(north), "--out", str(tmp_path / "o"), "--param", "p=nan")
    assert res.returncode == 2 and "Params.p" in res.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


# --- the mixed-platoon command (controller/cli.py, registered in pyproject.toml [project.scripts]) -----

CONSOLE = Path(sys.executable).with_name("mixed-platoon")


def _console(*args: str) -> subprocess.CompletedProcess:
    assert CONSOLE.is_file(), f"{CONSOLE} missing: reinstall the package (pip install -e '.[dev]')"
    return subprocess.run([str(CONSOLE), *args], capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_console_help_lists_the_subcommands():
    from controller.cli import SUBCOMMANDS
    res = _console("--help")
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("usage: mixed-platoon SUBCOMMAND")
    for name in ("run", "report", "reproduce", "stress", "benchmark", "build", "demand"):
        assert f"\n  {name} " in res.stdout, (name, res.stdout)
    for module, _ in SUBCOMMANDS.values():
        assert importlib.util.find_spec(module) is not None, module
    res = subprocess.run([sys.executable, "-m", "controller.cli", "--help"], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert res.returncode == 0 and res.stdout.startswith("usage: mixed-platoon SUBCOMMAND"), res.stderr


def test_console_unknown_subcommand_is_one_line_exit_2():
    res = _console("runn", "--out", "x")
    assert res.returncode == 2 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown subcommand 'runn'" in lines[0] and "run, report" in lines[0], lines


def test_console_run_takes_the_batch_options(demands, tmp_path):
    north, _ = demands
    res = _console("run", "--scenario", "intersection", "--demand", str(north), "--out", str(tmp_path / "o"),
                   "--bogus")
    assert res.returncode == 2 and "unrecognized arguments: --bogus" in res.stderr, res.stderr
    res = _console("run", "--scenario", "intersection", "--demand", str(north), "--out", str(tmp_path / "o"),
                   "--method", "magic", "--no-progress")
    script = _batch("--demand", str(north), "--out", str(tmp_path / "o"), "--method", "magic")
    assert res.returncode == script.returncode == 2 and "unknown method 'magic'" in res.stderr
    assert res.stderr == script.stderr
    assert not (tmp_path / "o").exists()
