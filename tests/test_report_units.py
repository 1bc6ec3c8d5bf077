"""controller.analysis.report pieces without SUMO: signal program, fcd trajectories, folder discovery, stats."""
from __future__ import annotations

import json
import re
import math
from pathlib import Path

import pytest

import sumo_scenarios
from controller.analysis import report as rp
from controller.analysis import report_values as rv
from controller.runs import run_folder as rf

NET = Path(sumo_scenarios.__file__).resolve().parent / "intersection" / "intersection.net.xml"


def test_static_program_of_bundled_net():
    prog = rv.static_program(NET, "C")
    assert prog is not None and prog.cycle_s == 70 and prog.offset_s == 0
    assert prog.links["N2C_0"] == (0, 1, 2) and prog.links["W2C_0"] == (9, 10, 11)
    assert prog.green_starts("N2C_0", 250) == [0, 70, 140, 210]
    assert prog.green_starts("E2C_0", 250) == [35, 105, 175, 245]
    assert prog.green_starts("E2C_0", 245) == [35, 105, 175]
    assert prog.intervals("N2C_0", 0, 70) == [(0, 30, "G"), (30, 33, "y"), (33, 70, "r")]
    assert prog.intervals("E2C_0", 50, 120) == [(50, 65, "G"), (65, 68, "y"), (68, 105, "r"), (105, 120, "G")]
    assert prog.cycle_window(2) == (140, 210) and prog.cycle_of(139.9) == 1 and prog.cycle_of(140) == 2
    assert rv.static_program(NET, "nope") is None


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
    with pytest.raises(rf.RunFolderError, match="metrics.json: missing"):
        rp.load_run(_run_folder(tmp_path / "x__none__seed1", None, rows))
    with pytest.raises(rf.RunFolderError, match="field 'seed'"):
        rp.load_run(_run_folder(tmp_path / "odd", {"method": "none", "seed": "one"}, rows))
    with pytest.raises(rf.RunFolderError, match=r"vehicles.csv: line 2: column 'idle_time_s' is not a number"):
        rp.load_run(_run_folder(tmp_path / "y__none__seed1", {}, HEADER + "v1,CAV,L_0,1,10,20,10,x,15,30,9\n"))


def test_stats_and_number_format():
    st = rv.stats([1.0, None, 3.0, float("nan")])
    assert st == {"mean": 2.0, "std": math.sqrt(2.0), "min": 1.0, "max": 3.0, "seeds": 2}
    assert rv.stats([5])["std"] is None and rv.stats([])["seeds"] == 0
    assert [rp._num(x) for x in (None, float("nan"), 3, 2.5, 1 / 3, 0.0, -1e-9, 131887.3972031)] == \
        ["", "", "3", "2.5", "0.333333", "0", "0", "131887.397203"]


# --- synthetic run folders with zones, fcd and the bundled network (no SUMO run) ----------------------------

ZONES = {"zones": [{"lane": "N2C_0", "approach_edge": "N2C", "oz_lanes": ["N2C_0"], "cz_lanes": ["N2C_0"],
                    "oz_length_m": 500.0, "cz_length_m": 300.0, "cz_end_pos_m": 1492.8}]}


def synthetic_run(batch: Path, seed: int = 1, method: str = "none", demand: str = "dem", end: float = 30.0,
                  n: int = 4, fcd: bool = True, **metrics) -> Path:
    """``batch/<demand>__<method>__seed<S>/`` as run_batch.py writes it (the fields the report reads): ``n``
    vehicles on N2C_0 that cross the stop line at t = 5.. s, ``sim_end_s = end``, optional fcd.xml."""
    name = f"{demand}__{method}__seed{seed}"
    rows = "".join(f"v{i},{'CAV' if i % 2 == 0 else 'HDV'},N2C_0,0,{1 + i},{5 + i},4,0.5,{10 + i},2,100\n"
                   for i in range(n))
    m = {"run": name, "method": method, "seed": seed, "scenario": str(NET), "tls_id": "C", "sim_end_s": end,
         "vehicles": n, "safety": {"collisions": 0, "teleports": 0, "emergency_braking": 0}}
    m.update(metrics)
    folder = _run_folder(batch / name, m, HEADER + rows)
    (folder / "zones.json").write_text(json.dumps(ZONES))
    if fcd:
        steps = "".join(f'  <timestep time="{t:.2f}"><vehicle id="v{i}" lane="N2C_0" pos="{1300 + 8 * t - 10 * i:.2f}"'
                        f' speed="8.00"/></timestep>\n' for t in range(int(end) + 1) for i in range(n))
        (folder / "fcd.xml").write_text(f'<?xml version="1.0"?>\n<fcd-export>\n{steps}</fcd-export>\n')
    return folder


