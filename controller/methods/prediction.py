"""Where the platoon methods expect vehicles to be: by a plan, or by a simple free-vehicle model.

:func:`plan_state_at` reads a platoon member's planned (CAV) or predicted (guided vehicle) state off a
:class:`~cloud_coordinator.coordinator.Plan`; :func:`free_vehicle_prediction` predicts a vehicle no plan
covers (towards a target speed, held at the stop line until its green, queued behind its leader by
Newell's simplified car-following); :class:`ApproachPredictor` applies both to the vehicles of an
approach, from the stop line back.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Callable, Container, Mapping

import numpy as np

from cloud_coordinator import AheadTrajectory
from cloud_coordinator.approach import earliest_arrival_s
from cloud_coordinator.coordinator import Plan
from cloud_coordinator.models import blov_acceleration, krauss_required_gap
from cloud_coordinator.params import Params
from cloud_coordinator.platoon import PlanVehicle, PlatoonSnapshot

if TYPE_CHECKING:
    from controller.signal import SignalInfo
    from controller.snapshot import Snapshot, SnapshotVehicle

__all__ = ["NEWELL_WAVE_TIME_S", "ApproachPredictor", "arrival_time", "clear_time", "free_vehicle_prediction",
           "green_to_use", "plan_arrays", "plan_holds", "plan_state_at"]


def plan_arrays(plan: Plan, vehicle_id: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(positions, speeds) of ``vehicle_id`` on ``plan.t_grid``: planned (CAVs) or predicted."""
    if vehicle_id == plan.lead_id:
        return plan.lead_position, plan.lead_speed
    if plan.trailing_id is not None and vehicle_id == plan.trailing_id:
        return plan.trailing_position, plan.trailing_speed
    if vehicle_id in plan.guided_ids:
        j = plan.guided_ids.index(vehicle_id)
        return plan.guided_positions[:, j], plan.guided_speeds[:, j]
    return None


#: where [m before the line] the BLOV roll-out of a plan's latency stops a vehicle at a red (the
#: free-vehicle prediction's stop)
STOP_OFFSET_M = 0.5

#: a running plan predicts a member for a plan's latency only while the member is within this
#: distance [m] and speed [m/s] of its plan (a lead that missed its window, or that SUMO held
#: back, is not where its plan says)
PLAN_HOLDS_M = 2.0
PLAN_HOLDS_MPS = 1.0


def plan_holds(plan: Plan, vehicle: "SnapshotVehicle", now_s: float, until_s: float) -> bool:
    """Does ``plan`` still describe ``vehicle`` from ``now_s`` to ``until_s``: its plan runs until
    then (t_f not passed) and the measured state is within :data:`PLAN_HOLDS_M` and
    :data:`PLAN_HOLDS_MPS` of the planned one now?"""
    if until_s > float(plan.t_grid[-1]) + 1e-9:
        return False
    state = plan_state_at(plan, vehicle.id, now_s)
    if state is None:
        return False
    return (abs(-float(vehicle.dist_to_stop_m) - state[0]) <= PLAN_HOLDS_M
            and abs(float(vehicle.speed_mps) - state[1]) <= PLAN_HOLDS_MPS)


def plan_state_at(plan: Plan, vehicle_id: str, t_abs_s: float) -> tuple[float, float] | None:
    """(position [m], speed [m/s]) of a platoon member at ``t_abs_s`` by the plan: planned (CAVs)
    or predicted (guided vehicles); None for a vehicle the plan does not model.

    Between nodes the cubic Hermite interpolant of the node positions and speeds (exact for the
    CAVs' piecewise-constant acceleration); before the grid its first node; after t_f the
    terminal speed held."""
    arrays = plan_arrays(plan, vehicle_id)
    if arrays is None:
        return None
    x, v = arrays
    t = plan.t_grid
    if t_abs_s <= t[0]:
        return float(x[0]), float(v[0])
    if t_abs_s >= t[-1]:
        return float(x[-1] + v[-1] * (t_abs_s - t[-1])), float(v[-1])
    k = min(int(np.searchsorted(t, t_abs_s, side="right")) - 1, len(t) - 2)
    h = float(t[k + 1] - t[k])
    s = (t_abs_s - float(t[k])) / h
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    pos = h00 * x[k] + h10 * h * v[k] + h01 * x[k + 1] + h11 * h * v[k + 1]
    return float(pos), float(np.interp(t_abs_s, t, v))


