"""Closed-loop platoon control in SUMO: the methods ``1+n+1`` and ``1+n``.

:class:`PlatoonMethod` plugs the :class:`cloud_coordinator.Coordinator` into the per-step controller:
it forms a platoon when a lead CAV is in a CZ, plans it from the signal and the vehicle ahead,
follows the plan with ``setSpeed`` (SUMO's checks on), re-plans, ends it when the lead leaves the CZ,
and falls back to SUMO's car-following model when a plan fails. The steps, the options and the
recording of planning problems: docs/methods.md.
"""

from __future__ import annotations

import logging
import math
import statistics
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Mapping

import numpy as np

from cloud_coordinator import AheadTrajectory, Coordinator, SignalWindow, form_platoons
from cloud_coordinator.platoon import PlatoonSnapshot
from cloud_coordinator.timing import platoon_green_timing, red_light_margin_s
from cloud_coordinator.coordinator import CoordinatorOptions, Plan
from cloud_coordinator.approach import earliest_arrival_s
from cloud_coordinator.interrupts import raise_if_interrupted
from cloud_coordinator.models import ov_backward_free, ov_forward_free
from cloud_coordinator.ocp import OcpOptions
from cloud_coordinator.problems import ProblemRecorder
from cloud_coordinator.solvers import SolverOptions
from cloud_coordinator.platoon import GUIDANCE_MARGIN_M, PlanVehicle

from controller.blov import blov_speed_commands
from controller.methods.approach_advice import ApproachAdvisor
from controller.errors import ConfigError
from controller.methods.base import Method, register_method
from controller.methods.failsafes import FAILSAFES, apply_failsafes
from controller.methods.platoon_options import PLATOON_DEFAULTS, RED_LIGHT_MARGIN, check_platoon_options
from controller.methods.platoon_records import ActivePlatoon as _Active, PlatoonRecord, record_row
from controller.methods.short_approaches import StorageGuard, first_plan_wait_s
from controller.methods.prediction import (arrival_time, clear_time, free_vehicle_prediction, green_to_use,
                                          plan_arrays, plan_state_at)
from controller.snapshot import CAV, CZ, MZ

if TYPE_CHECKING:
    from controller.actuator import Actuator
    from controller.snapshot import Snapshot, SnapshotVehicle

__all__ = ["PlatoonMethod", "OnePlusNPlusOne", "OnePlusN", "PlatoonRecord"]

log = logging.getLogger(__name__)

#: file (in the run folder) of the plan problems recorded with the option ``record_problems``
PROBLEMS_FILE = "plan_problems.jsonl"

#: wall-clock budget of a plan [s] when the option ``time_budget_s`` is null: in effect none
NO_TIME_BUDGET_S = 1e6

#: actuator source tag of BLOV commands for guided CAVs
GUIDED_CAV_SOURCE = "blov_guided_cav"

#: sumo-gui colours (RGBA) of the platoon roles, with ``colour_roles`` (``--gui`` runs)
ROLE_COLOURS: dict[str, tuple[int, int, int, int]] = {
    "lead": (30, 110, 255, 255),        # blue
    "guided": (255, 200, 0, 255),       # yellow
    "trailing": (0, 200, 80, 255),      # green
    "released": (170, 170, 170, 255),   # grey: the platoon ended, SUMO drives it again
}


