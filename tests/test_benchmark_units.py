"""Pure helpers of the benchmark (controller.analysis.benchmark, scripts/benchmark.py; no solver, no SUMO)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from controller.analysis import benchmark as benchmark_module

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def benchmark():
    return benchmark_module


def test_growth_exponent_is_the_log_log_slope(benchmark):
    assert benchmark.growth_exponent([2, 4, 8], [1.0, 2.0, 4.0]) == pytest.approx(1.0)
    assert benchmark.growth_exponent([10, 20], [1.0, 4.0]) == pytest.approx(2.0)
    assert benchmark.growth_exponent([25, 50, 100], [3.0, 3.0, 3.0]) == pytest.approx(0.0, abs=1e-12)


def test_growth_exponent_needs_two_sizes_and_skips_missing_times(benchmark):
    assert benchmark.growth_exponent([4], [1.0]) is None
    assert benchmark.growth_exponent([4, 4], [1.0, 2.0]) is None
    assert benchmark.growth_exponent([2, 4, 8], [1.0, None, 4.0]) == pytest.approx(1.0)
    assert benchmark.growth_exponent([2, 4], [1.0, 0.0]) is None


def test_solve_time_summary_counts_missed_deadlines():
    from controller.analysis.simbench import solve_time_summary

    s = solve_time_summary([10.0, 50.0, 100.0, 150.0, 2000.0])
    assert s["count"] == 5 and s["median_ms"] == 100.0 and s["max_ms"] == 2000.0
    assert s["over_100ms"] == pytest.approx(0.4)       # 100 ms itself meets the deadline
    assert s["over_1000ms"] == pytest.approx(0.2)
    assert 150.0 < s["p95_ms"] <= 2000.0
    empty = solve_time_summary([])
    assert empty["count"] == 0 and empty["median_ms"] is None and empty["over_100ms"] is None
    with pytest.raises(ValueError, match="solve_ms"):
        solve_time_summary([1.0, float("nan")])


def _traffic_run(cz=40.0, idle=4.0, fuel=70.0, trip=220.0, g_km=52.0, completed=100, collisions=0,
                 latency=None):
    return {"traffic": {"cz_time_s": cz, "idle_s": idle, "span_fuel_ml": fuel, "trip_s": trip,
                        "fuel_g_per_km": g_km, "completed": completed},
            "safety": {"collisions": collisions, "emergency_braking": 0, "teleports": 0},
            "plan_latency_median_s": latency, "plan_latency_max_s": latency}


def test_latency_comparison_is_relative_to_the_instant_coordinator():
    from controller.analysis.simbench import latency_comparison

    results = {"1+n+1": _traffic_run(latency=0.0),
               "1+n+1_latency_1s": _traffic_run(cz=41.0, idle=3.0, fuel=70.7, completed=98, collisions=1,
                                                latency=1.0)}
    out = latency_comparison(results)
    assert set(out) == {"1+n+1_latency_1s"}            # the measured-latency run was not made
    row = out["1+n+1_latency_1s"]
    assert row["change_pct"]["cz_time_s"] == pytest.approx(2.5)
    assert row["change_pct"]["idle_s"] == pytest.approx(-25.0)
    assert row["change_pct"]["span_fuel_ml"] == pytest.approx(1.0)
    assert row["change_pct"]["trip_s"] == pytest.approx(0.0)
    assert row["completed_change"] == -2
    assert row["added_safety_events"] == {"collisions": 1, "emergency_braking": 0, "teleports": 0}
    assert row["plan_latency_median_s"] == 1.0
    # a zero reference has no relative change; no reference, no comparison
    zero = latency_comparison({"1+n+1": _traffic_run(idle=0.0), "1+n+1_latency_1s": _traffic_run(idle=0.5)})
    assert zero["1+n+1_latency_1s"]["change_pct"]["idle_s"] is None
    assert latency_comparison({"1+n+1_latency_1s": _traffic_run()}) == {}


def test_target_rows_read_the_invocations_figures(benchmark):
    sim = {"ratio_to_plain": {"snapshot_only": 2.0, "none": 1.5, "1+n+1": 8.0},
           "runs": {"1+n+1": {"solve_times": {"p95_ms": 40.0, "max_ms": 900.0}}},
           "plan_latency": {"1+n+1_latency_1s": {
               "change_pct": {"cz_time_s": 0.5, "idle_s": -2.5, "span_fuel_ml": 1.0, "trip_s": 9.0},
               "added_safety_events": {"collisions": 0, "emergency_braking": 0, "teleports": -1}}}}
    ocp = [{"solver": "ipopt", "n": 10, "horizon_s": 25.0, "cold_ms_median": 2500.0},
           {"solver": "fatrop", "n": 10, "horizon_s": 25.0, "cold_ms_median": 100.0}]
    rows = {(r["target"], r["measure"]): r for r in benchmark.target_rows(ocp, sim)}
    by_name = [(r["target"], r["value"], r["met"]) for r in benchmark.target_rows(ocp, sim)]
    assert by_name[:4] == [("snapshot_only", 2.0, False), ("none", 1.5, True), ("1+n+1", 8.0, False),
                           ("1+n+1_receding", None, None)]          # not run: not measured
    assert [v for _, v, _ in by_name[4:7]] == [40.0, 900.0, 2500.0]  # IPOPT's n = 10, not fatrop's
    latency = [r for r in rows.values() if r["target"] == "plan_latency_s"]
    assert latency[0]["value"] == 2.5 and latency[0]["met"] is False   # |idling| change; trip not a target
    assert latency[1]["value"] == 0 and latency[1]["met"] is True       # fewer teleports add nothing
    nothing = benchmark.target_rows([], None)
    assert len(nothing) == len(benchmark.TARGETS) and all(r["met"] is None for r in nothing)


# ------------------------------------------------------------------ options and --out, before any work

SCRIPT = ROOT / "scripts" / "benchmark.py"


@pytest.fixture
def no_work(benchmark, monkeypatch):
    """main() must refuse bad input before it measures anything."""
    def fail(*a, **k):
        raise AssertionError("work started before the input was checked")
    for name in ("_machine", "run_ocp", "run_pso", "run_growth", "run_sim"):
        monkeypatch.setattr(benchmark, name, fail)
    return benchmark


def _cfg(benchmark, *argv):
    args = benchmark._parser().parse_args(list(argv))
    return benchmark._config(args), args


def test_config_keeps_explicit_values_and_defaults(benchmark):
    cfg, _ = _cfg(benchmark, "--repeats", "0", "--pso-budget", "0")
    assert cfg["repeats"] == 0 and cfg["pso_budget_s"] == 0.0          # not 3 and 60 s
    quick, _ = _cfg(benchmark, "--quick")
    assert quick["repeats"] == 1 and quick["pso_budget_s"] == 2.0 and quick["n"] == [2, 4]
    full, args = _cfg(benchmark)
    assert full["repeats"] == 3 and full["pso_budget_s"] == 60.0 and full["intervals"] == [25, 50, 100]
    assert benchmark.check_config(full, args.sim_end) is None
    assert benchmark.check_config(quick) is None


@pytest.mark.parametrize("argv, option", [
    (["--repeats", "0"], "--repeats"), (["--repeats", "-1"], "--repeats"),
    (["--pso-budget", "0"], "--pso-budget"), (["--pso-budget", "nan"], "--pso-budget"),
    (["--horizons", "nan"], "--horizons"), (["--horizons", "15", "inf"], "--horizons"),
    (["--horizons", "0"], "--horizons"), (["--pso-particles", "-5"], "--pso-particles"),
    (["--pso-particles", "1"], "--pso-particles"), (["--time-budget", "nan"], "--time-budget"),
    (["--time-budget", "0"], "--time-budget"), (["--sim-end", "-1"], "--sim-end"),
    (["--sim-end", "nan"], "--sim-end"), (["--n", "2", "-1"], "--n"), (["--intervals", "1"], "--intervals"),
    (["--growth-n", "-1"], "--growth-n"), (["--fatrop-max-n", "-1"], "--fatrop-max-n"),
])
def test_bad_option_is_named_in_one_line_before_any_work(no_work, tmp_path, capsys, argv, option):
    cfg, args = _cfg(no_work, *argv)
    assert no_work.check_config(cfg, args.sim_end).startswith(option + ": ")
    out = tmp_path / "b.json"
    assert no_work.main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"benchmark.py: {option}: ")
    assert list(tmp_path.iterdir()) == []


def test_bad_out_is_refused_before_any_work(no_work, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bdir").mkdir()
    (tmp_path / "afile").write_text("x")
    (tmp_path / "old.json").write_text("keep")
    for argv, text in ((["--out", "nodir/b.json"], "does not exist"),
                       (["--out", "bdir", "--overwrite"], "is a folder"),
                       (["--out", "bdir"], "is a folder"),
                       (["--out", "afile/b.json"], "is not a folder"),
                       (["--out", "old.json"], "exists (use --overwrite")):
        assert no_work.main(["--no-ocp", "--no-sim", *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("benchmark.py: --out: ") and text in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "bdir", "old.json"]
    assert list((tmp_path / "bdir").iterdir()) == [] and (tmp_path / "old.json").read_text() == "keep"


def test_write_result_failure_leaves_no_temp_file(benchmark, tmp_path):
    target = tmp_path / "bdir"
    target.mkdir()                                   # e.g. became a folder while the benchmark ran
    err = benchmark.write_result(target, "{}")
    assert err is not None and err.startswith("--out: ") and "\n" not in err
    assert [p.name for p in tmp_path.iterdir()] == ["bdir"] and list(target.iterdir()) == []
    ok = tmp_path / "b.json"
    assert benchmark.write_result(ok, '{"a": 1}') is None
    assert ok.read_text() == '{"a": 1}' and sorted(p.name for p in tmp_path.iterdir()) == ["b.json", "bdir"]


@pytest.mark.parametrize("argv, start", [
    (["--no-ocp", "--no-sim", "--out", "nodir/b.json"], "benchmark.py: --out: "),
    (["--no-ocp", "--no-sim", "--out", "bdir", "--overwrite"], "benchmark.py: --out: "),
    (["--no-ocp", "--no-sim", "--horizons", "nan", "--out", "b.json"], "benchmark.py: --horizons: "),
    (["--no-ocp", "--no-sim", "--repeats", "0", "--out", "b.json"], "benchmark.py: --repeats: "),
    (["--no-ocp", "--no-sim", "--sim-end", "-1", "--out", "b.json"], "benchmark.py: --sim-end: "),
])
def test_script_bad_input_is_one_line_exit_2(tmp_path, argv, start):
    """(--no-ocp --no-sim: a regression fails fast instead of running the benchmark.)"""
    (tmp_path / "bdir").mkdir()
    proc = subprocess.run([sys.executable, str(SCRIPT), *argv], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(start), proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bdir"]       # no bdir.tmp, no partial file


def test_no_work_run_writes_the_file(tmp_path):
    """--no-ocp --no-sim: only the machine record, written to a fresh file (and kept without --overwrite)."""
    out = tmp_path / "b.json"
    cmd = [sys.executable, str(SCRIPT), "--no-ocp", "--no-sim", "--out", str(out)]
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json
    data = json.loads(out.read_text())
    assert data["ocp"] == [] and data["config"]["repeats"] == 3
    assert [p.name for p in tmp_path.iterdir()] == ["b.json"]
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "exists" in again.stderr
    assert subprocess.run(cmd + ["--overwrite"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60).returncode == 0
