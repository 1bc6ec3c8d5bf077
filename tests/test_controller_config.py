"""Configuration and input checks: one-line errors naming the file and the field (no SUMO run)."""

import json
from pathlib import Path

import pytest

from cloud_coordinator.params import Params
from controller.runs.config import RunConfig, config_from_mapping, load_config_file, parse_param_overrides
from controller.errors import ConfigError, InputError
from controller.methods import Method, available_methods, create_method, get_method, register_method
from controller.runs.runner import run_name
from controller.runs.scenario import check_demand, validate_demand

EDGES = {"N2C", "C2S", "E2C", "C2W"}


def test_defaults_and_run_name():
    cfg = RunConfig(scenario="intersection", demand="/x/platoons.rou.xml")
    assert cfg.step_length_s == 0.1 and cfg.method == "none" and cfg.params == Params()
    assert run_name(cfg) == "platoons__none__seed1"
    assert run_name(cfg.replace(demand="a/b.xml", seed=7)) == "b__none__seed7"
    assert json.dumps(cfg.to_dict())  # JSON-able


@pytest.mark.parametrize("field,value", [("step_length_s", 0.0), ("step_length_s", float("nan")),
                                         ("end_s", -1.0), ("mpr", 1.5), ("seed", -1), ("method", "nope")])
def test_bad_values_raise(field, value):
    with pytest.raises(ConfigError):
        RunConfig(scenario="s", demand="d.rou.xml", **{field: value})


def test_config_file_unknown_key_and_params(tmp_path: Path):
    f = tmp_path / "run.json"
    f.write_text(json.dumps({"seed": 3, "params": {"p": 0.95}}))
    cfg = config_from_mapping(load_config_file(f), str(f), scenario="s", demand="d.rou.xml")
    assert cfg.seed == 3 and cfg.params.p == 0.95
    f.write_text(json.dumps({"sed": 3}))
    with pytest.raises(ConfigError, match=r"run\.json: unknown key 'sed'"):
        config_from_mapping(load_config_file(f), str(f), scenario="s", demand="d")
    f.write_text(json.dumps({"params": {"hc": 20}}))
    with pytest.raises(ConfigError, match=r"run\.json.*unknown parameter key 'hc'"):
        config_from_mapping(load_config_file(f), str(f), scenario="s", demand="d")
    f.write_text(json.dumps({"params": {"p": -0.3}}))
    with pytest.raises(ConfigError, match=r"run\.json.*Params\.p"):
        config_from_mapping(load_config_file(f), str(f), scenario="s", demand="d")
    f.write_text("{not json")
    with pytest.raises(ConfigError, match="malformed"):
        load_config_file(f)
    t = tmp_path / "run.toml"
    t.write_text('end_s = 120\n[params]\nsensitivity_per_s = 1.0\n')
    cfg = config_from_mapping(load_config_file(t), str(t), scenario="s", demand="d")
    assert cfg.end_s == 120 and cfg.params.sensitivity_per_s == 1.0


def test_param_overrides():
    p = parse_param_overrides(["p=0.85", "h_c_m=18"], Params())
    assert p.p == 0.85 and p.h_c_m == 18.0
    for bad in (["p"], ["zz=1"], ["p=abc"], ["p=nan"], ["sensitivity_per_s=-1"]):
        with pytest.raises(ConfigError):
            parse_param_overrides(bad, Params())


def _routes(tmp_path: Path, body: str) -> Path:
    f = tmp_path / "d.rou.xml"
    f.write_text(f'<routes><vType id="HDV"/><route id="r" edges="N2C C2S"/>{body}</routes>')
    return f


def test_validate_demand_errors(tmp_path: Path):
    ok = _routes(tmp_path, '<vehicle id="a" route="r" depart="0"/><flow id="f" from="E2C" to="C2W" '
                           'begin="0" end="10" number="2"/>')
    assert validate_demand(ok, EDGES) == 2
    cases = {
        '<vehicle id="a" route="r" depart="0"/><vehicle id="a" route="r" depart="1"/>': "duplicate vehicle id 'a'",
        '<vehicle id="a" depart="0"><route edges="N2C X9"/></vehicle>': "edge 'X9'",
        '<trip id="t" from="N2C" to="Q" depart="0"/>': "edge 'Q'",
        '<vehicle id="a" route="nope" depart="0"/>': "route 'nope'",
        '': "no vehicles",
    }
    for body, message in cases.items():
        with pytest.raises(InputError, match=message) as exc:
            validate_demand(_routes(tmp_path, body), EDGES)
        assert "d.rou.xml" in str(exc.value) and "\n" not in str(exc.value)
    bad = tmp_path / "bad.rou.xml"
    bad.write_text("<routes><vehicle id='a'></routes>")
    with pytest.raises(InputError, match=r"bad\.rou\.xml: malformed XML"):
        validate_demand(bad, EDGES)
    with pytest.raises(InputError, match="no such demand file"):
        validate_demand(tmp_path / "missing.rou.xml", EDGES)


def test_trips_and_flows_without_a_route_are_counted_as_routed_at_insertion(tmp_path: Path):
    body = ('<vehicle id="a" route="r" depart="0"/>'
            '<vehicle id="b" depart="0"><route edges="N2C C2S"/></vehicle>'
            '<trip id="t1" from="N2C" to="C2S" depart="0"/>'
            '<trip id="t2" from="E2C" to="C2W" via="C2W" depart="1"/>'
            '<flow id="f1" from="E2C" to="C2W" begin="0" end="10" number="2"/>'
            '<flow id="f2" route="r" begin="0" end="10" number="2"/>'
            '<trip id="t3" depart="2"><route edges="E2C C2W"/></trip>')
    found = check_demand(_routes(tmp_path, body), EDGES)
    assert found.elements == 7
    assert found.routed_at_insertion == 3          # t1, t2 and f1: SUMO routes them as they enter
    assert check_demand(_routes(tmp_path, '<vehicle id="a" route="r" depart="0"/>'), EDGES) == (1, 0)


def test_registry():
    assert "none" in available_methods()
    with pytest.raises(ConfigError, match="unknown method 'zzz'"):
        get_method("zzz")

    class Dummy(Method):
        name = "dummy-test"

        @classmethod
        def known_options(cls):
            return ("gain",)

    register_method(Dummy)
    assert create_method("dummy-test", Params(), {"gain": 2}).options == {"gain": 2}
    with pytest.raises(ConfigError, match="unknown option 'gian'"):
        create_method("dummy-test", Params(), {"gian": 2})
