"""scripts/report.py on real run folders made by scripts/run_batch.py (real SUMO, two seeds)."""
from __future__ import annotations

import csv
import json
import math
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

from controller.analysis.report import ReportError, ReportOptions, write_report

ROOT = Path(__file__).resolve().parent.parent
PY = sys.executable
DEMAND = "sumo_scenarios/intersection/platoons.rou.xml"
SEEDS = (1, 2)
PNGS = ("cz_travel_time.png", "idle_time.png", "headway.png", "fuel_per_vehicle.png", "passed_per_green.png",
        "passed_per_green__platoons.png")

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module")
def batch(tmp_path_factory) -> Path:
    """BATCH/platoons__none__seed1 and ..seed2: 120 s, with fcd (two run_batch processes in parallel)."""
    out = tmp_path_factory.mktemp("runs") / "batch"
    procs = [subprocess.Popen([PY, "scripts/run_batch.py", "--scenario", "intersection", "--demand", DEMAND,
                               "--method", "none", "--seed", str(s), "--end", "120", "--out", str(out), "--fcd",
                               "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for s in SEEDS]
    for p in procs:
        stdout, stderr = p.communicate(timeout=300)
        assert p.returncode == 0, stdout + stderr
    for s in SEEDS:
        assert (out / f"platoons__none__seed{s}" / "metrics.json").is_file()
    return out


def report_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "scripts/report.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def fnum(text: str) -> float:
    return float(text) if text != "" else math.nan


def close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=2e-6)


def independent_values(run: Path) -> dict[str, float]:
    """Per-run means straight from vehicles.csv and metrics.json, without controller.analysis.report."""
    rows = read_csv(run / "vehicles.csv")
    metrics = json.loads((run / "metrics.json").read_text())
    passed = [r for r in rows if r["cz_entry_s"] != "" and r["cz_exit_s"] != ""]
    done = [r for r in rows if r["completed"] == "1"]

    def mean(rs, col):
        vals = [float(r[col]) for r in rs if r[col] != ""]
        return statistics.fmean(vals) if vals else math.nan

    counts = [c for a in metrics["by_approach"].values() for c in a["passed_per_green"]]
    used = [c for c in counts if c > 0]
    return {
        "cz_travel_time_s": mean(passed, "cz_travel_time_s"),
        "idle_time_s": mean(passed, "idle_time_s"),
        "mean_headway_cz_m": mean(passed, "mean_headway_cz_m"),
        "fuel_akcelik_cz_ml": mean(passed, "fuel_akcelik_cz_ml"),
        "fuel_sumo_mg": mean(done, "fuel_sumo_mg"),
        "passed_per_green_max_veh": float(max(counts)),
        "passed_per_green_mean_veh": statistics.fmean(used) if used else math.nan,
        "vehicles_n": float(len(rows)),
        "cz_passed_n": float(len(passed)),
        "completed_n": float(len(done)),
        "collisions_n": float(metrics["safety"]["collisions"]),
    }


@pytest.fixture(scope="module")
def report(batch, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rep") / "report"
    res = report_cli(str(batch), "--out", str(out), "--cycle", "1", "--approach", "N2C")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == str(out / "report.md")
    return out


def test_report_files(report):
    for name in ("report.md", "report.html", "summary.csv", "summary_by_kind.csv", "runs.csv", "green_phases.csv",
                 "positions.csv", *PNGS,
                 "trajectories__platoons.png"):
        path = report / name
        assert path.is_file() and path.stat().st_size > 0, name
        if name.endswith(".png"):
            assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = (report / "report.md").read_text()
    for needle in ("## Methods side by side", "## Vehicles passed per green phase", "## Fuel per vehicle",
                   "## Time-space trajectories", "## Controller statistics", "## CAVs and HDVs",
                   "## Per platoon position", "CZ-passed vehicles", "completed trips only",
                   "(`by_approach.<lane>.passed_per_green`)", "approach `N2C_0`, cycle 1",
                   "![time-space trajectories, platoons](trajectories__platoons.png)"):
        assert needle in text, needle
    assert not list(report.parent.glob(".*partial*"))


def test_summary_equals_independent_means(batch, report):
    rows = read_csv(report / "summary.csv")
    assert len(rows) == 1
    row = rows[0]
    assert (row["demand"], row["method"], row["n_seeds"], row["seeds"]) == ("platoons", "none", "2", "1 2")
    per_run = [independent_values(batch / f"platoons__none__seed{s}") for s in SEEDS]
    for name in per_run[0]:
        vals = [v[name] for v in per_run if not math.isnan(v[name])]
        if not vals:  # e.g. SUMO fuel: no trip completes in 120 s
            assert row[f"{name}_mean"] == "" and row[f"{name}_seeds"] == "0", name
            continue
        assert close(fnum(row[f"{name}_mean"]), statistics.fmean(vals)), name
        assert close(fnum(row[f"{name}_std"]), statistics.stdev(vals) if len(vals) > 1 else math.nan), name
        assert close(fnum(row[f"{name}_min"]), min(vals)), name
        assert close(fnum(row[f"{name}_max"]), max(vals)), name
        assert int(row[f"{name}_seeds"]) == len(vals), name
    assert per_run[0]["cz_passed_n"] > 0  # the comparison above is not vacuous
    for kind_row in read_csv(report / "summary_by_kind.csv"):
        per_seed = []
        for s in SEEDS:
            rows_s = read_csv(batch / f"platoons__none__seed{s}" / "vehicles.csv")
            vals = [float(r["cz_travel_time_s"]) for r in rows_s
                    if r["kind"] == kind_row["kind"] and r["cz_entry_s"] != "" and r["cz_exit_s"] != ""]
            per_seed.append(statistics.fmean(vals))
        assert close(fnum(kind_row["cz_travel_time_s_mean"]), statistics.fmean(per_seed)), kind_row["kind"]
    assert sorted(r["kind"] for r in read_csv(report / "summary_by_kind.csv")) == ["CAV", "HDV"]
    runs = {r["seed"]: r for r in read_csv(report / "runs.csv")}
    for s, vals in zip(SEEDS, per_run):
        for name, v in vals.items():
            assert close(fnum(runs[str(s)][name]), v), name


def test_platoon_positions(batch, report):
    rows = {int(r["position"]): r for r in read_csv(report / "positions.csv")}
    assert sorted(rows) == list(range(1, 13))  # 12-vehicle platoons in platoons.rou.xml
    for pos in (1, 7, 12):
        per_seed = []
        for s in SEEDS:
            rows_s = read_csv(batch / f"platoons__none__seed{s}" / "vehicles.csv")
            vals = [float(r["fuel_akcelik_cz_ml"]) for r in rows_s
                    if r["id"].startswith("p") and r["id"].endswith(f"_{pos - 1:02d}")
                    and r["cz_entry_s"] != "" and r["cz_exit_s"] != ""]
            if vals:
                per_seed.append(statistics.fmean(vals))
        assert per_seed
        assert close(fnum(rows[pos]["fuel_akcelik_cz_ml_mean"]), statistics.fmean(per_seed)), pos
        assert int(rows[pos]["n_seeds"]) == len(per_seed)


def test_green_phases_match_metrics(batch, report):
    got: dict[tuple[str, str], list[int]] = {}
    starts: dict[tuple[str, str], list[float]] = {}
    for r in read_csv(report / "green_phases.csv"):
        assert r["source"] == "metrics.json" and r["green_start_source"] == "metrics.json"
        got.setdefault((r["seed"], r["approach"]), []).append(int(r["passed_veh"]))
        starts.setdefault((r["seed"], r["approach"]), []).append(float(r["green_start_s"]))
    for s in SEEDS:
        metrics = json.loads((batch / f"platoons__none__seed{s}" / "metrics.json").read_text())
        for lane, entry in metrics["by_approach"].items():
            assert got[(str(s), lane)] == entry["passed_per_green"]
            assert starts[(str(s), lane)] == pytest.approx(entry["green_starts_s"], abs=1e-6)


def _copy_runs(batch: Path, dest: Path, method: str | None = None, strip_green: bool = False,
               strip_starts: bool = False, fcd: bool = True) -> Path:
    dest.mkdir(parents=True, exist_ok=True)
    for s in SEEDS:
        src = batch / f"platoons__none__seed{s}"
        name = src.name if method is None else f"platoons__{method}__seed{s}"
        shutil.copytree(src, dest / name, ignore=None if fcd else shutil.ignore_patterns("fcd.xml"))
        mpath = dest / name / "metrics.json"
        m = json.loads(mpath.read_text())
        if method is not None:
            m["method"], m["run"] = method, name
        for entry in m["by_approach"].values():
            if strip_green:
                del entry["passed_per_green"]
            if strip_starts:
                entry.pop("green_starts_s", None)
        mpath.write_text(json.dumps(m))
    return dest


def test_derived_green_counts_and_methods_side_by_side(batch, report, tmp_path):
    """Copies as other 'methods' without green counts in metrics.json ('1+n': starts still there;
    '1+n+1': no starts either, so the network's static program) and without fcd: the counts derived from
    vehicles.csv equal the recorder's; all methods appear side by side."""
    a = _copy_runs(batch, tmp_path / "a", method="1+n+1", strip_green=True, strip_starts=True, fcd=False)
    b = _copy_runs(batch, tmp_path / "b", method="1+n", strip_green=True, fcd=False)
    out = tmp_path / "rep"
    write_report([batch, a, b], out, ReportOptions(trajectories=False))
    rows = read_csv(out / "summary.csv")
    assert [r["method"] for r in rows] == ["none", "1+n", "1+n+1"]
    for col in rows[0]:
        if col != "method":
            assert rows[0][col] == rows[1][col] == rows[2][col], col
    green = read_csv(out / "green_phases.csv")
    by_method: dict[str, list[tuple]] = {}
    for r in green:
        by_method.setdefault(r["method"], []).append((r["seed"], r["approach"], r["green_index"], r["cycle"],
                                                      r["passed_veh"], r["green_start_s"]))
        assert r["source"] == ("metrics.json" if r["method"] == "none" else "vehicles.csv")
        assert r["green_start_source"] == ("net" if r["method"] == "1+n+1" else "metrics.json")
    assert by_method["none"] == by_method["1+n"] == by_method["1+n+1"]
    assert len(by_method["none"]) == 8 * len(SEEDS)  # 4 approaches x 2 greens in 120 s
    text = (out / "report.md").read_text()
    assert "| value | none (n=2) | 1+n (n=2) | 1+n+1 (n=2) |" in text
    assert "derived from `vehicles.csv` `cz_exit_s`" in text
    assert "Change of the mean relative to `none`" in text


def test_no_fcd_skips_trajectories_with_note(batch, tmp_path):
    runs = _copy_runs(batch, tmp_path / "runs", fcd=False)
    out = tmp_path / "rep"
    write_report([runs], out, ReportOptions(html=False))
    text = (out / "report.md").read_text()
    assert "Skipped: no run folder holds `fcd.xml`" in text
    assert "no fcd.xml for any seed" in text
    assert not list(out.glob("trajectories__*.png"))
    assert not (out / "report.html").exists()


def test_deterministic(batch, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    opts = ReportOptions(window=(30.0, 90.0))
    write_report([batch / "platoons__none__seed2", batch / "platoons__none__seed1"], a, opts)
    write_report([batch], b, opts)
    for name in ("report.md", "report.html", "summary.csv", "runs.csv", "green_phases.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert sorted(p.name for p in a.iterdir()) == sorted(p.name for p in b.iterdir())


# --- bad input and output ----------------------------------------------------------------------

def _one_line_error(res: subprocess.CompletedProcess, *needles: str) -> str:
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    assert res.stdout == ""
    return lines[0]


def test_missing_and_empty_folders(tmp_path):
    _one_line_error(report_cli(str(tmp_path / "nope"), "--out", str(tmp_path / "r")), "nope: no such folder")
    (tmp_path / "empty").mkdir()
    _one_line_error(report_cli(str(tmp_path / "empty"), "--out", str(tmp_path / "r")), "empty: no run folders")
    assert not (tmp_path / "r").exists()


def test_malformed_metrics_and_vehicles(batch, tmp_path):
    runs = _copy_runs(batch, tmp_path / "runs", fcd=False)
    bad = runs / "platoons__none__seed2" / "metrics.json"
    bad.write_text("{\"run\": ")
    _one_line_error(report_cli(str(runs), "--out", str(tmp_path / "r")), str(bad), "malformed metrics.json")
    bad.write_text("[1, 2]")
    _one_line_error(report_cli(str(runs), "--out", str(tmp_path / "r")), str(bad), "malformed metrics.json")
    m = json.loads((batch / "platoons__none__seed2" / "metrics.json").read_text())
    m["by_approach"]["N2C_0"]["passed_per_green"] = "x"
    bad.write_text(json.dumps(m))
    _one_line_error(report_cli(str(runs), "--out", str(tmp_path / "r")), str(bad),
                    "'by_approach.N2C_0.passed_per_green' is not a list of numbers")
    shutil.copy(batch / "platoons__none__seed2" / "metrics.json", bad)
    veh = runs / "platoons__none__seed1" / "vehicles.csv"
    rows = veh.read_text().splitlines()
    veh.write_text("\n".join([rows[0].replace("idle_time_s", "idle")] + rows[1:]) + "\n")
    _one_line_error(report_cli(str(runs), "--out", str(tmp_path / "r")), str(veh), "'idle_time_s'")
    assert not (tmp_path / "r").exists()
    assert not list(tmp_path.glob(".*partial*"))


def test_refuses_existing_report_unless_overwrite(batch, tmp_path):
    runs = _copy_runs(batch, tmp_path / "runs", fcd=False)
    out = tmp_path / "rep"
    write_report([runs], out, ReportOptions(html=False))
    before = (out / "summary.csv").read_bytes()
    with pytest.raises(ReportError, match="already holds a report"):
        write_report([runs], out, ReportOptions())
    _one_line_error(report_cli(str(runs), "--out", str(out), "--no-trajectories"), "already holds a report",
                    "--overwrite")
    assert (out / "summary.csv").read_bytes() == before and not (out / "report.html").exists()
    res = report_cli(str(runs), "--out", str(out), "--overwrite", "--no-trajectories")
    assert res.returncode == 0, res.stderr
    assert (out / "report.html").is_file() and (out / "summary.csv").read_bytes() == before
    # a folder with other files is never replaced, not even with --overwrite
    _one_line_error(report_cli(str(runs), "--out", str(runs), "--overwrite"), "not a report folder")
    (out / "notes.txt").write_text("mine")
    _one_line_error(report_cli(str(runs), "--out", str(out), "--overwrite"), "'notes.txt'")
    assert (out / "notes.txt").read_text() == "mine" and (out / "report.md").is_file()
    assert sorted(p.name for p in runs.iterdir()) == ["platoons__none__seed1", "platoons__none__seed2"]


def test_bad_options(batch, tmp_path):
    _one_line_error(report_cli(str(batch), "--out", str(tmp_path / "r"), "--window", "90", "30"), "--window")
    _one_line_error(report_cli(str(batch), "--out", str(tmp_path / "r"), "--approach", "X2C"), "--approach",
                    "N2C_0")
    assert not (tmp_path / "r").exists()
    assert not list(tmp_path.glob(".*partial*"))


# --- the audit's defects through the CLI, on synthetic run folders (no SUMO run) ---------------------------

def test_cli_truncated_vehicles_and_count_mismatch(tmp_path):
    from test_report_units import synthetic_run
    run = synthetic_run(tmp_path / "b", n=4)
    veh = run / "vehicles.csv"
    good = veh.read_text()
    veh.write_text(good[:-12])
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(tmp_path / "r")), f"{veh}: line 5:", "cells")
    veh.write_text("".join(good.splitlines(keepends=True)[:-1]))
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(tmp_path / "r")), str(veh),
                    str(run / "metrics.json"), "field 'vehicles' says 4")
    assert not (tmp_path / "r").exists() and not list(tmp_path.glob(".*partial*"))


def test_cli_wrong_type_metrics(tmp_path):
    from test_report_units import synthetic_run
    run = synthetic_run(tmp_path / "b", sim_end_s="abc")
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(tmp_path / "r")), str(run / "metrics.json"),
                    "field 'sim_end_s'")
    m = json.loads((run / "metrics.json").read_text())
    m["sim_end_s"], m["safety"]["collisions"] = 30.0, "many"
    (run / "metrics.json").write_text(json.dumps(m))
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(tmp_path / "r")), str(run / "metrics.json"),
                    "field 'safety.collisions'")
    assert not (tmp_path / "r").exists()


