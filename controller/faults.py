"""Fault injection for reliability tests: faults in the vehicles and in the state link to the coordinator.

Enabled by the run option ``faults`` (a table in ``--config``, or ``RunConfig(faults={...})``); every
key is optional and an unknown key is an error naming it:

================================  =====================================================================
key                               effect
================================  =====================================================================
``remove_member_at_s``            at this time, remove one platoon member from the simulation: a guided
                                  vehicle of an active platoon when the method has one, else the
                                  nearest HDV behind a CAV in a CZ (retried each step until one exists)
``stop_cav_at_s``                 at this time, stop one CAV in a CZ (platoon lead preferred):
                                  ``setSpeed(0)`` with SUMO's checks on, re-issued after the method's
                                  command every step for ``stop_duration_s`` (default 5 s), then released
``teleport_cav_at_s``             at this time, move one CAV in a CZ forward on its lane by up to
                                  ``teleport_distance_m`` (default 30 m), never closer to its leader
                                  than a safe gap (``moveTo``; not a SUMO jam teleport)
``lane_change_into_cz_at_s``      at this time, make one vehicle in a CZ of a multi-lane approach change
                                  lane into the neighbouring lane's CZ (``changeLane``, SUMO's safety
                                  checks on); needs an approach with >= 2 lanes
``state_loss_fraction``           in [0, 1): each vehicle's state update to the method (the coordinator)
                                  is lost with this probability per step; the method then plans from
                                  that vehicle's last delivered state (or does not see it at all)
``state_latency_s``               >= 0: the method sees the state of this long ago (the newest snapshot at
                                  least this old); signal state and zone members are delayed alike
``seed``                          integer seed of the loss draws and of the vehicle choices (default 0)
================================  =====================================================================

State loss and latency sit between the snapshot and the method only: the BLOV step, the recorder,
the override counting and SUMO's own safety checks keep using the live state. The method's speed
commands for a vehicle that no longer exists in the live state are dropped (counted), so a stale
plan never reaches SUMO as an exception. What happened is counted in ``metrics.json["faults"]``.
"""

from __future__ import annotations

import logging
import math
import random
from collections import deque
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping

from controller.errors import ConfigError
from sumo_scenarios._io import unknown_key

__all__ = ["FaultSpec", "FaultInjector", "GuardedActuator", "parse_faults"]

log = logging.getLogger(__name__)

_CZ = "CZ"
_CAV = "CAV"
_HDV = "HDV"


@dataclass(frozen=True)
class FaultSpec:
    """What to inject (see the module docstring). Times are simulation times [s]."""

    remove_member_at_s: float | None = None
    stop_cav_at_s: float | None = None
    stop_duration_s: float = 5.0
    teleport_cav_at_s: float | None = None
    teleport_distance_m: float = 30.0
    lane_change_into_cz_at_s: float | None = None
    state_loss_fraction: float = 0.0
    state_latency_s: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ConfigError:
            return ConfigError(f"faults.{name}: {why}, got {getattr(self, name)!r}")

        for name in ("remove_member_at_s", "stop_cav_at_s", "teleport_cav_at_s", "lane_change_into_cz_at_s"):
            v = getattr(self, name)
            if v is not None and (not _is_number(v) or not math.isfinite(v) or v < 0):
                raise bad(name, "expected a finite number >= 0 or null")
        for name in ("stop_duration_s", "teleport_distance_m"):
            v = getattr(self, name)
            if not _is_number(v) or not math.isfinite(v) or v <= 0:
                raise bad(name, "expected a finite number > 0")
        v = self.state_loss_fraction
        if not _is_number(v) or not 0.0 <= v < 1.0:
            raise bad("state_loss_fraction", "expected a number in [0, 1)")
        v = self.state_latency_s
        if not _is_number(v) or not math.isfinite(v) or v < 0:
            raise bad("state_latency_s", "expected a finite number >= 0")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise bad("seed", "expected an integer")

    @property
    def degrades_state(self) -> bool:
        return self.state_loss_fraction > 0 or self.state_latency_s > 0

    @property
    def any(self) -> bool:
        return self.degrades_state or any(getattr(self, n) is not None for n in (
            "remove_member_at_s", "stop_cav_at_s", "teleport_cav_at_s", "lane_change_into_cz_at_s"))


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def parse_faults(values: Mapping[str, Any] | FaultSpec | None, source: str = "faults") -> FaultSpec | None:
    """A :class:`FaultSpec` from a mapping (the ``faults`` run option); None/empty -> None."""
    if values is None:
        return None
    if isinstance(values, FaultSpec):
        return values if values.any else None
    if not isinstance(values, Mapping):
        raise ConfigError(f"{source}: expected a table of fault settings, got {type(values).__name__}")
    key = unknown_key(values, FaultSpec)
    if key is not None:
        known = ", ".join(sorted(f.name for f in fields(FaultSpec)))
        raise ConfigError(f"{source}: unknown key {key!r} (known: {known})")
    spec = FaultSpec(**dict(values))
    return spec if spec.any else None


