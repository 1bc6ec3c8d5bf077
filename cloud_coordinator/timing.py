"""Signal timing and the terminal time t_f of eq. 21-22.

Times are absolute simulation seconds. A :class:`SignalWindow` gives the start of the *next*
green and the start of the *next* red of the platoon's signal group, as seen at ``t_now``:

* ``next_red_start_s < next_green_start_s``: the light is green now (until the red);
* ``next_green_start_s < next_red_start_s``: the light is red (or amber) now; the coming green
  lasts from ``next_green_start_s`` to ``next_red_start_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

from .params import Params


class TerminalTimeError(ValueError):
    """The terminal time cannot be determined from the given inputs (message names the field)."""


@dataclass(frozen=True)
class SignalWindow:
    """Signal timing of one signal group (absolute seconds).

    Attributes:
        next_green_start_s: start of the next green phase [s] (after ``t_now``).
        next_red_start_s: start of the next red phase [s] (after ``t_now``).
        cycle_s: cycle length [s]; needed only when the platoon must wait a whole cycle.
    """

    next_green_start_s: float
    next_red_start_s: float
    cycle_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("next_green_start_s", "next_red_start_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise TerminalTimeError(f"SignalWindow.{name}: must be a finite number, got {value!r}")
        if self.next_green_start_s == self.next_red_start_s:
            raise TerminalTimeError("SignalWindow.next_red_start_s: must differ from next_green_start_s")
        if self.cycle_s is not None and (not math.isfinite(self.cycle_s) or self.cycle_s <= 0):
            raise TerminalTimeError(f"SignalWindow.cycle_s: must be finite and > 0, got {self.cycle_s!r}")
        if self.cycle_s is not None:
            span = abs(self.next_red_start_s - self.next_green_start_s)
            if span >= self.cycle_s:
                raise TerminalTimeError(
                    f"SignalWindow.cycle_s: {self.cycle_s} must exceed the green/red gap {span}")

    def green_now(self) -> bool:
        return self.next_red_start_s < self.next_green_start_s


class TerminalTime(NamedTuple):
    """Result of :func:`terminal_time`."""

    t_f_s: float
    """Terminal time t_f [s, absolute]: the lead reaches the stop line."""
    v_target_mps: float
    """Target (average) speed D / (t_f - t) [m/s] = v_high of eq. 22."""
    v_low_mps: float
    """Lower end of the feasible speed window [m/s]."""
    green_start_s: float
    """Start of the green window used [s]."""
    red_start_s: float
    """End of the green window used (start of the following red) [s]."""
    cycles_waited: int
    """Index of the green window used: 0 = the current green (green now) or the coming green
    (red now); 1 = the one after it; ..."""


def terminal_time(distance_m: float, t_now_s: float, signal: SignalWindow, v_star_mps: float,
                  params: Params, max_cycles: int = 3) -> TerminalTime:
    """t_f of eq. 22: the earliest arrival inside a green window at a speed within the window.

    ``[v_low, v_high] = [D/(r - t), D/(g - t)] ∩ [v_min, (v_max + v*)/2]``, ``v_target = v_high``
    and ``t_f = t + D / v_target``. Cases:

    * green now: the current green is the window with ``g = t`` (any speed up to the cap
      arrives inside it, so ``D/(g-t)`` is +inf); ``v_target`` is the cap if
      ``D/(r-t) <= cap``.
    * red now: the coming green ``[g, r]``.
    * empty window (the platoon cannot reach the line before the red even at the cap): the next
      green, one cycle later (needs ``signal.cycle_s``), up to ``max_cycles`` cycles.

    Raises :class:`TerminalTimeError` for a non-positive distance, a missing cycle length when
    one is needed, or no window within ``max_cycles``.
    """
    if not math.isfinite(distance_m) or distance_m <= 0:
        raise TerminalTimeError(f"distance_m: must be finite and > 0 (lead before the stop line), got {distance_m!r}")
    if not math.isfinite(t_now_s):
        raise TerminalTimeError(f"t_now_s: must be finite, got {t_now_s!r}")
    if not math.isfinite(v_star_mps) or v_star_mps <= 0:
        raise TerminalTimeError(f"v_star_mps: must be finite and > 0, got {v_star_mps!r}")
    v_cap = min(params.v_max_mps, 0.5 * (params.v_max_mps + v_star_mps))
    v_min = params.v_min_mps
    if signal.green_now():
        windows = [(t_now_s, signal.next_red_start_s)]
        first_full_green = signal.next_green_start_s
        green_len = None if signal.cycle_s is None else signal.cycle_s - (
            signal.next_green_start_s - signal.next_red_start_s)
    else:
        windows = []
        first_full_green = signal.next_green_start_s
        green_len = signal.next_red_start_s - signal.next_green_start_s
    # the green windows to try, in time order
    for c in range(max_cycles + 1):
        g = first_full_green + (c * signal.cycle_s if signal.cycle_s is not None else 0.0)
        if c > 0 and signal.cycle_s is None:
            break
        if green_len is None:
            break
        windows.append((g, g + green_len))
    tried_next = False
    for idx, (g, r) in enumerate(windows):
        if r <= t_now_s:
            continue
        v_low = max(distance_m / (r - t_now_s), v_min)
        v_high = v_cap if g <= t_now_s else min(distance_m / (g - t_now_s), v_cap)
        if v_low <= v_high and v_high > 0:
            return TerminalTime(t_now_s + distance_m / v_high, v_high, v_low, g, r, idx)
        tried_next = True
    if signal.cycle_s is None and (tried_next or not windows):
        raise TerminalTimeError(
            "signal.cycle_s: the coming green window is unreachable and the cycle length is "
            "unknown, so the next window cannot be computed")
    raise TerminalTimeError(f"max_cycles: no reachable green window within {max_cycles} cycles")


# --- whole-platoon timing: which green a platoon uses, and how much of it fits ----------------

class PlatoonTiming(NamedTuple):
    """Result of :func:`platoon_green_timing`: the lead's arrival window and the members it carries."""

    lead_earliest_s: float
    """Earliest lead arrival at the stop line inside the green [s] (start of eq. 22's window)."""
    lead_latest_s: float
    """Latest lead arrival [s] so that the last member crossing with it still clears the green."""
    tail_deadline_s: float
    """Latest crossing of the platoon's last member [s] (the green's end less the end margin)."""
    green_start_s: float
    red_start_s: float
    members: int
    """How many members (lead first) cross in this green; fewer than the platoon's = a cut."""
    window_index: int