def test_cli_nonsense_cycle_and_seed(tmp_path):
    from test_report_units import synthetic_run
    for s in (1, 3):
        synthetic_run(tmp_path / "b", seed=s, end=30.0)
    out = tmp_path / "r"
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(out), "--cycle", "99"), "--cycle 99",
                    "1 signal cycle(s)")
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(out), "--seed", "7"), "--seed",
                    "seeds present: 1, 3")
    assert not out.exists() and not list(tmp_path.glob(".*partial*"))
    res = report_cli(str(tmp_path / "b"), "--out", str(out), "--cycle", "0", "--seed", "3")
    assert res.returncode == 0, res.stderr
    assert "none: seed 3 (4 vehicles)" in (out / "report.md").read_text()


def test_cli_overwrite_keeps_user_png(tmp_path):
    from test_report_units import synthetic_run
    synthetic_run(tmp_path / "b")
    out = tmp_path / "r"
    assert report_cli(str(tmp_path / "b"), "--out", str(out)).returncode == 0
    before = sorted(p.name for p in out.iterdir())
    (out / "my_figure.png").write_bytes(b"\x89PNG mine")
    _one_line_error(report_cli(str(tmp_path / "b"), "--out", str(out), "--overwrite"), "'my_figure.png'")
    assert (out / "my_figure.png").read_bytes() == b"\x89PNG mine"
    assert sorted(p.name for p in out.iterdir()) == sorted(before + ["my_figure.png"])
    (out / "my_figure.png").unlink()
    res = report_cli(str(tmp_path / "b"), "--out", str(out), "--overwrite")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in out.iterdir()) == before


