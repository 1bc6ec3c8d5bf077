"""Fast checks of controller.analysis.paper (no SUMO)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from controller.errors import ConfigError, OutputError
from controller.analysis.paper import (ExperimentSizes, platoon_vehicle, reproduce, run_table_means,
                                       sizes_from_json)
from controller.analysis.paper.analyse import _spread
from controller.analysis.paper.study import _clean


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


# ------------------------------------------------------------------ bad sizes, bad experiment.json

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "reproduce_paper.py"


@pytest.mark.parametrize("cycles", [0, -2])
def test_cycles_below_one_name_the_option(cycles):
    with pytest.raises(ConfigError, match=r"^--cycles: .*>= 1, got " + str(cycles)):
        ExperimentSizes.quick_sizes(cycles=cycles).validate()
    with pytest.raises(ConfigError, match=r"^--cycles: "):
        ExperimentSizes.full(cycles=cycles).validate()


@pytest.mark.parametrize("name", ["fig6_cycles", "sens_cycles", "cz_cycles"])
def test_every_cycles_field_must_be_at_least_one(name):
    with pytest.raises(ConfigError, match=rf"^{name}: .*>= 1"):
        ExperimentSizes.full(**{name: 0}).validate()


@pytest.mark.parametrize("change, name", [
    ({"cycles": 2.5}, "--cycles"), ({"size": 6.5}, "--size"), ({"seeds": ("a",)}, "--seeds"),
    ({"fig6_seeds": (-1,)}, "fig6_seeds"), ({"mpr": 1.5}, "mpr"), ({"mpr": math.nan}, "mpr"),
    ({"time_budget_s": math.nan}, "time_budget_s"), ({"platoon_spacing_s": 0.0}, "platoon_spacing_s"),
    ({"fig6_greens_s": (0.0,)}, "fig6_greens_s"), ({"cz_lengths_m": ()}, "cz_lengths_m"),
    ({"sens_ps": (0.4,)}, "sens_ps"), ({"sens_sizes": (2,)}, "sens_sizes"), ({"cz_seed": True}, "cz_seed"),
])
def test_sizes_validation_names_the_field(change, name):
    with pytest.raises(ConfigError, match="^" + name + ": "):
        ExperimentSizes.quick_sizes(**change).validate()


def _run_script(*args, cwd):
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120)


def _one_line_error(proc):
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize("cycles", ["0", "-2"])
def test_script_bad_cycles_is_one_line_exit_2_before_any_work(tmp_path, cycles):
    proc = _run_script("--quick", "--cycles", cycles, "--out", str(tmp_path / "out"), "--no-progress",
                       cwd=tmp_path)
    line = _one_line_error(proc)
    assert line.startswith("error: --cycles: ") and "net.xml" not in line
    assert list(tmp_path.iterdir()) == []          # no output folder, no partial sibling


def _sizes_file(tmp_path, text):
    folder = tmp_path / "old"
    folder.mkdir(exist_ok=True)
    (folder / "experiment.json").write_text(text, encoding="utf-8")
    return folder / "experiment.json"


def test_sizes_from_json_round_trip(tmp_path):
    sizes = ExperimentSizes.quick_sizes(seeds=(3, 4))
    path = _sizes_file(tmp_path, json.dumps(_clean(dataclasses.asdict(sizes)), indent=2))
    assert sizes_from_json(path) == sizes


@pytest.mark.parametrize("text, key", [
    ("{bad", None), ("", None), ("[1, 2]", None), ('{"seeds": "abc"}', "seeds"), ('{"seeds": []}', "seeds"),
    ('{"cycles": 0}', "cycles"), ('{"size": 6.5}', "size"), ('{"seedz": [1]}', "seedz"),
    ('{"parts": ["fig6"]}', "parts"), ('{"fig6_cycles": null}', "fig6_cycles"), ('{"mpr": "half"}', "mpr"),
])
def test_bad_experiment_json_names_the_file_and_key(tmp_path, text, key):
    path = _sizes_file(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        sizes_from_json(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg
    assert "--" not in msg[len(str(path)):]         # the file's key, not a command-line option
    if key is not None:
        assert f"field '{key}'" in msg


@pytest.mark.parametrize("text, key", [("{bad", None), ('{"seeds": "abc"}', "seeds"), ('{"cycles": -2}', "cycles")])
def test_script_reanalyse_bad_experiment_json_is_one_line_exit_2(tmp_path, text, key):
    path = _sizes_file(tmp_path, text)
    line = _one_line_error(_run_script("--reanalyse", str(path.parent), cwd=tmp_path))
    assert line.startswith(f"error: {path}: ")
    assert "--seeds" not in line and "--cycles" not in line
    if key is not None:
        assert f"field '{key}'" in line
    assert sorted(p.name for p in path.parent.iterdir()) == ["experiment.json"]   # nothing written