class GuardedActuator:
    """The method's view of the actuator: commands for vehicles absent from the live state are dropped.

    Everything else is delegated to the real :class:`~controller.actuator.Actuator`.
    """

    def __init__(self, actuator: Any, injector: "FaultInjector") -> None:
        self._actuator = actuator
        self._injector = injector

    def __getattr__(self, name: str) -> Any:
        return getattr(self._actuator, name)

    def _live(self, vid: str) -> bool:
        live = self._injector.live
        return live is not None and vid in live.vehicles

    def command_speed(self, vehicle_id: str, speed_mps: float, source: str) -> None:
        if self._live(vehicle_id):
            self._actuator.command_speed(vehicle_id, speed_mps, source)
        else:
            self._injector.counts["commands_dropped_stale"] += 1

    def command_speeds(self, vehicle_ids: list[str], speeds_mps: list[float], source: str) -> None:
        keep = [(v, s) for v, s in zip(vehicle_ids, speeds_mps) if self._live(v)]
        self._injector.counts["commands_dropped_stale"] += len(vehicle_ids) - len(keep)
        if keep:
            self._actuator.command_speeds([v for v, _ in keep], [s for _, s in keep], source)

    def release(self, vehicle_id: str) -> None:
        if self._live(vehicle_id):
            self._actuator.release(vehicle_id)
        else:
            self._injector.counts["releases_dropped_stale"] += 1

    def set_lane_change_mode(self, vehicle_id: str, mode: int) -> None:
        if self._live(vehicle_id):
            self._actuator.set_lane_change_mode(vehicle_id, mode)


