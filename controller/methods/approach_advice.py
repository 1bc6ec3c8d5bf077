"""Approach advice in the OZ for the platoon methods (method option ``oz_advice``).

A CAV still in the observation zone that would reach a red is slowed, gently, to the constant
speed at which it reaches the stop line when its lane's queue ahead of it has cleared in the next
usable green (:mod:`cloud_coordinator.approach`): the wait is absorbed over the whole approach,
as SUMO's GLOSA device does, instead of in the CZ's 300 m. In the CZ the paper's plan takes over.
Not in the paper; off by default (the paper's form). Why, measured: docs/methods.md, "Approach
advice in the OZ".
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any, Callable, Container

from cloud_coordinator.approach import advised_approach_speed, queue_crossing_times
from cloud_coordinator.models import coasting_decel_mps2
from cloud_coordinator.params import Params

from controller.methods.failsafes import FAILSAFES, apply_failsafes
from controller.snapshot import CAV, OZ

if TYPE_CHECKING:
    from controller.actuator import Actuator
    from controller.signal import SignalInfo
    from controller.snapshot import Snapshot

__all__ = ["ADVICE_SOURCE", "ApproachAdvisor"]

log = logging.getLogger(__name__)

#: actuator source tag of the OZ advice's commands
ADVICE_SOURCE = "oz_advice"

#: how often an advised speed is computed again for each CAV [s] (signal queries cost TraCI calls)
ADVICE_PERIOD_S = 1.0

#: a CAV is advised only when a red (not just the vehicles ahead) delays its crossing this much [s]
RED_WAIT_MIN_S = 1.0

#: the fixed deceleration [m/s^2] an advised CAV slowed at before ``oz_advice_decel_mps2`` became
#: "coast" (17 December 2026): a comfortable one, so that the vehicles behind follow it down without
#: braking hard
ADVICE_DECEL_MPS2 = 1.5


class ApproachAdvisor:
    """The OZ advice of one run: which CAVs are advised, at what speed, and the counts.

    ``headway_s``: how far apart (d*/v*) a queue's vehicles cross; ``hdv_free_speed_mps``: the
    speed an uncommanded vehicle approaches at (BLOV's free speed); ``end_margin_s``: how far into
    the yellow a vehicle may still cross (negative) or how early before the red it must;
    ``decel_mps2``: how fast an advised CAV slows to its advice [m/s^2], or None to coast
    (:func:`cloud_coordinator.models.coasting_decel_mps2` at its current speed).
    """

    def __init__(self, params: Params, headway_s: float, hdv_free_speed_mps: float,
                 min_speed_mps: float, end_margin_s: float, failsafe_margin_m: float,
                 failsafes: bool = True, decel_mps2: float | None = ADVICE_DECEL_MPS2) -> None:
        self.params = params
        self.decel_mps2 = None if decel_mps2 is None else float(decel_mps2)
        self.headway_s = float(headway_s)
        self.hdv_free_speed_mps = float(hdv_free_speed_mps)
        self.min_speed_mps = float(min_speed_mps)
        self.end_margin_s = float(end_margin_s)
        self.failsafe_margin_m = float(failsafe_margin_m)
        self.failsafes = bool(failsafes)
        self.advised: dict[str, float] = {}
        """CAV id -> advised speed [m/s]."""
        self.next_check_s: dict[str, float] = {}
        """CAV id -> when [s] the advice of an OZ CAV (advised or not) is computed again: every
        ``ADVICE_PERIOD_S``, not every simulation step."""
        self.vehicles_advised: set[str] = set()
        self.commands = 0
        self.failsafe_counts: dict[str, int] = {name: 0 for name in FAILSAFES}

    def step(self, snap: "Snapshot", signal_windows: Callable[[str], "SignalInfo | None"],
             actuator: "Actuator", busy: Container[str]) -> None:
        """Advise the OZ's CAVs for the next step. ``busy``: vehicles a platoon holds (never
        advised; an advised CAV that joins a platoon or leaves the OZ is handed back)."""
        t = snap.time_s
        for vid in list(self.next_check_s):
            v = snap.vehicles.get(vid)
            if v is None or v.zone != OZ or vid in busy:
                del self.next_check_s[vid]
                if self.advised.pop(vid, None) is not None and v is not None and vid not in busy:
                    actuator.release(vid)
        v_max = float(self.params.v_max_mps)
        ending = snap.ends_before_line
        for v in snap.vehicles.values():
            if (v.kind != CAV or v.zone != OZ or v.id in busy or v.id in ending
                    or t < self.next_check_s.get(v.id, -math.inf) - 1e-9):
                continue
            self.next_check_s[v.id] = t + ADVICE_PERIOD_S
            speed = self._advice(snap, v, signal_windows, v_max)
            if speed is None:
                if self.advised.pop(v.id, None) is not None:
                    actuator.release(v.id)
                continue
            self.advised[v.id] = speed
            self.vehicles_advised.add(v.id)
        dt = snap.step_length_s
        for vid, speed in self.advised.items():
            v = snap.vehicles[vid]
            decel = coasting_decel_mps2(v.speed_mps) if self.decel_mps2 is None else self.decel_mps2
            cmd = min(max(speed, v.speed_mps - decel * dt),
                      v.speed_mps + float(self.params.a_max_mps2) * dt)
            if self.failsafes:
                cmd, name = apply_failsafes(cmd, v, snap, self.params, self.failsafe_margin_m)
                if name is not None:
                    self.failsafe_counts[name] += 1
            actuator.command_speed(vid, cmd, ADVICE_SOURCE)
            self.commands += 1

    def _advice(self, snap: "Snapshot", cav: Any, signal_windows, v_max: float) -> float | None:
        info = signal_windows(cav.id)
        if info is None or not info.windows:
            return None
        ending = snap.ends_before_line      # they leave before the line: no place in its queue
        lane = [u for u in snap.approach_vehicles(cav.approach)
                if u.dist_to_stop_m <= cav.dist_to_stop_m + 1e-6 and u.dist_to_stop_m > 0
                and u.id not in ending]
        if not lane or lane[-1].id != cav.id:
            return None
        cruise = [v_max if u.kind == CAV else self.hdv_free_speed_mps for u in lane]
        args = (snap.time_s, [u.dist_to_stop_m for u in lane], [u.speed_mps for u in lane])
        accel = float(self.params.a_max_mps2)
        times = queue_crossing_times(*args, list(info.windows), self.headway_s, cruise, accel,
                                     self.end_margin_s)
        unsignalled = queue_crossing_times(*args, [(snap.time_s, math.inf)], self.headway_s, cruise,
                                           accel)
        if times[-1] - unsignalled[-1] < RED_WAIT_MIN_S:
            return None      # only the vehicles ahead hold it up: its car-following model does that
        return advised_approach_speed(float(cav.dist_to_stop_m), snap.time_s, times[-1], v_max,
                                      self.min_speed_mps)

    def metrics(self) -> dict[str, Any]:
        return {"oz_advised_vehicles": len(self.vehicles_advised), "oz_advice_commands": self.commands,
                "oz_advice_decel_mps2": "coast" if self.decel_mps2 is None else self.decel_mps2,
                "oz_advice_failsafes": dict(self.failsafe_counts)}
