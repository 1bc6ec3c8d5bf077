"""scripts/stress.py: the quick sweep runs in real SUMO, stays in its budget, writes its table, and
meets the safety target; an occupied output folder is refused; a tiny budget skips runs and says so."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest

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
