"""Approach speed advice in the observation zone (OZ): arrive at the CZ ready for the green.

The paper controls CAVs only inside the CZ (300 m). A CAV that will meet a red has then 300 m to
absorb the wait, so its plan slows it deeply and accelerates it again; SUMO's GLOSA device, which
sees the light over the whole approach, absorbs the same wait with a shallower dip and saves more
fuel (docs/methods.md, "Approach advice in the OZ"). This module is the pure part of the
extension that closes that gap: when each vehicle of a lane crosses the stop line (a point queue
on the signal's green windows), and the constant speed at which a CAV still in the OZ reaches the
line at its crossing time instead of early. (Aiming instead at the arrival the CZ plan would
choose, behind its predicted queue, was measured too: 5.7 s later on average, and worse traffic:
docs/methods.md.)

Times are absolute simulation seconds; distances are to the stop line, > 0 before it.
"""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["advised_approach_speed", "earliest_arrival_s", "queue_crossing_times"]


def earliest_arrival_s(distance_m: float, speed_mps: float, v_cruise_mps: float,
                       a_max_mps2: float) -> float:
    """Shortest time [s] to cover ``distance_m`` from ``speed_mps``: full ``a_max_mps2`` up to
    ``v_cruise_mps``, then that speed."""
    d = max(0.0, float(distance_m))
    cap = max(float(v_cruise_mps), 1e-6)
    v0 = min(max(0.0, float(speed_mps)), cap)
    a = float(a_max_mps2)
    d_acc = (cap * cap - v0 * v0) / (2.0 * a)
    if d_acc >= d:
        return (-v0 + math.sqrt(v0 * v0 + 2.0 * a * d)) / a
    return (cap - v0) / a + (d - d_acc) / cap


def queue_crossing_times(now_s: float, distances_m: Sequence[float], speeds_mps: Sequence[float],
                         windows: Sequence[tuple[float, float]], headway_s: float,
                         v_cruise_mps: "float | Sequence[float]", a_max_mps2: float,
                         end_margin_s: float = 0.0) -> list[float]:
    """When each vehicle of one lane crosses the stop line, nearest the line first (point queue).

    A vehicle crosses no sooner than its own fastest approach (:func:`earliest_arrival_s` up to its
    ``v_cruise_mps``: one speed for all, or one per vehicle), one
    ``headway_s`` after the vehicle ahead of it, and only inside a green window (green start,
    green end): one it would reach later than ``end_margin_s`` before the window's end (negative:
    into the yellow) waits for the next window. Past the last window it is given its unconstrained
    time (the caller knows no later green). ``windows`` are in time order; one green now starts at
    or before ``now_s``.
    """
    if len(distances_m) != len(speeds_mps):
        raise ValueError("distances_m and speeds_mps: one entry per vehicle each")
    if not math.isfinite(headway_s) or headway_s <= 0:
        raise ValueError(f"headway_s: must be finite and > 0, got {headway_s!r}")
    cruise = ([float(v_cruise_mps)] * len(distances_m) if isinstance(v_cruise_mps, (int, float))
              else list(v_cruise_mps))
    if len(cruise) != len(distances_m):
        raise ValueError("v_cruise_mps: one speed, or one per vehicle")
    out: list[float] = []
    previous = -math.inf
    for d, v, cap in zip(distances_m, speeds_mps, cruise):
        t = max(now_s + earliest_arrival_s(d, v, cap, a_max_mps2), previous + headway_s)
        for g, r in windows:
            if t <= r - end_margin_s + 1e-9:
                t = max(t, g)
                break
        out.append(t)
        previous = t
    return out


def advised_approach_speed(distance_m: float, now_s: float, crossing_s: float,
                           free_speed_mps: float, min_speed_mps: float,
                           tolerance_mps: float = 0.5) -> float | None:
    """The constant speed [m/s] that reaches the stop line at ``crossing_s`` instead of early, or
    None when the vehicle need not slow down (that speed is within ``tolerance_mps`` of its free
    speed, or it is late already). Never below ``min_speed_mps``: crawling far upstream would hold
    up the traffic behind, and the CZ plan absorbs what is left."""
    remaining = crossing_s - now_s
    if remaining <= 1e-6 or distance_m <= 0:
        return None
    v = distance_m / remaining
    if v >= free_speed_mps - tolerance_mps:
        return None
    return max(float(min_speed_mps), v)
