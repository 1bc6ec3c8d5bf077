"""Fast checks of controller.experiments (no SUMO)."""

from __future__ import annotations

import math

import pytest

from controller.errors import ConfigError, OutputError
from controller.experiments import (ExperimentSizes, platoon_vehicle, reproduce, run_table_means,
                                    _spread)


def test_platoon_vehicle_ids():
    assert platoon_vehicle("p0_N_00") == (0, 0)
    assert platoon_vehicle("p12_N_11") == (12, 11)
    assert platoon_vehicle("f_N_0001") is None
    assert platoon_vehicle("p1_S_03") is None


def test_run_table_means_ignores_nan_and_other_vehicles():
    nan = math.nan
    rows = [
        {"id": "p0_N_00", "cz_travel_time_s": 20.0, "mean_headway_cz_m": nan, "idle_time_s": 0.0,
         "fuel_akcelik_cz_ml": 40.0, "fuel_sumo_mg": 1000.0},
        {"id": "p0_N_01", "cz_travel_time_s": 30.0, "mean_headway_cz_m": 20.0, "idle_time_s": 10.0,
         "fuel_akcelik_cz_ml": 60.0, "fuel_sumo_mg": 3000.0},
        {"id": "f_N_0000", "cz_travel_time_s": 99.0, "mean_headway_cz_m": 99.0, "idle_time_s": 99.0,
         "fuel_akcelik_cz_ml": 99.0, "fuel_sumo_mg": 99.0},
    ]
    m = run_table_means(rows)
    assert m["travel_time_s"] == pytest.approx(25.0)
    assert m["headway_m"] == pytest.approx(20.0)
    assert m["idling_s"] == pytest.approx(5.0)
    assert m["fuel_l"] == pytest.approx(0.05)
    assert m["fuel_sumo_g"] == pytest.approx(2.0)
    assert m["stopped_share"] == pytest.approx(0.5)


def test_spread():
    s = _spread([1.0, 3.0, math.nan])
    assert s["mean"] == 2.0 and s["std"] == 1.0 and s["min"] == 1.0 and s["max"] == 3.0 and s["n"] == 2
    assert _spread([])["mean"] is None


def test_sizes_validation():
    ExperimentSizes.full().validate()
    ExperimentSizes.quick_sizes().validate()
    with pytest.raises(ConfigError):
        ExperimentSizes.full(seeds=()).validate()
    with pytest.raises(ConfigError):
        ExperimentSizes.full(parts=("fig6",)).validate()
    with pytest.raises(ConfigError):
        ExperimentSizes.full(size=2).validate()


def test_existing_results_are_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "something.txt").write_text("x")
    with pytest.raises(OutputError, match="already holds results"):
        reproduce(out, ExperimentSizes.quick_sizes(), progress=False)
    assert (out / "something.txt").read_text() == "x"
    assert not list(tmp_path.glob(".out.partial-*"))
