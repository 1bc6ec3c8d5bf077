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
#: the ablation rows and the folder their runs are in (runs/<group>/<folder>/)
ABLATIONS = {"1+n (plant p)": ("1+n", "1+n_plant_p", {"predict_with_plant_p": True}),
             "1+n+1 (lead timing)": ("1+n+1", "1+n+1_lead_timing", {"platoon_timing": "lead"}),
             "1+n+1 (w_gap 0)": ("1+n+1", "1+n+1_w_gap_0", {}),
             "1+n+1 (tool defaults)": ("1+n+1", "1+n+1_tool_defaults", {"oz_advice": True})}
ROWS = METHODS + tuple(ABLATIONS)
PLATOON = re.compile(r"^p\d+_N_\d+$")

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


def _mean(values):
    vals = [v for v in values if math.isfinite(v)]
    return sum(vals) / len(vals)


def _run_means(csv_path: Path) -> dict[str, float]:
    cols = {"travel_time_s": "cz_travel_time_s", "headway_m": "mean_headway_cz_m", "idling_s": "idle_time_s",
            "fuel_span_ml": "fuel_akcelik_span_ml", "fuel_cz_ml": "fuel_akcelik_cz_ml",
            "fuel_approach_ml": "fuel_akcelik_approach_ml"}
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
    assert set(data["table2"]) == set(ROWS)
    for m in ROWS:
        for key in ("travel_time_s", "headway_m", "idling_s"):
            v = data["table2"][m][key]
            assert isinstance(v, (int, float)) and math.isfinite(v), (m, key, v)
    assert data["table2"]["none"]["travel_time_s"] > 0
    assert set(data["table3"]) == set(ROWS) - {"none"}
    for m in set(ROWS) - {"none"}:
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
    assert "phase sweep" in md and "paper's case" in md and "blov_uncommanded_cavs" in md
    for fig in ("fig5_trajectories.png", "fig6_green.png", "fig7_vehicle6.png", "phase_sweep.png"):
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


def _rows_folders(out: Path, group: str, row: str) -> list[Path]:
    if row in ABLATIONS:
        method, folder, _opts = ABLATIONS[row]
        pattern = out / "runs" / group / folder / f"*__{method}__seed*"
    else:
        pattern = out / "runs" / group / f"*__{row}__seed*"
    return [Path(f) for f in sorted(glob.glob(str(pattern)))]


def test_ablation_and_fair_runs_are_what_they_say(quick_out):
    """Each row's runs carry its method and options; every run drives the uncommanded CAVs with BLOV,
    and the JSON says so from the runs."""
    out, _wall, _proc = quick_out
    data = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    n_runs = 0
    for group in ("table2", "sweep"):
        for row in ROWS:
            folders = _rows_folders(out, group, row)
            assert len(folders) == len(data["seeds"]) * (1 if group == "table2" else
                                                         len(data["phase_sweep"]["phases_s"]) - 1), (group, row)
            for f in folders:
                cfg = json.loads((f / "metrics.json").read_text(encoding="utf-8"))["config"]
                assert cfg["blov_uncommanded_cavs"] is True
                want_method, opts = (ABLATIONS[row][0], ABLATIONS[row][2]) if row in ABLATIONS else (row, {})
                assert cfg["method"] == want_method
                for k, v in opts.items():
                    assert cfg["method_options"][k] == v, (row, k)
                if row in ("1+n", "1+n+1"):
                    assert cfg["method_options"].get("predict_with_plant_p", False) is False
                    assert cfg["method_options"].get("platoon_timing", "whole") == "whole"
                if row != "none" and row not in ("1+n+1 (tool defaults)",):
                    assert cfg["method_options"]["oz_advice"] is False, row    # the paper's controller
                # the paper's Table 1 omega_3 in every row but the ones without the term
                assert cfg["params"]["w_gap"] == (0.0 if row in ("1+n+1 (w_gap 0)", "1+n+1 (tool defaults)")
                                                  else 1e2), row
                n_runs += 1
    assert data["fair"]["all_on"] is True and data["fair"]["field"] == "blov_uncommanded_cavs"
    assert data["fair"]["on_in_runs"] == data["fair"]["runs"] >= n_runs


