"""Vehicle snapshots and platoon formation ("1+n+1" and "1+n").

Positions follow docs/CONTRACTS.md: ``x = -(distance to the stop line)`` [m], so the stop line is
x = 0 and x grows in the direction of travel; a lane's vehicles are given front to back
(non-increasing x).

Formation rules (stateless: re-run on every snapshot, so vehicles that join or leave a lane
simply change the next result; the Coordinator starts cold when a platoon's members change):

* vehicles past the stop line (x > ``stop_line_m``) are ignored (they are in the MZ);
* vehicles ahead of the first CAV are not in any platoon (free HDVs);
* a platoon starts at a CAV (the lead). Vehicles behind it join as guided vehicles until the
  next CAV (which closes the platoon as its trailing CAV in "1+n+1" mode), a gap larger than
  ``max_gap_m`` (out of range, :data:`GUIDANCE_RANGE_M` by default), or ``max_guided`` guided
  vehicles;
* a CAV met while the platoon has fewer than ``min_guided`` guided vehicles becomes a guided
  vehicle itself (the paper treats guided CAVs as HDVs);
* "1+n+1" mode: a CAV belongs to one platoon only, so the next platoon starts at the next CAV
  *behind* the trailing CAV; vehicles between are free. A platoon with no CAV behind it in range
  (or cut at ``max_guided``) is returned as "1+n" (``trailing`` is None); n = 0 is allowed
  (two adjacent CAVs, or a lone CAV);
* "1+n" mode: every CAV leads the vehicles up to the next CAV; no trailing CAV;
* a platoon cut at ``max_guided``: the vehicles after the cut up to the next CAV are free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Iterable, Sequence

import numpy as np


GUIDANCE_MARGIN_M = 10.0
"""How far beyond h_c [m] a vehicle still counts as following the one ahead (see
:data:`GUIDANCE_RANGE_M`); the closed-loop methods' default ``max_gap_m`` is h_c + this."""

GUIDANCE_RANGE_M = 20.0 + GUIDANCE_MARGIN_M
"""Default ``max_gap_m`` [m] of :func:`form_platoons`: the largest front-bumper headway at which a
vehicle still counts as following the one ahead, h_c + 10 m at Table 1's h_c = 20 m. BLOV's forward term (eq. 4) is saturated beyond about
h_c + 5 m (its slope there is below 2e-4 of its peak at h_c), so a vehicle farther back does not
respond to its leader at all; putting it into the platoon makes the OCP brake the lead to wait for
it (measured: a lead planned to a standstill for an HDV 97 m behind). Not in the paper, whose
platoons start at headways of 19-25 m."""


class PlatoonFormationError(ValueError):
    """The lane snapshot is not usable (order, duplicates, bad values); names the field."""


class VehicleKind(str, Enum):
    CAV = "CAV"
    HDV = "HDV"


@dataclass(frozen=True)
class PlanVehicle:
    """One vehicle's observed state.

    Attributes:
        vehicle_id: SUMO vehicle id.
        kind: CAV or HDV (a string "CAV"/"HDV" is accepted, case-insensitive).
        position_m: x = -(distance of the front bumper to the stop line) [m].
        speed_mps: speed [m/s] (>= 0).
        accel_mps2: acceleration [m/s^2] (informative; the models' state is position and speed).
    """

    vehicle_id: str
    kind: VehicleKind
    position_m: float
    speed_mps: float
    accel_mps2: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle_id, str) or not self.vehicle_id:
            raise PlatoonFormationError(f"PlanVehicle.vehicle_id: must be a non-empty string, got {self.vehicle_id!r}")
        kind = self.kind
        if isinstance(kind, str) and not isinstance(kind, VehicleKind):
            try:
                kind = VehicleKind(kind.upper())
            except ValueError:
                raise PlatoonFormationError(
                    f"PlanVehicle.kind of {self.vehicle_id!r}: expected 'CAV' or 'HDV', got {self.kind!r}") from None
            object.__setattr__(self, "kind", kind)
        for name in ("position_m", "speed_mps", "accel_mps2"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating)) or not math.isfinite(value):
                raise PlatoonFormationError(
                    f"PlanVehicle.{name} of {self.vehicle_id!r}: must be a finite number, got {value!r}")
        if self.speed_mps < 0:
            raise PlatoonFormationError(
                f"PlanVehicle.speed_mps of {self.vehicle_id!r}: must be >= 0, got {self.speed_mps!r}")

    @property
    def is_cav(self) -> bool:
        return self.kind is VehicleKind.CAV


