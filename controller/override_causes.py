"""Why SUMO overrode a speed command, from SUMO's own car-following functions.

With speedMode 31 SUMO moves a commanded vehicle at (SUMO 1.28, ``MSCFModel::finalizeSpeed`` and the
TraCI speed influencer)::

    v_next = clip(min(command, v_safe), v - decel * dt, min(v + accel * dt, speed limit))

where ``v_safe`` is the lowest of the safe speeds SUMO plans with: behind the leader (the
car-following model's follow speed), before a stop line it may not pass (a red or yellow light, a link
without right of way), and the speed limits ahead. :class:`OverrideClassifier` rebuilds the bounds of
that formula for one overridden command from the state the command was issued in (the previous
:class:`~controller.snapshot.Snapshot`), asks SUMO for the model-dependent ones
(``vehicle.getFollowSpeed``, ``vehicle.getStopSpeed``, the vType's accel/decel/maxSpeed), and names the
bound that equals the speed SUMO reached (within the actuator's tolerance). When SUMO reached
``v - decel * dt``, below the command, it braked at the decel limit for a safe speed lower still: the
lowest stop-line or leader bound below the reached speed is the cause. On the bundled scenario every
bound found matched SUMO's speed to 1e-12 m/s.

``accel_limit``
    ``v + accel * dt``: the command asked for more acceleration than the vType's ``accel``.
``decel_limit``
    ``v - decel * dt``: the command asked for harder braking than the vType's ``decel`` (SUMO was
    faster than commanded).
``speed_limit``
    the lane's speed limit times the vehicle's speed factor (read once per vehicle), or the vType's
    ``maxSpeed``.
``leader_safe_speed``
    the follow speed behind the leader (for Krauss: the safe speed with the vType's ``tau`` and
    ``decel``).
``red_light``
    SUMO's stop speed (``vehicle.getStopSpeed``) before the controlled junction's stop line, less
    SUMO's stop offset (``jmStoplineGap``, 1 m by default), while the vehicle's link was red, yellow
    (one it can still stop for) or red-yellow.
``junction``
    the stop speed before the stop line while the link was green (no foe let it pass) or green without
    priority or off (yielding), or an unexplained override on an internal lane of a junction (right of
    way inside it).
``other``
    none of these bounds equals the speed reached (e.g. a foe or a lane-change partner, a lower speed
    limit ahead, a stop).
``unobserved``
    the command's vehicle was not in the previous snapshot, so its state is unknown.

When several bounds equal the reached speed, the first in the order above wins (SUMO's follow and
stop speeds are themselves capped at ``v + accel * dt``). Nothing is computed for commands SUMO kept.
"""

from __future__ import annotations

import logging
import math
from typing import Any, Iterable, Iterator, NamedTuple

from controller.snapshot import Snapshot, SnapshotVehicle

__all__ = ["ACCEL_LIMIT", "DECEL_LIMIT", "SPEED_LIMIT", "RED_LIGHT", "JUNCTION", "LEADER_SAFE_SPEED", "OTHER",
           "UNOBSERVED", "CAUSES", "RED_STATES", "DEFAULT_STOPLINE_GAP_M", "OverrideClassifier"]

log = logging.getLogger(__name__)

ACCEL_LIMIT = "accel_limit"
DECEL_LIMIT = "decel_limit"
SPEED_LIMIT = "speed_limit"
RED_LIGHT = "red_light"
JUNCTION = "junction"
LEADER_SAFE_SPEED = "leader_safe_speed"
OTHER = "other"
UNOBSERVED = "unobserved"
#: every cause, in the order of precedence when several bounds explain the speed reached
CAUSES = (ACCEL_LIMIT, DECEL_LIMIT, SPEED_LIMIT, LEADER_SAFE_SPEED, RED_LIGHT, JUNCTION, OTHER, UNOBSERVED)

#: link states SUMO stops for as a red light with speedMode bit 4 (red, yellow, red-yellow)
RED_STATES = frozenset("ryu")


#: SUMO's default jmStoplineGap: a vehicle stops this far before a red light's stop line [m]
DEFAULT_STOPLINE_GAP_M = 1.0
#: SUMO's POSITION_EPS [m]: the smallest stop offset
POSITION_EPS_M = 0.1
#: SUMO's default ``--tls.yellow.min-decel`` [m/s^2]
DEFAULT_YELLOW_MIN_DECEL_MPS2 = 3.0


class _TypeDynamics(NamedTuple):
    accel_mps2: float
    decel_mps2: float
    emergency_decel_mps2: float
    max_speed_mps: float
    stopline_gap_m: float
    """jmStoplineGap: the stop offset before a red or yellow light, and before a priority link."""


