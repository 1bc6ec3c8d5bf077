"""Input at the edge of what SUMO accepts is refused before SUMO starts, in one line naming the file (or
option) and the field: step lengths below SUMO's 1 ms, seeds beyond its 32-bit ``--seed``, end times
beyond its int64-millisecond clock, Table 1 entries given as ``--param`` that are no model parameters,
garbled ``zones.json`` files and non-finite builder options.

No simulation runs: the command-line cases stop at option checking (exit 2), the zones cases in
:func:`controller.runs.runner.run_one`'s input checks, the builder before netconvert.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from cloud_coordinator.params import ParameterError, Params
from controller.runs.config import (MAX_END_S, MAX_SEED, MIN_STEP_LENGTH_S, RunConfig, config_from_mapping,
                               parse_param_overrides)
from controller.errors import ConfigError, InputError
from controller.runs.runner import RunSpec, run_one
from controller.snapshot import ZoneLayout

ROOT = Path(__file__).resolve().parent.parent
BUNDLED = ROOT / "sumo_scenarios" / "intersection"
SCRIPT = ROOT / "scripts" / "run_batch.py"
DEMAND = BUNDLED / "platoons.rou.xml"


def _one_line_error(text: str) -> str:
    err = text.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, text
    return err


def _run_batch(tmp_path: Path, *args: str, config: dict | None = None) -> subprocess.CompletedProcess:
    extra = []
    if config is not None:
        cfg = tmp_path / "cfg.json"
        cfg.write_text(json.dumps(config))
        extra = ["--config", str(cfg)]
    return subprocess.run([sys.executable, str(SCRIPT), "--scenario", "intersection", "--demand", str(DEMAND),
                           "--out", str(tmp_path / "o"), "--no-progress", *extra, *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)


def _assert_cli_refused(tmp_path: Path, proc: subprocess.CompletedProcess, *words: str) -> str:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = _one_line_error(proc.stderr)
    for w in words:
        assert w in err, err
    assert not (tmp_path / "o").exists()                 # refused before any run folder (or SUMO)
    return err


# --- 1. RunConfig: values SUMO itself would reject ------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("step_length_s", 0.0009),            # SUMO rounds to 1 ms ...
    ("step_length_s", 0.0005),
    ("step_length_s", 0.0001),            # ... or refuses: "the minimum step-length is 0.001"
    ("seed", MAX_SEED + 1),               # SUMO: "Could not parse commandline options."
    ("seed", 2**63),
    ("seed", -1),
    ("end_s", 1e308),                     # SUMO: "Invalid Time Format ... exceeds the time value range"
    ("end_s", 9.223372036854775e15),      # int64 ms limit, already refused by SUMO
    ("end_s", 1e16),
])
def test_run_config_refuses_values_sumo_rejects(field, value):
    with pytest.raises(ConfigError, match=f"RunConfig.{field}") as exc:
        RunConfig("intersection", "d.rou.xml", **{field: value})
    assert "\n" not in str(exc.value)


def test_run_config_accepts_the_limits():
    assert MIN_STEP_LENGTH_S == 0.001 and MAX_SEED == 2**31 - 1
    assert 1e15 < MAX_END_S < 2**63 / 1000             # below SUMO's int64-millisecond clock
    cfg = RunConfig("intersection", "d.rou.xml", step_length_s=0.001, seed=MAX_SEED, end_s=MAX_END_S)
    assert (cfg.step_length_s, cfg.seed, cfg.end_s) == (0.001, MAX_SEED, MAX_END_S)
    RunConfig("intersection", "d.rou.xml", seed=0, end_s=0.001)


def test_config_file_limits_name_the_file(tmp_path):
    for values, field in (({"end_s": 1e16}, "end_s"), ({"seed": MAX_SEED + 1}, "seed"),
                          ({"step_length_s": 0.0002}, "step_length_s")):
        with pytest.raises(ConfigError) as exc:
            config_from_mapping(values, str(tmp_path / "run.json"), scenario="intersection",
                                demand="d.rou.xml")
        msg = str(exc.value)
        assert msg.startswith(f"{tmp_path / 'run.json'}: ") and f"RunConfig.{field}" in msg
        assert "\n" not in msg


@pytest.mark.parametrize("args, words", [
    (["--step-length", "0.0005"], ["step_length_s", "0.001"]),
    (["--seed", "2147483648"], ["seed", "2147483647"]),
    (["--end", "1e308"], ["end_s"]),
    (["--end", "9.3e15"], ["end_s"]),
])
def test_cli_refuses_values_sumo_rejects(tmp_path, args, words):
    _assert_cli_refused(tmp_path, _run_batch(tmp_path, *args), *words)


@pytest.mark.parametrize("config, field", [({"end_s": 1e16}, "end_s"), ({"seed": 2**40}, "seed"),
                                           ({"step_length_s": 0.0001}, "step_length_s")])
def test_cli_config_file_values_sumo_rejects(tmp_path, config, field):
    _assert_cli_refused(tmp_path, _run_batch(tmp_path, config=config), "cfg.json", field)


# --- 2. --param gets the same hint as a config file's params section -------------------------------

def _from_mapping_message(key: str) -> str:
    with pytest.raises(ParameterError) as exc:
        Params.from_mapping({key: 1.0}, source="X")
    return str(exc.value)


@pytest.mark.parametrize("key, hint", [("cz_length_m", "run config's cz_length_m"),
                                       ("oz_length_m", "run config's oz_length_m"),
                                       ("dt_s", "step_length_s")])
def test_param_override_gives_the_hint(key, hint):
    with pytest.raises(ConfigError) as exc:
        parse_param_overrides([f"{key}=200"], Params())
    msg = str(exc.value)
    assert msg.startswith("--param: ") and f"unknown parameter key {key!r}" in msg and hint in msg, msg
    assert "\n" not in msg
    assert msg == _from_mapping_message(key).replace("X: ", "--param: ", 1)   # the same text, same hint


def test_param_override_unknown_key_without_hint():
    with pytest.raises(ConfigError, match=r"^--param: unknown parameter key 'zz'$"):
        parse_param_overrides(["zz=1"], Params())


def test_cli_param_override_hint(tmp_path):
    err = _assert_cli_refused(tmp_path, _run_batch(tmp_path, "--param", "cz_length_m=200"),
                              "--param", "'cz_length_m'", "run config's cz_length_m")
    assert "unknown parameter key" in err


# --- 3. garbled zones.json -----------------------------------------------------------------------

GARBLED = [
    ({"tls_id": "C", "zones": "x"}, "field 'zones' must be a list of objects"),
    ({"tls_id": "C", "zones": {"lane": "N2C_0"}}, "field 'zones' must be a list of objects"),
    ({"tls_id": "C", "zones": [1, 2]}, "field 'zones' must be a list of objects"),
    ({"tls_id": ["C"], "zones": []}, "field 'tls_id' must be a non-empty string"),
    ({"zones": []}, "lacks field 'tls_id'"),
    ({"tls_id": "C"}, "lacks field 'zones'"),
    ({"tls_id": "C", "zones": [{"lane": "N2C_0"}]}, "lacks field 'zones[0].cz_detector'"),
    ({"tls_id": "C", "zones": [{"lane": 7, "cz_detector": "CZ"}]}, "field 'zones[0].lane'"),
    ({"tls_id": "C", "zones": [{"lane": "N2C_0", "cz_detector": "CZ", "cz_lanes": "N2C_0"}]},
     "field 'zones[0].cz_lanes'"),
    ({"tls_id": "C", "zones": [{"lane": "N2C_0", "cz_detector": "CZ", "oz_detector": 3}]},
     "field 'zones[0].oz_detector'"),
    ({"tls_id": "C", "zones": [], "cz_length_m": "300"}, "field 'cz_length_m'"),
    ({"tls_id": "C", "zones": [], "oz_length_m": None}, "field 'oz_length_m'"),
    (["C"], "object at the top level"),
]


@pytest.mark.parametrize("data, words", GARBLED)
def test_garbled_zones_json(tmp_path, data, words):
    path = tmp_path / "my.zones.json"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError) as exc:
        ZoneLayout.from_json(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and words in msg and "\n" not in msg, msg


def test_zones_json_still_reads_the_bundled_file():
    layout = ZoneLayout.from_json(BUNDLED / "intersection.zones.json")
    assert layout.tls_id == "C" and len(layout.zones) == 4
    assert layout.zones[0].lane == "N2C_0" and layout.zones[0].cz_lanes == ("N2C_0",)


def _scenario_with_zones(tmp_path: Path, zones_text: str) -> Path:
    dst = tmp_path / "scen"
    dst.mkdir()
    for name in ("intersection.net.xml", "intersection.zones.add.xml", "intersection.sumocfg"):
        shutil.copy(BUNDLED / name, dst / name)
    (dst / "intersection.zones.json").write_text(zones_text)
    return dst / "intersection.sumocfg"


def test_garbled_zones_json_refused_before_sumo(tmp_path):
    cfg = _scenario_with_zones(tmp_path, '{"tls_id":"C","zones":"x"}')
    out = tmp_path / "out"
    with pytest.raises(InputError) as exc:
        run_one(RunSpec(RunConfig(str(cfg), str(DEMAND)), str(out)))
    msg = str(exc.value)
    assert "intersection.zones.json" in msg and "field 'zones'" in msg and "\n" not in msg, msg
    assert "string indices" not in msg
    assert not out.exists() or not any(out.iterdir())


def test_garbled_zones_json_in_a_batch(tmp_path):
    """The zones file is shared by every run: refused once, before any run (exit 2, one line
    naming the file and the field), with no traceback and no output folder."""
    cfg = _scenario_with_zones(tmp_path, '{"tls_id":"C","zones":"x"}')
    out = tmp_path / "o"
    proc = subprocess.run([sys.executable, str(SCRIPT), "--scenario", str(cfg), "--demand", str(DEMAND),
                           "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "intersection.zones.json: field 'zones' must be a list of objects" in _one_line_error(proc.stderr)
    assert "Traceback" not in proc.stderr and "string indices" not in proc.stdout + proc.stderr
    assert not out.exists()


# --- 4. the builder: non-finite numeric options ----------------------------------------------------

@pytest.mark.parametrize("args, field", [
    (["--green", "nan"], "green_s"),
    (["--green", "inf"], "green_s"),
    (["--green", "30,inf"], "green_s"),
    (["--yellow", "nan"], "yellow_s"),
    (["--red", "2,nan"], "red_s"),
    (["--approach-length", "inf"], "approach_length_m"),
    (["--speed", "nan"], "speed_limit_mps"),
    (["--cz-length", "inf"], "cz_length_m"),
    (["--oz-length", "nan"], "oz_length_m"),
    (["--flow-veh-per-hour", "inf"], "flow_veh_per_hour"),
    (["--flow-end", "nan"], "flow_end_s"),
    (["--step-length", "inf"], "step_length_s"),
    (["--step-length", "0.0004"], "step_length_s"),
])
def test_build_refuses_non_finite_options(tmp_path, capsys, args, field):
    from sumo_scenarios import build
    out = tmp_path / "o"
    assert build.main(["scenario", "--out", str(out), *args]) == 2
    err = _one_line_error(capsys.readouterr().err)
    assert f"field '{field}'" in err and "netconvert" not in err and ".build." not in err, err
    assert not out.exists() and list(tmp_path.iterdir()) == []   # no temporary build folder left either


@pytest.mark.parametrize("text, field", [('{"cz_length_m": NaN}', "cz_length_m"),
                                         ('{"green_s": [30, Infinity]}', "green_s"),
                                         ('{"mpr": "0.5"}', "mpr"),
                                         ('{"seed": 1.5}', "seed"),
                                         ('{"red_s": ["a", 2]}', "red_s")])
def test_build_options_file_non_finite(tmp_path, capsys, text, field):
    from sumo_scenarios import build
    opts = tmp_path / "build.json"
    opts.write_text(text)
    out = tmp_path / "o"
    assert build.main(["scenario", "--out", str(out), "--options", str(opts)]) == 2
    err = _one_line_error(capsys.readouterr().err)
    assert f"field '{field}'" in err, err
    assert not out.exists()


def test_build_cli_green_nan_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sumo_scenarios.build", "scenario",
                           "--out", str(tmp_path / "o"), "--green", "nan"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    err = _one_line_error(proc.stderr)
    assert "field 'green_s'" in err and "finite" in err, err
    assert list(tmp_path.iterdir()) == []


def test_build_options_defaults_still_valid():
    from sumo_scenarios import build
    build.BuildOptions().validate()
    build.BuildOptions.from_json_file(BUNDLED / "build.json").validate()
    assert all(math.isfinite(v) for v in build.BuildOptions().green_s)
