"""scripts/stress.py: the quick sweep runs in real SUMO, stays in its budget, writes its table, and
meets the safety target; an occupied output folder is refused; a tiny budget skips runs and says so;
--overwrite refuses foreign entries, and a failed or interrupted sweep leaves the previous outputs as they
were (only a completed sweep replaces them)."""

from __future__ import annotations

import csv
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controller.runs.paths import resolve_recorded

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "stress.py"

pytestmark = pytest.mark.sumo


def _stress(*args: str, timeout: float = 400) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def test_refuses_occupied_output_and_bad_options(tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    proc = _stress("--quick", "--out", str(out))
    assert proc.returncode == 2 and "not empty" in proc.stderr and "--overwrite" in proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    proc = _stress("--quick", "--out", str(tmp_path / "t"), "--methods", "magic")
    assert proc.returncode == 2 and "unknown method 'magic'" in proc.stderr


def test_tiny_budget_skips_and_says_so(tmp_path):
    out = tmp_path / "s"
    proc = _stress("--quick", "--out", str(out), "--max-minutes", "0.001", timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Time budget reached: 8 of 8 runs skipped" in proc.stdout
    rows = list(csv.DictReader(open(out / "stress.csv")))
    assert len(rows) == 8 and {r["status"] for r in rows} == {"skipped"}


def test_quick_sweep_is_safe_and_tabulated(tmp_path):
    out = tmp_path / "s"
    proc = _stress("--quick", "--out", str(out), "--jobs", "2")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = list(csv.DictReader(open(out / "stress.csv")))
    assert len(rows) == 8
    assert {r["method"] for r in rows} == {"none", "1+n", "1+n+1", "glosa"}
    assert {r["step_s"] for r in rows} == {"0.1", "0.5"} and {r["veh_per_h_lane"] for r in rows} == {"1800", "900"}
    for r in rows:
        assert r["status"] == "ok", r
        assert r["collisions"] == "0" and r["teleports"] == "0" and r["emergency_braking"] == "0", r
        assert r["verdict"] == "ok"
        if r["method"] in ("1+n", "1+n+1"):
            assert int(r["plans"]) > 0 and r["fallbacks"] != "" and r["solver_failures"] != ""
    md = (out / "stress.md").read_text()
    assert "| run | method |" in md and "Totals: runs 8, completed 8, failed 0, skipped 0, collisions 0" in md
    assert md.strip() in proc.stdout.strip()
    assert len(list((out / "runs").iterdir())) == 8


# --- --overwrite: only a previous sweep's outputs are replaced, atomically, at the end -------------------

def _tree(folder: Path) -> dict[str, bytes | None]:
    """Every entry under ``folder`` (dirs as None, files with their bytes)."""
    return {str(p.relative_to(folder)): (None if p.is_dir() else p.read_bytes()) for p in folder.rglob("*")}


def _hidden_siblings(out: Path) -> list[str]:
    return sorted(p.name for p in out.parent.iterdir() if p.name.startswith(f".{out.name}."))


@pytest.mark.parametrize("foreign, named", [("thesis/notes.txt", "thesis"), ("runs/notes.txt", "runs/notes.txt"),
                                            ("demands/mine.txt", "demands/mine.txt")])
def test_overwrite_refuses_foreign_entry_and_touches_nothing(tmp_path, foreign, named):
    out = tmp_path / "mywork"
    (out / "demands").mkdir(parents=True)
    (out / "stress.csv").write_text("run\n")
    (out / "demands" / "a.rou.xml").write_text("<routes/>\n")
    (out / foreign).parent.mkdir(parents=True, exist_ok=True)
    (out / foreign).write_text("x\n")
    before = _tree(out)
    proc = _stress("--quick", "--out", str(out), "--overwrite", "--methods", "none", "--max-minutes", "0.001",
                   timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and repr(named) in lines[0], lines
    assert "not a stress output" in lines[0]
    assert _tree(out) == before and _hidden_siblings(out) == []


def test_overwrite_refuses_folder_without_a_sweep_table(tmp_path):
    out = tmp_path / "mine"
    (out / "demands").mkdir(parents=True)
    (out / "demands" / "own.rou.xml").write_text("<routes/>\n")   # looks like ours, but no stress.csv/md
    before = _tree(out)
    proc = _stress("--quick", "--out", str(out), "--overwrite", "--max-minutes", "0.001", timeout=120)
    assert proc.returncode == 2 and "not a stress output folder" in proc.stderr and str(out) in proc.stderr
    assert _tree(out) == before and _hidden_siblings(out) == []


def test_failed_or_interrupted_overwrite_keeps_previous_sweep_success_replaces_it(tmp_path):
    import json
    import signal
    import time
    out = tmp_path / "s"
    proc = _stress("--quick", "--out", str(out), "--methods", "none", "--flow-s", "20", "--max-minutes", "1",
                   timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    before = _tree(out)
    assert "stress.csv" in before and len(list((out / "runs").iterdir())) == 2
    assert "Poisson flows for 20 s" in (out / "stress.md").read_text()

    # a bad value found only while building (after the output checks): exit 2, nothing replaced
    proc = _stress("--quick", "--out", str(out), "--overwrite", "--methods", "none", "--oz-length", "inf",
                   timeout=120)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert _tree(out) == before and _hidden_siblings(out) == []
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and lines[0].endswith(f"previous outputs in {out} kept")

    # Ctrl-C while the new sweep runs: exit 130, one line, nothing replaced, no partial folder left
    # (the child gets Python's SIGINT handler even if this process runs in the background with SIGINT ignored)
    code = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')")
    child = subprocess.Popen([sys.executable, "-c", code, str(SCRIPT), "--quick", "--out", str(out), "--overwrite",
                              "--jobs", "1", "--max-minutes", "1"], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 60
        while not _hidden_siblings(out) and child.poll() is None and time.monotonic() < t_end:
            time.sleep(0.02)
        time.sleep(2.0)                        # into the runs (8 runs with the OCP: far from done)
        assert child.poll() is None, child.communicate()
        child.send_signal(signal.SIGINT)
        stdout, stderr = child.communicate(timeout=90)
    finally:
        if child.poll() is None:
            child.kill()
            child.communicate()
    assert _tree(out) == before and _hidden_siblings(out) == []
    assert child.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1] == f"interrupted; previous outputs in {out} kept", stderr

    # a sweep that completes replaces the previous outputs, and its run records point into --out
    proc = _stress("--quick", "--out", str(out), "--overwrite", "--methods", "none", "--flow-s", "30",
                   "--max-minutes", "1", timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Poisson flows for 30 s" in (out / "stress.md").read_text()
    assert _tree(out) != before and _hidden_siblings(out) == []
    assert sorted(p.name for p in out.iterdir()) == ["demands", "runs", "scenarios", "stress.csv", "stress.md"]
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 2
    for run in runs:
        m = json.loads((run / "metrics.json").read_text())
        # the scenario and demand built in the tree are recorded relative to the run folder
        for key in ("scenario", "demand"):
            assert not Path(m[key]).is_absolute(), m[key]
            path = resolve_recorded(run, m[key])
            assert path.is_file() and path.is_relative_to(out), m[key]
        assert ".partial-" not in (run / "config.json").read_text() + (run / "command.txt").read_text()
    # a moved sweep still names its own inputs
    moved = tmp_path / "moved"
    shutil.move(str(out), str(moved))
    for run in sorted((moved / "runs").iterdir()):
        m = json.loads((run / "metrics.json").read_text())
        for key in ("scenario", "demand"):
            assert resolve_recorded(run, m[key]).is_file() and resolve_recorded(run, m[key]).is_relative_to(moved)
        assert resolve_recorded(run, "statistics.xml").is_file()
