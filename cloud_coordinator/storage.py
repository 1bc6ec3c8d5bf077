"""Queue storage of a short approach: does a plan that slows the lead leave room behind it?

A lead CAV planned to arrive at the green's start drives slowly through its CZ, and every vehicle
behind it (its platoon and whoever arrives later) follows it at that speed. The column starts
further up the approach than a queue at the stop line would, and a slow column of BLOV vehicles
is long: BLOV's equilibrium headway (eq. 14) is 17.6 m at 0.1 m/s and 20 m at 5.9 m/s with
Table 1, against SUMO's ``L + d_safe + tau*v`` (7.5 m standing) for a CAV that SUMO drives. On
an approach that ends at an upstream junction within the CZ (a truncated CZ), the column can reach
that junction and block it, which a queue at the stop line would not have done. Measured on a generated 3x3 grid with 98 m approaches (6 seeds): 180-830
vehicle-steps per run standing within 15 m of the approach's start under 1+n+1 without the guard,
0-7 under ``none``, 1-103 with the guard (docs/methods.md, "Storage guard").

:func:`storage_needed_m` gives, along a plan, the road from the stop line to the end of the
column behind the lead; a plan needs no more than the approach's length less a margin
(:func:`plan_fits_storage`). Pure numpy: the controller measures the arrival rate and the vehicles
behind the lead, this module decides.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .models import equilibrium_headway, equilibrium_speed
from .params import Params

__all__ = ["StorageCheck", "blov_spacing_m", "krauss_spacing_m", "storage_needed_m", "plan_fits_storage"]


class StorageCheck(NamedTuple):
    """Result of :func:`plan_fits_storage`."""

    fits: bool
    """The column behind the lead stays inside the approach less the margin along the whole plan."""
    max_needed_m: float
    """Largest road needed from the stop line to the column's end [m] (slow moments only)."""
    at_s: float
    """Time from the plan's start at which it is largest [s]."""
    available_m: float
    """Approach length less the margin [m]."""


#: BLOV's headway is taken at this speed at least [m/s]: its equilibrium headway tends to 0 at
#: standstill, but a BLOV vehicle that closes in on a standing leader has all but stopped at about
#: this speed (V(h) is 0.1 m/s at h = 17.6 m with Table 1), and creeps on at less than 1 mm/s.
BLOV_CREEP_SPEED_MPS = 0.1


def blov_spacing_m(speed_mps: np.ndarray, params: Params) -> np.ndarray:
    """Front-to-front spacing [m] of a BLOV vehicle behind a leader at ``speed_mps``: eq. 14's
    equilibrium headway (at least at the creep speed), never below SUMO's own safe spacing."""
    v = np.asarray(speed_mps, dtype=float)
    k = float(equilibrium_speed(1e9, params))           # the largest equilibrium speed (2p-1) v_max
    h = np.asarray(equilibrium_headway(np.clip(v, BLOV_CREEP_SPEED_MPS, 0.999 * k), params), dtype=float)
    return np.maximum(h, krauss_spacing_m(v, params))


def krauss_spacing_m(speed_mps: np.ndarray, params: Params) -> np.ndarray:
    """Front-to-front spacing [m] of a vehicle SUMO drives behind a leader at ``speed_mps``:
    ``L + d_safe + tau * v`` (Krauss with a 1 s time gap)."""
    v = np.maximum(np.asarray(speed_mps, dtype=float), 0.0)
    return float(params.vehicle_length_m) + float(params.d_safe_m) + float(params.cav_time_gap_s) * v