class FaultInjector:
    """Applies a :class:`FaultSpec` inside :class:`~controller.plugin.ControllerListener`.

    Per step: :meth:`method_view` (degraded snapshot for the method) before the method runs, then
    :meth:`apply` (vehicle faults) after the method's commands.
    """

    def __init__(self, sim: Any, spec: FaultSpec) -> None:
        self.sim = sim
        self.spec = spec
        self._rng = random.Random(spec.seed)
        self._exc = getattr(sim, "TraCIException", RuntimeError)
        self.live = None
        self._history: deque = deque()
        self._known: dict[str, Any] = {}
        self._stopped: dict[str, float] = {}          # vid -> release time
        self._done: set[str] = set()
        self.events: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {
            "state_updates": 0, "state_updates_lost": 0, "vehicles_unseen_by_method": 0,
            "stale_steps": 0, "commands_dropped_stale": 0, "releases_dropped_stale": 0,
            "members_removed": 0, "cavs_stopped": 0, "cavs_teleported": 0, "lane_changes_requested": 0,
            "lane_changes_done": 0,
        }
        self._lane_change: tuple[str, str] | None = None   # (vid, target lane)
        self.guarded_actuator: GuardedActuator | None = None

    # -- state link ---------------------------------------------------------------------------
    def method_view(self, snap: Any, actuator: Any) -> tuple[Any, Any]:
        """(snapshot, actuator) for the method this step; unchanged without state faults."""
        self.live = snap
        if not self.spec.degrades_state:
            return snap, actuator
        if self.guarded_actuator is None:
            self.guarded_actuator = GuardedActuator(actuator, self)
        latency = self.spec.state_latency_s
        self._history.append(snap)
        base = snap
        if latency > 0:
            # the newest snapshot at least `latency` old; before that exists, the oldest one
            while len(self._history) > 1 and self._history[1].time_s <= snap.time_s - latency + 1e-9:
                self._history.popleft()
            base = self._history[0]
            if base is not snap:
                self.counts["stale_steps"] += 1
        else:
            self._history.clear()
        loss = self.spec.state_loss_fraction
        vehicles: dict[str, Any] = {}
        for vid, state in base.vehicles.items():
            self.counts["state_updates"] += 1
            if loss > 0 and self._rng.random() < loss:
                self.counts["state_updates_lost"] += 1
                old = self._known.get(vid)
                if old is None:
                    self.counts["vehicles_unseen_by_method"] += 1
                    continue
                vehicles[vid] = old
            else:
                self._known[vid] = state
                vehicles[vid] = state
        for vid in base.arrived:
            self._known.pop(vid, None)
        for vid in [v for v in self._known if v not in base.vehicles]:
            del self._known[vid]
        view = replace(base, time_s=snap.time_s, step_length_s=snap.step_length_s, vehicles=vehicles)
        return view, self.guarded_actuator

    # -- vehicle faults -----------------------------------------------------------------------
    def _event(self, kind: str, t: float, vid: str, **extra: Any) -> None:
        self.events.append({"t_s": round(t, 3), "fault": kind, "vehicle": vid, **extra})
        log.info("t=%.1f fault %s on %s %s", t, kind, vid, extra or "")

    def _due(self, key: str, t: float) -> bool:
        at = getattr(self.spec, key)
        return at is not None and key not in self._done and t + 1e-9 >= at

    def apply(self, snap: Any, actuator: Any, method: Any) -> None:
        """Inject the vehicle faults due at ``snap.time_s`` (after the method's commands)."""
        t = snap.time_s
        vehicles = snap.vehicles
        if self._due("remove_member_at_s", t):
            vid = self._member_to_remove(snap, method)
            if vid is not None:
                self._try(lambda: self._remove(vid), "remove_member_at_s", t, vid, "members_removed")
        if self._due("stop_cav_at_s", t):
            vid = self._cav_in_cz(snap, method)
            if vid is not None:
                self._stopped[vid] = t + self.spec.stop_duration_s
                self._done.add("stop_cav_at_s")
                self.counts["cavs_stopped"] += 1
                self._event("stop_cav", t, vid, duration_s=self.spec.stop_duration_s)
        for vid, until in list(self._stopped.items()):
            if vid not in vehicles:
                del self._stopped[vid]
            elif t + 1e-9 >= until:
                del self._stopped[vid]
                actuator.release(vid)
            else:
                actuator.command_speed(vid, 0.0, "fault_stop")
        if self._due("teleport_cav_at_s", t):
            self._teleport(snap, method, t)
        if self._due("lane_change_into_cz_at_s", t):
            self._request_lane_change(snap, t)
        if self._lane_change is not None:
            vid, target = self._lane_change
            v = vehicles.get(vid)
            if v is None:
                self._lane_change = None
            elif v.lane == target:
                self.counts["lane_changes_done"] += 1
                self._event("lane_change_done", t, vid, lane=target)
                self._lane_change = None

    def _remove(self, vid: str) -> None:
        # drop the controller's subscription first: a subscribed vehicle removed by TraCI makes the
        # next libsumo step fail on the stale subscription
        self.sim.vehicle.unsubscribe(vid)
        self.sim.vehicle.remove(vid)

    def _try(self, action, key: str, t: float, vid: str, counter: str, **extra: Any) -> bool:
        try:
            action()
        except self._exc as exc:
            log.warning("t=%.1f fault %s on %s failed: %s", t, key, vid, exc)
            return False
        self._done.add(key)
        self.counts[counter] += 1
        self._event(key.replace("_at_s", ""), t, vid, **extra)
        return True

    @staticmethod
    def _platoons(method: Any) -> list[Any]:
        active = getattr(method, "active", None)
        return list(active.values()) if isinstance(active, dict) else []

    def _member_to_remove(self, snap: Any, method: Any) -> str | None:
        vehicles = snap.vehicles
        for act in self._platoons(method):
            guided = [g for g in getattr(act, "guided_ids", ()) if g in vehicles]
            if guided:
                return guided[len(guided) // 2]
        # no platoon: an HDV directly behind a CAV in a CZ
        for v in sorted(vehicles.values(), key=lambda s: s.id):
            if v.kind == _HDV and v.zone == _CZ and v.leader_id in vehicles \
                    and vehicles[v.leader_id].kind == _CAV:
                return v.id
        return None

    def _cav_in_cz(self, snap: Any, method: Any) -> str | None:
        vehicles = snap.vehicles
        for act in self._platoons(method):
            lead = getattr(act, "lead_id", None)
            if lead in vehicles and vehicles[lead].zone == _CZ:
                return lead
        cavs = sorted(v.id for v in vehicles.values() if v.kind == _CAV and v.zone == _CZ)
        return cavs[0] if cavs else None

    def _teleport(self, snap: Any, method: Any, t: float) -> None:
        vehicles = snap.vehicles
        candidates = []
        first = self._cav_in_cz(snap, method)
        if first is not None:
            candidates.append(first)
        candidates += sorted(v.id for v in vehicles.values()
                             if v.kind == _CAV and v.zone == _CZ and v.id != first)
        for vid in candidates:
            v = vehicles[vid]
            lane_len = float(self.sim.lane.getLength(v.lane))
            room = lane_len - v.lane_pos_m - 1.0
            if math.isfinite(v.headway_front_m):
                # keep a gap of minGap + 2 s at the current speed + the leader's length to the leader
                room = min(room, v.headway_front_m - v.length_m - v.min_gap_m - 2.0 * v.speed_mps - 5.0)
            dist = min(self.spec.teleport_distance_m, room)
            if dist < 5.0:
                continue
            new_pos = v.lane_pos_m + dist
            if self._try(lambda: self.sim.vehicle.moveTo(vid, v.lane, new_pos), "teleport_cav_at_s", t, vid,
                         "cavs_teleported", lane=v.lane, from_pos_m=round(v.lane_pos_m, 2),
                         to_pos_m=round(new_pos, 2)):
                return

    def _request_lane_change(self, snap: Any, t: float) -> None:
        """Ask one CZ vehicle to move into the neighbouring lane's CZ, preferring the busiest target."""
        options = []
        for v in sorted(snap.vehicles.values(), key=lambda s: s.id):
            if v.zone != _CZ or not v.lane or v.lane.startswith(":"):
                continue
            edge, _, idx = v.lane.rpartition("_")
            try:
                index = int(idx)
                n_lanes = int(self.sim.edge.getLaneNumber(edge))
            except (ValueError, self._exc):
                continue
            if n_lanes < 2:
                continue
            target = index + 1 if index + 1 < n_lanes else index - 1
            target_lane = f"{edge}_{target}"
            busy = sum(1 for w in snap.vehicles.values() if w.lane == target_lane and w.zone == _CZ)
            options.append((-busy, v.id, target, target_lane))
        for neg_busy, vid, target, target_lane in sorted(options):
            try:
                self.sim.vehicle.setLaneChangeMode(vid, 1621)
                self.sim.vehicle.changeLane(vid, target, 5.0)
            except self._exc as exc:
                log.warning("t=%.1f fault lane_change_into_cz on %s failed: %s", t, vid, exc)
                continue
            self._done.add("lane_change_into_cz_at_s")
            self.counts["lane_changes_requested"] += 1
            self._lane_change = (vid, target_lane)
            self._event("lane_change_into_cz", t, vid, from_lane=snap.vehicles[vid].lane, to_lane=target_lane,
                        target_lane_vehicles=-neg_busy)
            return

    def summary(self) -> dict[str, Any]:
        """The ``faults`` entry of metrics.json: the spec, counters and the injected events in order."""
        pending = sorted(k for k in ("remove_member_at_s", "stop_cav_at_s", "teleport_cav_at_s",
                                     "lane_change_into_cz_at_s")
                         if getattr(self.spec, k) is not None and k not in self._done)
        return {"spec": {f.name: getattr(self.spec, f.name) for f in fields(self.spec)},
                **self.counts, "not_injected": pending, "events": self.events}
