"""The BLOV step (eq. 3-5) for HDVs on the approaches of the controlled junction.

The model itself is :func:`cloud_coordinator.models.blov_acceleration` (the optimiser's code); this
module only rebuilds its inputs from SUMO and applies its output:

- headways are front-bumper differences ``x[i-1] - x[i]`` rebuilt from SUMO's gaps
  (:func:`headway_from_leader_gap`, :func:`headway_from_follower_gap`); ``inf`` for no neighbour, which
  makes the OV function take its free-road limit;
- the speed command is the explicit Euler step ``v + a dt`` (clipped at v_min), applied with setSpeed
  under speedMode 31 so SUMO's safety checks stay on; the actuator counts the steps where SUMO's checks
  changed the result (an override).

Vehicles under BLOV: HDVs in an OZ or CZ of the controlled junction. When an HDV leaves them (into the
junction) it is released to SUMO's car-following model (setSpeed -1).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

import numpy as np

from cloud_coordinator.models import blov_acceleration
from cloud_coordinator.params import Params

if TYPE_CHECKING:
    from controller.actuator import Actuator
    from controller.snapshot import Snapshot

__all__ = ["headway_from_leader_gap", "headway_from_follower_gap", "blov_speed_commands", "BlovDriver",
           "BLOV_SOURCE"]

log = logging.getLogger(__name__)

#: actuator source tag of BLOV commands
BLOV_SOURCE = "blov"


def headway_from_leader_gap(gap_m: float, ego_min_gap_m: float, leader_length_m: float) -> float:
    """Front-bumper headway to the leader [m] from SUMO's ``getLeader`` gap.

    SUMO's gap is leader back bumper minus (ego front bumper + ego minGap), so
    ``x_leader - x_ego = gap + ego minGap + leader length``.
    """
    return gap_m + ego_min_gap_m + leader_length_m


def headway_from_follower_gap(gap_m: float, follower_min_gap_m: float, ego_length_m: float) -> float:
    """Front-bumper headway to the follower [m] from SUMO's ``getFollower`` gap.

    SUMO's gap is ego back bumper minus (follower front bumper + follower minGap), so
    ``x_ego - x_follower = gap + follower minGap + ego length``.
    """
    return gap_m + follower_min_gap_m + ego_length_m


def blov_speed_commands(speed_mps: np.ndarray, headway_front_m: np.ndarray, headway_back_m: np.ndarray,
                        params: Params, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised BLOV step: ``(acceleration [m/s^2], commanded speed [m/s])`` per vehicle.

    The acceleration is eq. 3 (inf headway = free-road limit); the command is ``max(v_min, v + a dt)``.
    """
    accel = np.asarray(blov_acceleration(np.asarray(speed_mps, float), np.asarray(headway_front_m, float),
                                         np.asarray(headway_back_m, float), params), dtype=float)
    command = np.maximum(params.v_min_mps, speed_mps + accel * dt_s)
    return accel, command


class BlovDriver:
    """Applies the BLOV step to the HDVs in the OZ/CZ each simulation step."""

    def __init__(self, params: Params, zones: tuple[str, ...] = ("OZ", "CZ")) -> None:
        self.params = params
        self.zones = frozenset(zones)
        self._controlled: set[str] = set()
        self.last_accel: dict[str, float] = {}
        """BLOV acceleration computed in the last step, per vehicle id (for checks and traces)."""

    @property
    def controlled(self) -> frozenset[str]:
        return frozenset(self._controlled)

    def step(self, snapshot: "Snapshot", actuator: "Actuator") -> None:
        zones = self.zones
        ids: list[str] = []
        speeds: list[float] = []
        front: list[float] = []
        back: list[float] = []
        for v in snapshot.vehicles.values():
            if v.kind == "HDV" and v.zone in zones:
                ids.append(v.id)
                speeds.append(v.speed_mps)
                front.append(v.headway_front_m)
                back.append(v.headway_back_m)
        now = set(ids)
        for vid in self._controlled - now:
            if vid in snapshot.vehicles:
                actuator.release(vid)
        self._controlled = now
        if not ids:
            self.last_accel = {}
            return
        accel, command = blov_speed_commands(np.array(speeds), np.array(front), np.array(back),
                                             self.params, snapshot.step_length_s)
        actuator.command_speeds(ids, command.tolist(), BLOV_SOURCE)
        self.last_accel = dict(zip(ids, accel.tolist()))