def platoon_green_timing(windows: "Sequence[tuple[float, float]]", now_s: float,
                         earliest_s: "Sequence[float]", headway_time_s: float,
                         start_margin_s: float = 0.0, end_margin_s: float = 0.0) -> PlatoonTiming | None:
    """The first green window the platoon's lead can use, and how many members cross in it.

    The rules (docs/methods.md, "Whole-platoon timing"):

    * member ``j`` (lead = 0) cannot reach the stop line before ``earliest_s[j]`` (its own fastest
      approach from where it is; for the lead also the vehicle ahead plus a headway), nor, in a
      green that has not started yet, before the green's start plus ``start_margin_s``;
    * members cross at least one equilibrium headway time ``headway_time_s`` (d*/v*) apart;
    * the last member must cross ``end_margin_s`` before the green ends (a negative margin lets
      members cross that long into the yellow; the lead always arrives within the green);
    * a green that cannot take the whole platoon takes as many members as fit (at least the lead):
      the platoon is cut there and the rest waits for the next green;
    * a green the lead cannot reach at all is skipped.

    ``windows`` are (green start, green end) pairs in time order; a window green now starts at
    ``now_s``. Returns None when no window is usable.
    """
    members = len(earliest_s)
    if members < 1:
        raise TerminalTimeError("earliest_s: needs one time per member, the lead first")
    if not math.isfinite(headway_time_s) or headway_time_s <= 0:
        raise TerminalTimeError(f"headway_time_s: must be finite and > 0, got {headway_time_s!r}")
    for k, (g, r) in enumerate(windows):
        start = max(earliest_s[0], g + (start_margin_s if g > now_s + 1e-9 else 0.0))
        deadline = r - end_margin_s
        if start > min(r, deadline):    # the lead itself arrives within the green
            continue
        carried, t = 1, start
        while carried < members:
            t = max(t + headway_time_s, earliest_s[carried])
            if t > deadline + 1e-9:
                break
            carried += 1
        return PlatoonTiming(start, deadline - (carried - 1) * headway_time_s, deadline, g, r, carried, k)
    return None


#: SUMO's default stop offset before a stop line [m] (``jmStoplineGap``): a vehicle stopping for a
#: red light stops this far before the line.
SUMO_STOPLINE_GAP_M = 1.0


def red_light_margin_s(speed_mps: float, params: Params, step_s: float,
                       stopline_gap_m: float = SUMO_STOPLINE_GAP_M, decel_mps2: float | None = None) -> float:
    """How long after its green starts a vehicle must cross the stop line at ``speed_mps`` so that
    SUMO does not brake it for the red before [s].

    Until the light switches, SUMO keeps every vehicle able to stop ``stopline_gap_m`` before the
    line with its vType's decel b (``decel_mps2``; None: ``|params.a_min_mps2|``): at speed v, in steps of
    ``step_s``, at least about v^2 / 2b + v dt + gap from the line. A vehicle crossing at
    t_g + m at constant v is v m from the line at t_g, so m = v / 2b + dt + gap / v. With Table 1
    at v* = 11.7 m/s and 0.1 s steps: 1.16 s. Measured in the paper's phase sweep (docs/methods.md,
    "Green-start margin"): a lead planned to cross at the green's start was braked at b for the
    last second before it, and its platoon behind it braked in a wave.
    """
    v = float(speed_mps)
    if not (math.isfinite(v) and v > 0):
        raise TerminalTimeError(f"red_light_margin_s: speed must be finite and > 0 [m/s], got {speed_mps!r}")
    b = abs(float(params.a_min_mps2)) if decel_mps2 is None else float(decel_mps2)
    if not (math.isfinite(b) and b > 0):
        raise TerminalTimeError(f"red_light_margin_s: decel must be finite and > 0 [m/s^2], got {decel_mps2!r}")
    return v / (2.0 * b) + float(step_s) + float(stopline_gap_m) / v
