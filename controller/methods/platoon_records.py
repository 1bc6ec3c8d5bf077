"""What the platoon methods keep per platoon: the record of its plans and outcome (a row of
``method_metrics.platoons`` in metrics.json) and the state of a platoon the method holds."""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass, field, fields
from typing import Any

from cloud_coordinator.coordinator import Plan

__all__ = ["ActivePlatoon", "PlatoonRecord", "record_row", "records_summary"]


@dataclass
class PlatoonRecord:
    """One platoon's plan and outcome (a row of ``method_metrics.platoons`` in metrics.json)."""

    lead_id: str
    trailing_id: str | None
    guided_ids: list[str]
    structure: str
    approach: str
    formed_s: float
    lead_distance_m: float
    """Lead's distance to the stop line when the platoon formed [m]."""
    lead_speed_mps: float
    t_f_s: float
    """Planned arrival of the lead at the stop line (last plan) [s]."""
    window_start_s: float
    """Start of the green window of the last plan (after the platoon-ahead guard) [s]."""
    window_end_s: float
    v_star_mps: float
    """Terminal speed of the last plan [m/s] (v*, or the lead's own with no guided vehicle)."""
    plans: int = 0
    fallbacks: int = 0
    fallback_reasons: list[str] = field(default_factory=list)
    solve_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    max_soft_violation: float = 0.0
    max_control_variation_mps2: float = 0.0
    """Largest :attr:`Plan.control_variation_mps2` of the platoon's optimised plans (chattering)."""
    lead_cross_s: float | None = None
    """When the lead actually crossed the stop line (entered the junction) [s]."""
    end_reason: str = ""
    lead_overrides: int = 0
    """Steps in which SUMO's checks overrode the lead's planned speed."""
    trailing_overrides: int = 0
    """Steps in which SUMO's checks overrode the trailing CAV's planned speed."""
    plan_speed_error_mps: list[float] = field(default_factory=list)
    """|SUMO speed - planned speed| of the controlled CAVs at every step their command was the plan's
    speed (no failsafe changed it) and SUMO kept it (summarised at the end)."""
    override_deficit_mps: list[float] = field(default_factory=list)
    """Commanded speed - SUMO speed of the controlled CAVs at every step SUMO overrode their
    command (summarised at the end: how much, not only how often)."""
    tail_id: str = ""
    """The platoon's last member (trailing CAV, else the last guided vehicle, else the lead)."""
    tail_deadline_s: float = math.nan
    """Latest crossing of the last member that the timing allowed (green end less the margin) [s]."""
    tail_cross_s: float | None = None
    """When the last member actually crossed the stop line [s]."""
    members_cut: int = 0
    """Vehicles the last plan left out because the green could not take them (green-capacity split)."""
    lead_failsafe_steps: int = 0
    """Commands of the lead that a failsafe changed from the plan's speed
    (:mod:`controller.methods.failsafes`)."""
    trailing_failsafe_steps: int = 0
    """Commands of the trailing CAV that a failsafe changed from the plan's speed."""
    failsafe_replans: int = 0
    """Re-plans because a failsafe kept acting for ``failsafe_replan_s``."""
    plan_latency_s: list[float] = field(default_factory=list)
    """Simulated computing time of each plan: from its request to the time it was applied [s]."""

    def note_plan(self, plan: Plan, latency_s: float) -> None:
        """Count one plan of this platoon: its latency, its solve (when one ran), its largest soft
        violation and, for an optimised plan, its control variation."""
        self.plans += 1
        self.plan_latency_s.append(round(latency_s, 6))
        d = plan.diagnostics
        if d.iterations >= 0:          # a solve ran (not a fallback decided before solving)
            self.solve_ms.append(round(1000.0 * d.wall_time_s, 3))
            self.iterations.append(int(d.iterations))
        if d.violations:
            self.max_soft_violation = max(self.max_soft_violation, max(d.violations.values()))
        if not plan.fallback:
            self.max_control_variation_mps2 = max(self.max_control_variation_mps2,
                                                  round(plan.control_variation_mps2, 4))

    @property
    def arrived_in_window(self) -> bool | None:
        if self.lead_cross_s is None:
            return None
        return self.window_start_s - 0.5 <= self.lead_cross_s <= self.window_end_s + 1e-6

    @property
    def tail_in_green(self) -> bool | None:
        """The last member crossed before the green it was planned for ended (None: not yet)."""
        if self.tail_cross_s is None or not math.isfinite(self.tail_deadline_s):
            return None
        return self.tail_cross_s <= self.tail_deadline_s + 1e-6


