"""The method options of the platoon methods (``1+n``, ``1+n+1``): defaults and checks.

Their meaning: docs/methods.md. A bad value is refused at start with one line naming the option.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

from cloud_coordinator.dynamics import FUEL_MODELS
from controller.errors import ConfigError
from controller.methods.short_approaches import LONE_CAV_PLANS

__all__ = ["PLATOON_DEFAULTS", "PLATOON_TIMINGS", "RED_LIGHT_MARGIN", "check_platoon_options"]

#: How the green window of a platoon is chosen (method option ``platoon_timing``):
#: "whole" = the whole platoon crosses in it, cut where it cannot (docs/methods.md); "lead" = the
#: lead's arrival alone decides, as in the paper (and before whole-platoon timing).
PLATOON_TIMINGS = ("whole", "lead")


#: Terminal speed of a platoon without guided vehicles (option ``unguided_terminal_speed``): "own" =
#: the lead's speed when the platoon forms (at least v*, at most v_max); "v_star" = eq. 13's v*.
UNGUIDED_TERMINAL_SPEEDS = ("own", "v_star")


#: ``green_start_margin_s`` value for the margin SUMO's red-light check needs at the plan's terminal
#: speed (:func:`cloud_coordinator.timing.red_light_margin_s`)
RED_LIGHT_MARGIN = "red_light"


#: Largest fixed ``plan_latency_s`` accepted [s]: a plan computed for a state predicted further ahead
#: than this is a prediction, not a plan from measurements.
MAX_PLAN_LATENCY_S = 10.0


#: Defaults of every option (``method_options`` of the run configuration).
PLATOON_DEFAULTS: dict[str, Any] = {
    "replan_period_s": None,
    "replan_tolerance_m": None,
    "replan_tolerance_mps": None,
    "max_guided": 20,
    "min_guided": 0,
    "max_gap_m": None,
    "max_cached_solvers": None,
    "time_budget_s": None,
    "n_intervals": None,
    "short_platoon_intervals": 25,
    "short_platoon_max_guided": 1,
    "rescue_intervals": 25,
    "rescue_max_iter": 1000,
    "cost_scale": None,
    "retry_period_s": 2.0,
    "max_retries": 3,
    "min_plan_distance_m": 30.0,
    "missed_window_s": 2.0,
    "ahead_gap_time_s": None,
    "members_lead_again": True,
    "max_iter": None,
    "record_problems": False,
    "exact_cav_states": True,
    "platoon_timing": "whole",
    "ahead_windows": False,
    "ahead_keeps_speed": True,
    "ahead_accel_mps2": 2.5,
    "unguided_terminal_speed": "own",
    "green_start_margin_s": "red_light",
    "predict_with_plant_p": False,
    "failsafes": True,
    "failsafe_margin_m": 0.5,
    "failsafe_replan_s": None,
    "safe_gap_margin_m": 1.0,
    "plan_latency_s": 0.0,
    "plan_latency_scale": 1.0,
    "oz_advice": True,
    "oz_advice_min_speed_mps": 5.0,
    "oz_advice_decel_mps2": "coast",
    "storage_guard": True,
    "lone_cav_plans": "with_oz",
    "no_oz_min_plan_speed_mps": 5.0,
    "fuel_model": "akcelik",
}


#: Method option checks of :class:`PlatoonMethod`: option -> (kind, least value, null allowed).
#: Kinds: "positive" (a finite number > 0), "non_negative" (>= 0), "int" (an integer >= the least
#: value) and "bool". A bool is never accepted as a number, although Python's True == 1.
_OPTION_CHECKS: dict[str, tuple[str, float, bool]] = {
    "replan_period_s": ("positive", 0, True),
    "replan_tolerance_m": ("positive", 0, True),
    "replan_tolerance_mps": ("positive", 0, True),
    "cost_scale": ("positive", 0, True),
    "max_gap_m": ("positive", 0, True),
    "time_budget_s": ("positive", 0, True),
    "retry_period_s": ("positive", 0, False),
    "min_plan_distance_m": ("positive", 0, False),
    "missed_window_s": ("positive", 0, False),
    "ahead_gap_time_s": ("non_negative", 0, True),
    "max_cached_solvers": ("int", 1, True),
    "max_iter": ("int", 0, True),
    "n_intervals": ("int", 2, True),
    "short_platoon_intervals": ("int", 2, True),
    "rescue_intervals": ("int", 2, True),
    "rescue_max_iter": ("int", 0, True),
    "short_platoon_max_guided": ("int", 0, False),
    "max_guided": ("int", 0, False),
    "min_guided": ("int", 0, False),
    "max_retries": ("int", 0, False),
    "record_problems": ("bool", 0, False),
    "members_lead_again": ("bool", 0, False),
    "exact_cav_states": ("bool", 0, False),
    "platoon_timing": ("choice", 0, False),
    "ahead_windows": ("bool", 0, False),
    "ahead_keeps_speed": ("bool", 0, False),
    "ahead_accel_mps2": ("positive", 0, False),
    "predict_with_plant_p": ("bool", 0, False),
    "failsafes": ("bool", 0, False),
    "failsafe_margin_m": ("non_negative", 0, False),
    "failsafe_replan_s": ("non_negative", 0, True),
    "safe_gap_margin_m": ("non_negative", 0, False),
    "plan_latency_scale": ("positive", 0, False),
    "oz_advice": ("bool", 0, False),
    "oz_advice_min_speed_mps": ("positive", 0, False),
    "storage_guard": ("bool", 0, False),
    "no_oz_min_plan_speed_mps": ("positive", 0, True),
}


def check_platoon_options(method: str, opts: Mapping[str, Any]) -> None:
    """Raise :class:`ConfigError` naming the method and the option for the first bad value."""
    for key, (kind, least, nullable) in _OPTION_CHECKS.items():
        val = opts[key]
        if val is None and nullable:
            continue
        is_number = isinstance(val, (int, float)) and not isinstance(val, bool)
        if kind == "bool":
            ok, want = isinstance(val, bool), "true or false"
        elif kind == "choice":
            ok, want = val in PLATOON_TIMINGS, " or ".join(repr(c) for c in PLATOON_TIMINGS)
        elif kind == "int":
            ok, want = isinstance(val, int) and not isinstance(val, bool) and val >= least, \
                f"an integer >= {least:g}"
        elif kind == "positive":
            ok, want = is_number and math.isfinite(val) and val > least, "a number > 0"
        else:
            ok, want = is_number and math.isfinite(val) and val >= least, "a number >= 0"
        if not ok:
            raise ConfigError(f"method {method!r}: option {key!r} must be {want}"
                              f"{' or null' if nullable else ''}, got {val!r}")
    decel = opts["oz_advice_decel_mps2"]
    if not (decel == "coast" or (isinstance(decel, (int, float)) and not isinstance(decel, bool)
                                 and math.isfinite(decel) and decel > 0)):
        raise ConfigError(f"method {method!r}: option 'oz_advice_decel_mps2' must be a number > 0 "
                          f"or \"coast\", got {decel!r}")
    if opts["fuel_model"] not in FUEL_MODELS:
        raise ConfigError(f"method {method!r}: option 'fuel_model' must be "
                          + " or ".join(repr(c) for c in FUEL_MODELS) + f", got {opts['fuel_model']!r}")
    if opts["unguided_terminal_speed"] not in UNGUIDED_TERMINAL_SPEEDS:
        raise ConfigError(f"method {method!r}: option 'unguided_terminal_speed' must be "
                          + " or ".join(repr(c) for c in UNGUIDED_TERMINAL_SPEEDS)
                          + f", got {opts['unguided_terminal_speed']!r}")
    if opts["lone_cav_plans"] not in LONE_CAV_PLANS:
        raise ConfigError(f"method {method!r}: option 'lone_cav_plans' must be "
                          + " or ".join(repr(c) for c in LONE_CAV_PLANS)
                          + f", got {opts['lone_cav_plans']!r}")
    margin = opts["green_start_margin_s"]
    if not (margin == RED_LIGHT_MARGIN or (isinstance(margin, (int, float)) and not isinstance(margin, bool)
                                           and math.isfinite(margin) and margin >= 0)):
        raise ConfigError(f"method {method!r}: option 'green_start_margin_s' must be a number >= 0 [s] "
                          f"or \"{RED_LIGHT_MARGIN}\", got {margin!r}")
    lat = opts["plan_latency_s"]
    if not (lat == "measured" or (isinstance(lat, (int, float)) and not isinstance(lat, bool)
                                  and math.isfinite(lat) and 0 <= lat <= MAX_PLAN_LATENCY_S)):
        raise ConfigError(f"method {method!r}: option 'plan_latency_s' must be a number of seconds "
                          f"from 0 to {MAX_PLAN_LATENCY_S:g} or \"measured\", got {lat!r}")
    if opts["min_guided"] > opts["max_guided"]:
        raise ConfigError(f"method {method!r}: option 'min_guided' ({opts['min_guided']}) must not "
                          f"exceed 'max_guided' ({opts['max_guided']})")
    for key in ("replan_tolerance_m", "replan_tolerance_mps"):
        if opts[key] is not None and opts["replan_period_s"] is None:
            raise ConfigError(f"method {method!r}: option {key!r} needs 'replan_period_s' (the "
                              "period of the deviation check)")
