"""The vehicle directly ahead of a platoon's lead CAV, as a predicted trajectory.

The SUMO side passes, for each platoon, the predicted motion of the vehicle in front of the lead
(the last vehicle of the platoon ahead - e.g. that plan's trailing CAV or last guided vehicle -
or a free vehicle extrapolated by the caller). The coordinator interpolates it onto the plan's
node grid and hands it to the OCP as NLP parameters (no new solver is built for it).

Conventions as everywhere (docs/CONTRACTS.md): absolute times [s], positions
x = -(distance of the front bumper to the stop line) [m], speeds [m/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


class AheadTrajectoryError(ValueError):
    """An :class:`AheadTrajectory` is malformed; the message names the field."""


@dataclass(frozen=True)
class AheadTrajectory:
    """Predicted trajectory of the vehicle directly ahead of a lead CAV.

    Attributes:
        vehicle_id: SUMO id of the vehicle ahead.
        t_s: absolute times [s], strictly increasing (one entry = a constant-speed prediction).
        position_m: front-bumper positions x [m] at ``t_s`` (x = -(distance to the stop line)).
        speed_mps: speeds [m/s] at ``t_s`` (>= 0).
        length_m: its length [m]; None uses ``Params.vehicle_length_m``.

    Between samples position and speed are interpolated linearly; outside ``[t_s[0], t_s[-1]]``
    the vehicle is extrapolated at the end sample's constant speed.
    """

    vehicle_id: str
    t_s: np.ndarray
    position_m: np.ndarray
    speed_mps: np.ndarray
    length_m: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle_id, str) or not self.vehicle_id:
            raise AheadTrajectoryError(
                f"AheadTrajectory.vehicle_id: must be a non-empty string, got {self.vehicle_id!r}")
        arrays = {}
        for name in ("t_s", "position_m", "speed_mps"):
            try:
                arr = np.array(getattr(self, name), dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise AheadTrajectoryError(
                    f"AheadTrajectory.{name}: expected a sequence of numbers, got "
                    f"{getattr(self, name)!r}") from None
            if arr.size == 0:
                raise AheadTrajectoryError(f"AheadTrajectory.{name}: must not be empty")
            if not np.all(np.isfinite(arr)):
                raise AheadTrajectoryError(f"AheadTrajectory.{name}: all values must be finite")
            arr.setflags(write=False)
            arrays[name] = arr
        size = arrays["t_s"].size
        for name in ("position_m", "speed_mps"):
            if arrays[name].size != size:
                raise AheadTrajectoryError(
                    f"AheadTrajectory.{name}: expected {size} values (as t_s), got {arrays[name].size}")
        if size > 1 and np.any(np.diff(arrays["t_s"]) <= 0):
            raise AheadTrajectoryError("AheadTrajectory.t_s: must be strictly increasing")
        if np.any(arrays["speed_mps"] < 0):
            raise AheadTrajectoryError("AheadTrajectory.speed_mps: must be >= 0")
        if self.length_m is not None and (not isinstance(self.length_m, (int, float))
                                          or not math.isfinite(self.length_m) or self.length_m <= 0):
            raise AheadTrajectoryError(
                f"AheadTrajectory.length_m: must be a finite number > 0 or None, got {self.length_m!r}")
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)

    @classmethod
    def constant_speed(cls, vehicle_id: str, t_s: float, position_m: float, speed_mps: float,
                       length_m: float | None = None) -> "AheadTrajectory":
        """A vehicle observed once at ``t_s`` and predicted at constant speed."""
        return cls(vehicle_id, np.array([t_s]), np.array([position_m]), np.array([speed_mps]),
                   length_m)

    def at(self, t_abs_s) -> tuple[np.ndarray, np.ndarray]:
        """(positions [m], speeds [m/s]) at absolute times ``t_abs_s`` (see class docstring)."""
        t = np.asarray(t_abs_s, dtype=float)
        ts, xs, vs = self.t_s, self.position_m, self.speed_mps
        x = np.interp(t, ts, xs)
        v = np.interp(t, ts, vs)
        after = t > ts[-1]
        before = t < ts[0]
        x = np.where(after, xs[-1] + vs[-1] * (t - ts[-1]), x)
        x = np.where(before, xs[0] - vs[0] * (ts[0] - t), x)
        return x, v
