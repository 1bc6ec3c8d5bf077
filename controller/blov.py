"""The BLOV step (eq. 3-5) for HDVs on the approaches of the controlled junction.

The model itself is :func:`cloud_coordinator.models.blov_acceleration` (the optimiser's code); this
module only rebuilds its inputs from SUMO and applies its output:

- headways are front-bumper differences ``x[i-1] - x[i]`` rebuilt from SUMO's gaps
  (:func:`headway_from_leader_gap`, :func:`headway_from_follower_gap`); ``inf`` for no neighbour, which
  makes the OV function take its free-road limit;
- the speed command is the explicit Euler step ``v + a dt`` (clipped at v_min), applied with setSpeed
  under speedMode 31 so SUMO's safety checks stay on; the actuator counts the steps where SUMO's checks
  changed the result (an override).

Vehicles under BLOV: HDVs in an OZ or CZ of the controlled junction, and with the run option
``blov_uncommanded_cavs`` also the CAVs there that the method holds no speed command for. When a vehicle
leaves them (into the junction) it is released to SUMO's car-following model (setSpeed -1).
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
    """Applies the BLOV step to the vehicles in the OZ/CZ each simulation step.

    :meth:`step` drives the HDVs (``hdvs``); :meth:`step_cavs`, called after the method's hooks, drives
    the CAVs the method holds no speed command for (``cavs``: the run option ``blov_uncommanded_cavs``).
    """

    def __init__(self, params: Params, zones: tuple[str, ...] = ("OZ", "CZ"), *, hdvs: bool = True,
                 cavs: bool = False) -> None:
        self.params = params
        self.zones = frozenset(zones)
        self.hdvs = bool(hdvs)
        self.cavs = bool(cavs)
        self._controlled: set[str] = set()
        self._controlled_cavs: set[str] = set()
        self.cav_commands = 0
        """BLOV commands given to CAVs (:meth:`step_cavs`), also counted under ``blov``."""
        self.last_accel: dict[str, float] = {}
        """BLOV acceleration computed in the last step, per vehicle id (for checks and traces)."""

    @property
    def controlled(self) -> frozenset[str]:
        return frozenset(self._controlled | self._controlled_cavs)

    def step(self, snapshot: "Snapshot", actuator: "Actuator") -> None:
        """The HDVs' BLOV step (nothing unless ``hdvs``): one vector computation for all of them."""
        self.last_accel = {}
        if not self.hdvs:
            return
        zones = self.zones
        c = snapshot.cols()
        chosen = [i for i, (k, z) in enumerate(zip(c.kinds, c.zones)) if k == "HDV" and z in zones]
        self._controlled = self._drive(snapshot, actuator, chosen, self._controlled, None)

    def step_cavs(self, snapshot: "Snapshot", actuator: "Actuator") -> None:
        """BLOV for the CAVs in the OZ/CZ without a standing command of another source.

        Call after the method's hooks of the step: a CAV the method commanded in this step, or holds
        a command for from an earlier one (SUMO keeps a setSpeed until it is released), is left to the
        method, so no command is counted twice. A CAV that BLOV drove and that left the zones is
        released to SUMO, unless another source has taken it over.
        """
        if not self.cavs:
            return
        zones = self.zones
        holder = actuator.holder
        c = snapshot.cols()
        chosen = [i for i, (vid, k, z) in enumerate(zip(c.ids, c.kinds, c.zones))
                  if k == "CAV" and z in zones and holder.get(vid, BLOV_SOURCE) == BLOV_SOURCE]
        before = actuator.commands[BLOV_SOURCE]
        self._controlled_cavs = self._drive(snapshot, actuator, chosen, self._controlled_cavs, holder)
        self.cav_commands += actuator.commands[BLOV_SOURCE] - before

    def _drive(self, snapshot: "Snapshot", actuator: "Actuator", chosen: list[int], previous: set[str],
               holder: dict[str, str] | None) -> set[str]:
        """BLOV commands for the snapshot's vehicles at column indices ``chosen``; releases those of
        ``previous`` no longer chosen (if ``holder`` is given: only if BLOV still holds them)."""
        c = snapshot.cols()
        col_ids = c.ids
        ids = [col_ids[i] for i in chosen]
        now = set(ids)
        for vid in previous - now:
            if vid in snapshot.vehicles and (holder is None or holder.get(vid) == BLOV_SOURCE):
                actuator.release(vid)
        if not ids:
            return now
        pick = np.array(chosen, dtype=np.intp)
        accel, command = blov_speed_commands(np.array(c.speed_mps)[pick], np.array(c.headway_front_m)[pick],
                                             np.array(c.headway_back_m)[pick], self.params,
                                             snapshot.step_length_s)
        actuator.command_speeds(ids, command.tolist(), BLOV_SOURCE)
        self.last_accel.update(zip(ids, accel.tolist()))
        return now
