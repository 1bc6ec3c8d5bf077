"""Model and controller parameters, with the paper's Table 1 as defaults.

Every field carries its unit in its name or in the comment beside it. ``Params`` is frozen and
validated on construction: a bad value raises :class:`ParameterError` naming the field, so nothing
downstream has to re-check it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields
from typing import Any, Mapping


#: omega_3 of the paper's Table 1 (``Params.w_gap`` defaults to 0: see its docstring)
TABLE1_W_GAP = 1e2


class ParameterError(ValueError):
    """A parameter value is outside its meaningful range; the message names the field."""


@dataclass(frozen=True)
class Params:
    """Parameters of the 1+n+1 mixed platoon model (paper, Table 1, unless noted otherwise)."""

    # --- vehicle kinematics -------------------------------------------------------------
    v_min_mps: float = 0.0
    """Minimum speed v_min [m/s] (eq. 17, 21)."""
    v_max_mps: float = 15.0
    """Maximum speed v_max [m/s] (eq. 17) and the CZ speed limit."""
    a_max_mps2: float = 3.0
    """Maximum acceleration a_max [m/s^2] (eq. 18)."""
    a_min_mps2: float = -6.0
    """Minimum acceleration (largest braking) a_min [m/s^2] (eq. 18); must be negative."""
    vehicle_length_m: float = 5.0
    """Vehicle length L_veh [m] (eq. 15-16)."""
    d_safe_m: float = 2.5
    """Minimum bumper-to-bumper gap d_safe [m] (eq. 15-16). Not in Table 1: SUMO's default minGap."""
    cav_time_gap_s: float = 1.0
    """Reaction time tau [s] of the CAVs in SUMO's Krauss safe-gap condition (the CAV vType's
    ``tau``; not in the paper): a CAV f behind a vehicle l keeps
    ``bumper gap - d_safe >= tau v_f + (v_f^2 - v_l^2) / (2 |a_min|)`` (soft families
    ``trailing_safe_gap`` and ``lead_ahead_gap`` of the OCP). 0 reduces it to a braking-distance
    condition."""

    # --- BLOV car-following model (eq. 3-5) ----------------------------------------------
    h_c_m: float = 20.0
    """Safety distance h_c [m] of the OV functions; headways are front-bumper differences."""
    p: float = 0.9
    """Forward/backward-looking influence factor p, in (0.5, 1]; p = 1 is the plain OV model."""
    sensitivity_per_s: float = 0.85
    """Driver sensitivity a [1/s] of eq. 3."""
    v_max_forward_mps: float = 15.0
    """v_max^F [m/s] of the forward-looking OV function V_F (eq. 4)."""
    v_max_backward_mps: float = 15.0
    """v_max^B [m/s] of the backward-looking OV function V_B (eq. 5)."""

    # --- cost weights (eq. 9) ------------------------------------------------------------
    w_position: float = 1e5
    """omega_1 [1/m^2]: weight of the lead CAV's terminal position error."""
    w_speed: float = 1e4
    """omega_2 [s^2/m^2]: weight of every vehicle's terminal speed error."""
    w_gap: float = 0.0
    """omega_3 [1/m^2]: weight of the squared lead-to-trailing CAV distance at t_f. Table 1:
    1e2 (:data:`TABLE1_W_GAP`, which the paper study uses). Default 0: the term rewards a platoon
    compressed because it is slow, and one 12-vehicle platoon at four arrival phases (3 seeds)
    had 8 % longer CZ times and 15 % more fuel over the CZ and 200 m past the line with it than
    without it (docs/methods.md, "The paper's terminal gap term")."""

    # --- Akcelik fuel model (eq. 11-12) --------------------------------------------------
    fuel_idle_mlps: float = 0.666
    """alpha [mL/s]: idle fuel rate."""
    fuel_beta1_ml_per_kj: float = 0.072
    """beta_1 [mL/kJ]: fuel per unit of tractive energy (Table 1 prints mL/s; the model needs mL/kJ)."""
    fuel_beta2_ml_per_kj_mps2: float = 0.0344
    """beta_2 [mL/(kJ*m/s^2)]: extra fuel per unit of inertial energy while accelerating."""
    drag_d1_kn: float = 0.0269
    """d_1 [kN]: rolling-resistance term of the resistive power (times v in m/s gives kW)."""
    drag_d2_kn_per_mps: float = 0.0171
    """d_2 [kN/(m/s)]."""
    drag_d3_kn_s2_per_m2: float = 0.000672
    """d_3 [kN/(m/s)^2]: aerodynamic term."""
    mass_kg: float = 1680.0
    """Vehicle mass m [kg]; the model converts m*a*v from W to kW."""

    # --- terminal condition ------------------------------------------------------------
    x0_max_m: float = 5.0
    """x_0^max [m] of eq. 19: the lead CAV may end at most this far before the stop line.
    Not given numerically in the paper."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ParameterError(f"Params.{f.name}: expected a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ParameterError(f"Params.{f.name}: must be finite, got {value!r}")
        positive = (
            "v_max_mps", "a_max_mps2", "vehicle_length_m", "h_c_m", "sensitivity_per_s",
            "v_max_forward_mps", "v_max_backward_mps", "mass_kg",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ParameterError(f"Params.{name}: must be > 0, got {getattr(self, name)!r}")
        non_negative = (
            "v_min_mps", "d_safe_m", "cav_time_gap_s", "w_position", "w_speed", "w_gap", "fuel_idle_mlps",
            "fuel_beta1_ml_per_kj", "fuel_beta2_ml_per_kj_mps2", "drag_d1_kn",
            "drag_d2_kn_per_mps", "drag_d3_kn_s2_per_m2", "x0_max_m",
        )
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ParameterError(f"Params.{name}: must be >= 0, got {getattr(self, name)!r}")
        if self.a_min_mps2 >= 0:
            raise ParameterError(f"Params.a_min_mps2: must be < 0, got {self.a_min_mps2!r}")
        if not (0.5 < self.p <= 1.0):
            raise ParameterError(f"Params.p: must lie in (0.5, 1], got {self.p!r}")
        if self.v_min_mps >= self.v_max_mps:
            raise ParameterError(
                f"Params.v_min_mps: must be < v_max_mps ({self.v_max_mps}), got {self.v_min_mps!r}")

    # -- convenience --------------------------------------------------------------------
    def replace(self, **changes: Any) -> "Params":
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], source: str = "parameters") -> "Params":
        """Build from a mapping (e.g. a config file section); unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ParameterError(unknown_parameter_message(unknown[0], source))
        return cls(**dict(values))


def unknown_parameter_message(key: str, source: str = "parameters") -> str:
    """The one-line error for a key that is no :class:`Params` field, with a pointer to where a
    Table 1 entry that is not a model parameter here is set instead."""
    hint = _NOT_A_MODEL_PARAMETER.get(key)
    return f"{source}: unknown parameter key {key!r}" + (f" ({hint})" if hint else "")


#: Table 1 entries that are not model parameters here, and where they are set instead.
_NOT_A_MODEL_PARAMETER = {
    "cz_length_m": "the CZ length is the run config's cz_length_m, or the scenario's detectors",
    "oz_length_m": "the OZ length is the run config's oz_length_m, or the scenario's detectors",
    "drag_d3_kn_per_mps2": "renamed drag_d3_kn_s2_per_m2: its unit is kN/(m/s)^2",
    "dt_s": "the simulation step is the run config's step_length_s; the OCP's grid is the "
            "method option n_intervals over the horizon",
}
