"""Following the plans of the platoon methods: each step's commands, and how SUMO kept them.

:class:`PlanFollower` sends, every step, the planned speeds of each following platoon's controlled
CAVs (lead and, under ``1+n+1``, trailing CAV) through the named failsafes
(:mod:`controller.methods.failsafes`), and BLOV commands to the guided CAVs in the CZ (guided
vehicles drive BLOV, whatever their kind). One step later it reads back what SUMO made of them: a
command SUMO overrode is counted with its deficit, a kept one gives the error of SUMO's speed against
the plan's. The counts land in the platoon records and the method's metrics (docs/outputs.md).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from cloud_coordinator.coordinator import Plan
from cloud_coordinator.params import Params

from controller.blov import blov_speed_commands
from controller.methods.failsafes import FAILSAFES, apply_failsafes
from controller.methods.platoon_records import ActivePlatoon
from controller.snapshot import CAV, CZ

if TYPE_CHECKING:
    from controller.actuator import Actuator
    from controller.snapshot import Snapshot

__all__ = ["GUIDED_CAV_SOURCE", "PlanFollower"]

log = logging.getLogger(__name__)

#: actuator source tag of BLOV commands for guided CAVs
GUIDED_CAV_SOURCE = "blov_guided_cav"


class PlanFollower:
    """Each step's commands of the platoons that follow their plans (actuator tag ``source``).

    ``failsafes``: pass the planned speeds through the failsafes (option ``failsafes``) with
    ``margin_m`` off the safe-following gap (``failsafe_margin_m``).
    """

    def __init__(self, params: Params, source: str, failsafes: bool, margin_m: float) -> None:
        self.params = params
        self.source = source
        self.failsafes = bool(failsafes)
        self.margin_m = float(margin_m)
        self.failsafe_counts: dict[str, int] = {name: 0 for name in FAILSAFES}
        """Commands of planned CAVs that each failsafe changed."""
        self.planned_commands = 0
        """Commands of planned CAVs (lead and trailing), with or without a failsafe."""
        self._commanded: dict[str, tuple[ActivePlatoon, Plan, float, bool]] = {}
        """CAVs commanded last step: (platoon, plan, command sent, a failsafe changed it)."""

    @property
    def failsafe_share(self) -> float:
        """Share of the planned commands that a failsafe changed."""
        return sum(self.failsafe_counts.values()) / self.planned_commands if self.planned_commands else 0.0

    def command(self, snap: "Snapshot", act: ActivePlatoon, actuator: "Actuator") -> None:
        """The commands of one following platoon for the step after ``snap``."""
        vehicles = snap.vehicles
        t, t_next = snap.time_s, snap.time_s + snap.step_length_s
        plan: Plan | None = act.plan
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
            if self.failsafes:
                speed, name = apply_failsafes(planned, vehicles[vid], snap, self.params, self.margin_m)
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
            actuator.command_speed(vid, speed, self.source)
            self._commanded[vid] = (act, plan, speed, name is not None)
        if not acted:
            act.failsafe_since_s = None
        elif act.failsafe_since_s is None:
            act.failsafe_since_s = t
        self._guided_cav_commands(snap, act, actuator)

    def _guided_cav_commands(self, snap: "Snapshot", act: ActivePlatoon, actuator: "Actuator") -> None:
        ids = [g for g in act.guided_ids if g in snap.vehicles and snap.vehicles[g].kind == CAV
               and snap.vehicles[g].zone == CZ]
        if not ids:
            return
        vs = [snap.vehicles[g] for g in ids]
        _acc, cmd = blov_speed_commands(np.array([v.speed_mps for v in vs]),
                                        np.array([v.headway_front_m for v in vs]),
                                        np.array([v.headway_back_m for v in vs]),
                                        self.params, snap.step_length_s)
        actuator.command_speeds(ids, cmd.tolist(), GUIDED_CAV_SOURCE)

    def track(self, snap: "Snapshot", actuator: "Actuator") -> None:
        """What SUMO made of last step's commands: overrides counted (with the deficit), and
        |SUMO speed - plan speed| of the commands it kept that no failsafe changed."""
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
