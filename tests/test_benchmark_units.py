"""Pure helpers of scripts/benchmark.py (no solver, no SUMO)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def benchmark():
    spec = importlib.util.spec_from_file_location("benchmark_script", ROOT / "scripts" / "benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
    from controller.simbench import solve_time_summary

    s = solve_time_summary([10.0, 50.0, 100.0, 150.0, 2000.0])
    assert s["count"] == 5 and s["median_ms"] == 100.0 and s["max_ms"] == 2000.0
    assert s["over_100ms"] == pytest.approx(0.4)       # 100 ms itself meets the deadline
    assert s["over_1000ms"] == pytest.approx(0.2)
    assert 150.0 < s["p95_ms"] <= 2000.0
    empty = solve_time_summary([])
    assert empty["count"] == 0 and empty["median_ms"] is None and empty["over_100ms"] is None
    with pytest.raises(ValueError, match="solve_ms"):
        solve_time_summary([1.0, float("nan")])
