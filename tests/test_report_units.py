"""controller.reporting pieces without SUMO: signal program, fcd trajectories, folder discovery, stats."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

import sumo_scenarios
from controller import reporting as rp

NET = Path(sumo_scenarios.__file__).resolve().parent / "intersection" / "intersection.net.xml"


def test_static_program_of_bundled_net():
    prog = rp._read_program(NET, "C")
    assert prog is not None and prog.cycle_s == 70 and prog.offset_s == 0
    assert prog.links["N2C_0"] == (0, 1, 2) and prog.links["W2C_0"] == (9, 10, 11)
    assert prog.green_starts("N2C_0", 250) == [0, 70, 140, 210]
    assert prog.green_starts("E2C_0", 250) == [35, 105, 175, 245]
    assert prog.green_starts("E2C_0", 245) == [35, 105, 175]
    assert prog.intervals("N2C_0", 0, 70) == [(0, 30, "G"), (30, 33, "y"), (33, 70, "r")]
    assert prog.intervals("E2C_0", 50, 120) == [(50, 65, "G"), (65, 68, "y"), (68, 105, "r"), (105, 120, "G")]
    assert prog.cycle_window(2) == (140, 210) and prog.cycle_of(139.9) == 1 and prog.cycle_of(140) == 2
    assert rp._read_program(NET, "nope") is None


def test_program_offset():
    prog = rp.SignalProgram("T", 10.0, ((30.0, "G"), (40.0, "r")), {"L": (0,)})
    assert prog.green_starts("L", 100) == [10, 80]
    assert prog.intervals("L", 0, 20) == [(0, 10, "r"), (10, 20, "G")]
    assert prog.cycle_window(0) == (10, 80)


FCD = """<?xml version="1.0"?>
<fcd-export>
  <timestep time="0.00"><vehicle id="a" lane="U_0" pos="40.00" speed="10.00"/>
                        <vehicle id="z" lane="X_0" pos="5.00" speed="3.00"/></timestep>
  <timestep time="0.50"><vehicle id="a" lane="L_0" pos="0.00" speed="10.00"/></timestep>
  <timestep time="1.00"><vehicle id="a" lane="L_0" pos="95.00" speed="10.00"/>
                        <vehicle id="b" lane="L_0" pos="10.00" speed="0.00"/></timestep>
  <timestep time="1.50"><vehicle id="a" lane=":C_1_0" pos="2.00" speed="6.00"/>
                        <vehicle id="b" lane="L_0" pos="10.00" speed="0.00"/></timestep>
  <timestep time="2.00"><vehicle id="a" lane="O_0" pos="1.00" speed="6.00"/></timestep>
</fcd-export>
"""


def test_read_trajectories(tmp_path):
    fcd = tmp_path / "fcd.xml"
    fcd.write_text(FCD)
    traj = rp.read_trajectories(fcd, ["U_0", "L_0"], "L_0", 100.0, 0.0, 10.0)
    assert sorted(traj) == ["a", "b"]  # z never on the approach
    ts, xs = traj["a"]
    assert ts == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert xs[1] == -100 and xs[2] == -5  # on the stop lane: pos - stop line
    assert math.isclose(xs[0], -105) and math.isclose(xs[3], -1) and math.isclose(xs[4], 2)  # integrated speed
    assert traj["b"] == ([1.0, 1.5], [-90.0, -90.0])
    win = rp.read_trajectories(fcd, ["L_0"], "L_0", 100.0, 1.0, 1.5, x_max_m=-2.0)
    assert win["a"] == ([1.0], [-5.0]) and win["b"][0] == [1.0, 1.5]
    (tmp_path / "bad.xml").write_text("<fcd-export><timestep time='0'>")
    with pytest.raises(rp.ReportError, match="bad.xml: malformed fcd-output"):
        rp.read_trajectories(tmp_path / "bad.xml", ["L_0"], "L_0", 100.0, 0, 10)


def _run_folder(path: Path, metrics: dict | None, vehicles: str | None) -> Path:
    path.mkdir(parents=True)
    if metrics is not None:
        (path / "metrics.json").write_text(json.dumps(metrics))
    if vehicles is not None:
        (path / "vehicles.csv").write_text(vehicles)
    return path


HEADER = ",".join(rp.REQUIRED_VEHICLE_COLUMNS) + "\n"


def test_discovery_and_folder_name_fallback(tmp_path):
    batch = tmp_path / "batch"
    rows = HEADER + "v1,CAV,L_0,1,10,20,10,2,15,30,900\nv2,HDV,L_0,0,12,,,5,,,\n"
    _run_folder(batch / "dem__1+n__seed7", {}, rows)
    _run_folder(batch / ".dem__none__seed1.partial-1-abc", {"method": "none", "seed": 1}, rows)
    (batch / "notes").mkdir()
    assert [p.name for p in rp.discover_run_folders([batch])] == ["dem__1+n__seed7"]
    (run,) = rp.load_runs([batch])
    assert (run.demand, run.method, run.seed) == ("dem", "1+n", 7)
    vals = rp.run_values(run, [])
    assert vals["cz_travel_time_s"] == 10 and vals["idle_time_s"] == 2 and vals["fuel_sumo_mg"] == 900
    assert vals["cz_passed_n"] == 1 and vals["vehicles_n"] == 2 and vals["passed_per_green_max_veh"] is None
    assert vals["collisions_n"] is None
    with pytest.raises(rp.ReportError, match="metrics.json: missing"):
        rp.load_run(_run_folder(tmp_path / "x__none__seed1", None, rows))
    with pytest.raises(rp.ReportError, match="field 'seed'"):
        rp.load_run(_run_folder(tmp_path / "odd", {"method": "none", "seed": "one"}, rows))
    with pytest.raises(rp.ReportError, match=r"vehicles.csv: line 2: column 'idle_time_s' is not a number"):
        rp.load_run(_run_folder(tmp_path / "y__none__seed1", {}, HEADER + "v1,CAV,L_0,1,10,20,10,x,15,30,9\n"))


def test_stats_and_number_format():
    st = rp._stats([1.0, None, 3.0, float("nan")])
    assert st == {"mean": 2.0, "std": math.sqrt(2.0), "min": 1.0, "max": 3.0, "seeds": 2}
    assert rp._stats([5])["std"] is None and rp._stats([])["seeds"] == 0
    assert [rp._num(x) for x in (None, float("nan"), 3, 2.5, 1 / 3, 0.0, -1e-9, 131887.3972031)] == \
        ["", "", "3", "2.5", "0.333333", "0", "0", "131887.397203"]
