"""Short approaches (a user's network): the storage guard and the first plan on approaches without an OZ.

**Storage guard** (option ``storage_guard``): on an approach whose CZ is truncated (the approach
ends at an upstream junction within the CZ length), a lead planned to arrive at the green's start
leads a slow column that can reach back into the upstream junction. :class:`StorageGuard`
measures, per approach, the vehicles behind the lead and the rate at which vehicles enter it, and
asks :func:`cloud_coordinator.storage.plan_fits_storage` whether the column behind the lead stays
inside the approach along the plan. A plan that does not fit is not applied (the CAVs stay with
SUMO, as without control); a running plan that stops fitting (more arrivals than measured) is
ended. Approach lanes that share their upstream-most CZ lane (one road lane that splits into turn
lanes before the line) share one storage: their vehicles and arrivals are counted together.

**Approaches without an OZ** (:func:`first_plan_wait_s`, option ``lone_cav_plans``): the first
plan waits until followers in guidance range can be seen, and a lone CAV stays with SUMO there.

Rules and measurements: docs/methods.md, "Approaches without an OZ" and "Storage guard".
"""

from __future__ import annotations

import collections
import math
from typing import TYPE_CHECKING

import numpy as np

from cloud_coordinator.storage import StorageCheck, plan_fits_storage
from controller.snapshot import CAV, HDV

if TYPE_CHECKING:
    from cloud_coordinator.coordinator import Plan
    from cloud_coordinator.params import Params
    from controller.snapshot import Snapshot, SnapshotVehicle, ZoneLayout, ZoneSpec

__all__ = ["LONE_CAV_PLANS", "NOBODY_TO_GUIDE", "STOPS_ANYWAY", "StorageGuard", "first_plan_wait_s"]

#: arrival rates are measured over this many seconds of simulation [s] (about one or two cycles)
ARRIVAL_WINDOW_S = 120.0


class StorageGuard:
    """Per-approach arrival rates and the storage check of plans on truncated approaches."""

    def __init__(self, layout: "ZoneLayout", params: "Params", slow_speed_mps: float,
                 window_s: float = ARRIVAL_WINDOW_S) -> None:
        self.params = params
        self.slow_speed_mps = float(slow_speed_mps)
        """Only plan moments with the lead slower than this count [m/s] (a faster column flows)."""
        self.window_s = float(window_s)
        self.group_of: dict[str, str] = {}
        """Approach lane -> its storage group (the upstream-most CZ lane)."""
        self.length_m: dict[str, float] = {}
        """Storage group -> its length [m] (the shortest truncated CZ of its approach lanes)."""
        for z in layout.zones:
            if not z.cz_truncated or z.cz_length_m is None:
                continue
            group = z.cz_lanes[0] if z.cz_lanes else z.lane
            self.group_of[z.lane] = group
            self.length_m[group] = min(self.length_m.get(group, float("inf")), float(z.cz_length_m))
        self._entries: dict[tuple[str, str], collections.deque[float]] = {
            (g, kind): collections.deque() for g in self.length_m for kind in (CAV, HDV)}
        """(storage group, kind) -> times [s] at which vehicles of that kind entered it lately."""
        self._seen: set[str] = set()
        self._start_s: float | None = None
        self._checked_s: dict[str, float] = {}
        """Lead id -> when its running plan was last checked [s]."""
        self.refused = 0
        """Plans not applied because they did not fit."""
        self.ended = 0
        """Running plans ended because they stopped fitting."""

    @property
    def active(self) -> bool:
        """Whether any approach is guarded (else :meth:`observe` and :meth:`check` do nothing)."""
        return bool(self.length_m)

    def observe(self, snap: "Snapshot") -> None:
        """Count the vehicles that entered a guarded approach in this step."""
        if not self.length_m:
            return
        t = snap.time_s
        if self._start_s is None:
            self._start_s = t
        for vid in snap.arrived:
            self._seen.discard(vid)
            self._checked_s.pop(vid, None)
        for v in snap.vehicles.values():
            group = self.group_of.get(v.approach)
            if group is None:
                if v.id in self._seen and v.zone == "":
                    self._seen.discard(v.id)
                continue
            if v.id not in self._seen:
                self._seen.add(v.id)
                self._entries[(group, CAV if v.kind == CAV else HDV)].append(t)
        for entries in self._entries.values():
            while entries and entries[0] < t - self.window_s:
                entries.popleft()

    def arrivals_per_s(self, group: str, kind: str, t_s: float) -> float:
        """Mean rate [veh/s] at which vehicles of ``kind`` entered the group's approach lanes lately
        (over at least 30 s, so that the first vehicles of a run do not make a rate of many)."""
        span = min(self.window_s, max(t_s - (self._start_s if self._start_s is not None else t_s), 1.0))
        return len(self._entries[(group, kind)]) / max(span, 30.0)

    def check(self, snap: "Snapshot", lead: "SnapshotVehicle", plan: "Plan",
              from_s: float | None = None) -> StorageCheck | None:
        """Whether ``plan`` (from ``from_s``, default its start) leaves the column behind ``lead``
        inside its approach; None when the lead's approach is not guarded."""
        group = self.group_of.get(lead.approach)
        if group is None:
            return None
        members = set(plan.guided_ids) | ({plan.trailing_id} if plan.trailing_id else set())
        blov = krauss = 0
        for v in snap.vehicles.values():
            if (self.group_of.get(v.approach) == group and v.zone in ("CZ", "OZ")
                    and v.dist_to_stop_m > lead.dist_to_stop_m):
                if v.kind == CAV and v.id not in members:
                    krauss += 1          # a CAV that SUMO drives keeps Krauss's spacing
                else:
                    blov += 1            # HDVs drive BLOV; platoon members keep BLOV-like gaps
        t = np.asarray(plan.t_grid, dtype=float)
        keep = t >= (t[0] if from_s is None else from_s) - 1e-9
        if not keep.any():
            return None
        t0 = snap.time_s
        return plan_fits_storage(-np.asarray(plan.lead_position, dtype=float)[keep],
                                 np.asarray(plan.lead_speed, dtype=float)[keep], t[keep] - t0,
                                 self.length_m[group], self.params, behind_blov=blov, behind_krauss=krauss,
                                 arrivals_blov_per_s=self.arrivals_per_s(group, HDV, t0),
                                 arrivals_krauss_per_s=self.arrivals_per_s(group, CAV, t0),
                                 slow_speed_mps=self.slow_speed_mps)

    def check_due(self, lead_id: str, t_s: float, period_s: float = 1.0) -> bool:
        """Whether a running plan of ``lead_id`` is due for its check (once every ``period_s``);
        a True answer counts as the check."""
        if t_s < self._checked_s.get(lead_id, -math.inf) + period_s - 1e-9:
            return False
        self._checked_s[lead_id] = t_s
        return True

    def metrics(self) -> dict[str, object]:
        return {"storage_guarded_approaches": sorted(self.group_of), "storage_refusals": self.refused,
                "storage_ended": self.ended}


