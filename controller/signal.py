"""Signal timing of one link of a traffic light: when its next green starts and when it ends.

SUMO has no "time to green" getter: :func:`link_timing` walks the running program's phases from the
current one (``trafficlight.getAllProgramLogics``, ``getProgram``, ``getPhase``, ``getNextSwitch``) for
the link index that ``vehicle.getNextTLS`` reports. The walk itself is the pure function
:func:`walk_link_timing`, unit-testable without SUMO.

Green is ``G`` or ``g`` (yellow ``y``/``Y`` counts as not green): ``red_start_s`` is the first time the
link leaves green, so a plan that reaches the stop line before it never enters on yellow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

__all__ = ["LinkTiming", "walk_link_timing", "link_timing", "vehicle_link_timing", "GREEN_STATES",
           "SignalInfo", "walk_green_windows", "link_green_windows", "vehicle_green_windows"]

GREEN_STATES = frozenset("Gg")


@dataclass(frozen=True)
class LinkTiming:
    """Timing of one signal link, absolute simulation times [s]."""

    tls_id: str
    link_index: int
    now_s: float
    green_now: bool
    """The link shows green at ``now_s``."""
    green_start_s: float
    """Start of the current green (``now_s`` if green now) or of the next green; inf if never green."""
    red_start_s: float
    """End of that green (first non-green time after ``green_start_s``); inf if always green."""

    @property
    def time_to_green_s(self) -> float:
        return max(0.0, self.green_start_s - self.now_s)

    @property
    def time_to_red_s(self) -> float:
        return self.red_start_s - self.now_s


def _check_walk(who: str, phases: Sequence[tuple[float, str]], current_phase: int, link_index: int) -> None:
    if not phases:
        raise ValueError(f"{who}: empty phase list")
    if not 0 <= current_phase < len(phases):
        raise ValueError(f"{who}: current_phase {current_phase} outside 0..{len(phases) - 1}")
    for _, state in phases:
        if not 0 <= link_index < len(state):
            raise ValueError(f"{who}: link_index {link_index} outside the state {state!r}")


def walk_link_timing(phases: Sequence[tuple[float, str]], current_phase: int, next_switch_s: float,
                     now_s: float, link_index: int, max_cycles: int = 3) -> tuple[bool, float, float]:
    """Walk a cyclic phase list from the current phase; return ``(green_now, green_start, red_start)``.

    ``phases`` are ``(duration_s, state)`` pairs; the current phase ends at ``next_switch_s`` (absolute,
    as ``trafficlight.getNextSwitch`` returns it), the following phases last their durations. Times are
    absolute [s]; a link that never turns green (or never leaves it) within ``max_cycles`` gives inf.
    """
    _check_walk("walk_link_timing", phases, current_phase, link_index)
    n = len(phases)

    def green(k: int) -> bool:
        return phases[k % n][1][link_index] in GREEN_STATES

    green_now = green(current_phase)
    t = next_switch_s          # end of the phase being looked at
    k = current_phase
    green_start = now_s if green_now else math.inf
    red_start = math.inf
    for _ in range(max_cycles * n):
        k += 1
        is_green = green(k)
        if math.isinf(green_start):
            if is_green:
                green_start = t
        elif not is_green:
            red_start = t
            break
        t += float(phases[k % n][0])
    return green_now, float(green_start), float(red_start)


def _program_state(sim: Any, tls_id: str) -> tuple[list[tuple[float, str]], int, float, float]:
    """(phases of the running program, current phase, its end [s], now [s]) from SUMO."""
    tl = sim.trafficlight
    program = tl.getProgram(tls_id)
    logics = tl.getAllProgramLogics(tls_id)
    logic = next((lg for lg in logics if lg.programID == program), logics[0])
    phases = [(float(p.duration), p.state) for p in logic.phases]
    return phases, int(tl.getPhase(tls_id)), float(tl.getNextSwitch(tls_id)), float(sim.simulation.getTime())


def link_timing(sim: Any, tls_id: str, link_index: int) -> LinkTiming:
    """Timing of ``link_index`` of traffic light ``tls_id`` in the running simulation ``sim``.

    ``sim`` is the ``libsumo`` or ``traci`` module (or a traci connection). Call it on events (a
    platoon forms), not every step: it costs a handful of TraCI calls.
    """
    phases, current, next_switch, now = _program_state(sim, tls_id)
    green_now, green_start, red_start = walk_link_timing(phases, current, next_switch, now, link_index)
    return LinkTiming(tls_id, link_index, now, green_now, green_start, red_start)


def vehicle_link_timing(sim: Any, vehicle_id: str, tls_id: str | None = None) -> LinkTiming | None:
    """Timing of the link the vehicle will use at its next traffic light (``tls_id`` if given).

    None when the vehicle has no (such) traffic light ahead.
    """
    for tls, index, _dist, _state in sim.vehicle.getNextTLS(vehicle_id):
        if tls_id is None or tls == tls_id:
            return link_timing(sim, tls, int(index))
    return None


@dataclass(frozen=True)
class SignalInfo:
    """The coming green windows of one link, absolute simulation times [s]."""

    tls_id: str
    link_index: int
    now_s: float
    windows: tuple[tuple[float, float], ...]
    """(green start, red start) of the current green (start = now) and the following ones."""
    cycle_s: float
    """Sum of the program's phase durations [s] (the cycle of a fixed-time program)."""


def walk_green_windows(phases: Sequence[tuple[float, str]], current_phase: int, next_switch_s: float,
                       now_s: float, link_index: int, count: int = 3) -> list[tuple[float, float]]:
    """The next ``count`` green windows ``(start, end)`` of a link, walking the cyclic program.

    A window that is green at ``now_s`` starts at ``now_s``. Pure: the same inputs as
    :func:`walk_link_timing`.
    """
    _check_walk("walk_green_windows", phases, current_phase, link_index)
    n = len(phases)
    windows: list[tuple[float, float]] = []
    k = current_phase
    green = phases[k][1][link_index] in GREEN_STATES
    start = now_s if green else math.nan
    t = next_switch_s
    for _ in range((count + 2) * n):
        k = (k + 1) % n
        g = phases[k][1][link_index] in GREEN_STATES
        if g and not green:
            start = t
        elif green and not g:
            windows.append((float(start), float(t)))
            if len(windows) >= count:
                break
        green = g
        t += float(phases[k][0])
    return windows


def link_green_windows(sim: Any, tls_id: str, link_index: int, count: int = 3) -> SignalInfo:
    """:class:`SignalInfo` of ``link_index`` of ``tls_id`` in the running simulation ``sim``."""
    phases, current, next_switch, now = _program_state(sim, tls_id)
    windows = walk_green_windows(phases, current, next_switch, now, link_index, count)
    return SignalInfo(tls_id, link_index, now, tuple(windows), float(sum(d for d, _ in phases)))


def vehicle_green_windows(sim: Any, vehicle_id: str, tls_id: str | None = None,
                          count: int = 3) -> SignalInfo | None:
    """:class:`SignalInfo` of the vehicle's link at its next traffic light (``tls_id`` if given)."""
    for tls, index, _dist, _state in sim.vehicle.getNextTLS(vehicle_id):
        if tls_id is None or tls == tls_id:
            return link_green_windows(sim, tls, int(index), count)
    return None
