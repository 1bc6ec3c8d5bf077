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


# ------------------------------------------------------------------ the paper's case, the sweep, the rows

from controller.analysis.paper.plan import (ABLATIONS, PAPER_PHASE_S, VARIANTS, plan_jobs,  # noqa: E402
                                            variant_slug)


def test_variant_slugs_are_distinct_folder_names():
    slugs = [variant_slug(v.label) for v in VARIANTS]
    assert len(set(slugs)) == len(slugs)
    assert variant_slug("1+n (plant p)") == "1+n_plant_p"
    assert all("/" not in s and " " not in s for s in slugs)


def test_plan_runs_every_row_at_every_phase_with_fair_cavs(tmp_path):
    sizes = ExperimentSizes.full(sweep_phases_s=(0.0, 45.0, 60.0), parts=("table2", "sweep"))
    jobs = plan_jobs(tmp_path, sizes, build_files=False)
    rows = [v.label for v in VARIANTS]
    assert len(jobs) == 3 * len(rows) * len(sizes.seeds)          # the paper's 45 s is not run twice
    by = {(j.key["phase_s"], j.key["method"], j.key["seed"]): j for j in jobs}
    assert len(by) == len(jobs)
    assert {j.group for j in jobs if j.key["phase_s"] == PAPER_PHASE_S} == {"table2"}
    assert {j.group for j in jobs if j.key["phase_s"] != PAPER_PHASE_S} == {"sweep"}
    assert len({j.folder for j in jobs}) == len(jobs)              # ablations do not share a folder
    for j in jobs:
        cfg = j.spec.config
        assert cfg.blov_uncommanded_cavs is True
        variant = next(v for v in VARIANTS if v.label == j.key["method"])
        assert cfg.method == variant.method
        for k, v in variant.options.items():
            assert cfg.method_options[k] == v
    # the same demand file for every row of a phase and seed
    for phase in (0.0, 45.0, 60.0):
        demands = {by[(phase, r, 1)].spec.config.demand for r in rows}
        assert len(demands) == 1 and f"_ph{phase:g}_" in demands.pop()
    assert {a.label for a in ABLATIONS} <= set(rows)


def test_demand_starts_at_the_phase(tmp_path):
    sizes = ExperimentSizes.quick_sizes(parts=("table2", "sweep"), sweep_phases_s=(20.0,))
    jobs = plan_jobs(tmp_path, sizes)
    import xml.etree.ElementTree as ET
    for phase in (20.0, PAPER_PHASE_S):
        j = next(j for j in jobs if j.key["phase_s"] == phase)
        departs = [float(v.get("depart")) for v in ET.parse(j.spec.config.demand).getroot().iter("vehicle")]
        assert min(departs) == pytest.approx(phase)


@pytest.mark.parametrize("change, name", [
    ({"sweep_phases_s": (-5.0,)}, "sweep_phases_s"), ({"sweep_phases_s": ()}, "sweep_phases_s"),
    ({"variants": ("none", "1+n")}, "variants"), ({"variants": ("none", "1+n", "1+n+1", "x")}, "variants"),
    ({"paper_phase_s": math.inf}, "paper_phase_s"),
])
def test_sweep_fields_are_checked(change, name):
    with pytest.raises(ConfigError, match=f"^({name}|--phases|--variants): "):
        ExperimentSizes.full(**change).validate()


def test_signal_at_entry():
    from controller.analysis.paper.analyse import signal_at
    from sumo_scenarios import scenario_path
    from sumo_scenarios.signal_program import read_signal_program
    cfg = Path(scenario_path("intersection"))
    prog = read_signal_program(cfg.with_name(cfg.stem + ".net.xml"), "C")
    assert signal_at(prog, 45.0) == {"colour": "r", "s_to_green": 25.0, "green_left_s": 0.0}
    assert signal_at(prog, 10.0) == {"colour": "G", "s_to_green": 0.0, "green_left_s": 20.0}
    assert signal_at(prog, 31.0)["colour"] == "y"