def storage_needed_m(lead_dist_m: np.ndarray, lead_speed_mps: np.ndarray, t_rel_s: np.ndarray,
                     params: Params, behind_blov: int = 0, behind_krauss: int = 0,
                     arrivals_blov_per_s: float = 0.0, arrivals_krauss_per_s: float = 0.0) -> np.ndarray:
    """Road [m] from the stop line to the end of the column behind the lead, along a plan.

    Args:
        lead_dist_m: the lead's planned distance to the stop line [m] at ``t_rel_s``.
        lead_speed_mps: the lead's planned speed [m/s] at ``t_rel_s``.
        t_rel_s: times from the plan's start [s].
        behind_blov: vehicles behind the lead now that keep BLOV's spacing (HDVs, and the CAVs of
            its platoon: guided CAVs drive BLOV, the trailing CAV keeps a gap up to h_c).
        behind_krauss: vehicles behind the lead now that SUMO drives (the other CAVs).
        arrivals_blov_per_s, arrivals_krauss_per_s: mean rates at which vehicles of each kind
            enter the approach [veh/s]; each one joins the column.

    The column moves at the lead's speed. Vehicles ahead of the lead do not count: they are
    between it and the line.
    """
    d = np.asarray(lead_dist_m, dtype=float)
    v = np.maximum(np.asarray(lead_speed_mps, dtype=float), 0.0)
    t = np.asarray(t_rel_s, dtype=float)
    if not (d.shape == v.shape == t.shape):
        raise ValueError("lead_dist_m, lead_speed_mps and t_rel_s: need the same shape")
    for name, n in (("behind_blov", behind_blov), ("behind_krauss", behind_krauss)):
        if not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"{name}: must be an integer >= 0, got {n!r}")
    for name, q in (("arrivals_blov_per_s", arrivals_blov_per_s),
                    ("arrivals_krauss_per_s", arrivals_krauss_per_s)):
        if not math.isfinite(q) or q < 0:
            raise ValueError(f"{name}: must be finite and >= 0, got {q!r}")
    elapsed = np.maximum(t, 0.0)
    return (np.maximum(d, 0.0)
            + (behind_blov + arrivals_blov_per_s * elapsed) * blov_spacing_m(v, params)
            + (behind_krauss + arrivals_krauss_per_s * elapsed) * krauss_spacing_m(v, params))


def plan_fits_storage(lead_dist_m: np.ndarray, lead_speed_mps: np.ndarray, t_rel_s: np.ndarray,
                      approach_length_m: float, params: Params, *, behind_blov: int = 0,
                      behind_krauss: int = 0, arrivals_blov_per_s: float = 0.0,
                      arrivals_krauss_per_s: float = 0.0, slow_speed_mps: float = math.inf,
                      margin_m: float | None = None) -> StorageCheck:
    """Whether a plan leaves the column behind its lead inside the approach (arguments as
    :func:`storage_needed_m`).

    Only the moments when the lead is slower than ``slow_speed_mps`` count: a column at speed that
    reaches back beyond the approach is moving traffic, which vehicles from the upstream junction
    join without stopping in it. ``margin_m`` (default one standing spacing ``L + d_safe``) is kept
    free at the approach's start, so that a vehicle entering from the upstream junction does not
    stop inside that junction.
    """
    if not math.isfinite(approach_length_m) or approach_length_m <= 0:
        raise ValueError(f"approach_length_m: must be finite and > 0, got {approach_length_m!r}")
    if math.isnan(slow_speed_mps) or slow_speed_mps <= 0:
        raise ValueError(f"slow_speed_mps: must be > 0, got {slow_speed_mps!r}")
    margin = float(params.vehicle_length_m) + float(params.d_safe_m) if margin_m is None else float(margin_m)
    need = storage_needed_m(lead_dist_m, lead_speed_mps, t_rel_s, params, behind_blov, behind_krauss,
                            arrivals_blov_per_s, arrivals_krauss_per_s)
    need = np.where(np.asarray(lead_speed_mps, dtype=float) < slow_speed_mps, need, 0.0)
    available = float(approach_length_m) - margin
    if not need.size:
        return StorageCheck(True, 0.0, 0.0, available)
    k = int(np.argmax(need))
    worst = float(need[k])
    return StorageCheck(worst <= available, worst, float(np.asarray(t_rel_s, dtype=float)[k]), available)
