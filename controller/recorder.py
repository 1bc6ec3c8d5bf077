"""Per-vehicle records in the control zone and vehicles passed per green phase, built from snapshots.

Per vehicle (a :class:`VehicleRecord`):

- CZ entry / exit: first and last snapshot time [s] inside a CZ detector; the exit is recorded when the
  vehicle leaves the CZ past the stop line (into the junction);
- idling: time [s] with speed below ``idle_speed_mps`` while before the stop line on an approach
  (OZ/CZ lanes of the controlled junction);
- mean CZ headway: mean front-bumper headway to the leader over CZ steps that have a leader in range;
- Akcelik fuel in the CZ [mL]: rectangle rule of eq. 11-12 (``cloud_coordinator.models.akcelik_fuel_rate``
  with Table 1 parameters) over CZ steps, with SUMO's speed and acceleration;
- Akcelik fuel over the span [mL]: the same sum from CZ entry to the first step at which the vehicle is
  ``Snapshot.exit_span_m`` (:data:`controller.snapshot.FUEL_EXIT_DISTANCE_M`, 200 m) past the stop line
  (its CZ steps, then the steps after its stop-line crossing, from :attr:`Snapshot.span`), and the time
  that took. So every method is charged for the same distance, including the re-acceleration after the
  line. NaN when the vehicle did not drive the whole span: its route ended before, it was still on the
  span at the end of the run, or it went unobserved for a step (e.g. a teleport).
- Akcelik fuel over the approach [mL]: the span's fuel plus the OZ steps before the CZ entry, i.e. from
  the vehicle's first step in the OZ (its OZ entry, or its departure inside the OZ) to the span's end.
  A method that acts in the OZ (the OZ advice, SUMO's GLOSA) slows vehicles before the CZ; the CZ-entry
  span would miss that coasting and charge only the re-acceleration. NaN when the span is NaN or the
  vehicle went unobserved between its OZ entry and its CZ entry; equal to the span's fuel for a vehicle
  first seen in the CZ.

Green phases: for each approach lane the intervals where one of its signal links shows ``G``/``g``; a
vehicle crossing the stop line counts for the latest green interval of its approach (a crossing on yellow
counts for the green it followed).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from cloud_coordinator.models import akcelik_fuel_rate
from cloud_coordinator.params import Params

from controller.signal import GREEN_STATES
from controller.snapshot import CZ, OZ, Snapshot, SpanSample

__all__ = ["VehicleRecord", "Recorder"]

log = logging.getLogger(__name__)


@dataclass(slots=True)
class VehicleRecord:
    id: str
    kind: str
    type_id: str
    first_seen_s: float
    approach: str = ""
    cz_entry_s: float = math.nan
    cz_exit_s: float = math.nan
    idle_s: float = 0.0
    headway_sum_m: float = 0.0
    headway_samples: int = 0
    fuel_cz_ml: float = 0.0
    cz_steps: int = 0
    in_cz: bool = False
    arrived_s: float = math.nan
    fuel_post_ml: float = 0.0
    """Akcelik fuel [mL] of the span steps after the stop-line crossing."""
    span_open: bool = False
    """Crossed the stop line after a CZ entry and not yet ``exit_span_m`` past it."""
    span_last_s: float = math.nan
    """Time of the last step counted in the span [s]."""
    span_end_s: float = math.nan
    """First step at or beyond ``exit_span_m`` past the stop line [s]; NaN while not reached."""
    oz_leg: "OzLeg | None" = None
    """The OZ steps before the CZ entry (set at the CZ entry; None if first seen in the CZ)."""

    @property
    def cz_travel_time_s(self) -> float:
        return self.cz_exit_s - self.cz_entry_s

    @property
    def span_travel_time_s(self) -> float:
        """Time from CZ entry to ``exit_span_m`` past the stop line [s]; NaN if the span was not driven."""
        return self.span_end_s - self.cz_entry_s

    @property
    def fuel_span_ml(self) -> float:
        """Akcelik fuel from CZ entry to ``exit_span_m`` past the stop line [mL]; NaN if not driven
        (after :meth:`Recorder.flush`)."""
        if math.isnan(self.span_end_s) or not self.cz_steps:
            return math.nan
        return self.fuel_cz_ml + self.fuel_post_ml

    @property
    def approach_entry_s(self) -> float:
        """First step in the OZ before the CZ entry (the CZ entry if none) [s]."""
        return self.oz_leg.entry_s if self.oz_leg is not None else self.cz_entry_s

    @property
    def fuel_approach_ml(self) -> float:
        """Akcelik fuel from the OZ entry to ``exit_span_m`` past the stop line [mL]; NaN if the span was
        not driven or the OZ leg was not observed whole (after :meth:`Recorder.flush`)."""
        span = self.fuel_span_ml
        if math.isnan(span) or (self.oz_leg is not None and self.oz_leg.broken):
            return math.nan
        return span + (self.oz_leg.fuel_ml if self.oz_leg is not None else 0.0)

    @property
    def approach_travel_time_s(self) -> float:
        """Time from the OZ entry to ``exit_span_m`` past the stop line [s]; NaN like the fuel."""
        if math.isnan(self.fuel_approach_ml):
            return math.nan
        return self.span_end_s - self.approach_entry_s

    @property
    def mean_headway_cz_m(self) -> float:
        return self.headway_sum_m / self.headway_samples if self.headway_samples else math.nan


@dataclass(slots=True)
class OzLeg:
    """A vehicle's consecutive OZ steps before its CZ entry (Akcelik fuel summed at each flush)."""

    entry_s: float
    last_s: float
    fuel_ml: float = 0.0
    broken: bool = False
    """A step was unobserved (e.g. a teleport) or the vehicle left the OZ lanes and came back."""