def test_moved_run_folders_still_report(tmp_path):
    """Run folders record their files relative to themselves, and inputs below RunSpec.tree_root
    relative to the run folder: a tree moved elsewhere (shutil.move) still finds its scenario, so the
    report reads the green starts of the moved network."""
    from controller.analysis.report_values import signal_program
    from controller.runs.config import RunConfig
    from controller.runs.run_folder import load_run
    from controller.runs.runner import RunSpec, run_one

    tree = tmp_path / "tree"
    shutil.copytree(ROOT / "sumo_scenarios" / "intersection", tree / "scenario")
    config = RunConfig(scenario=str(tree / "scenario" / "intersection.sumocfg"),
                       demand=str(tree / "scenario" / DEMAND.rsplit("/", 1)[1]), end_s=120.0)
    folder = run_one(RunSpec(config, str(tree / "runs"), quiet=True, tree_root=str(tree)))
    m = json.loads((folder / "metrics.json").read_text())
    assert m["scenario"] == "../../scenario/intersection.sumocfg"
    assert m["demand"] == "../../scenario/platoons.rou.xml"
    assert json.loads((folder / "config.json").read_text())["scenario"] == m["scenario"] == m["config"]["scenario"]
    cmd = m["sumo_command"]
    assert cmd[cmd.index("--statistic-output") + 1] == "statistics.xml"
    assert cmd[cmd.index("-c") + 1] == m["scenario"]
    assert (folder / "command.txt").read_text().splitlines()[1] == " ".join(cmd)
    assert str(tmp_path) not in (folder / "command.txt").read_text() + json.dumps(cmd)

    moved = tmp_path / "elsewhere" / "tree"
    moved.parent.mkdir()
    shutil.move(str(tree), str(moved))
    run = load_run(moved / "runs" / folder.name)
    assert run.resolve(m["scenario"]) == moved / "scenario" / "intersection.sumocfg"
    for i, arg in enumerate(cmd):
        if cmd[i - 1] in ("-c", "--route-files", "--additional-files", "--statistic-output", "--tripinfo-output",
                          "--log"):
            assert run.resolve(arg).is_file(), arg
    prog, note = signal_program(run)
    assert prog is not None, note

    # without green counts and starts in metrics.json the report takes them from the moved network
    mpath = moved / "runs" / folder.name / "metrics.json"
    stripped = json.loads(mpath.read_text())
    for entry in stripped["by_approach"].values():
        del entry["passed_per_green"], entry["green_starts_s"]
    mpath.write_text(json.dumps(stripped))
    out = tmp_path / "rep"
    write_report([moved / "runs"], out, ReportOptions(trajectories=False))
    rows = read_csv(out / "green_phases.csv")
    assert rows and all(r["green_start_source"] == "net" for r in rows)
    got: dict[str, list[int]] = {}
    starts: dict[str, list[float]] = {}
    for r in rows:
        got.setdefault(r["approach"], []).append(int(r["passed_veh"]))
        starts.setdefault(r["approach"], []).append(float(r["green_start_s"]))
    for lane, entry in m["by_approach"].items():
        assert got[lane] == entry["passed_per_green"], lane
        assert starts[lane] == pytest.approx(entry["green_starts_s"], abs=1e-6), lane
