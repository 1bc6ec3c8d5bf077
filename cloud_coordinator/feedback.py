"""The simple feedback laws (PD) of the OCP's roll-out guess and of the Coordinator's fallback plans."""

from __future__ import annotations

from .models import krauss_required_gap
from .params import Params


def clip(value: float, lower: float, upper: float) -> float:
    """``float(np.clip(value, lower, upper))`` for scalars, without numpy's call overhead."""
    return float(min(max(value, lower), upper))


def trailing_reference_headway(v_follower_mps: float, v_leader_mps: float,
                               params: Params) -> float:
    """Headway reference [m] of the trailing CAV's PD laws (initial guess, fallback): midway
    between the Krauss safe headway and h_c (the band of eq. 16 narrowed by SUMO's safe gap);
    the safe headway plus 0.5 m when that exceeds h_c."""
    safe = params.vehicle_length_m + krauss_required_gap(v_follower_mps, v_leader_mps, params)
    lo = max(safe, params.vehicle_length_m + params.d_safe_m)
    if lo + 0.5 >= params.h_c_m:
        return float(lo + 0.5)
    return float(0.5 * (lo + params.h_c_m))


def follow_accel(gap_m: float, v_mps: float, v_ahead_mps: float, params: Params) -> float:
    """Acceleration [m/s^2] of a PD law keeping a CAV 1 m beyond the Krauss safe bumper gap
    ``gap_m`` to the vehicle ahead (used by the initial guess and the fallback plans)."""
    ref = max(krauss_required_gap(v_mps, v_ahead_mps, params), params.d_safe_m) + 1.0
    return float(0.5 * (gap_m - ref) + 1.0 * (v_ahead_mps - v_mps))