def arrival_time(t: np.ndarray, x: np.ndarray, v: np.ndarray) -> float:
    """First time [s] the trajectory reaches the stop line x = 0 (constant speed past the end)."""
    idx = np.nonzero(x >= 0.0)[0]
    if idx.size:
        k = int(idx[0])
        if k == 0:
            return float(t[0])
        frac = (0.0 - x[k - 1]) / max(x[k] - x[k - 1], 1e-9)
        return float(t[k - 1] + frac * (t[k] - t[k - 1]))
    return float(t[-1] + (-float(x[-1])) / max(float(v[-1]), 0.5))


NEWELL_WAVE_TIME_S = 1.0
"""Wave time tau [s] of the prediction of vehicles that no plan covers: Newell's simplified
car-following (Newell 2002), ``x_i(t) <= x_{i-1}(t - tau) - delta`` with ``delta`` the standstill
spacing (leader's length + follower's minGap). 1 s is SUMO's default Krauss tau; with delta = 7.5 m
it is a backward wave of 27 km/h, inside the range Newell gives."""


def free_vehicle_prediction(t0: float, x0: float, v0: float, green_s: float, v_target: float,
                             horizon_s: float, dt: float = 0.5, accel: float = 1.0,
                             decel: float = 3.0, leader: AheadTrajectory | None = None,
                             spacing_m: float = 7.5, wave_time_s: float = NEWELL_WAVE_TIME_S
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A simple prediction of a vehicle no plan covers (t, x, v): it tends to ``v_target`` at
    ``accel``, and stops (braking at most ``decel``) before the stop line until ``green_s``.

    With a ``leader`` (the predicted vehicle ahead of it) it also stays behind it by Newell's
    rule, ``x(t) <= x_leader(t - tau) - spacing``, driving at the leader's speed of ``t - tau``
    while the rule binds (a vehicle that starts closer keeps its gap rather than stopping), and
    never closer than ``spacing`` to the leader's position at ``t``: it queues behind a stopped
    leader instead of at the line, and leaves the queue one wave time after it."""
    n = int(math.ceil(horizon_s / dt)) + 1
    t = t0 + dt * np.arange(n)
    x = np.empty(n)
    v = np.empty(n)
    x[0], v[0] = x0, max(0.0, v0)
    if leader is not None:
        newell_x, newell_v = leader.at(t - wave_time_s)
        newell_x = newell_x - spacing_m
        hard_x = leader.at(t)[0] - spacing_m
    for k in range(1, n):
        vk, xk = v[k - 1], x[k - 1]
        a = min(max((v_target - vk) / dt, -decel), accel)  # np.clip costs 5 us a scalar call
        if t[k - 1] < green_s and xk < 0.0:
            room = max(-xk - 0.5, 0.0)                      # stop half a metre before the line
            a = min(a, (math.sqrt(2.0 * decel * room) - vk) / dt)
        vn = max(0.0, vk + a * dt)
        xn = xk + 0.5 * (vk + vn) * dt
        if t[k - 1] < green_s and xk < 0.0:
            xn = min(xn, -0.5) if xk <= -0.5 else xk
            if xn == xk:
                vn = 0.0
        if leader is not None and xn > newell_x[k]:
            v_lead = float(newell_v[k])
            xn = min(xn, max(float(newell_x[k]), xk + v_lead * dt), float(hard_x[k]))
            xn, vn = max(xn, xk), min(vn, v_lead)
            if xn == xk:
                vn = 0.0
        x[k], v[k] = xn, vn
    return t, x, v


def green_to_use(windows: list[tuple[float, float]], now_s: float, dist_m: float, speed_mps: float,
                 v_target_mps: float, accel_mps2: float = 1.0, yellow_pass_s: float = 0.0) -> float:
    """Start of the green a vehicle no plan covers will cross in [s]: the first window that is
    still green (or less than ``yellow_pass_s`` into its yellow) when it arrives, accelerating at
    ``accel_mps2`` towards ``v_target_mps``."""
    arrival = now_s + earliest_arrival_s(dist_m, speed_mps, v_target_mps, accel_mps2)
    for g, r in windows:
        if r + yellow_pass_s > arrival:
            return max(g, now_s)
    return max(windows[-1][0], now_s)


def clear_time(ahead: AheadTrajectory, speed_mps: float, params: Params) -> float:
    """First time [s] a follower could cross the stop line at ``speed_mps`` behind the predicted
    vehicle ``ahead`` without SUMO's Krauss check braking it: the vehicle ahead is then at least its
    length plus the Krauss safe gap (:func:`cloud_coordinator.models.krauss_required_gap`) past the
    line. Behind a queue that discharges slowly this is well after the queue's own crossing; behind
    a vehicle at the same speed it is about one headway. Past the prediction's end the vehicle
    ahead is extrapolated at its last speed."""
    length = params.vehicle_length_m if ahead.length_m is None else float(ahead.length_m)
    need = length + krauss_required_gap(speed_mps, np.asarray(ahead.speed_mps, float), params)
    ok = np.nonzero(np.asarray(ahead.position_m, float) >= need)[0]
    t, x, v = (np.asarray(a, float) for a in (ahead.t_s, ahead.position_m, ahead.speed_mps))
    if ok.size:
        k = int(ok[0])
        if k == 0:
            return float(t[0])
        # linear between the samples of the margin x - need
        m0, m1 = x[k - 1] - need[k - 1], x[k] - need[k]
        return float(t[k - 1] + (t[k] - t[k - 1]) * (-m0) / max(m1 - m0, 1e-9))
    last_need = length + float(krauss_required_gap(speed_mps, v[-1], params))
    return float(t[-1] + max(last_need - x[-1], 0.0) / max(v[-1], 0.5))


class ApproachPredictor:
    """Predicted trajectories of the vehicles on an approach, as the platoon methods plan with them.

    A vehicle that a running plan covers (a planned CAV or a predicted guided vehicle of a platoon
    that follows its plan) is predicted by that plan; any other by :func:`free_vehicle_prediction`
    towards v* (or its own speed, ``ahead_keeps_speed``), held at the line until the green it will
    use and queued behind the prediction of the vehicle ahead of it.

    ``plan_of(vehicle_id)``: the plan that covers a vehicle, or None; ``signal_windows(vehicle_id)``:
    the coming green windows of its link, or None when unknown.
    """

    def __init__(self, params: Params, opts: Mapping[str, Any], v_star_mps: float, horizon_s: float,
                 yellow_pass_s: float, plan_of: Callable[[str], Plan | None],
                 signal_windows: Callable[[str], "SignalInfo | None"]) -> None:
        self.params = params
        self.v_star_mps = float(v_star_mps)
        self.horizon_s = float(horizon_s)
        self.yellow_pass_s = float(yellow_pass_s)
        self.use_windows = bool(opts["ahead_windows"])
        self.keeps_speed = bool(opts["ahead_keeps_speed"])
        self.accel_mps2 = float(opts["ahead_accel_mps2"])
        self.plan_of = plan_of
        self.signal_windows = signal_windows

    def ahead(self, snap: "Snapshot", lead: "SnapshotVehicle") -> AheadTrajectory | None:
        """Predicted trajectory of the vehicle directly ahead of ``lead`` on its approach, the chain
        in front of it predicted from the stop line back (a queue at the red is predicted as a
        queue); None when nobody is ahead."""
        chain = [v for v in snap.approach_vehicles(lead.approach)
                 if v.dist_to_stop_m < lead.dist_to_stop_m - 1e-6]   # nearest the line first
        predicted: AheadTrajectory | None = None
        previous = None
        for v in chain:
            predicted = self.vehicle(snap, v, predicted, None if previous is None else previous.length_m)
            previous = v
        return predicted

    def green_for(self, snap: "Snapshot", vehicle: "SnapshotVehicle") -> float:
        """When [s] the vehicle may cross the line at the earliest: the start of the green it will
        use (now when its signal is unknown)."""
        info = self.signal_windows(vehicle.id)
        if info is None or not info.windows:
            return float(snap.time_s)
        if self.use_windows:
            return green_to_use(list(info.windows), snap.time_s, float(vehicle.dist_to_stop_m),
                                float(vehicle.speed_mps), self.v_star_mps,
                                float(self.params.a_max_mps2), self.yellow_pass_s)
        return float(info.windows[0][0])

    def planned(self, snap: "Snapshot", vehicle: "SnapshotVehicle",
                until_s: float | None = None) -> AheadTrajectory | None:
        """The vehicle's trajectory by the running plan that covers it, or None: no plan covers it,
        or (``until_s`` given) the plan no longer describes it until then (:func:`plan_holds`)."""
        plan = self.plan_of(vehicle.id)
        if plan is None or (until_s is not None and not plan_holds(plan, vehicle, snap.time_s, until_s)):
            return None
        arrays = plan_arrays(plan, vehicle.id)
        if arrays is None:
            return None
        return AheadTrajectory(vehicle.id, plan.t_grid, arrays[0], np.maximum(arrays[1], 0.0),
                               vehicle.length_m)

    def vehicle(self, snap: "Snapshot", vehicle: "SnapshotVehicle", leader: AheadTrajectory | None,
                leader_length_m: float | None, plan_until_s: float | None = None) -> AheadTrajectory:
        """Predicted trajectory of ``vehicle`` behind the predicted ``leader`` (None: free).

        ``plan_until_s``: the plan that covers the vehicle predicts it only if it still describes
        it (:func:`plan_holds`) until then; else it is predicted as a free vehicle."""
        planned = self.planned(snap, vehicle, plan_until_s)
        if planned is not None:
            return planned
        green = self.green_for(snap, vehicle)
        spacing = (leader_length_m or 0.0) + float(vehicle.min_gap_m)
        target = self.v_star_mps
        if self.keeps_speed:
            # a vehicle cruising faster than v* keeps its speed (SUMO drives it at its own desired
            # speed); predicted towards v*, it held the leads behind it back
            target = min(max(target, float(vehicle.speed_mps)), float(self.params.v_max_mps))
        t, x, v = free_vehicle_prediction(snap.time_s, -float(vehicle.dist_to_stop_m),
                                          float(vehicle.speed_mps), green, target, self.horizon_s,
                                          accel=self.accel_mps2, leader=leader,
                                          spacing_m=max(spacing, 1.0))
        return AheadTrajectory(vehicle.id, t, x, v, vehicle.length_m)

    def platoon_at(self, snap: "Snapshot", psnap: PlatoonSnapshot, ahead: AheadTrajectory | None,
                   t_s: float, blov_kinds: Container[str] = ()) -> PlatoonSnapshot:
        """The platoon's state predicted for ``t_s`` (a plan's request time plus its latency), front
        to back: a member whose running plan still holds until ``t_s`` by that plan; a member of a
        kind in ``blov_kinds`` (those BLOV drives in the run: HDVs, and CAVs without a command with
        ``blov_uncommanded_cavs``) by the BLOV law the run drives it with, rolled out at the step
        length behind the members predicted ahead of it (the lead behind ``ahead``) and stopped at
        the line before its green (:meth:`_blov_rollout`); any other by :meth:`vehicle`. Kept in
        order front to back."""
        now = float(snap.time_s)
        members = [snap.vehicles[pv.vehicle_id] for pv in psnap.vehicles]
        leader, leader_length = ahead, (None if ahead is None else ahead.length_m)
        trajs: list[AheadTrajectory] = []
        planned: list[bool] = []
        for v in members:
            by_plan = self.planned(snap, v, t_s)
            traj = by_plan if by_plan is not None else self.vehicle(snap, v, leader, leader_length,
                                                                    plan_until_s=t_s)
            trajs.append(traj)
            planned.append(by_plan is not None)
            leader, leader_length = traj, v.length_m
        state = [tuple(float(np.ravel(a)[0]) for a in traj.at(t_s)) for traj in trajs]
        driven = [i for i, v in enumerate(members) if v.kind in blov_kinds and not planned[i]]
        if driven and t_s > now + 1e-9:
            greens = {i: self.green_for(snap, members[i]) for i in driven}
            rolled = self._blov_rollout(members, trajs, greens, ahead, now, t_s, float(snap.step_length_s))
            for i in driven:
                state[i] = rolled[i]
        out: list[PlanVehicle] = []
        for pv, (x, speed) in zip(psnap.vehicles, state):
            if out:                      # keep the order front to back
                x = min(x, out[-1].position_m - float(members[len(out) - 1].length_m))
            out.append(PlanVehicle(pv.vehicle_id, pv.kind, x, max(0.0, speed), 0.0))
        guided = out[1:-1] if psnap.trailing is not None else out[1:]
        return PlatoonSnapshot(out[0], tuple(guided), out[-1] if psnap.trailing is not None else None)

    def _blov_rollout(self, members: list, trajs: list[AheadTrajectory], greens: Mapping[int, float],
                      ahead: AheadTrajectory | None, now_s: float, t_s: float,
                      step_s: float) -> list[tuple[float, float]]:
        """(position, speed) at ``t_s`` of each member: the driven ones (the keys of ``greens``) by
        the BLOV step the run applies (:func:`controller.blov.blov_speed_commands`' law: ``v + a dt``,
        at least v_min; position by the new speed), stopped at the line before their green
        (``greens``: when each may cross; SUMO stops them at a red), the others along ``trajs``;
        headways are front-bumper differences, the last member's follower kept at its measured
        headway."""
        driven = sorted(greens)
        params = self.params
        steps = max(1, int(round((t_s - now_s) / max(step_s, 1e-3))))
        h = (t_s - now_s) / steps
        x = np.array([-float(v.dist_to_stop_m) for v in members])
        v = np.array([float(u.speed_mps) for u in members])
        back = float(members[-1].headway_back_m)
        pick = np.array(driven, dtype=np.intp)
        others = sorted(set(range(len(members))) - set(driven))
        for k in range(steps):
            t = now_s + k * h
            front = np.empty_like(x)
            front[0] = (float(np.ravel(ahead.at(t)[0])[0]) - x[0]) if ahead is not None else np.inf
            front[1:] = x[:-1] - x[1:]
            behind = np.append(x[:-1] - x[1:], back)
            accel = np.asarray(blov_acceleration(v[pick], front[pick], behind[pick], params), float)
            v_new, x_new = v.copy(), x.copy()
            v_new[pick] = np.maximum(float(params.v_min_mps), v[pick] + accel * h)
            x_new[pick] = x[pick] + v_new[pick] * h
            for i in driven:
                if x_new[i] > -STOP_OFFSET_M and t + h < greens[i] - 1e-9:
                    x_new[i], v_new[i] = max(x[i], -STOP_OFFSET_M), 0.0
            for i in others:
                xi, vi = trajs[i].at(t + h)
                x_new[i], v_new[i] = float(np.ravel(xi)[0]), float(np.ravel(vi)[0])
            x, v = x_new, v_new
        return [(float(a), float(b)) for a, b in zip(x, v)]
