"""The coming green windows of one link of a traffic light in the running simulation.

SUMO has no "time to green" getter: :func:`link_green_windows` reads the running program's phases
(``trafficlight.getAllProgramLogics``, ``getProgram``, ``getPhase``, ``getNextSwitch``) and walks them
with the pure :func:`sumo_scenarios.signal_program.walk_green_windows` for the link index that
``vehicle.getNextTLS`` reports. Reading a program from a network file is
:func:`sumo_scenarios.signal_program.read_signal_program`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sumo_scenarios.signal_program import GREEN_STATES, walk_green_windows

__all__ = ["GREEN_STATES", "SignalInfo", "link_green_windows", "vehicle_green_windows", "walk_green_windows"]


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


def _program_state(sim: Any, tls_id: str) -> tuple[list[tuple[float, str]], int, float, float]:
    """(phases of the running program, current phase, its end [s], now [s]) from SUMO."""
    tl = sim.trafficlight
    program = tl.getProgram(tls_id)
    logics = tl.getAllProgramLogics(tls_id)
    logic = next((lg for lg in logics if lg.programID == program), logics[0])
    phases = [(float(p.duration), p.state) for p in logic.phases]
    return phases, int(tl.getPhase(tls_id)), float(tl.getNextSwitch(tls_id)), float(sim.simulation.getTime())


def link_green_windows(sim: Any, tls_id: str, link_index: int, count: int = 3) -> SignalInfo:
    """:class:`SignalInfo` of ``link_index`` of ``tls_id`` in the running simulation ``sim``.

    ``sim`` is the ``libsumo`` or ``traci`` module (or a traci connection). Call it on events (a
    platoon forms), not every step: it costs a handful of TraCI calls.
    """
    phases, current, next_switch, now = _program_state(sim, tls_id)
    windows = walk_green_windows(phases, current, next_switch, now, link_index, count)
    return SignalInfo(tls_id, link_index, now, tuple(windows), float(sum(d for d, _ in phases)))


def vehicle_green_windows(sim: Any, vehicle_id: str, tls_id: str | None = None,
                          count: int = 3) -> SignalInfo | None:
    """:class:`SignalInfo` of the vehicle's link at its next traffic light (``tls_id`` if given);
    None when the vehicle has no (such) traffic light ahead."""
    for tls, index, _dist, _state in sim.vehicle.getNextTLS(vehicle_id):
        if tls_id is None or tls == tls_id:
            return link_green_windows(sim, tls, int(index), count)
    return None
