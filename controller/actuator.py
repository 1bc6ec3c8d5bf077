"""Speed commands through setSpeed with SUMO's safety checks on, and the count of overrides.

A command issued after step k sets the vehicle's speed for step k+1. At the next snapshot the actuator
compares the speed reached with the command: a difference above ``tol_mps`` means SUMO's checks (safe
speed, acceleration limits, right of way, red light; speedMode 31) overrode it, and is counted per
source (``blov``, a method name) and per vehicle. Each override is also given a cause
(:mod:`controller.override_causes`: the bound of SUMO's speed formula that the reached speed equals,
from SUMO's own follow and stop speeds), counted per source; nothing is computed for kept commands.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any, NamedTuple

from controller.override_causes import OverrideClassifier
from controller.snapshot import Snapshot

__all__ = ["Actuator", "CommandOutcome", "SAFE_SPEED_MODE"]

log = logging.getLogger(__name__)

#: speedMode with all of SUMO's checks on (safe speed, accel, decel, right of way, red light)
SAFE_SPEED_MODE = 31


class CommandOutcome(NamedTuple):
    """One resolved command (kept only when tracing)."""

    time_s: float
    """Time of the step in which the command was in force (end of that step)."""
    vehicle_id: str
    source: str
    speed_before_mps: float
    commanded_mps: float
    reached_mps: float
    accel_mps2: float
    overridden: bool



class Actuator:
    """Issues setSpeed / setLaneChangeMode and records overrides."""

    def __init__(self, sim: Any, tol_mps: float = 1e-3, trace: bool = False) -> None:
        self.sim = sim
        self.tol_mps = float(tol_mps)
        self.trace_enabled = trace
        self.trace: list[CommandOutcome] = []
        self.commands: Counter[str] = Counter()
        self.overrides: Counter[str] = Counter()
        self.overrides_by_vehicle: Counter[str] = Counter()
        self.commands_by_vehicle: Counter[str] = Counter()
        self.override_causes: dict[str, Counter[str]] = {}
        """source -> cause -> overridden commands (:mod:`controller.override_causes`)."""
        self.override_log: list[tuple[float, str, str, str]] = []
        """(time_s, vehicle_id, source, cause) of every override, kept only when tracing."""
        self.classifier = OverrideClassifier(sim, self.tol_mps)
        self._pending: dict[str, tuple[float, str]] = {}     # vid -> (commanded, source)
        self._moded: set[str] = set()
        self.holder: dict[str, str] = {}
        """vehicle id -> source of its standing speed command (SUMO keeps a setSpeed until released)."""
        self._snapshot: Snapshot | None = None
        self.last_overridden: set[str] = set()
        """Vehicles whose command of the previous step SUMO overrode (as of the last :meth:`bind`)."""
        self.last_override_causes: dict[str, str] = {}
        """vehicle id -> cause of the overrides of :attr:`last_overridden`."""

    def bind(self, snapshot: Snapshot) -> None:
        """Resolve the previous step's commands against ``snapshot`` and make it current."""
        vehicles = snapshot.vehicles
        tol = self.tol_mps
        prev_snapshot = self._snapshot
        prev = prev_snapshot.vehicles if prev_snapshot is not None else {}
        overridden_now: set[str] = set()
        causes_now: dict[str, str] = {}
        for vid, (commanded, source) in self._pending.items():
            v = vehicles.get(vid)
            if v is None:
                continue
            overridden = abs(v.speed_mps - commanded) > tol
            if overridden:
                overridden_now.add(vid)
                self.overrides[source] += 1
                self.overrides_by_vehicle[vid] += 1
                cause = self.classifier.classify(vid, commanded, v.speed_mps, prev_snapshot)
                causes_now[vid] = cause
                by_cause = self.override_causes.get(source)
                if by_cause is None:
                    by_cause = self.override_causes[source] = Counter()
                by_cause[cause] += 1
                if self.trace_enabled:
                    self.override_log.append((snapshot.time_s, vid, source, cause))
            if self.trace_enabled:
                before = prev[vid].speed_mps if vid in prev else float("nan")
                self.trace.append(CommandOutcome(snapshot.time_s, vid, source, before,
                                                 commanded, v.speed_mps, v.accel_mps2, overridden))
        self._pending = {}
        self.last_overridden = overridden_now
        self.last_override_causes = causes_now
        for vid in snapshot.arrived:
            self._moded.discard(vid)
            self.holder.pop(vid, None)
        if snapshot.arrived:
            self.classifier.forget(snapshot.arrived)
        self._snapshot = snapshot

    def command_speed(self, vehicle_id: str, speed_mps: float, source: str) -> None:
        """Command the speed of the next step (SUMO's safety checks stay on)."""
        if vehicle_id not in self._moded:
            self.sim.vehicle.setSpeedMode(vehicle_id, SAFE_SPEED_MODE)
            self._moded.add(vehicle_id)
        self.sim.vehicle.setSpeed(vehicle_id, speed_mps)
        self._pending[vehicle_id] = (float(speed_mps), source)
        self.holder[vehicle_id] = source
        self.commands[source] += 1
        self.commands_by_vehicle[vehicle_id] += 1

    def command_speeds(self, vehicle_ids: list[str], speeds_mps: list[float], source: str) -> None:
        """:meth:`command_speed` for many vehicles at once (the BLOV hot path)."""
        moded = self._moded
        set_speed = self.sim.vehicle.setSpeed
        pending = self._pending
        per_vehicle = self.commands_by_vehicle
        holder = self.holder
        for vid, v in zip(vehicle_ids, speeds_mps):
            if vid not in moded:
                self.sim.vehicle.setSpeedMode(vid, SAFE_SPEED_MODE)
                moded.add(vid)
            set_speed(vid, v)
            pending[vid] = (v, source)
            holder[vid] = source
            per_vehicle[vid] = per_vehicle.get(vid, 0) + 1
        self.commands[source] += len(vehicle_ids)

    def release(self, vehicle_id: str) -> None:
        """Hand the vehicle back to SUMO's car-following model."""
        self.sim.vehicle.setSpeed(vehicle_id, -1.0)
        self._pending.pop(vehicle_id, None)
        self.holder.pop(vehicle_id, None)

    def set_colour(self, vehicle_id: str, rgba: tuple[int, int, int, int]) -> None:
        """Colour a vehicle in sumo-gui (e.g. by its platoon role); no effect on the dynamics."""
        self.sim.vehicle.setColor(vehicle_id, rgba)

    def set_lane_change_mode(self, vehicle_id: str, mode: int) -> None:
        """E.g. 0 to forbid lane changes inside the CZ, 1621 (SUMO's default) to allow them again."""
        self.sim.vehicle.setLaneChangeMode(vehicle_id, int(mode))

    def summary(self) -> dict[str, Any]:
        """``commands`` and ``overrides`` per source, ``override_share`` (overrides / commands) per
        source with commands, and ``override_causes`` (cause -> count, per source with overrides)."""
        commands = dict(sorted(self.commands.items()))
        return {"commands": commands,
                "overrides": dict(sorted(self.overrides.items())),
                "override_share": {src: self.overrides.get(src, 0) / n for src, n in commands.items() if n},
                "override_causes": {src: dict(sorted(c.items()))
                                    for src, c in sorted(self.override_causes.items())}}