@dataclass(frozen=True)
class PlatoonSnapshot:
    """A platoon at one instant: lead CAV, guided vehicles (front to back), optional trailing CAV."""

    lead: PlanVehicle
    guided: tuple[PlanVehicle, ...] = ()
    trailing: PlanVehicle | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "guided", tuple(self.guided))
        if not self.lead.is_cav:
            raise PlatoonFormationError(f"PlatoonSnapshot.lead: {self.lead.vehicle_id!r} is not a CAV")
        if self.trailing is not None and not self.trailing.is_cav:
            raise PlatoonFormationError(f"PlatoonSnapshot.trailing: {self.trailing.vehicle_id!r} is not a CAV")
        ids = [v.vehicle_id for v in self.vehicles]
        if len(set(ids)) != len(ids):
            raise PlatoonFormationError(f"PlatoonSnapshot: duplicate vehicle ids in {ids}")
        pos = [v.position_m for v in self.vehicles]
        for a, b, va, vb in zip(pos, pos[1:], self.vehicles, self.vehicles[1:]):
            if b > a:
                raise PlatoonFormationError(
                    f"PlatoonSnapshot: vehicles must be ordered front to back; {vb.vehicle_id!r} "
                    f"(x={b}) is ahead of {va.vehicle_id!r} (x={a})")

    @property
    def vehicles(self) -> tuple[PlanVehicle, ...]:
        """All members front to back."""
        tail = (self.trailing,) if self.trailing is not None else ()
        return (self.lead, *self.guided, *tail)

    @property
    def n(self) -> int:
        """Number of guided vehicles n."""
        return len(self.guided)

    @property
    def structure(self) -> str:
        """"1+n+1" with a trailing CAV, "1+n" without."""
        return "1+n+1" if self.trailing is not None else "1+n"

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(v.vehicle_id for v in self.vehicles)

    @property
    def positions_m(self) -> np.ndarray:
        return np.array([v.position_m for v in self.vehicles], float)

    @property
    def speeds_mps(self) -> np.ndarray:
        return np.array([v.speed_mps for v in self.vehicles], float)


def _check_lane(vehicles: Sequence[PlanVehicle]) -> None:
    seen: set[str] = set()
    for i, v in enumerate(vehicles):
        if not isinstance(v, PlanVehicle):
            raise PlatoonFormationError(f"vehicles[{i}]: expected a PlanVehicle, got {type(v).__name__}")
        if v.vehicle_id in seen:
            raise PlatoonFormationError(f"vehicles[{i}]: duplicate vehicle id {v.vehicle_id!r}")
        seen.add(v.vehicle_id)
        if i and v.position_m > vehicles[i - 1].position_m:
            raise PlatoonFormationError(
                f"vehicles[{i}]: lane must be ordered front to back; {v.vehicle_id!r} "
                f"(x={v.position_m}) is ahead of {vehicles[i - 1].vehicle_id!r} "
                f"(x={vehicles[i - 1].position_m})")


def form_platoons(vehicles: Iterable[PlanVehicle], method: str = "1+n+1", *,
                  max_guided: int = 20, min_guided: int = 0, max_gap_m: float = GUIDANCE_RANGE_M,
                  stop_line_m: float = 0.0) -> list[PlatoonSnapshot]:
    """Form platoons from one lane's vehicles, ordered front to back (see module docstring).

    Args:
        vehicles: the lane's vehicles, front to back.
        method: "1+n+1" (lead, guided, trailing CAV) or "1+n" (lead and guided only).
        max_guided: largest n; a longer run is cut after ``max_guided`` guided vehicles.
        min_guided: CAVs met before the platoon has this many guided vehicles are guided.
        max_gap_m: a front-bumper headway larger than this [m] ends the platoon (out of range).
        stop_line_m: vehicles with x greater than this have passed the stop line and are ignored.

    Returns:
        The platoons, front to back.
    """
    if method not in ("1+n+1", "1+n"):
        raise PlatoonFormationError(f"method: expected '1+n+1' or '1+n', got {method!r}")
    if not isinstance(max_guided, int) or max_guided < 0:
        raise PlatoonFormationError(f"max_guided: must be an integer >= 0, got {max_guided!r}")
    if not isinstance(min_guided, int) or not 0 <= min_guided <= max_guided:
        raise PlatoonFormationError(f"min_guided: must be an integer in [0, max_guided], got {min_guided!r}")
    if not math.isfinite(max_gap_m) or max_gap_m <= 0:
        raise PlatoonFormationError(f"max_gap_m: must be finite and > 0, got {max_gap_m!r}")
    lane = list(vehicles)
    _check_lane(lane)
    lane = [v for v in lane if v.position_m <= stop_line_m]
    platoons: list[PlatoonSnapshot] = []
    i = 0
    while i < len(lane):
        if not lane[i].is_cav:
            i += 1
            continue
        lead = lane[i]
        guided: list[PlanVehicle] = []
        trailing = None
        j = i + 1
        while j < len(lane):
            if lane[j - 1].position_m - lane[j].position_m > max_gap_m:
                break
            if lane[j].is_cav and len(guided) >= min_guided:
                if method == "1+n+1":
                    trailing = lane[j]
                break
            if len(guided) >= max_guided:
                break
            guided.append(lane[j])
            j += 1
        platoons.append(PlatoonSnapshot(lead, tuple(guided), trailing))
        i = j + 1 if trailing is not None else j
    return platoons