class Recorder:
    """Accumulates :class:`VehicleRecord` s and green-phase counts; call :meth:`update` every step."""

    #: Akcelik samples buffered before one vectorised evaluation (see :meth:`flush`)
    FUEL_BATCH = 4096

    def __init__(self, params: Params, lane_links: Mapping[str, tuple[int, ...]],
                 idle_speed_mps: float = 0.1) -> None:
        self.params = params
        self.idle_speed_mps = float(idle_speed_mps)
        self.lane_links = {lane: tuple(ix) for lane, ix in lane_links.items()}
        self.records: dict[str, VehicleRecord] = {}
        self.green_counts: dict[str, list[int]] = {lane: [] for lane in self.lane_links}
        self.green_starts: dict[str, list[float]] = {lane: [] for lane in self.lane_links}
        self.crossings_before_first_green = 0
        self._green: dict[str, bool] = {lane: False for lane in self.lane_links}
        self._tls_state = None
        self._in_cz: set[str] = set()
        self._fuel_recs: list[VehicleRecord] = []
        self._fuel_v: list[float] = []
        self._fuel_a: list[float] = []
        self._fuel_dt: list[float] = []
        self._post_recs: list[VehicleRecord] = []
        self._post_v: list[float] = []
        self._post_a: list[float] = []
        self._post_dt: list[float] = []
        #: OZ legs of vehicles in the OZ that have not entered the CZ yet
        self._oz_legs: dict[str, OzLeg] = {}
        #: vehicles whose OZ leg was dropped (left the OZ, not into the CZ): a return gives a broken leg
        self._oz_dropped: set[str] = set()
        self._oz_objs: list[OzLeg] = []
        self._oz_v: list[float] = []
        self._oz_a: list[float] = []
        self._oz_dt: list[float] = []
        #: how far past the stop line the span reaches [m] (the snapshots' ``exit_span_m``; 0: no span)
        self.exit_span_m = 0.0
        self.steps = 0

    def _update_green(self, state: str, time_s: float) -> None:
        for lane, idx in self.lane_links.items():
            g = any(i < len(state) and state[i] in GREEN_STATES for i in idx)
            if g and not self._green[lane]:
                self.green_counts[lane].append(0)
                self.green_starts[lane].append(time_s)
            self._green[lane] = g

    def update(self, snapshot: Snapshot) -> None:
        self.steps += 1
        t = snapshot.time_s
        dt = snapshot.step_length_s
        if snapshot.tls_state != self._tls_state:
            self._tls_state = snapshot.tls_state
            # the state in force during the step that ended at t began at t - dt
            self._update_green(snapshot.tls_state, t - dt)
        records = self.records
        idle_v = self.idle_speed_mps
        vehicles = snapshot.vehicles
        in_cz = self._in_cz
        now_cz: dict[str, str] = {}
        now_oz: list[str] = []
        for (zone, lane), ids in snapshot.zone_members.items():
            if zone == CZ:
                for vid in ids:
                    v = vehicles.get(vid)
                    if v is not None and v.zone == CZ:
                        now_cz[vid] = lane
            elif zone == OZ:
                now_oz.extend(ids)
        self._update_oz(now_oz, now_cz, vehicles, t, dt)
        cz_recs = self._fuel_recs
        cz_v = self._fuel_v
        cz_a = self._fuel_a
        inf = math.inf
        for vid, lane in now_cz.items():
            v = vehicles[vid]
            rec = records.get(vid)
            if rec is None:
                rec = records[vid] = VehicleRecord(vid, v.kind, v.type_id, t)
            if vid not in in_cz:
                rec.in_cz = True
                if math.isnan(rec.cz_entry_s):
                    rec.cz_entry_s = t
                    leg = self._oz_legs.pop(vid, None)
                    if leg is not None:
                        if t - leg.last_s > 1.5 * dt:     # unobserved right before the CZ entry
                            leg.broken = True
                        rec.oz_leg = leg
            rec.approach = v.approach
            cz_recs.append(rec)
            cz_v.append(v.speed_mps)
            cz_a.append(v.accel_mps2)
            hf = v.headway_front_m
            if hf != inf:
                rec.headway_sum_m += hf
                rec.headway_samples += 1
        for vid in in_cz:
            if vid in now_cz:
                continue
            rec = records[vid]
            rec.in_cz = False
            v = vehicles.get(vid)
            # past the stop line (or gone: teleported/off the approach lanes) counts as the exit
            if v is None or not v.dist_to_stop_m > 0:
                if v is None and vid not in snapshot.arrived:
                    continue                  # e.g. teleporting: not a stop-line crossing
                rec.cz_exit_s = t
                if v is not None and snapshot.exit_span_m > 0 and not math.isnan(rec.cz_entry_s):
                    rec.span_open = True
                    rec.span_last_s = t - dt
                counts = self.green_counts.get(rec.approach)
                if counts:
                    counts[-1] += 1
                else:
                    self.crossings_before_first_green += 1
        self._in_cz = set(now_cz)
        if snapshot.span:
            self._update_span(snapshot.span, snapshot.exit_span_m, t, dt)
        self.exit_span_m = snapshot.exit_span_m
        cols = snapshot.cols()
        if cols.ids:
            # idling: one vector comparison (NaN distances, off the approaches, compare False)
            idle = np.flatnonzero((np.array(cols.speed_mps) < idle_v) & (np.array(cols.dist_to_stop_m) > 0))
            ids, kinds, type_ids = cols.ids, cols.kinds, cols.type_ids
            for i in idle.tolist():
                vid = ids[i]
                rec = records.get(vid)
                if rec is None:
                    rec = records[vid] = VehicleRecord(vid, kinds[i], type_ids[i], t)
                rec.idle_s += dt
        self._fuel_dt.extend([dt] * (len(cz_recs) - len(self._fuel_dt)))
        if (len(cz_recs) >= self.FUEL_BATCH or len(self._post_recs) >= self.FUEL_BATCH
                or len(self._oz_objs) >= self.FUEL_BATCH):
            self.flush()
        for vid in snapshot.arrived:
            rec = records.get(vid)
            if rec is not None:
                rec.arrived_s = t
                rec.span_open = False         # the route ended before the span did: span NaN
            self._oz_legs.pop(vid, None)
            self._oz_dropped.discard(vid)

    def _update_oz(self, now_oz: list[str], now_cz: Mapping[str, str],
                   vehicles: Mapping[str, Any], t: float, dt: float) -> None:
        """Buffer the OZ samples of vehicles not yet in the CZ; drop legs of vehicles that left the OZ
        other than into the CZ (their CZ entry, if any, then has no approach figure)."""
        legs = self._oz_legs
        records = self.records
        gap = 1.5 * dt
        seen = set()
        for vid in now_oz:
            v = vehicles.get(vid)
            if v is None or v.zone != OZ or vid in seen:
                continue
            rec = records.get(vid)
            if rec is not None and not math.isnan(rec.cz_entry_s):
                continue                      # back in an OZ after the CZ (a loop route): not counted
            seen.add(vid)
            leg = legs.get(vid)
            if leg is None:
                leg = legs[vid] = OzLeg(t, t, broken=vid in self._oz_dropped)
            else:
                if t - leg.last_s > gap:
                    leg.broken = True
                leg.last_s = t
            self._oz_objs.append(leg)
            self._oz_v.append(v.speed_mps)
            self._oz_a.append(v.accel_mps2)
            self._oz_dt.append(dt)
        if len(legs) > len(seen):
            for vid in [vid for vid in legs if vid not in seen and vid not in now_cz]:
                leg = legs[vid]
                if t - leg.last_s > gap:      # left the OZ, not into the CZ, a step ago or more
                    del legs[vid]
                    self._oz_dropped.add(vid)

    def _update_span(self, span: Mapping[str, SpanSample], span_m: float, t: float, dt: float) -> None:
        """Buffer the span samples of vehicles past the stop line; close spans that reach ``span_m``."""
        records = self.records
        gap = 1.5 * dt
        for vid, s in span.items():
            rec = records.get(vid)
            if rec is None or not rec.span_open:
                continue
            if t - rec.span_last_s > gap:     # a step unobserved (teleport?): the sum would miss it
                rec.span_open = False
                continue
            if s.past_line_m >= span_m:
                rec.span_end_s = t
                rec.span_open = False
                continue
            rec.span_last_s = t
            self._post_recs.append(rec)
            self._post_v.append(s.speed_mps)
            self._post_a.append(s.accel_mps2)
            self._post_dt.append(dt)

    def flush(self) -> None:
        """Evaluate the buffered Akcelik fuel samples (done in batches: one numpy call per batch).

        Call before reading ``fuel_cz_ml`` / ``cz_steps`` / ``fuel_span_ml`` / ``fuel_approach_ml``
        mid-run; the plug-in calls it at the end.
        """
        if self._fuel_recs:
            rates = akcelik_fuel_rate(np.array(self._fuel_v), np.array(self._fuel_a), self.params)
            for rec, rate, dt in zip(self._fuel_recs, np.asarray(rates, float).tolist(), self._fuel_dt):
                rec.fuel_cz_ml += rate * dt
                rec.cz_steps += 1
            self._fuel_recs, self._fuel_v, self._fuel_a, self._fuel_dt = [], [], [], []
        if self._post_recs:
            rates = akcelik_fuel_rate(np.array(self._post_v), np.array(self._post_a), self.params)
            for rec, rate, dt in zip(self._post_recs, np.asarray(rates, float).tolist(), self._post_dt):
                rec.fuel_post_ml += rate * dt
            self._post_recs, self._post_v, self._post_a, self._post_dt = [], [], [], []
        if self._oz_objs:
            rates = akcelik_fuel_rate(np.array(self._oz_v), np.array(self._oz_a), self.params)
            for leg, rate, dt in zip(self._oz_objs, np.asarray(rates, float).tolist(), self._oz_dt):
                leg.fuel_ml += rate * dt
            self._oz_objs, self._oz_v, self._oz_a, self._oz_dt = [], [], [], []

    def green_summary(self) -> dict[str, Any]:
        """Vehicles passed per green phase: max, mean over greens with >= 1 vehicle, mean over all."""
        all_counts = [c for counts in self.green_counts.values() for c in counts]
        used = [c for c in all_counts if c > 0]
        return {
            "green_phases": len(all_counts),
            "green_phases_used": len(used),
            "passed_per_green_max": max(all_counts) if all_counts else 0,
            "passed_per_green_mean": float(np.mean(used)) if used else 0.0,
            "passed_per_green_mean_all": float(np.mean(all_counts)) if all_counts else 0.0,
            "crossings_before_first_green": self.crossings_before_first_green,
        }