@dataclass
class ActivePlatoon:
    """A platoon the method holds: its record, its plan and its members."""

    record: PlatoonRecord
    plan: Plan
    lead_id: str
    trailing_id: str | None
    guided_ids: tuple[str, ...]
    approach: str
    following: bool
    """True while the CAVs follow ``plan``; False after a fallback (released to SUMO)."""
    next_replan_s: float
    next_retry_s: float = math.inf
    formed_ids: tuple[str, ...] = ()
    """The members of the platoon snapshot the plan was made for (lead first)."""
    failsafe_since_s: float | None = None
    """Since when a failsafe has changed a command of this platoon's CAVs in every step [s]."""
    apply_at_s: float = -math.inf
    """``plan`` is applied from this time on (the plan's request time plus its latency) [s]."""
    previous_plan: Plan | None = None
    """The plan the CAVs follow until ``apply_at_s`` (None: they are not commanded until then)."""

    @property
    def member_ids(self) -> tuple[str, ...]:
        """Lead, guided vehicles and trailing CAV (if any): the vehicles a following plan commands
        or predicts."""
        return (self.lead_id, *self.guided_ids) + ((self.trailing_id,) if self.trailing_id else ())


#: the record's fields in their order (the keys of a metrics.json row, before the derived ones)
_RECORD_FIELDS = tuple(f.name for f in fields(PlatoonRecord))


def record_row(r: PlatoonRecord) -> dict[str, Any]:
    """The metrics.json row of a record: per-step lists summarised, the derived flags added."""
    # field by field, not dataclasses.asdict: asdict deep-copies the per-step lists only for them to
    # be summarised here (a fifth of the end of a one-hour run); every field holds plain values
    row = {name: (list(value) if isinstance(value, list) else value)
           for name, value in ((f, getattr(r, f)) for f in _RECORD_FIELDS)}
    errs = row.pop("plan_speed_error_mps")
    deficits = row.pop("override_deficit_mps")
    row["override_deficit_median_mps"] = round(statistics.median(deficits), 4) if deficits else None
    row["override_deficit_max_mps"] = round(max(deficits), 4) if deficits else None
    row["arrived_in_window"] = r.arrived_in_window
    row["tail_in_green"] = r.tail_in_green
    row["plan_speed_error_max_mps"] = round(max(errs), 4) if errs else None
    return row


def records_summary(records: list[PlatoonRecord]) -> dict[str, Any]:
    """Figures over all platoons of a run (keys of ``method_metrics`` in metrics.json): solve times,
    iterations, arrivals in the window, tails in their green, plan latencies, SUMO's overrides."""
    solve_ms = [s for r in records for s in r.solve_ms]
    latencies = [x for r in records for x in r.plan_latency_s]
    deficits = [d for r in records for d in r.override_deficit_mps]
    iters = [i for r in records for i in r.iterations if i >= 0]
    arrived = [r.arrived_in_window for r in records if r.arrived_in_window is not None]
    tails = [r.tail_in_green for r in records if r.tail_in_green is not None]
    return {
        "solve_ms_median": round(statistics.median(solve_ms), 3) if solve_ms else None,
        "solve_ms_max": round(max(solve_ms), 3) if solve_ms else None,
        "solve_ms_total": round(sum(solve_ms), 3),
        "iterations_median": statistics.median(iters) if iters else None,
        "leads_arrived_in_window": sum(bool(a) for a in arrived),
        "leads_arrived": len(arrived),
        "tails_crossed_in_green": sum(bool(a) for a in tails),
        "tails_crossed": len(tails),
        "plan_latency_median_s": (round(statistics.median(latencies), 6) if latencies else None),
        "plan_latency_max_s": round(max(latencies), 6) if latencies else None,
        "override_steps": len(deficits),
        "override_deficit_median_mps": round(statistics.median(deficits), 4) if deficits else None,
        "platoons": [record_row(r) for r in records],
    }
