"""Closed-loop platoon control in SUMO: the methods ``1+n+1`` and ``1+n``.

:class:`PlatoonMethod` plugs the :class:`cloud_coordinator.Coordinator` into the per-step controller:
it forms a platoon when a lead CAV is in a CZ, plans it from the signal and the vehicle ahead,
follows the plan with ``setSpeed`` (SUMO's checks on), re-plans, ends it when the lead leaves the CZ,
and falls back to SUMO's car-following model when a plan fails. The steps, the options and the
recording of planning problems: docs/methods.md.

Its rooms: the timing rules (green window, cut, terminal speed) in :mod:`.platoon_timing`, the
predictions of the vehicles on an approach in :mod:`.prediction`, each step's commands and SUMO's
overrides of them in :mod:`.plan_following`, the per-platoon records in :mod:`.platoon_records`, the
options in :mod:`.platoon_options`, the OZ advice in :mod:`.approach_advice` and the short approaches'
rules in :mod:`.short_approaches`.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Mapping

from cloud_coordinator import AheadTrajectory, Coordinator, form_platoons
from cloud_coordinator.coordinator import CoordinatorOptions, Plan
from cloud_coordinator.interrupts import raise_if_interrupted
from cloud_coordinator.models import ov_backward_free, ov_forward_free
from cloud_coordinator.ocp import OcpOptions
from cloud_coordinator.problems import ProblemRecorder
from cloud_coordinator.solvers import SolverOptions
from cloud_coordinator.platoon import GUIDANCE_MARGIN_M, PlanVehicle

from controller.methods.approach_advice import ApproachAdvisor
from controller.errors import ConfigError
from controller.methods.base import Method, register_method
from controller.methods.platoon_options import PLATOON_DEFAULTS, RED_LIGHT_MARGIN, check_platoon_options
from controller.methods.plan_following import PlanFollower
from controller.methods.platoon_records import ActivePlatoon as _Active, PlatoonRecord, records_summary
from controller.methods.platoon_timing import PlatoonTiming, WindowChoice
from controller.methods.short_approaches import NOBODY_TO_GUIDE, STOPS_ANYWAY, StorageGuard, first_plan_wait_s
from controller.methods.prediction import ApproachPredictor, plan_state_at
from controller.snapshot import CAV, CZ, MZ

if TYPE_CHECKING:
    from controller.actuator import Actuator
    from controller.signal import SignalInfo
    from controller.snapshot import Snapshot, SnapshotVehicle

__all__ = ["PlatoonMethod", "OnePlusNPlusOne", "OnePlusN", "PlatoonRecord"]

log = logging.getLogger(__name__)

#: file (in the run folder) of the plan problems recorded with the option ``record_problems``
PROBLEMS_FILE = "plan_problems.jsonl"

#: wall-clock budget of a plan [s] when the option ``time_budget_s`` is null: in effect none
NO_TIME_BUDGET_S = 1e6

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
        self.yellow_pass_s = self.coordinator.v_star / (2.0 * abs(float(params.a_min_mps2)))
        """A member may still cross this long after its green ends [s]: at v* it is within its
        comfortable stopping distance v*^2 / 2b of the line at the yellow's onset, so SUMO lets it
        pass (0.98 s with Table 1). Measured: one headway d*/v* (1.87 s) instead carried members
        that SUMO then stopped at the yellow."""
        margin = opts["green_start_margin_s"]
        self.timing = PlatoonTiming(params, self.coordinator_method, opts, self.coordinator.v_star,
                                    self.headway_time_s, self.guided_free_speed, self.yellow_pass_s,
                                    None if margin == RED_LIGHT_MARGIN else float(margin))
        """The timing rules: green window, cut, terminal speed (:mod:`.platoon_timing`)."""
        self.predictor = ApproachPredictor(params, opts, self.coordinator.v_star,
                                           self.coordinator.options.max_horizon_s, self.yellow_pass_s,
                                           self._following_plan, self._signal_info)
        """Predictions of the vehicles on an approach (:class:`.prediction.ApproachPredictor`)."""
        self._actuator: "Actuator | None" = None
        self._tails: dict[str, PlatoonRecord] = {}
        """Last members of ended platoons, until they cross (their crossing time is recorded)."""
        self.active: dict[str, _Active] = {}          # lead id -> platoon
        self.member_of: dict[str, str] = {}           # vehicle id -> lead id of its platoon
        self.led: set[str] = set()                    # CAVs that have led a platoon to its end
        self.records: list[PlatoonRecord] = []
        self.counts = {"platoons_formed": 0, "plans": 0, "replans": 0, "fallbacks": 0,
                       "missed_window_replans": 0, "trailing_lost": 0, "lead_lost": 0,
                       "members_left": 0, "replans_skipped": 0, "platoons_cut": 0,
                       "failsafe_replans": 0, "rescue_solves": 0, "rescued_plans": 0,
                       "latency_too_late": 0}
        self.follower = PlanFollower(params, self.name, bool(opts["failsafes"]),
                                     float(opts["failsafe_margin_m"]))
        """Each step's commands of the following platoons (:mod:`.plan_following`)."""
        self.replan_triggers: dict[str, int] = {}
        """Event-triggered mode: why each periodic check re-planned (members, position, speed)."""
        self.fallback_reasons: dict[str, int] = {}
        self.build_ms_total = 0.0      # wall time spent building OCPs and solvers [ms]
        self.problem_recorder = (ProblemRecorder(self.coordinator) if opts["record_problems"]
                                 else None)
        latency = opts["plan_latency_s"]
        self.measured_latency = latency == "measured"
        """``plan_latency_s`` "measured": a plan takes the solver's wall time (times
        ``plan_latency_scale``) of simulated time."""
        self.fixed_latency_s = 0.0 if self.measured_latency else float(latency)
        self._latency_estimate_s = self.fixed_latency_s
        """The latency the next plan is computed for: the fixed one, or the last measured."""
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
        self.stop_anyway_unplanned: set[str] = set()
        """Leads on approaches without an OZ left to SUMO because their green was too far away to
        reach without stopping (``no_oz_min_plan_speed_mps``, at least once)."""
        self.lone_unplanned: set[str] = set()
        """Leads of platoons with nobody to guide (a lone CAV, a CAV pair) left to SUMO by
        ``lone_cav_plans`` (at least once)."""

    # --- helpers ------------------------------------------------------------------------------
    def _plan_vehicle(self, v: "SnapshotVehicle") -> PlanVehicle:
        return PlanVehicle(v.id, v.kind, -float(v.dist_to_stop_m), max(0.0, float(v.speed_mps)),
                           float(v.accel_mps2))

    def _following_plan(self, vehicle_id: str) -> Plan | None:
        """The plan that covers a vehicle: its platoon's, while the platoon follows it."""
        owner = self.member_of.get(vehicle_id)
        if owner is not None and owner in self.active and self.active[owner].following:
            return self.active[owner].plan
        return None

    def _signal_info(self, vehicle_id: str) -> "SignalInfo | None":
        """The coming green windows of a vehicle's link (None before the start or with no signal)."""
        return self.context.signal_windows(vehicle_id) if self.context is not None else None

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

    def _signal_window(self, snap: "Snapshot", lead: "SnapshotVehicle", ahead: AheadTrajectory | None,
                       members: "list[SnapshotVehicle]", start_margin_s: float = 0.0) -> WindowChoice | None:
        """The platoon's green window (:meth:`PlatoonTiming.window`) from the lead's signal."""
        return self.timing.window(snap.time_s, lead, ahead, members, self._signal_info(lead.id),
                                  start_margin_s)

    def _plan(self, snap: "Snapshot", lead: "SnapshotVehicle", previous: _Active | None) -> bool:
        try:
            formed = self._form(snap, lead)
            if formed is None:
                return False
            psnap, _ = formed
            ahead = self.predictor.ahead(snap, lead)
            # the lead's own speed: the terminal speed of a platoon without guided vehicles
            own_speed = previous.record.lead_speed_mps if previous is not None else float(lead.speed_mps)
            # the margin at the terminal speed of the platoon as formed (a cut below may leave its lead
            # alone, to be planned to its own speed: then this margin is the one of v*)
            # SUMO brakes the lead for the red at its vType's decel, not at the model's a_min
            decel = self.context.type_decel_mps2(lead.type_id) if self.context is not None else None
            margin = self.timing.start_margin_for(self.timing.terminal_speed(psnap, own_speed),
                                                  snap.step_length_s, decel)
            sig = self._signal_window(snap, lead, ahead, [snap.vehicles[v] for v in psnap.vehicle_ids],
                                      margin)
            if sig is None:
                return False
            window, g, r, carried, tail_deadline = sig
            members_cut = len(psnap.vehicles) - carried
            if self.timing.leads_again(lead.id) and carried < 2:
                return False            # nobody behind it fits into its green: nothing to lead
            if members_cut > 0:
                self.timing.note_cut(psnap.vehicle_ids[carried:], tail_deadline)
                psnap = self.timing.cut(psnap, carried)
            if previous is None:
                wait, why = first_plan_wait_s(self._zone_spec.get(lead.approach), float(lead.dist_to_stop_m),
                                              not psnap.guided, self.max_gap_m,
                                              float(self.opts["min_plan_distance_m"]),
                                              self.opts["lone_cav_plans"], g - snap.time_s,
                                              self.opts["no_oz_min_plan_speed_mps"])
                if why == NOBODY_TO_GUIDE:
                    self.lone_unplanned.add(lead.id)
                elif why == STOPS_ANYWAY:
                    self.stop_anyway_unplanned.add(lead.id)
                if wait is not None:
                    self._retry_first_plan_s[lead.id] = snap.time_s + wait
                    return False
            warm = previous.plan.warm_start if previous is not None and previous.following else None
            t_plan = snap.time_s + self._latency_estimate_s
            plan_psnap = (psnap if self._latency_estimate_s <= 0.0
                          else self.predictor.platoon_at(snap, psnap, ahead, t_plan,
                                                         self.context.blov_kinds if self.context else ()))
            if (self._latency_estimate_s > 0.0
                    and -plan_psnap.lead.position_m <= float(self.opts["min_plan_distance_m"])):
                # the lead is at the line before a plan could apply: as for a lead too near it,
                # nothing to plan, and a running platoon is left to SUMO until its lead crosses
                self.counts["latency_too_late"] += 1
                if previous is not None:
                    self._hand_to_sumo(previous, math.inf)
                return False
            terminal = self.timing.terminal_speed(psnap, own_speed)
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
        if self.measured_latency:
            latency = float(self.opts["plan_latency_scale"]) * max(0.0, float(d.wall_time_s))
            self._latency_estimate_s = latency
        else:
            latency = self.fixed_latency_s
        rec.note_plan(plan, latency)
        self.build_ms_total += 1000.0 * d.build_time_s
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
                self._to_release.update(previous.member_ids)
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
        self._hand_to_sumo(act, retry_s)

    def _hand_to_sumo(self, act: _Active, retry_s: float) -> None:
        """Release a following platoon's vehicles to SUMO; its lead may plan again from ``retry_s``."""
        if act.following:
            self._to_release.update(act.member_ids)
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
                self.timing.note_leads_again(act.trailing_id, act.record.tail_deadline_s)
            else:
                self.led.add(act.trailing_id)

    # --- hooks --------------------------------------------------------------------------------
    def on_step(self, snap: "Snapshot", actuator: "Actuator") -> None:
        t = snap.time_s
        vehicles = snap.vehicles
        self._actuator = actuator
        for vid in snap.arrived:
            self.timing.forget(vid)
            self._retry_first_plan_s.pop(vid, None)
        self.follower.track(snap, actuator)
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
        for act in self.active.values():
            if act.following:
                self.follower.command(snap, act, actuator)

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
        summary = records_summary(self.records)
        return {
            **self.counts,
            "fallback_reasons": dict(sorted(self.fallback_reasons.items())),
            "replan_period_s": self.opts["replan_period_s"],
            "replan_tolerance_m": self.opts["replan_tolerance_m"],
            "replan_tolerance_mps": self.opts["replan_tolerance_mps"],
            "replan_triggers": dict(sorted(self.replan_triggers.items())),
            **{k: summary[k] for k in ("solve_ms_median", "solve_ms_max", "solve_ms_total")},
            "build_ms_total": round(self.build_ms_total, 3),
            "solvers_built": len(self.coordinator.cached_structures) + self.coordinator.solvers_dropped,
            "solvers_dropped": self.coordinator.solvers_dropped,
            **{k: summary[k] for k in ("iterations_median", "leads_arrived_in_window", "leads_arrived",
                                       "tails_crossed_in_green", "tails_crossed")},
            "platoon_timing": self.opts["platoon_timing"],
            "plan_latency_s": self.opts["plan_latency_s"],
            **{k: summary[k] for k in ("plan_latency_median_s", "plan_latency_max_s")},
            "failsafes": dict(self.follower.failsafe_counts) if self.opts["failsafes"] else None,
            "planned_commands": self.follower.planned_commands,
            "failsafe_share": self.follower.failsafe_share,
            **{k: summary[k] for k in ("override_steps", "override_deficit_median_mps")},
            "lone_cav_plans": self.opts["lone_cav_plans"],
            "lone_cavs_unplanned": len(self.lone_unplanned),
            "no_oz_min_plan_speed_mps": self.opts["no_oz_min_plan_speed_mps"],
            "stop_anyway_unplanned": len(self.stop_anyway_unplanned),
            "storage_guard": bool(self.opts["storage_guard"]),
            **({"storage_guarded_approaches": [], "storage_refusals": 0, "storage_ended": 0}
               if self.storage is None else self.storage.metrics()),
            "oz_advice": self.advisor is not None,
            **({} if self.advisor is None else self.advisor.metrics()),
            "platoons": summary["platoons"],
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
