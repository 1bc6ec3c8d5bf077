"""End to end: ``scripts/reproduce_paper.py --quick`` with real SUMO (libsumo) and CasADi.

The JSON's Table 2 means are recomputed here from the run folders' vehicles.csv, independently of
controller.analysis.paper.
"""

from __future__ import annotations

import csv
import glob
import json
import math
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from controller.runs.paths import resolve_recorded

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"
METHODS = ("none", "1+n", "1+n+1")
PLATOON = re.compile(r"^p\d+_N_\d+$")

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def _mean(values):
    vals = [v for v in values if math.isfinite(v)]
    return sum(vals) / len(vals)


def _run_means(csv_path: Path) -> dict[str, float]:
    cols = {"travel_time_s": "cz_travel_time_s", "headway_m": "mean_headway_cz_m", "idling_s": "idle_time_s"}
    values: dict[str, list[float]] = {k: [] for k in cols}
    with open(csv_path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if not PLATOON.match(row["id"]):
                continue
            for key, col in cols.items():
                if row[col] != "":
                    values[key].append(float(row[col]))
    return {k: _mean(v) for k, v in values.items()}


@pytest.fixture(scope="module")
def quick_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "out"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(out), "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, wall, proc


def test_outputs_and_schema(quick_out):
    out, wall, proc = quick_out
    md = (out / "paper_comparison.md").read_text(encoding="utf-8")
    data = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    assert "Table 2" in md and "Table 3" in md and "Fig. 6" in md and "differ" in md
    assert "29.07" in md and "0.084" in md            # the paper's figures are quoted beside ours
    assert set(data["table2"]) == set(METHODS)
    for m in METHODS:
        for key in ("travel_time_s", "headway_m", "idling_s"):
            v = data["table2"][m][key]
            assert isinstance(v, (int, float)) and math.isfinite(v), (m, key, v)
    assert data["table2"]["none"]["travel_time_s"] > 0
    assert set(data["table3"]) == {"1+n", "1+n+1"}
    for m in ("1+n", "1+n+1"):
        v = data["table3"][m]["fuel_l_mean"]
        assert isinstance(v, (int, float)) and 0 < v < 1, (m, v)
    assert set(data["fig6"]) == set(METHODS)
    for m in METHODS:
        pts = data["fig6"][m]
        assert isinstance(pts, list) and len(pts) >= 2
        for g, n in pts:
            assert g > 0 and n >= 0
    assert isinstance(data["seeds"], list) and len(data["seeds"]) >= 1
    assert not data["failed_runs"]
    for fig in ("fig5_trajectories.png", "fig6_green.png", "fig7_vehicle6.png"):
        assert (out / "figures" / fig).stat().st_size > 1000
    # no temporary siblings left behind
    assert not list(out.parent.glob(f".{out.name}.partial-*"))
    assert wall < 600, f"--quick took {wall:.0f} s"


def test_table2_means_match_vehicles_csv(quick_out):
    out, _wall, _proc = quick_out
    data = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    for m in METHODS:
        files = sorted(glob.glob(str(out / "runs" / "table2" / f"*__{m}__seed*" / "vehicles.csv")))
        assert len(files) == len(data["seeds"]), (m, files)
        per_run = [_run_means(Path(f)) for f in files]
        for key in ("travel_time_s", "headway_m", "idling_s"):
            expected = sum(r[key] for r in per_run) / len(per_run)
            assert data["table2"][m][key] == pytest.approx(expected, rel=1e-5, abs=1e-6), (m, key)


def test_run_folders_point_at_the_final_folder(quick_out, tmp_path):
    out, _wall, _proc = quick_out
    metrics = glob.glob(str(out / "runs" / "*" / "*" / "metrics.json"))
    assert metrics
    for f in metrics:
        text = Path(f).read_text(encoding="utf-8")
        assert f".{out.name}.partial-" not in text
        assert str(out) in text                    # the command line (--out)
        m = json.loads(text)
        run = Path(f).parent
        # the demand built in the output folder is recorded relative to the run folder, and resolves into it
        assert not Path(m["demand"]).is_absolute(), m["demand"]
        assert resolve_recorded(run, m["demand"]).is_file()
        assert resolve_recorded(run, m["demand"]).is_relative_to(out)
        assert resolve_recorded(run, m["scenario"]).is_file()
        for name in ("config.json", "command.txt"):
            assert f".{out.name}.partial-" not in (run / name).read_text(encoding="utf-8")
    # a copy moved elsewhere names its own inputs (the scenario variants of Fig. 6 too)
    moved = tmp_path / "moved"
    shutil.move(str(shutil.copytree(out, tmp_path / "copy")), str(moved))
    variants = 0
    for f in glob.glob(str(moved / "runs" / "*" / "*" / "metrics.json")):
        m = json.loads(Path(f).read_text(encoding="utf-8"))
        for key in ("demand", "scenario"):
            path = resolve_recorded(Path(f).parent, m[key])
            assert path.is_file() and (path.is_relative_to(moved) or Path(m[key]).is_absolute()), m[key]
        variants += resolve_recorded(Path(f).parent, m["scenario"]).is_relative_to(moved / "scenarios")
    assert variants > 0


def test_existing_output_is_refused(quick_out):
    out, _wall, _proc = quick_out
    before = (out / "paper_comparison.json").read_bytes()
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(out), "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "already holds results" in proc.stderr
    assert (out / "paper_comparison.json").read_bytes() == before


def test_reanalyse_gives_the_same_tables(quick_out):
    out, _wall, _proc = quick_out
    before = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    proc = subprocess.run([sys.executable, str(SCRIPT), "--reanalyse", str(out)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    after = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    for key in ("table2", "table3", "fig6", "seeds"):
        assert after[key] == before[key]