class PlatoonMethod(Method):
    """Base of the ``1+n+1`` and ``1+n`` closed-loop methods (docs/methods.md)."""

    coordinator_method: ClassVar[str] = "1+n+1"
    control_period_s = None

    DEFAULTS: ClassVar[dict[str, Any]] = PLATOON_DEFAULTS

    @classmethod
    def known_options(cls) -> tuple[str, ...]:
        return tuple(cls.DEFAULTS)

    def __init__(self, params, options: Mapping[str, Any] | None = None) -> None:
        super().__init__(params, options)
        opts = {**self.DEFAULTS, **self.options}
        self.opts = opts
        check_platoon_options(self.name, opts)
        self.event_triggered = (opts["replan_tolerance_m"] is not None
                                or opts["replan_tolerance_mps"] is not None)
        mcs, mi = opts["max_cached_solvers"], opts["max_iter"]
        ocp_kwargs: dict[str, Any] = {"exact_cav_states": opts["exact_cav_states"],
                                      "safe_gap_margin_m": float(opts["safe_gap_margin_m"])}
        if opts["n_intervals"] is not None:
            ocp_kwargs["n_intervals"] = opts["n_intervals"]
        if opts["cost_scale"] is not None:
            ocp_kwargs["cost_scale"] = float(opts["cost_scale"])
        ocp = OcpOptions(**ocp_kwargs)
        # no budget: no wall-clock limit, so that the same seed and inputs give the same results on
        # any machine under any load (a solve is bounded by max_iter instead)
        budget = NO_TIME_BUDGET_S if opts["time_budget_s"] is None else float(opts["time_budget_s"])
        solver = SolverOptions(max_wall_time_s=budget, **({} if mi is None else {"max_iter": mi}))
        self.coordinator = Coordinator(params, self.coordinator_method, CoordinatorOptions(
            ocp=ocp, solver=solver, time_budget_s=budget, max_cached_solvers=mcs,
            short_platoon_intervals=opts["short_platoon_intervals"],
            short_platoon_max_guided=int(opts["short_platoon_max_guided"]),
            rescue_intervals=opts["rescue_intervals"], rescue_max_iter=opts["rescue_max_iter"],
            one_plus_n_uses_plant_p=opts["predict_with_plant_p"], fuel_model=opts["fuel_model"]))
        self.max_gap_m = (float(params.h_c_m) + GUIDANCE_MARGIN_M if opts["max_gap_m"] is None
                          else float(opts["max_gap_m"]))
        """Guidance range [m]: a vehicle farther than this behind its leader is not guided."""
        self.guided_free_speed = float(ov_forward_free(params) + ov_backward_free(params))
        """BLOV's free speed (2p - 1) v_max [m/s]: no guided vehicle approaches faster."""
        self.headway_time_s = self.coordinator.d_star / self.coordinator.v_star
        """Equilibrium headway time d*/v* [s]: members of a platoon cross this far apart."""
        gap_time = opts["ahead_gap_time_s"]
        self.ahead_gap_time_s = self.headway_time_s if gap_time is None else float(gap_time)
        self.yellow_pass_s = self.coordinator.v_star / (2.0 * abs(float(params.a_min_mps2)))
        """A member may still cross this long after its green ends [s]: at v* it is within its
        comfortable stopping distance v*^2 / 2b of the line at the yellow's onset, so SUMO lets it
        pass (0.98 s with Table 1). Measured: one headway d*/v* (1.87 s) instead carried members
        that SUMO then stopped at the yellow."""
        margin = opts["green_start_margin_s"]
        self.start_margin_s: float | None = None if margin == RED_LIGHT_MARGIN else float(margin)
        """The lead reaches the line no sooner than this after its green starts [s]; None: the
        red-light margin at the plan's terminal speed (:func:`red_light_margin_s`)."""
        self._actuator: "Actuator | None" = None
        self._tails: dict[str, PlatoonRecord] = {}
        self._cut_from: dict[str, float] = {}
        """Members left out of a platoon by a cut, with the end of the green they were cut from [s]."""
        self._lead_again_until: dict[str, float] = {}
        """Trailing CAVs of ended platoons that may lead the vehicles behind them, with the end of the
        green their platoon carried them in [s]."""
        """Last members of ended platoons, until they cross (their crossing time is recorded)."""
        self.active: dict[str, _Active] = {}          # lead id -> platoon
        self.member_of: dict[str, str] = {}           # vehicle id -> lead id of its platoon
        self.led: set[str] = set()                    # CAVs that have led a platoon to its end
        self.records: list[PlatoonRecord] = []
        self.counts = {"platoons_formed": 0, "plans": 0, "replans": 0, "fallbacks": 0,
                       "missed_window_replans": 0, "trailing_lost": 0, "lead_lost": 0,
                       "members_left": 0, "replans_skipped": 0, "platoons_cut": 0,
                       "failsafe_replans": 0, "rescue_solves": 0, "rescued_plans": 0}
        self.failsafe_counts: dict[str, int] = {name: 0 for name in FAILSAFES}
        """Commands of planned CAVs that each failsafe changed."""
        self.planned_commands = 0
        """Commands of planned CAVs (lead and trailing), with or without a failsafe."""
        self.replan_triggers: dict[str, int] = {}
        """Event-triggered mode: why each periodic check re-planned (members, position, speed)."""
        self.fallback_reasons: dict[str, int] = {}
        self.build_ms_total = 0.0      # wall time spent building OCPs and solvers [ms]
        self.problem_recorder = (ProblemRecorder(self.coordinator) if opts["record_problems"]
                                 else None)
        self._blov_params = params
        latency = opts["plan_latency_s"]
        self.measured_latency = latency == "measured"
        """``plan_latency_s`` "measured": a plan takes the solver's wall time (times
        ``plan_latency_scale``) of simulated time."""
        self.fixed_latency_s = 0.0 if self.measured_latency else float(latency)
        self._latency_estimate_s = self.fixed_latency_s
        """The latency the next plan is computed for: the fixed one, or the last measured."""
        self._commanded: dict[str, tuple[_Active, Plan, float, bool]] = {}
        """CAVs commanded last step: (platoon, plan, command sent, a failsafe changed it)."""
        self._to_release: set[str] = set()
        """CAVs of a platoon whose re-plan fell back: handed back to SUMO at the next commands."""
        self.advisor = (ApproachAdvisor(params, self.headway_time_s, self.guided_free_speed,
                                        float(opts["oz_advice_min_speed_mps"]), -self.yellow_pass_s,
                                        float(opts["failsafe_margin_m"]), bool(opts["failsafes"]),
                                        None if opts["oz_advice_decel_mps2"] == "coast"
                                        else float(opts["oz_advice_decel_mps2"]))
                        if opts["oz_advice"] else None)
        """OZ approach advice (option ``oz_advice``), None when off."""
        self.storage: StorageGuard | None = None
        """Storage guard of truncated approaches (option ``storage_guard``; made at the start)."""
        self._retry_first_plan_s: dict[str, float] = {}
        """CAVs whose first plan waits (storage guard, an approach without an OZ), with when to try
        again [s]."""
        self._zone_spec: dict[str, Any] = {}
        """Approach lane -> its ZoneSpec (made at the start)."""
        self.lone_unplanned: set[str] = set()
        """Lone CAVs left to SUMO by ``lone_cav_plans`` (at least once)."""

    # --- helpers ------------------------------------------------------------------------------
    def _plan_vehicle(self, v: "SnapshotVehicle") -> PlanVehicle:
        return PlanVehicle(v.id, v.kind, -float(v.dist_to_stop_m), max(0.0, float(v.speed_mps)),
                           float(v.accel_mps2))

    def _predict_ahead(self, snap: "Snapshot", lead: "SnapshotVehicle") -> AheadTrajectory | None:
        """Predicted trajectory of the vehicle directly ahead of the lead on its approach.

        From its own platoon's plan when one covers it (planned CAV or predicted guided vehicle);
        otherwise :func:`~controller.methods.prediction.free_vehicle_prediction` towards v*, held at the line until its green
        and queued behind the prediction of the vehicle ahead of it (predicted the same way,
        from the stop line back: a queue at the red is predicted as a queue).
        """
        chain = [v for v in snap.approach_vehicles(lead.approach)
                 if v.dist_to_stop_m < lead.dist_to_stop_m - 1e-6]   # nearest the line first
        predicted: AheadTrajectory | None = None
        previous = None
        for v in chain:
            predicted = self._predict_vehicle(snap, v, predicted,
                                              None if previous is None else previous.length_m)
            previous = v
        return predicted

    def _predict_vehicle(self, snap: "Snapshot", vehicle: "SnapshotVehicle",
                         leader: AheadTrajectory | None, leader_length_m: float | None
                         ) -> AheadTrajectory:
        owner = self.member_of.get(vehicle.id)
        if owner is not None and owner in self.active and self.active[owner].following:
            plan = self.active[owner].plan
            arrays = plan_arrays(plan, vehicle.id)
            if arrays is not None:
                return AheadTrajectory(vehicle.id, plan.t_grid, arrays[0],
                                       np.maximum(arrays[1], 0.0), vehicle.length_m)
        info = self.context.signal_windows(vehicle.id) if self.context is not None else None
        if info is None or not info.windows:
            green = snap.time_s
        elif self.opts["ahead_windows"]:
            green = green_to_use(list(info.windows), snap.time_s, float(vehicle.dist_to_stop_m),
                                  float(vehicle.speed_mps), self.coordinator.v_star,
                                  float(self.params.a_max_mps2), self.yellow_pass_s)
        else:
            green = info.windows[0][0]
        spacing = (leader_length_m or 0.0) + float(vehicle.min_gap_m)
        target = self.coordinator.v_star
        if self.opts["ahead_keeps_speed"]:
            # a vehicle cruising faster than v* keeps its speed (SUMO drives it at its own desired
            # speed); predicted towards v*, it held the leads behind it back
            target = min(max(target, float(vehicle.speed_mps)), float(self.params.v_max_mps))
        t, x, v = free_vehicle_prediction(snap.time_s, -float(vehicle.dist_to_stop_m),
                                           float(vehicle.speed_mps), green, target,
                                           self.coordinator.options.max_horizon_s,
                                           accel=float(self.opts["ahead_accel_mps2"]),
                                           leader=leader, spacing_m=max(spacing, 1.0))
        return AheadTrajectory(vehicle.id, t, x, v, vehicle.length_m)

    def _predicted_platoon(self, snap: "Snapshot", psnap: PlatoonSnapshot, ahead: AheadTrajectory | None,
                           t_s: float) -> PlatoonSnapshot:
        """The platoon's state predicted for ``t_s`` (a plan's request time plus its latency): each
        member by its platoon's current plan when one covers it, else by the free-vehicle prediction
        queued behind the prediction of the vehicle ahead of it (:meth:`_predict_vehicle`)."""
        leader, leader_length = ahead, (None if ahead is None else ahead.length_m)
        out: list[PlanVehicle] = []
        for pv in psnap.vehicles:
            v = snap.vehicles[pv.vehicle_id]
            traj = self._predict_vehicle(snap, v, leader, leader_length)
            x, speed = traj.at(t_s)
            x = float(np.ravel(x)[0])
            if out:                      # keep the order front to back
                x = min(x, out[-1].position_m - float(leader_length or v.length_m))
            out.append(PlanVehicle(pv.vehicle_id, pv.kind, x, max(0.0, float(np.ravel(speed)[0])), 0.0))
            leader, leader_length = traj, v.length_m
        guided = out[1:-1] if psnap.trailing is not None else out[1:]
        return PlatoonSnapshot(out[0], tuple(guided), out[-1] if psnap.trailing is not None else None)

    def _form(self, snap: "Snapshot", lead: "SnapshotVehicle") -> tuple[Any, list[str]] | None:
        lane = [v for v in snap.approach_vehicles(lead.approach)
                if v.dist_to_stop_m >= lead.dist_to_stop_m - 1e-6]
        # vehicles of other platoons are not taken; this lead's own members are (a re-plan
        # re-forms the platoon from them)
        lane = [v for v in lane if v.id == lead.id or self.member_of.get(v.id, lead.id) == lead.id]
        if not lane or lane[0].id != lead.id:
            return None
        # a vehicle whose trip ends before the stop line never crosses it: the platoon ends in
        # front of it (planning it to a green would hold it, and those behind it, for nothing)
        ending = snap.ends_before_line
        if ending:
            cut = next((k for k, v in enumerate(lane) if v.id in ending), len(lane))
            if cut == 0:
                return None
            lane = lane[:cut]
        psnaps = form_platoons([self._plan_vehicle(v) for v in lane], self.coordinator_method,
                               max_guided=int(self.opts["max_guided"]),
                               min_guided=int(self.opts["min_guided"]),
                               max_gap_m=self.max_gap_m)
        if not psnaps or psnaps[0].lead.vehicle_id != lead.id:
            return None
        return psnaps[0], [v.id for v in lane]

    def _earliest_arrival_s(self, lead: "SnapshotVehicle", cap: float | None = None) -> float:
        """Shortest time [s] for a vehicle to reach the stop line: full a_max up to ``cap`` (default
        the eq. 22 cap, for a controlled CAV).

        Eq. 22 only bounds the average speed; from a low speed a short window can still be out of
        reach with a_max, which would make the OCP's terminal constraint infeasible.
        """
        prm = self.params
        if cap is None:
            cap = min(prm.v_max_mps, 0.5 * (prm.v_max_mps + self.coordinator.v_star))
        return earliest_arrival_s(float(lead.dist_to_stop_m), float(lead.speed_mps), cap, prm.a_max_mps2)

    def _signal_window(self, snap: "Snapshot", lead: "SnapshotVehicle", ahead: AheadTrajectory | None,
                       members: "list[SnapshotVehicle]", start_margin_s: float = 0.0
                       ) -> tuple[SignalWindow, float, float, int, float] | None:
        """(eq. 22 window, its start and end, members carried, tail deadline) for the platoon.
        ``start_margin_s``: the lead reaches the line no sooner than this after a green that has not
        started yet (``green_start_margin_s``, with "whole" timing).

        ``platoon_timing`` "whole": :func:`cloud_coordinator.timing.platoon_green_timing` (the lead
        arrives early enough for the last member to clear the green; a green that cannot take the
        whole platoon takes what fits; docs/methods.md). "lead": the first green ending after the
        lead's earliest arrival, whatever the platoon behind it.
        """
        info = self.context.signal_windows(lead.id) if self.context is not None else None
        if info is None or not info.windows:
            return None
        now = snap.time_s
        earliest = now + self._earliest_arrival_s(lead)
        if ahead is not None:
            if self.opts["ahead_gap_time_s"] is None:
                # arrive at v* no sooner than SUMO's safe gap behind the vehicle ahead allows
                earliest = max(earliest, clear_time(ahead, self.coordinator.v_star, self.params))
            else:
                arrival = arrival_time(ahead.t_s, ahead.position_m, ahead.speed_mps)
                earliest = max(earliest, arrival + self.ahead_gap_time_s)
        windows = list(info.windows)
        after = self._cut_from.get(lead.id)
        if after is not None:
            # the rest of a cut platoon waits for a green after the one it was cut from
            windows = [w for w in windows if w[0] >= after - 1e-6]
            if not windows:
                return None
        until = self._lead_again_until.get(lead.id)
        if until is not None:
            # a trailing CAV leading again keeps the green its platoon carried it in
            windows = [w for w in windows if w[0] < until]
            if not windows:
                return None
        whole = self.opts["platoon_timing"] == "whole"
        # a member cannot arrive before its own fastest approach: a controlled CAV up to the eq. 22 cap,
        # a guided vehicle up to BLOV's free speed (2p - 1) v_max
        earliest_s = [earliest] + [
            now + self._earliest_arrival_s(v, None if k == len(members) - 1 and v.kind == CAV
                                           and self.coordinator_method == "1+n+1" else self.guided_free_speed)
            for k, v in enumerate(members) if k > 0]
        timing = platoon_green_timing(windows, now, earliest_s, self.headway_time_s,
                                      start_margin_s if whole else 0.0,
                                      -self.yellow_pass_s if whole else 0.0)
        if timing is None:              # no window reachable: aim at the last one, late
            g, r = windows[-1]
            g, r, carried, deadline = max(g, earliest), max(r, earliest + 1.0), len(members), math.nan
        elif whole:
            g, r, carried = timing.lead_earliest_s, timing.lead_latest_s, timing.members
            deadline = timing.tail_deadline_s
        else:
            g, r, carried, deadline = timing.lead_earliest_s, timing.red_start_s, len(members), math.nan
        if g <= now + 1e-9:
            # green now: SignalWindow wants the red start first and the next green after it
            nxt = [w for w in windows if w[0] > r]
            next_green = nxt[0][0] if nxt else r + (info.cycle_s or 60.0) / 2
            window = SignalWindow(next_green, r, info.cycle_s)
        else:
            window = SignalWindow(g, r, info.cycle_s)
        return window, g, r, carried, deadline

    def _cut(self, psnap: PlatoonSnapshot, carried: int) -> PlatoonSnapshot:
        """The first ``carried`` members of a platoon (green-capacity split); a CAV that ends the
        cut part is its trailing CAV (1+n+1)."""
        kept = psnap.vehicles[:carried]
        if self.coordinator_method == "1+n+1" and len(kept) >= 2 and kept[-1].is_cav:
            return PlatoonSnapshot(kept[0], kept[1:-1], kept[-1])
        return PlatoonSnapshot(kept[0], kept[1:], None)

    def _terminal_speed(self, psnap: PlatoonSnapshot, lead: "SnapshotVehicle",
                        previous: _Active | None) -> float | None:
        """The terminal speed of a platoon without guided vehicles under ``unguided_terminal_speed``
        "own" [m/s]; None (eq. 13's v*) otherwise."""
        if psnap.guided or self.opts["unguided_terminal_speed"] != "own":
            return None
        # nobody to guide: eq. 13's v* is the guided HDVs' equilibrium; a plan to it only
        # slowed lone CAVs from their own speed (+2 s in the CZ, +2.5 g per trip, flows)
        own = previous.record.lead_speed_mps if previous is not None else float(lead.speed_mps)
        return min(max(self.coordinator.v_star, own), float(self.params.v_max_mps))

    def _plan(self, snap: "Snapshot", lead: "SnapshotVehicle", previous: _Active | None) -> bool:
        try:
            formed = self._form(snap, lead)
            if formed is None:
                return False
            psnap, _ = formed
            ahead = self._predict_ahead(snap, lead)
            margin = self.start_margin_s
            if margin is None:
                # at the terminal speed of the platoon as formed (a cut below may leave its lead alone,
                # to be planned to its own speed: then this margin is the one of v*)
                terminal = self._terminal_speed(psnap, lead, previous)
                margin = red_light_margin_s(self.coordinator.v_star if terminal is None else terminal,
                                            self.params, snap.step_length_s)
            sig = self._signal_window(snap, lead, ahead, [snap.vehicles[v] for v in psnap.vehicle_ids],
                                      margin)
            if sig is None:
                return False
            window, g, r, carried, tail_deadline = sig
            members_cut = len(psnap.vehicles) - carried
            if lead.id in self._lead_again_until and carried < 2:
                return False            # nobody behind it fits into its green: nothing to lead
            if members_cut > 0:
                for vid in psnap.vehicle_ids[carried:]:
                    self._cut_from[vid] = tail_deadline
                psnap = self._cut(psnap, carried)
            if previous is None:
                wait, lone = first_plan_wait_s(self._zone_spec.get(lead.approach), float(lead.dist_to_stop_m),
                                               not psnap.guided and psnap.trailing is None, self.max_gap_m,
                                               float(self.opts["min_plan_distance_m"]),
                                               self.opts["lone_cav_plans"])
                if lone:
                    self.lone_unplanned.add(lead.id)
                if wait is not None:
                    self._retry_first_plan_s[lead.id] = snap.time_s + wait
                    return False
            warm = previous.plan.warm_start if previous is not None and previous.following else None
            t_plan = snap.time_s + self._latency_estimate_s
            plan_psnap = (psnap if self._latency_estimate_s <= 0.0
                          else self._predicted_platoon(snap, psnap, ahead, t_plan))
            terminal = self._terminal_speed(psnap, lead, previous)
            plan = self.coordinator.plan(plan_psnap, window, t_plan, warm_start=warm, ahead=ahead,
                                         terminal_speed_mps=terminal)
        except Exception as exc:  # noqa: BLE001 - planning should not raise; never into SUMO
            raise_if_interrupted(exc)
            reason = f"exception:{type(exc).__name__}"
            log.warning("t=%.1f platoon %s: planning raised %s: %s; CAVs follow SUMO", snap.time_s,
                        lead.id, type(exc).__name__, exc)
            if previous is not None:
                self._stop_following(previous, reason, snap.time_s + float(self.opts["retry_period_s"]))
                return True
            self.counts["fallbacks"] += 1
            self.fallback_reasons[reason] = self.fallback_reasons.get(reason, 0) + 1
            return False
        if self.problem_recorder is not None:
            self.problem_recorder.record(psnap, window, snap.time_s, warm, ahead, plan, terminal)
        if self.storage is not None and not plan.fallback:
            fit = self.storage.check(snap, lead, plan)
            if fit is not None and not fit.fits:
                return self._storage_refuse(snap, lead, previous, fit)
        self.counts["plans"] += 1
        d = plan.diagnostics
        if d.rescued_from is not None:
            self.counts["rescue_solves"] += 1
            self.counts["rescued_plans"] += not plan.fallback
        ids = psnap.vehicle_ids
        trailing = psnap.trailing.vehicle_id if (psnap.trailing is not None and plan.trailing_id) else None
        guided = tuple(v.vehicle_id for v in psnap.guided)
        if previous is None:
            rec = PlatoonRecord(lead.id, trailing, list(guided), plan.method if trailing else "1+n",
                                lead.approach, snap.time_s, float(lead.dist_to_stop_m), float(lead.speed_mps),
                                float(plan.t_f), g, r, float(plan.v_star))
            self.records.append(rec)
            self.counts["platoons_formed"] += 1
        else:
            rec = previous.record
            rec.trailing_id, rec.guided_ids = trailing, list(guided)
            rec.t_f_s, rec.window_start_s, rec.window_end_s = float(plan.t_f), g, r
            rec.v_star_mps = float(plan.v_star)
            self._release_members(previous, keep=set(ids))
        rec.tail_id, rec.tail_deadline_s, rec.members_cut = ids[-1], float(tail_deadline), members_cut
        if members_cut:
            self.counts["platoons_cut"] += 1
        rec.plans += 1
        if self.measured_latency:
            latency = float(self.opts["plan_latency_scale"]) * max(0.0, float(d.wall_time_s))
            self._latency_estimate_s = latency
        else:
            latency = self.fixed_latency_s
        rec.plan_latency_s.append(round(latency, 6))
        self.build_ms_total += 1000.0 * d.build_time_s
        if d.iterations >= 0:          # a solve ran (not a fallback decided before solving)
            rec.solve_ms.append(round(1000.0 * d.wall_time_s, 3))
            rec.iterations.append(int(d.iterations))
        if d.violations:
            rec.max_soft_violation = max(rec.max_soft_violation, max(d.violations.values()))
        if not plan.fallback:
            rec.max_control_variation_mps2 = max(rec.max_control_variation_mps2,
                                                 round(plan.control_variation_mps2, 4))
        # the trailing CAV of a 1+n platoon is not controlled and stays free to lead its own
        members = (lead.id, *guided) + ((trailing,) if trailing else ())
        replan = self.opts["replan_period_s"]
        act = _Active(rec, plan, lead.id, trailing, guided, lead.approach, not plan.fallback,
                      snap.time_s + replan if replan else math.inf, formed_ids=psnap.vehicle_ids,
                      apply_at_s=snap.time_s + latency,
                      previous_plan=(previous.plan if previous is not None and previous.following
                                     and latency > 0.0 else None))
        if plan.fallback:
            reason = d.fallback_reason or "fallback"
            rec.fallbacks += 1
            rec.fallback_reasons.append(reason)
            self.counts["fallbacks"] += 1
            self.fallback_reasons[reason] = self.fallback_reasons.get(reason, 0) + 1
            act.next_retry_s = snap.time_s + float(self.opts["retry_period_s"])
            if previous is not None and previous.following:
                # the CAVs hold the last commanded speed until released: hand them to SUMO
                self._to_release.update(v for v in (previous.lead_id, previous.trailing_id,
                                                    *previous.guided_ids) if v)
            log.info("t=%.1f platoon %s: fallback (%s); CAVs follow SUMO", snap.time_s, lead.id, reason)
        self.active[lead.id] = act
        for vid in members:
            self.member_of[vid] = lead.id
        self._colour(act, snap)
        return True

    def _storage_refuse(self, snap: "Snapshot", lead: "SnapshotVehicle", previous: _Active | None,
                        fit) -> bool:
        """A plan that would fill the lead's approach is not applied: its CAVs stay with SUMO and
        the lead tries again after ``retry_period_s`` (docs/methods.md, "Storage guard")."""
        assert self.storage is not None
        self.storage.refused += 1
        retry = snap.time_s + float(self.opts["retry_period_s"])
        log.info("t=%.1f platoon %s: plan refused by the storage guard (needs %.1f m of %.1f m at +%.1f s)",
                 snap.time_s, lead.id, fit.max_needed_m, fit.available_m, fit.at_s)
        if previous is None:
            self._retry_first_plan_s[lead.id] = retry
            return False
        self._stop_following(previous, "storage", retry)
        return True

    def _stop_following(self, act: _Active, reason: str, retry_s: float) -> None:
        """Hand a platoon's CAVs back to SUMO, counted as a fallback for ``reason``; the lead
        may plan again from ``retry_s``."""
        self.counts["fallbacks"] += 1
        self.fallback_reasons[reason] = self.fallback_reasons.get(reason, 0) + 1
        act.record.fallbacks += 1
        act.record.fallback_reasons.append(reason)
        if act.following:
            self._to_release.update(v for v in (act.lead_id, act.trailing_id, *act.guided_ids) if v)
        act.following = False
        act.next_retry_s = retry_s

    def _storage_still_fits(self, snap: "Snapshot", lead: "SnapshotVehicle", act: _Active) -> bool:
        """Once a second: does the running plan still leave room behind the lead (arrivals may
        exceed the measured rate)? A plan that does not is ended."""
        t = snap.time_s
        if self.storage is None or not act.following or not self.storage.check_due(act.lead_id, t):
            return True
        fit = self.storage.check(snap, lead, act.plan, from_s=t)
        if fit is None or fit.fits:
            return True
        self.storage.ended += 1
        log.info("t=%.1f platoon %s: plan ended by the storage guard (needs %.1f m of %.1f m at +%.1f s)",
                 t, act.lead_id, fit.max_needed_m, fit.available_m, fit.at_s)
        self._stop_following(act, "storage", t + float(self.opts["retry_period_s"]))
        return False

    def _replan_trigger(self, snap: "Snapshot", lead: "SnapshotVehicle", act: _Active) -> str | None:
        """Why the event-triggered check must re-plan ("members", "position", "speed"), or None
        while the measured platoon is still on its plan."""
        formed = self._form(snap, lead)
        if formed is None or formed[0].vehicle_ids != act.formed_ids:
            return "members"
        tol_m, tol_mps = self.opts["replan_tolerance_m"], self.opts["replan_tolerance_mps"]
        for vid in act.formed_ids:
            v = snap.vehicles.get(vid)
            state = plan_state_at(act.plan, vid, snap.time_s)
            if v is None or state is None:
                continue
            dx, dv = -float(v.dist_to_stop_m) - state[0], float(v.speed_mps) - state[1]
            for cause, dev, tol in (("position", dx, tol_m), ("speed", dv, tol_mps)):
                if tol is not None and abs(dev) > tol:
                    log.debug("t=%.1f platoon %s: re-plan, %s %s off its plan by %+.2f (x %+.2f m, "
                              "v %+.2f m/s)", snap.time_s, act.lead_id, vid, cause, dev, dx, dv)
                    return cause
        return None

    def _colour(self, act: _Active, snap: "Snapshot", role: str | None = None) -> None:
        """Colour a platoon's members by role in sumo-gui (``colour_roles``; nothing otherwise)."""
        if self.context is None or not self.context.colour_roles or self._actuator is None:
            return
        roles = [(act.lead_id, "lead"), *((g, "guided") for g in act.guided_ids)]
        if act.trailing_id:
            roles.append((act.trailing_id, "trailing"))
        for vid, own in roles:
            if vid in snap.vehicles:
                self._actuator.set_colour(vid, ROLE_COLOURS[role or own])

    def _release_members(self, act: _Active, keep: set[str] = frozenset()) -> None:
        for vid, owner in list(self.member_of.items()):
            if owner == act.lead_id and vid not in keep:
                del self.member_of[vid]

    def _end(self, act: _Active, snap: "Snapshot", actuator: "Actuator", reason: str) -> None:
        act.record.end_reason = reason
        self._colour(act, snap, "released")
        if act.record.tail_id and act.record.tail_cross_s is None:
            self._tails[act.record.tail_id] = act.record
        for vid in (act.lead_id, act.trailing_id, *act.guided_ids):
            if vid and vid in snap.vehicles and snap.vehicles[vid].kind == CAV:
                actuator.release(vid)
        self._release_members(act)
        del self.active[act.lead_id]
        self.led.add(act.lead_id)
        # guided vehicles keep following the platoon ahead of them; the trailing CAV, still in the CZ,
        # may lead the vehicles behind it, which no plan covers (members_lead_again)
        self.led.update(act.record.guided_ids)
        if act.trailing_id:
            if self.opts["members_lead_again"] and math.isfinite(act.record.tail_deadline_s):
                self._lead_again_until[act.trailing_id] = act.record.tail_deadline_s
            else:
                self.led.add(act.trailing_id)

    # --- hooks --------------------------------------------------------------------------------
    def on_step(self, snap: "Snapshot", actuator: "Actuator") -> None:
        t = snap.time_s
        vehicles = snap.vehicles
        self._actuator = actuator
        for vid in snap.arrived:
            self._cut_from.pop(vid, None)
            self._lead_again_until.pop(vid, None)
            self._retry_first_plan_s.pop(vid, None)
        self._track(snap, actuator)
        self._track_tails(snap)
        if self.storage is not None:
            self.storage.observe(snap)
        # 1. platoons whose lead left the CZ, or lost members
        for act in list(self.active.values()):
            lead = vehicles.get(act.lead_id)
            if lead is None or lead.zone != CZ:
                if lead is not None and (lead.zone == MZ or not lead.dist_to_stop_m > 0):
                    act.record.lead_cross_s = t
                    self._end(act, snap, actuator, "lead_crossed")
                else:
                    self.counts["lead_lost"] += 1
                    self._end(act, snap, actuator, "lead_left")
                continue
            if act.trailing_id is not None and act.trailing_id not in vehicles:
                self.counts["trailing_lost"] += 1
                act.trailing_id = None
            gone = [g for g in act.guided_ids if g not in vehicles]
            if gone:
                self.counts["members_left"] += len(gone)
                act.guided_ids = tuple(g for g in act.guided_ids if g in vehicles)
                for g in gone:
                    self.member_of.pop(g, None)
        # 2. re-planning (receding horizon, retries after a fallback, missed windows)
        for act in list(self.active.values()):
            lead = vehicles[act.lead_id]
            far_enough = lead.dist_to_stop_m > float(self.opts["min_plan_distance_m"])
            if not act.following:
                if (t >= act.next_retry_s and far_enough
                        and act.record.fallbacks <= int(self.opts["max_retries"])):
                    self.counts["replans"] += 1
                    if not self._plan(snap, lead, act):
                        act.next_retry_s = t + float(self.opts["retry_period_s"])
                continue
            if not self._storage_still_fits(snap, lead, act):
                continue
            after = self.opts["failsafe_replan_s"]
            if (after is not None and act.failsafe_since_s is not None and far_enough
                    and t - act.failsafe_since_s >= float(after) - 1e-9):
                # the plan asks for speeds the real traffic ahead does not allow: re-plan from here
                self.counts["failsafe_replans"] += 1
                self.counts["replans"] += 1
                act.record.failsafe_replans += 1
                act.failsafe_since_s = None
                self._plan(snap, lead, act)
                continue
            if t > act.plan.t_f + float(self.opts["missed_window_s"]):
                # the lead missed its window (held up by traffic ahead): plan for the next green if
                # there is room to, else hand the platoon to SUMO until the lead crosses
                self.counts["missed_window_replans"] += 1
                if far_enough:
                    self.counts["replans"] += 1
                    self._plan(snap, lead, act)
                else:
                    act.following = False
                    act.next_retry_s = math.inf
                    for vid in (act.lead_id, act.trailing_id):
                        if vid and vid in vehicles:
                            actuator.release(vid)
            elif t >= act.next_replan_s and far_enough:
                trigger = self._replan_trigger(snap, lead, act) if self.event_triggered else "period"
                if trigger is None:
                    self.counts["replans_skipped"] += 1
                    act.next_replan_s = t + float(self.opts["replan_period_s"])
                    continue
                if self.event_triggered:
                    self.replan_triggers[trigger] = self.replan_triggers.get(trigger, 0) + 1
                self.counts["replans"] += 1
                self._plan(snap, lead, act)
        # 3. new platoons: a CAV in a CZ that leads nothing and is in no platoon
        started: set[str] = set()
        for v in vehicles.values():
            if (v.kind == CAV and v.zone == CZ and v.id not in self.member_of and v.id not in self.led
                    and v.approach not in started
                    and v.dist_to_stop_m > float(self.opts["min_plan_distance_m"])
                    and self._retry_first_plan_s.get(v.id, -math.inf) <= t):
                if self._plan(snap, v, None):
                    started.add(v.approach)
                    self._retry_first_plan_s.pop(v.id, None)
                elif v.id not in self._retry_first_plan_s or self._retry_first_plan_s[v.id] <= t:
                    self.led.add(v.id)     # no platoon possible (no signal ahead): leave it to SUMO
        # 4. commands for the step that follows
        for vid in self._to_release:
            v = vehicles.get(vid)
            if v is not None and v.kind == CAV:
                actuator.release(vid)
        self._to_release = set()
        if self.advisor is not None and self.context is not None:
            self.advisor.step(snap, self.context.signal_windows, actuator, self.member_of)
        t_next = t + snap.step_length_s
        source = self.name
        failsafes = bool(self.opts["failsafes"])
        margin = float(self.opts["failsafe_margin_m"])
        for act in self.active.values():
            if not act.following:
                continue
            plan = act.plan
            if t_next < act.apply_at_s - 1e-9:
                # the plan is still being computed (plan_latency_s): the CAVs keep the previous
                # plan, or SUMO's model when there was none
                plan = act.previous_plan
            acted = False
            for vid in (act.lead_id, act.trailing_id):
                if vid is None or vid not in vehicles or plan is None or vid not in plan.controlled_ids:
                    continue
                planned = max(0.0, plan.commanded_speed(vid, t_next))
                speed, name = planned, None
                if failsafes:
                    speed, name = apply_failsafes(planned, vehicles[vid], snap, self.params, margin)
                    if name is not None:
                        log.debug("t=%.1f platoon %s: failsafe %s changed %s's command %.2f -> %.2f m/s "
                                  "(leader %s)", t, act.lead_id, name, vid, planned, speed,
                                  vehicles[vid].leader_id)
                        acted = True
                        self.failsafe_counts[name] += 1
                        if vid == act.lead_id:
                            act.record.lead_failsafe_steps += 1
                        else:
                            act.record.trailing_failsafe_steps += 1
                self.planned_commands += 1
                actuator.command_speed(vid, speed, source)
                self._commanded[vid] = (act, plan, speed, name is not None)
            if not acted:
                act.failsafe_since_s = None
            elif act.failsafe_since_s is None:
                act.failsafe_since_s = t
            self._guided_cav_commands(snap, act, actuator)

    def _track_tails(self, snap: "Snapshot") -> None:
        """Record when the last members of ended platoons cross the stop line."""
        if not self._tails:
            return
        for vid in list(self._tails):
            v = snap.vehicles.get(vid)
            if v is None:
                del self._tails[vid]          # left the observed area without a crossing seen
            elif v.zone == MZ or not v.dist_to_stop_m > 0:
                self._tails.pop(vid).tail_cross_s = snap.time_s

    def _guided_cav_commands(self, snap: "Snapshot", act: _Active, actuator: "Actuator") -> None:
        ids = [g for g in act.guided_ids if g in snap.vehicles and snap.vehicles[g].kind == CAV
               and snap.vehicles[g].zone == CZ]
        if not ids:
            return
        vs = [snap.vehicles[g] for g in ids]
        _acc, cmd = blov_speed_commands(np.array([v.speed_mps for v in vs]),
                                        np.array([v.headway_front_m for v in vs]),
                                        np.array([v.headway_back_m for v in vs]),
                                        self._blov_params, snap.step_length_s)
        actuator.command_speeds(ids, cmd.tolist(), GUIDED_CAV_SOURCE)

    def _track(self, snap: "Snapshot", actuator: "Actuator") -> None:
        """|SUMO speed - plan speed| of the CAVs commanded last step whose command SUMO kept."""
        overridden = actuator.last_overridden
        for vid, (act, plan, commanded, failsafed) in self._commanded.items():
            v = snap.vehicles.get(vid)
            if v is None:
                continue
            if vid in overridden:
                if vid == act.lead_id:
                    act.record.lead_overrides += 1
                else:
                    act.record.trailing_overrides += 1
                act.record.override_deficit_mps.append(commanded - v.speed_mps)
                continue
            if not failsafed:
                act.record.plan_speed_error_mps.append(abs(v.speed_mps - plan.commanded_speed(vid, snap.time_s)))
        self._commanded = {}

    def on_start(self, context) -> None:
        super().on_start(context)
        if self.problem_recorder is not None and context.output_dir is None:
            raise ConfigError(f"method {self.name!r}: option 'record_problems' needs an output folder "
                              "(ControllerListener(output_dir=...); runs of the runner have one)")
        layout = context.layout
        self._zone_spec = {z.lane: z for z in layout.zones} if layout is not None else {}
        if self.opts["storage_guard"] and layout is not None:
            # a column slower than half of v* passes fewer vehicles a second (v / (L + d_safe + tau v),
            # 0.44 veh/s with Table 1) than a green feeds it at saturation: it fills the approach
            guard = StorageGuard(layout, self.params, 0.5 * self.coordinator.v_star)
            self.storage = guard if guard.active else None

    def on_finish(self) -> dict[str, Any]:
        if self.problem_recorder is not None and self.context is not None \
                and self.context.output_dir is not None:
            path = self.problem_recorder.write(Path(self.context.output_dir) / PROBLEMS_FILE)
            log.info("wrote %d plan problems to %s", len(self.problem_recorder.problems), path)
        for act in list(self.active.values()):
            act.record.end_reason = act.record.end_reason or "run_ended"
        solve_ms = [s for r in self.records for s in r.solve_ms]
        latencies = [x for r in self.records for x in r.plan_latency_s]
        deficits = [d for r in self.records for d in r.override_deficit_mps]
        iters = [i for r in self.records for i in r.iterations if i >= 0]
        arrived = [r.arrived_in_window for r in self.records if r.arrived_in_window is not None]
        tails = [r.tail_in_green for r in self.records if r.tail_in_green is not None]
        rows = [record_row(r) for r in self.records]
        return {
            **self.counts,
            "fallback_reasons": dict(sorted(self.fallback_reasons.items())),
            "replan_period_s": self.opts["replan_period_s"],
            "replan_tolerance_m": self.opts["replan_tolerance_m"],
            "replan_tolerance_mps": self.opts["replan_tolerance_mps"],
            "replan_triggers": dict(sorted(self.replan_triggers.items())),
            "solve_ms_median": round(statistics.median(solve_ms), 3) if solve_ms else None,
            "solve_ms_max": round(max(solve_ms), 3) if solve_ms else None,
            "solve_ms_total": round(sum(solve_ms), 3),
            "build_ms_total": round(self.build_ms_total, 3),
            "solvers_built": len(self.coordinator.cached_structures) + self.coordinator.solvers_dropped,
            "solvers_dropped": self.coordinator.solvers_dropped,
            "iterations_median": statistics.median(iters) if iters else None,
            "leads_arrived_in_window": sum(bool(a) for a in arrived),
            "leads_arrived": len(arrived),
            "tails_crossed_in_green": sum(bool(a) for a in tails),
            "tails_crossed": len(tails),
            "platoon_timing": self.opts["platoon_timing"],
            "plan_latency_s": self.opts["plan_latency_s"],
            "plan_latency_median_s": (round(statistics.median(latencies), 6) if latencies else None),
            "plan_latency_max_s": round(max(latencies), 6) if latencies else None,
            "failsafes": dict(self.failsafe_counts) if self.opts["failsafes"] else None,
            "planned_commands": self.planned_commands,
            "failsafe_share": (sum(self.failsafe_counts.values()) / self.planned_commands
                               if self.planned_commands else 0.0),
            "override_steps": len(deficits),
            "override_deficit_median_mps": round(statistics.median(deficits), 4) if deficits else None,
            "lone_cav_plans": self.opts["lone_cav_plans"],
            "lone_cavs_unplanned": len(self.lone_unplanned),
            "storage_guard": bool(self.opts["storage_guard"]),
            **({"storage_guarded_approaches": [], "storage_refusals": 0, "storage_ended": 0}
               if self.storage is None else self.storage.metrics()),
            "oz_advice": self.advisor is not None,
            **({} if self.advisor is None else self.advisor.metrics()),
            "platoons": rows,
            **({} if self.problem_recorder is None else
               {"plan_problems": len(self.problem_recorder.problems)}),
        }


@register_method
class OnePlusNPlusOne(PlatoonMethod):
    """The paper's "1+n+1" control: lead and trailing CAV planned with the BLOV prediction."""

    name = "1+n+1"
    coordinator_method = "1+n+1"


@register_method
class OnePlusN(PlatoonMethod):
    """The "1+n" benchmark: lead CAV only, predicted without the backward-looking effect (p = 1)."""

    name = "1+n"
    coordinator_method = "1+n"