def test_phase_sweep_numbers_come_from_the_runs(quick_out):
    """The sweep's per-phase means are recomputed from each run's vehicles.csv (the paper's phase from
    the Table 2 runs), and the mean over phases from those."""
    out, _wall, _proc = quick_out
    data = json.loads((out / "paper_comparison.json").read_text(encoding="utf-8"))
    sw = data["phase_sweep"]
    paper = data["paper_phase_s"]
    assert paper in sw["phases_s"] and len(sw["phases_s"]) >= 2
    assert sw["phases_in_mean"] == sw["phases_s"]
    assert set(sw["by_phase"]) == set(ROWS) == set(sw["mean_over_phases"])
    for row in ROWS:
        means = {"travel_time_s": [], "fuel_span_l": [], "fuel_approach_l": []}
        for i, phase in enumerate(sw["phases_s"]):
            entry = sw["by_phase"][row][i]
            assert entry["phase_s"] == phase
            group = "table2" if phase == paper else "sweep"
            folders = [f for f in _rows_folders(out, group, row) if f"_ph{phase:g}_" in f.name]
            assert len(folders) == len(data["seeds"]) == entry["seeds"], (row, phase)
            per_run = [_run_means(f / "vehicles.csv") for f in folders]
            tt = sum(r["travel_time_s"] for r in per_run) / len(per_run)
            span = sum(r["fuel_span_ml"] for r in per_run) / len(per_run) / 1000.0
            assert entry["travel_time_s"]["mean"] == pytest.approx(tt, rel=1e-5), (row, phase)
            assert entry["travel_time_s"]["min"] <= entry["travel_time_s"]["mean"] <= entry["travel_time_s"]["max"]
            assert entry["fuel_span_l"]["mean"] == pytest.approx(span, rel=1e-5), (row, phase)
            # the span reaches past the stop line: more fuel than the CZ alone
            assert entry["fuel_span_l"]["mean"] > entry["fuel_l"]["mean"] > 0
            # the approach figure adds the OZ steps (the platoon departs inside the OZ)
            appr = sum(r["fuel_approach_ml"] for r in per_run) / len(per_run) / 1000.0
            assert entry["fuel_approach_l"]["mean"] == pytest.approx(appr, rel=1e-5), (row, phase)
            assert entry["fuel_approach_l"]["mean"] > entry["fuel_span_l"]["mean"]
            means["fuel_approach_l"].append(appr)
            assert entry["stops"]["mean"] is not None and entry["stops"]["mean"] >= 0
            means["travel_time_s"].append(tt)
            means["fuel_span_l"].append(span)
        for k, vals in means.items():
            assert sw["mean_over_phases"][row][k] == pytest.approx(sum(vals) / len(vals), rel=1e-5), (row, k)
    # Table 2 is the sweep's paper phase
    i = sw["phases_s"].index(paper)
    for row in ROWS:
        assert data["table2"][row]["travel_time_s"] == pytest.approx(sw["by_phase"][row][i]["travel_time_s"]["mean"])
    # the signal at the CZ entry, from the network's program (NS green 0-30 s of the 70 s cycle)
    for phase, sig in zip(sw["phases_s"], sw["signal_at_cz_entry"]):
        if phase < 30:
            assert sig["colour"] == "G" and sig["green_left_s"] == pytest.approx(30 - phase)
        elif phase >= 35:
            assert sig["colour"] == "r" and sig["s_to_green"] == pytest.approx(70 - phase)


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
    for key in ("table2", "table3", "fig6", "seeds", "phase_sweep", "table2_same_quantities", "fair"):
        assert after[key] == before[key]
