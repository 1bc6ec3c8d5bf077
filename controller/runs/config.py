"""Run configuration: one frozen, validated :class:`RunConfig` per simulation run.

A configuration file (JSON, or TOML for ``.toml``) holds any :class:`RunConfig` field except
``scenario``/``demand`` (which come from the command line) plus a ``params`` table with
:class:`cloud_coordinator.Params` fields (Table 1 defaults). Unknown keys are an error naming the file
and the key.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from cloud_coordinator.params import ParameterError, Params, unknown_parameter_message

from controller.errors import ConfigError
from controller.faults import parse_faults
from controller.methods import get_method

__all__ = ["RunConfig", "load_config_file", "config_from_mapping", "parse_param_overrides",
           "DEFAULT_STEP_LENGTH_S", "PAPER_STEP_LENGTH_S", "MIN_STEP_LENGTH_S", "MAX_SEED", "MAX_END_S"]

#: Default SUMO step [s]: explicit Euler on BLOV is unstable at the paper's 0.5 s (see model-notes).
DEFAULT_STEP_LENGTH_S = 0.1
#: The paper's Table 1 step [s], available as an option.
PAPER_STEP_LENGTH_S = 0.5

#: SUMO's smallest step length [s] ("the minimum step-length is 0.001"): its clock counts milliseconds.
MIN_STEP_LENGTH_S = 0.001
#: Largest ``--seed`` SUMO accepts (a 32-bit signed int option).
MAX_SEED = 2**31 - 1
#: Largest end time [s] accepted here. SUMO's time is int64 milliseconds (max ~9.223e15 s) and it already
#: refuses ``--end 9.223372036854775e15`` ("exceeds the time value range"); 9e15 s leaves a margin.
MAX_END_S = 9e15

#: Keys a configuration file may not set (they come from the command line).
_CLI_ONLY = ("scenario", "demand")


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines one simulation run. Units are in the field names."""

    scenario: str
    """Bundled scenario name (``intersection``) or a path to a ``.sumocfg``."""
    demand: str
    """Route file (``.rou.xml``) of this run; replaces the scenario's own route files."""
    method: str = "none"
    """Controller method, by registry name (see :mod:`controller.methods`)."""
    method_options: Mapping[str, Any] = field(default_factory=dict)
    """Options passed to the method's constructor."""
    seed: int = 1
    """SUMO's ``--seed`` and the seed of the CAV marking (``mpr``)."""
    end_s: float | None = None
    """Simulation end time [s]; None runs until the demand is served."""
    step_length_s: float = DEFAULT_STEP_LENGTH_S
    """SUMO step length [s]; 0.1 by default, the paper's 0.5 is an option."""
    mpr: float | None = None
    """CAV market penetration rate in [0, 1]; None keeps the kinds given in the demand."""
    tls_id: str | None = None
    """Controlled traffic light; None = the zones file's TLS or the single TLS of the net."""
    fcd: bool = False
    """Write SUMO's fcd-output (large)."""
    blov: bool = True
    """Drive HDVs on the approaches (OZ and CZ) with BLOV (eq. 3-5); False leaves them to SUMO."""
    blov_uncommanded_cavs: bool = False
    """Also drive with BLOV every CAV in the OZ/CZ that the method holds no speed command for in a
    step (never commanded, or released): under ``none`` every vehicle on the approaches drives BLOV,
    under ``1+n`` also the unplanned last CAV, under ``1+n+1`` the released and not-yet-planned CAVs,
    so every vehicle a method does not command drives the same model under every method. False
    (default): such CAVs drive SUMO's own car-following model. A CAV the method commands is never
    also a BLOV command in that step (metrics.json ``control.blov_cav_commands`` counts the CAVs'
    BLOV commands, part of ``blov_commands``). Not with ``glosa``, whose CAVs follow SUMO's GLOSA
    device rather than commands (BLOV would replace it)."""
    neighbour_range_m: float = 150.0
    """Leader/follower look-up range [m]; beyond it a neighbour counts as absent (free-road limit)."""
    override_tol_mps: float = 1e-3
    """A commanded speed counts as overridden when the speed reached differs by more than this [m/s]."""
    idle_speed_mps: float = 0.1
    """Idling threshold [m/s]: time below it before the stop line counts as idling."""
    cz_lane_change_mode: int | None = 1
    """SUMO laneChangeMode for vehicles inside a CZ, for every method alike: 1 (default) = only the
    lane changes a vehicle's route needs (the paper's assumption 3, no discretionary lane changes in
    the CZ; 0 also forbids those and strands a vehicle in the wrong lane of a short approach with turn
    lanes until SUMO teleports it); None = SUMO's default."""
    fuel_exit_distance_m: float = 200.0
    """How far past the stop line [m] vehicles stay observed for the fuel over the same work
    (vehicles.csv ``fuel_akcelik_span_ml``): far enough for every method to be back at speed; 0
    switches the span off."""
    cz_length_m: float = 300.0
    """CZ length [m] when zones are derived for a user network."""
    oz_length_m: float = 500.0
    """OZ length [m] when zones are derived for a user network."""
    use_traci: bool = False
    """Run over socket TraCI instead of libsumo (implied by ``gui``)."""
    gui: bool = False
    """Run sumo-gui over socket TraCI."""
    sumo_args: tuple[str, ...] = ()
    """Extra SUMO command-line arguments, appended as given."""
    params: Params = field(default_factory=Params)
    """Model parameters (Table 1 by default): BLOV a, p, h_c, v_max^F, v_max^B and the fuel model."""
    faults: Mapping[str, Any] = field(default_factory=dict)
    """Fault injection (:mod:`controller.faults`: removed members, stopped/moved CAVs, lane changes into
    the CZ, lost or delayed state updates); empty = none."""

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"RunConfig.{name}: {why}, got {getattr(self, name)!r}")

        for name in ("scenario", "demand", "method"):
            if not isinstance(getattr(self, name), str) or not getattr(self, name):
                raise bad(name, "expected a non-empty string")
        if (not isinstance(self.seed, int) or isinstance(self.seed, bool)
                or not 0 <= self.seed <= MAX_SEED):
            raise bad("seed", f"expected an integer in [0, {MAX_SEED}] (SUMO's --seed is a 32-bit int)")
        for name in ("step_length_s", "neighbour_range_m", "override_tol_mps", "idle_speed_mps",
                     "cz_length_m", "oz_length_m"):
            value = getattr(self, name)
            if not _is_number(value) or not math.isfinite(value) or value <= 0:
                raise bad(name, "expected a finite number > 0")
        if (not _is_number(self.fuel_exit_distance_m) or not math.isfinite(self.fuel_exit_distance_m)
                or self.fuel_exit_distance_m < 0):
            raise bad("fuel_exit_distance_m", "expected a finite number >= 0")
        if self.step_length_s < MIN_STEP_LENGTH_S:
            raise bad("step_length_s",
                      f"expected at least {MIN_STEP_LENGTH_S:g} s (SUMO's minimum step length)")
        if self.end_s is not None and (not _is_number(self.end_s) or not math.isfinite(self.end_s)
                                       or self.end_s <= 0):
            raise bad("end_s", "expected a finite number > 0 or null")
        if self.end_s is not None and self.end_s > MAX_END_S:
            raise bad("end_s", f"expected at most {MAX_END_S:g} s (SUMO's time range: int64 milliseconds)")
        if self.mpr is not None and (not _is_number(self.mpr) or not 0.0 <= self.mpr <= 1.0):
            raise bad("mpr", "expected a number in [0, 1] or null")
        for name in ("fcd", "blov", "blov_uncommanded_cavs", "use_traci", "gui"):
            if not isinstance(getattr(self, name), bool):
                raise bad(name, "expected true or false")
        if self.cz_lane_change_mode is not None and (
                not isinstance(self.cz_lane_change_mode, int) or isinstance(self.cz_lane_change_mode, bool)
                or not 0 <= self.cz_lane_change_mode < 4096):
            raise bad("cz_lane_change_mode", "expected an integer in [0, 4095] or null")
        if self.tls_id is not None and (not isinstance(self.tls_id, str) or not self.tls_id):
            raise bad("tls_id", "expected a non-empty string or null")
        if not isinstance(self.params, Params):
            raise bad("params", "expected a Params instance")
        if not isinstance(self.method_options, Mapping):
            raise bad("method_options", "expected a mapping")
        object.__setattr__(self, "sumo_args", tuple(str(a) for a in self.sumo_args))
        object.__setattr__(self, "method_options", dict(self.method_options))
        if not isinstance(self.faults, Mapping):
            raise bad("faults", "expected a mapping")
        object.__setattr__(self, "faults", dict(self.faults))
        parse_faults(self.faults, "RunConfig.faults")
        get_method(self.method)
        if self.blov_uncommanded_cavs and self.method == "glosa":
            raise bad("blov_uncommanded_cavs", "cannot be true with method 'glosa' (its CAVs follow SUMO's "
                      "GLOSA device, not commands; BLOV would replace it)")

    def replace(self, **changes: Any) -> "RunConfig":
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dictionary (the ``config`` entry of metrics.json)."""
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Params):
                value = value.to_dict()
            elif isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, Mapping):
                value = dict(value)
            out[f.name] = value
        return out


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


_INT_FIELDS = {"seed"}
_FLOAT_FIELDS = {"end_s", "step_length_s", "mpr", "neighbour_range_m", "override_tol_mps",
                 "idle_speed_mps", "cz_length_m", "oz_length_m", "fuel_exit_distance_m"}


def config_from_mapping(values: Mapping[str, Any], source: str, **fixed: Any) -> RunConfig:
    """Build a :class:`RunConfig` from a mapping (a parsed config file) plus ``fixed`` fields.

    ``source`` names the file in error messages. Unknown keys, keys reserved for the command line and
    bad values raise :class:`ConfigError`.
    """
    known = {f.name for f in fields(RunConfig)}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f"{source}: unknown key {key!r}")
        if key in _CLI_ONLY:
            raise ConfigError(f"{source}: key {key!r} is given on the command line, not in a config file")
        if key == "params":
            if not isinstance(value, Mapping):
                raise ConfigError(f"{source}: key 'params' must be a table of parameters")
            try:
                value = Params.from_mapping(value, source=f"{source}: params")
            except ParameterError as exc:
                raise ConfigError(_with_source(str(exc), source)) from None
            except TypeError as exc:
                raise ConfigError(f"{source}: params: {exc}") from None
        elif key == "sumo_args":
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{source}: key 'sumo_args' must be a list of strings")
            value = tuple(value)
        kwargs[key] = value
    kwargs.update(fixed)
    try:
        return RunConfig(**kwargs)
    except ConfigError as exc:
        raise ConfigError(_with_source(str(exc), source)) from None


def _with_source(message: str, source: str) -> str:
    return message if message.startswith(source) else f"{source}: {message}"


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Parse a JSON (or ``.toml``) configuration file into a mapping; errors name the file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config file ({exc.strerror or exc})") from None
    try:
        if path.suffix.lower() == ".toml":
            import tomllib  # late: Python 3.11+ only (3.10 reads JSON configs)
            data = tomllib.loads(text)
        else:
            data = json.loads(text)
    except Exception as exc:  # json.JSONDecodeError, tomllib.TOMLDecodeError
        raise ConfigError(f"{path}: malformed config file: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the config file must hold a table/object at the top level")
    return data


def parse_param_overrides(items: list[str] | tuple[str, ...], base: Params,
                          source: str = "--param") -> Params:
    """Apply ``KEY=VALUE`` strings (command line ``--param``) to ``base``; errors name the key."""
    changes: dict[str, float] = {}
    known = {f.name for f in fields(Params)}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep:
            raise ConfigError(f"{source}: expected KEY=VALUE, got {item!r}")
        if key not in known:
            raise ConfigError(unknown_parameter_message(key, source))
        try:
            changes[key] = float(raw)
        except ValueError:
            raise ConfigError(f"{source}: parameter {key!r} expects a number, got {raw!r}") from None
    try:
        return base.replace(**changes)
    except ParameterError as exc:
        raise ConfigError(f"{source}: {exc}") from None