#: ``lone_cav_plans``: where a platoon with nobody to guide (a lone CAV, or a lead and the trailing CAV
#: right behind it) is planned
LONE_CAV_PLANS = ("with_oz", "always", "never")


#: :func:`first_plan_wait_s`'s reasons for leaving a lead to SUMO for now
NOBODY_TO_GUIDE = "nobody_to_guide"
STOPS_ANYWAY = "stops_anyway"


def first_plan_wait_s(zone: "ZoneSpec | None", lead_dist_m: float, lone: bool, guidance_range_m: float,
                      min_plan_distance_m: float, lone_cav_plans: str, green_in_s: float | None = None,
                      min_plan_speed_mps: float | None = None) -> tuple[float | None, str | None]:
    """(how long a lead's first plan waits [s] or None to plan now, why it is left to SUMO meanwhile:
    :data:`NOBODY_TO_GUIDE`, :data:`STOPS_ANYWAY` or None).

    On an approach without an OZ the vehicles behind a CAV that has just entered the CZ are not
    observed yet: the platoon is formed once the lead is ``guidance_range_m`` into the CZ (or close
    to ``min_plan_distance_m``), 0.5 s at a time. A platoon with nobody to guide (``lone``: no guided
    vehicle; its lead alone, or a lead and the trailing CAV right behind it) is planned only where
    ``lone_cav_plans`` allows it: "with_oz" where an OZ observes its approach, "always", "never"; else
    it tries again a second later (followers may have come into range).

    On an approach without an OZ, a lead that would have to average less than ``min_plan_speed_mps``
    to reach the stop line no sooner than ``green_in_s`` from now (its green is that far away) stops
    at the line whatever the plan; planned from this close, such a platoon only crossed later and
    burned more. It is left to SUMO and tries again a second later (None: no such rule).
    """
    blind = zone is not None and zone.oz_detector is None and zone.cz_length_m is not None
    if blind and float(zone.cz_length_m) - lead_dist_m < guidance_range_m \
            and lead_dist_m > min_plan_distance_m + 1.0:
        return 0.5, None
    if lone and (lone_cav_plans == "never" or (lone_cav_plans == "with_oz" and blind)):
        return 1.0, NOBODY_TO_GUIDE
    if blind and min_plan_speed_mps is not None and green_in_s is not None \
            and lead_dist_m < float(min_plan_speed_mps) * green_in_s:
        return 1.0, STOPS_ANYWAY
    return None, None
