"""scripts/benchmark.py --quick from a fresh process: solver and simulation sections (real CasADi, real SUMO)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def test_benchmark_quick_writes_all_sections(tmp_path):
    out = tmp_path / "benchmark.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--out", str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    data = json.loads(out.read_text())
    for row in data["ocp"]:
        for key in ("n", "horizon_s", "solver", "cold_ms_median", "warm_ms_median", "objective", "max_violation"):
            assert key in row
    assert {r["solver"] for r in data["ocp"]} >= {"ipopt"}
    assert all(r["cold_ms_median"] > 0 for r in data["ocp"] if r["cold_ms_median"] is not None)
    assert data["pso"] and all(r["objective"] > 0 for r in data["pso"])
    # growth in the number of time steps N (and the fitted exponents in n and N)
    growth = data["growth"]
    assert [r["n_intervals"] for r in growth["rows"]] == [25, 50]
    assert all(r["cold_ms_median"] > 0 and r["ms_per_iteration"] > 0 for r in growth["rows"])
    for key in ("n", "intervals"):
        assert np.isfinite(growth[key]["exponent_solve"])
        assert np.isfinite(growth[key]["exponent_per_iteration"])
    assert "one iteration ~ N^" in proc.stdout
    sim = data["sim"]
    assert sim["plain_sumo_sim_s_per_wall_s"] > 1.0          # faster than real time on any machine
    assert set(sim["ratio_to_plain"]) == {"snapshot_only", "none", "1+n", "1+n+1", "1+n+1_receding",
                                        "1+n+1_triggered", "1+n+1_latency_1s", "1+n+1_latency_measured"}
    # the reading-only reference (plain SUMO + the snapshot reader) ran the same simulation
    assert sim["runs"]["snapshot_only"]["sim_s"] == sim["runs"]["plain_sumo"]["sim_s"]
    assert all(r > 0 for r in sim["ratio_to_plain"].values())
    assert all(sim["runs"][m]["collisions"] == 0 for m in sim["ratio_to_plain"] if m != "snapshot_only")
    # controlled runs split their wall time: solver calls and solver builds are parts of it
    for m in ("1+n", "1+n+1", "1+n+1_receding", "1+n+1_triggered", "1+n+1_latency_1s",
              "1+n+1_latency_measured"):
        r = sim["runs"][m]
        assert r["solve_s_total"] >= 0 and r["build_s_total"] >= 0
        assert r["solve_s_total"] + r["build_s_total"] < r["wall_s"]
        assert (r["plans"] > 0) == (r["solve_s_total"] > 0)
        assert sum(r["fallback_reasons"].values()) == r["fallbacks"]
        st = r["solve_times"]               # per plan, against real-time deadlines
        assert 0 < st["count"] <= r["plans"]
        assert st["median_ms"] <= st["p95_ms"] <= st["max_ms"]
        assert 0.0 <= st["over_1000ms"] <= st["over_100ms"] <= 1.0
        assert f"{m} per plan: median" in proc.stdout
    assert sim["runs"]["none"]["solve_s_total"] is None
    # plan_latency_s against the instant coordinator: each plan applied its latency later
    lat = sim["plan_latency"]
    assert set(lat) == {"1+n+1_latency_1s", "1+n+1_latency_measured"}
    assert sim["runs"]["1+n+1"]["plan_latency_max_s"] == 0.0
    assert lat["1+n+1_latency_1s"]["plan_latency_median_s"] == pytest.approx(1.0)
    measured = lat["1+n+1_latency_measured"]
    assert 0.0 < measured["plan_latency_median_s"] <= measured["plan_latency_max_s"]
    for row in lat.values():
        assert all(np.isfinite(v) for v in row["change_pct"].values() if v is not None)
        assert row["added_safety_events"]["collisions"] == 0
    assert "plan_latency_s against an instant coordinator" in proc.stdout
    # the targets table reads this invocation's figures
    targets = {(t["target"], t["measure"]): t for t in data["targets"]}
    assert targets[("1+n+1", "wall time x plain SUMO")]["value"] == pytest.approx(sim["ratio_to_plain"]["1+n+1"])
    assert all(t["value"] is not None for t in data["targets"] if not t["target"].startswith("n = 10"))
    assert "issue 19's targets" in proc.stdout
    assert data["batch"]["jobs1_wall_s"] > 0 and data["batch"]["jobs2_wall_s"] > 0
    assert "simulation:" in proc.stdout
    # an existing file is kept
    again = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--out", str(out)],
                           cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "exists" in again.stderr


def test_benchmark_sim_only_runs_the_chosen_methods(tmp_path):
    """--no-ocp skips the solver part; --sim-methods limits the throughput runs (real SUMO)."""
    out = tmp_path / "sim.json"
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "benchmark.py"), "--quick", "--no-ocp",
                           "--sim-methods", "none", "--sim-end", "60", "--out", str(out)],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data["ocp"] == [] and data["pso"] == [] and data["growth"] is None
    sim = data["sim"]
    assert set(sim["ratio_to_plain"]) == {"snapshot_only", "none"}
    assert set(sim["runs"]) == {"plain_sumo", "snapshot_only", "none"}
    assert sim["runs"]["none"]["sim_s"] == 60.0
    assert sim["runs"]["none"]["collisions"] == 0
    # the per-step profile: ms per step by phase, the phases within the run's wall time
    prof = sim["step_profile_ms"]
    assert set(prof) == {"plain_sumo", "snapshot_only", "none"}
    for name, row in prof.items():
        assert row["total"] == pytest.approx(1e3 * sim["runs"][name]["wall_s"] / 600)
        assert all(v >= 0 for k, v in row.items() if k != "other")
        assert sum(v for k, v in row.items() if k != "total") == pytest.approx(row["total"])
    from controller.plugin import STEP_PHASES
    assert set(STEP_PHASES) <= set(prof["none"])
    assert prof["none"]["snapshot"] > 0 and prof["none"]["blov"] > 0 and prof["none"]["recorder"] > 0
    assert prof["snapshot_only"]["snapshot"] > 0
    # the libsumo result calls are timed apart from the reader's Python, in both runs that read
    assert prof["none"]["subscription_results"] > 0 and prof["snapshot_only"]["subscription_results"] > 0
    assert all(sim["cpu_ratio_to_plain"][m] > 0 for m in ("snapshot_only", "none"))
    assert "per-step profile [ms per step]" in proc.stdout