class OverrideClassifier:
    """Names the cause of one overridden command (see the module docstring).

    ``sim`` is the ``libsumo`` or ``traci`` module (or a traci connection); ``tol_mps`` is how close a
    bound must be to the reached speed to explain it (the actuator's override tolerance).
    """

    def __init__(self, sim: Any, tol_mps: float) -> None:
        self.sim = sim
        self.tol_mps = float(tol_mps)
        self._types: dict[str, _TypeDynamics] = {}
        self._lane_speed: dict[str, float] = {}
        self._options: tuple[bool, float] | None = None
        self._speed_factor: dict[str, float] = {}

    def forget(self, vehicle_ids: Iterable[str]) -> None:
        """Drop what is cached about vehicles that have left the simulation."""
        for vid in vehicle_ids:
            self._speed_factor.pop(vid, None)

    def _dynamics(self, type_id: str) -> _TypeDynamics:
        dyn = self._types.get(type_id)
        if dyn is None:
            vt = self.sim.vehicletype
            gap = _float_or(vt.getParameter(type_id, "junctionModel.jmStoplineGap"), DEFAULT_STOPLINE_GAP_M)
            dyn = self._types[type_id] = _TypeDynamics(
                float(vt.getAccel(type_id)), float(vt.getDecel(type_id)), float(vt.getEmergencyDecel(type_id)),
                float(vt.getMaxSpeed(type_id)), gap)
        return dyn

    def _sim_options(self) -> tuple[bool, float]:
        """(ballistic position update, ``--tls.yellow.min-decel``), read once."""
        if self._options is None:
            get = self.sim.simulation.getOption
            try:
                ballistic = str(get("step-method.ballistic")).strip().lower() in ("true", "1")
                yellow = _float_or(get("tls.yellow.min-decel"), DEFAULT_YELLOW_MIN_DECEL_MPS2)
            except Exception:   # a TraCI server without getOption: SUMO's defaults
                log.debug("simulation.getOption unavailable: assuming Euler steps and SUMO's yellow decel")
                ballistic, yellow = False, DEFAULT_YELLOW_MIN_DECEL_MPS2
            self._options = (ballistic, yellow)
        return self._options

    def classify(self, vehicle_id: str, commanded_mps: float, reached_mps: float,
                 previous: Snapshot | None) -> str:
        """The cause of SUMO reaching ``reached_mps`` instead of ``commanded_mps``.

        ``previous`` is the snapshot the command was issued after (the vehicle's state at the start of
        the step SUMO executed it in).
        """
        v = previous.vehicles.get(vehicle_id) if previous is not None else None
        if v is None:
            return UNOBSERVED
        tol = self.tol_mps
        dyn = self._dynamics(v.type_id)
        v_min = max(0.0, v.speed_mps - dyn.decel_mps2 * previous.step_length_s)
        if reached_mps > commanded_mps:
            # only the deceleration bound raises a command
            return DECEL_LIMIT if abs(reached_mps - v_min) <= tol else OTHER
        braked_fully = abs(reached_mps - v_min) <= tol
        lowest: tuple[float, str] | None = None
        for cause, bound, binds_below in self._upper_bounds(v, previous):
            if abs(bound - reached_mps) <= tol:
                return cause
            if braked_fully and binds_below and bound < reached_mps and (lowest is None or bound < lowest[0]):
                lowest = (bound, cause)
        if lowest is not None:      # a safe speed below v - decel * dt, SUMO braking at the decel limit
            return lowest[1]
        if v.lane.startswith(":"):
            return JUNCTION
        return OTHER

    def bounds(self, vehicle_id: str, previous: Snapshot) -> dict[str, float]:
        """Every speed bound of the vehicle's next step by cause, from the state in ``previous``
        (for analysis and tests; :meth:`classify` computes them only as far as needed)."""
        v = previous.vehicles[vehicle_id]
        dyn = self._dynamics(v.type_id)
        out = {DECEL_LIMIT: max(0.0, v.speed_mps - dyn.decel_mps2 * previous.step_length_s)}
        for cause, bound, _ in self._upper_bounds(v, previous):
            out[cause] = bound
        return out

    def _upper_bounds(self, v: SnapshotVehicle, prev: Snapshot) -> Iterator[tuple[str, float, bool]]:
        """(cause, speed bound, may bind below the decel limit) in order of precedence, computed
        one at a time."""
        sim = self.sim
        dyn = self._dynamics(v.type_id)
        yield ACCEL_LIMIT, v.speed_mps + dyn.accel_mps2 * prev.step_length_s, False
        lane_speed = self._lane_speed.get(v.lane)
        if lane_speed is None:
            lane_speed = self._lane_speed[v.lane] = float(sim.lane.getMaxSpeed(v.lane))
        factor = self._speed_factor.get(v.id)
        if factor is None:
            factor = self._speed_factor[v.id] = float(sim.vehicle.getSpeedFactor(v.id))
        yield SPEED_LIMIT, min(dyn.max_speed_mps, lane_speed * factor), False
        lead = self._leader_bound(v, prev)
        if lead is not None:
            yield LEADER_SAFE_SPEED, lead, True
        stop = self._stop_line(v, prev, dyn)
        if stop is not None:
            yield stop

    def _stop_line(self, v: SnapshotVehicle, prev: Snapshot,
                   dyn: _TypeDynamics) -> tuple[str, float, bool] | None:
        """SUMO's stop speed before the controlled junction's stop line, from the vehicle's link state
        in ``prev``: ``red_light`` (red, yellow, red-yellow), ``junction`` (other states; only an exact
        match counts for a priority green, which SUMO passes unless a foe blocks it)."""
        seen = v.dist_to_stop_m
        if not (seen > 0.0) or not prev.tls_state:
            return None
        sim = self.sim
        index = -1
        for tls_id, link_index, _dist, _state in sim.vehicle.getNextTLS(v.id):
            if tls_id == prev.tls_id:
                index = int(link_index)
                break
        if not 0 <= index < len(prev.tls_state):
            return None
        state = prev.tls_state[index]
        red = state in RED_STATES
        ballistic, yellow_decel = self._sim_options()
        stop_decel = max(min(yellow_decel, dyn.emergency_decel_mps2), dyn.decel_mps2) if red \
            else dyn.decel_mps2
        brake_gap = _brake_gap_m(v.speed_mps, stop_decel, prev.step_length_s, ballistic)
        if state == "y" and seen < brake_gap:
            return None         # SUMO drives on through a yellow it cannot stop for
        # SUMO's stop offset: jmStoplineGap before a red or a priority link, POSITION_EPS before a minor
        # one, shortened so as not to need more than the stop deceleration, at least POSITION_EPS
        offset = dyn.stopline_gap_m if red or state == "G" else POSITION_EPS_M
        if seen >= brake_gap:
            offset = min(offset, seen - brake_gap)
        offset = max(POSITION_EPS_M, offset)
        speed = float(sim.vehicle.getStopSpeed(v.id, v.speed_mps, max(0.0, seen - offset)))
        return (RED_LIGHT if red else JUNCTION), speed, state != "G"

    def _leader_bound(self, v: SnapshotVehicle, prev: Snapshot) -> float | None:
        """The car-following model's follow speed behind the snapshot's leader, None without one."""
        leader = v.leader_id
        if not leader or not math.isfinite(v.headway_front_m):
            return None
        sim = self.sim
        lv = prev.vehicles.get(leader)
        try:
            if lv is not None:
                length, speed = lv.length_m, lv.speed_mps
                decel = self._dynamics(lv.type_id).decel_mps2
            else:       # not observed: its speed before the step from its speed and acceleration now
                length = float(sim.vehicle.getLength(leader))
                speed = float(sim.vehicle.getSpeed(leader)) - float(sim.vehicle.getAcceleration(leader)) \
                    * prev.step_length_s
                decel = float(sim.vehicle.getDecel(leader))
        except Exception:   # libsumo.TraCIException / traci.TraCIException: the leader has left
            log.debug("leader %s of %s left before its override was classified", leader, v.id)
            return None
        gap = v.headway_front_m - v.min_gap_m - length      # headway_from_leader_gap, inverted
        return float(sim.vehicle.getFollowSpeed(v.id, v.speed_mps, gap, speed, decel, leader))


def _brake_gap_m(speed_mps: float, decel_mps2: float, step_s: float, ballistic: bool) -> float:
    """SUMO's braking distance from ``speed_mps`` at ``decel_mps2`` with no reaction time
    (``MSCFModel::brakeGap``): the sum of the Euler steps' distances, or v^2 / 2b for ballistic steps."""
    if decel_mps2 <= 0.0:
        return math.inf
    if ballistic:
        return speed_mps * speed_mps / (2.0 * decel_mps2)
    reduction = decel_mps2 * step_s
    steps = int(speed_mps / reduction)
    return step_s * (steps * speed_mps - reduction * steps * (steps + 1) / 2.0)


def _float_or(text: Any, default: float) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return default
    return value if math.isfinite(value) else default
