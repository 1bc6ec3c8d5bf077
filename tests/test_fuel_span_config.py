"""The fuel span's distance is a run option (fuel_exit_distance_m): checked, and used by a real run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from controller.errors import ConfigError
from controller.runs.config import RunConfig

ROOT = Path(__file__).resolve().parent.parent
DEMAND = ROOT / "sumo_scenarios" / "intersection" / "platoons.rou.xml"


@pytest.mark.parametrize("bad", [-1.0, float("nan"), "far", True])
def test_bad_distance_is_refused_naming_the_field(bad):
    with pytest.raises(ConfigError, match="fuel_exit_distance_m"):
        RunConfig("intersection", str(DEMAND), fuel_exit_distance_m=bad)


@pytest.mark.sumo
def test_a_run_uses_the_configured_distance(tmp_path):
    cfg = tmp_path / "span.json"
    cfg.write_text(json.dumps({"fuel_exit_distance_m": 60.0}))
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "run_batch.py"), "--scenario", "intersection",
                          "--demand", str(DEMAND), "--method", "none", "--seed", "1", "--end", "120",
                          "--config", str(cfg), "--no-progress", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr
    metrics = json.loads((tmp_path / "out" / "platoons__none__seed1" / "metrics.json").read_text())
    assert metrics["fuel_exit_distance_m"] == 60.0
    assert metrics["config"]["fuel_exit_distance_m"] == 60.0
