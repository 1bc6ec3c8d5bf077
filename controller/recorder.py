"""Per-vehicle records in the control zone and vehicles passed per green phase, built from snapshots.

Per vehicle (a :class:`VehicleRecord`):

- CZ entry / exit: first and last snapshot time [s] inside a CZ detector; the exit is recorded when the
  vehicle leaves the CZ past the stop line (into the junction);
- idling: time [s] with speed below ``idle_speed_mps`` while before the stop line on an approach
  (OZ/CZ lanes of the controlled junction);
- mean CZ headway: mean front-bumper headway to the leader over CZ steps that have a leader in range;
- Akcelik fuel in the CZ [mL]: rectangle rule of eq. 11-12 (``cloud_coordinator.models.akcelik_fuel_rate``
  with Table 1 parameters) over CZ steps, with SUMO's speed and acceleration.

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
from controller.snapshot import CZ, Snapshot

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

    @property
    def cz_travel_time_s(self) -> float:
        return self.cz_exit_s - self.cz_entry_s

    @property
    def mean_headway_cz_m(self) -> float:
        return self.headway_sum_m / self.headway_samples if self.headway_samples else math.nan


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
        for (zone, lane), ids in snapshot.zone_members.items():
            if zone == CZ:
                for vid in ids:
                    v = vehicles.get(vid)
                    if v is not None and v.zone == CZ:
                        now_cz[vid] = lane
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
                counts = self.green_counts.get(rec.approach)
                if counts:
                    counts[-1] += 1
                else:
                    self.crossings_before_first_green += 1
        self._in_cz = set(now_cz)
        for v in vehicles.values():
            if v.speed_mps < idle_v and v.dist_to_stop_m > 0:
                rec = records.get(v.id)
                if rec is None:
                    rec = records[v.id] = VehicleRecord(v.id, v.kind, v.type_id, t)
                rec.idle_s += dt
        self._fuel_dt.extend([dt] * (len(cz_recs) - len(self._fuel_dt)))
        if len(cz_recs) >= self.FUEL_BATCH:
            self.flush()
        for vid in snapshot.arrived:
            rec = records.get(vid)
            if rec is not None:
                rec.arrived_s = t

    def flush(self) -> None:
        """Evaluate the buffered Akcelik fuel samples (done in batches: one numpy call per batch).

        Call before reading ``fuel_cz_ml`` / ``cz_steps`` mid-run; the plug-in calls it at the end.
        """
        if not self._fuel_recs:
            return
        rates = akcelik_fuel_rate(np.array(self._fuel_v), np.array(self._fuel_a), self.params)
        for rec, rate, dt in zip(self._fuel_recs, np.asarray(rates, float).tolist(), self._fuel_dt):
            rec.fuel_cz_ml += rate * dt
            rec.cz_steps += 1
        self._fuel_recs, self._fuel_v, self._fuel_a, self._fuel_dt = [], [], [], []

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