def test_truncated_and_overlong_vehicles_rows(tmp_path):
    """Defect 1: a vehicles.csv cut mid-row (or with a row too long) is refused naming the file and line; a
    row count that disagrees with metrics.json 'vehicles' is refused naming both files."""
    run = synthetic_run(tmp_path / "b", n=4)
    veh = run / "vehicles.csv"
    good = veh.read_text()
    assert len(rp.load_run(run).vehicles) == 4
    veh.write_text(good[:-12])  # cut inside the last row (line 5)
    with pytest.raises(rf.RunFolderError, match=r"vehicles\.csv: line 5: \d+ cells, the header has 11 columns"):
        rp.load_run(run)
    with pytest.raises(rp.ReportError, match=r"vehicles\.csv: line 5"):
        rp.write_report([tmp_path / "b"], tmp_path / "rep")
    assert not (tmp_path / "rep").exists() and not list(tmp_path.glob(".*partial*"))
    lines = good.splitlines()
    lines[2] += ",7"
    veh.write_text("\n".join(lines) + "\n")
    with pytest.raises(rf.RunFolderError, match=r"vehicles\.csv: line 3: 12 cells, the header has 11 columns"):
        rp.load_run(run)
    veh.write_text("".join(good.splitlines(keepends=True)[:-1]))  # cut at a row boundary: one row lost
    with pytest.raises(rf.RunFolderError) as exc:
        rp.load_run(run)
    msg = str(exc.value)
    assert f"{veh}: 3 vehicle rows" in msg and f"{run / 'metrics.json'} field 'vehicles' says 4" in msg
    veh.write_text(good)
    m = json.loads((run / "metrics.json").read_text())
    m["vehicles"] = "48"
    (run / "metrics.json").write_text(json.dumps(m))
    with pytest.raises(rf.RunFolderError, match=r"metrics\.json: malformed metrics\.json \(field 'vehicles' must be"):
        rp.load_run(run)


def test_wrong_type_metrics_fields(tmp_path):
    """Defect 2: a present metrics.json field of the wrong type is refused naming the file and the field;
    missing or null stays "not available"."""
    run = synthetic_run(tmp_path / "b", safety={"collisions": "many", "teleports": 0, "emergency_braking": 0})
    mpath = run / "metrics.json"
    with pytest.raises(rf.RunFolderError, match=rf"{mpath}: malformed metrics.json \(field 'safety.collisions' "
                                             r"must be a count \(an integer >= 0\), got str 'many'\)"):
        rp.load_run(run)
    with pytest.raises(rp.ReportError, match="field 'safety.collisions'"):
        rp.write_report([tmp_path / "b"], tmp_path / "rep")
    assert not (tmp_path / "rep").exists()
    m = json.loads(mpath.read_text())
    m["safety"]["collisions"] = 2
    m["sim_end_s"] = "abc"
    mpath.write_text(json.dumps(m))
    with pytest.raises(rf.RunFolderError, match=r"metrics.json: malformed metrics.json \(field 'sim_end_s' must be "
                                             r"a number, got str 'abc'\)"):
        rp.load_run(run)
    m["sim_end_s"] = 30.0
    m["safety"]["teleports"] = 1.5
    mpath.write_text(json.dumps(m))
    with pytest.raises(rf.RunFolderError, match="field 'safety.teleports' must be a count"):
        rp.load_run(run)
    # the safe() path on a Run built directly (not through load_run), and sim_end_s likewise
    loaded = rp.Run(run, "r", "dem", "none", 1, {"safety": {"emergency_braking": [1]}}, [])
    with pytest.raises(rp.ReportError, match="field 'safety.emergency_braking'"):
        rp.run_values(loaded, [])
    with pytest.raises(rf.RunFolderError, match="field 'sim_end_s'"):
        rp.Run(run, "r", "dem", "none", 1, {"sim_end_s": True}, []).sim_end_s
    # missing / null: "–" as documented
    m["safety"] = {"collisions": None, "teleports": 0}
    del m["sim_end_s"]
    mpath.write_text(json.dumps(m))
    got = rp.load_run(run)
    vals = rp.run_values(got, [])
    assert got.sim_end_s is None and vals["collisions_n"] is None and vals["teleports_n"] == 0
    assert vals["emergency_braking_n"] is None


def test_nonsense_cycle_and_seed_refused(tmp_path):
    """Defect 3: --cycle beyond the simulated time (30 s of a 70 s cycle: only cycle 0) and a --seed no run
    has are refused before anything is written; valid ones are drawn."""
    batch = tmp_path / "b"
    for s in (1, 2):
        synthetic_run(batch, seed=s, end=30.0)
    out = tmp_path / "rep"
    with pytest.raises(rp.ReportError, match=r"^--cycle 99: the dem run\(s\) simulate 30 s, which is 1 signal "
                                             r"cycle\(s\) of 70 s \(only --cycle 0\)$"):
        rp.write_report([batch], out, rp.ReportOptions(cycle=99, html=False))
    with pytest.raises(rp.ReportError, match=r"--cycle 1: .* 1 signal cycle"):
        rp.write_report([batch], out, rp.ReportOptions(cycle=1, html=False))
    with pytest.raises(rp.ReportError, match=r"^--seed: no run has seed 7 \(seeds present: 1, 2\)$"):
        rp.write_report([batch], out, rp.ReportOptions(seed=7, html=False))
    assert not out.exists() and not list(tmp_path.glob(".*partial*"))
    rp.write_report([batch], out, rp.ReportOptions(cycle=0, seed=2, html=False))
    text = (out / "report.md").read_text()
    assert "approach `N2C_0`, cycle 0; none: seed 2 (4 vehicles)" in text
    assert (out / "trajectories__dem.png").is_file()
    # a longer run has more cycles: 150 s = cycles 0, 1, 2 (the last cut short)
    long = tmp_path / "long"
    synthetic_run(long, end=150.0, n=2)
    with pytest.raises(rp.ReportError, match=r"--cycle 3: .* 150 s, which is 3 signal cycle\(s\) of 70 s "
                                             r"\(--cycle 0 to 2\)"):
        rp.write_report([long], tmp_path / "rep2", rp.ReportOptions(cycle=3, html=False))
    rp.write_report([long], tmp_path / "rep2", rp.ReportOptions(cycle=2, html=False))
    nofcd = tmp_path / "nofcd"  # nothing to draw: a cycle beyond the runs is still refused
    synthetic_run(nofcd, end=30.0, fcd=False)
    with pytest.raises(rp.ReportError, match=r"--cycle 5: .* 1 signal cycle"):
        rp.write_report([nofcd], tmp_path / "rep3", rp.ReportOptions(cycle=5, html=False))


def test_overwrite_refuses_foreign_png(tmp_path):
    """Defect 4: --overwrite replaces only the report's own files; any other file, a PNG included, is
    foreign and the folder is left as it was."""
    batch = tmp_path / "b"
    synthetic_run(batch)
    out = tmp_path / "rep"
    rp.write_report([batch], out, rp.ReportOptions(html=False))
    own = sorted(p.name for p in out.iterdir())
    assert {"trajectories__dem.png", "passed_per_green__dem.png", "headway.png"} <= set(own)
    rp.write_report([batch], out, rp.ReportOptions(html=False), overwrite=True)  # its own files only: replaced
    assert sorted(p.name for p in out.iterdir()) == own
    for mine in ("my_plot.png", "trajectories__other.png", "Headway.png"):
        (out / mine).write_bytes(b"\x89PNG mine")
        with pytest.raises(rp.ReportError, match=rf"holds '{re.escape(mine)}', which is not a file of this report"):
            rp.write_report([batch], out, rp.ReportOptions(html=False), overwrite=True)
        assert (out / mine).read_bytes() == b"\x89PNG mine"
        assert sorted(p.name for p in out.iterdir()) == sorted(own + [mine])
        (out / mine).unlink()
    (out / "headway.png").unlink()
    (out / "headway.png").mkdir()  # a folder under a report name is not the report's
    with pytest.raises(rp.ReportError, match="holds 'headway.png'"):
        rp.write_report([batch], out, rp.ReportOptions(html=False), overwrite=True)
    assert (out / "headway.png").is_dir()
    assert rp.report_outputs(out) == set(rp.REPORT_FILES) | set(own)
