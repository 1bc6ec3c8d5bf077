"""Named failsafes between a plan's speed and the command a CAV is given.

A plan is computed from predictions: of the guided HDVs, of the vehicle ahead of the lead, of the
signal. When the real vehicle ahead brakes earlier than predicted, the planned speed is no longer safe
and SUMO (speedMode 31) refuses it; measured on the bundled platoons, 99 % of SUMO's overrides of
planned speeds were such leader-safe-speed overrides (``leader_safe_speed``,
:mod:`controller.override_causes`). A CAV's own safety layer does not send such commands. Before each
command, in this order:

``safe_follow``
    the command is capped at the Krauss safe speed behind the leader the snapshot shows
    (:func:`cloud_coordinator.models.krauss_safe_speed`, the model the OCP's safe-gap rows use), with
    ``margin_m`` taken off the gap (SUMO's own bound is the Euler-discretised one, a little lower than
    the continuous formula);
``accel_limits``
    the command is clipped to what one step of the CAV's acceleration limits reaches (``a_max``,
    ``a_min`` of the model parameters).

SUMO's checks stay on: a command that passed the failsafes can still be overridden (a red light, a
leader outside the snapshot, a vType whose limits differ from the model's), and is counted as before.
A failsafe that changed a command is counted per name (``method_metrics.failsafes``), and one that acts
on a platoon for ``replan_after_s`` makes the platoon re-plan from the state it is really in.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

from cloud_coordinator.models import krauss_safe_speed
from cloud_coordinator.params import Params

if TYPE_CHECKING:
    from controller.snapshot import Snapshot, SnapshotVehicle

__all__ = ["SAFE_FOLLOW", "ACCEL_LIMITS", "FAILSAFES", "FailsafeResult", "apply_failsafes"]

SAFE_FOLLOW = "safe_follow"
ACCEL_LIMITS = "accel_limits"
#: the failsafes, in the order they are applied
FAILSAFES = (SAFE_FOLLOW, ACCEL_LIMITS)

#: a failsafe "changed" a command when it moved it by more than this [m/s]
_CHANGE_TOL_MPS = 1e-6


class FailsafeResult(NamedTuple):
    speed_mps: float
    """The command after the failsafes [m/s]."""
    acted: str | None
    """The last failsafe that changed the command, None if none did."""


def apply_failsafes(planned_mps: float, vehicle: "SnapshotVehicle", snap: "Snapshot", params: Params,
                    margin_m: float) -> FailsafeResult:
    """The command for ``vehicle`` (its state in ``snap``) whose plan asks for ``planned_mps``."""
    v = max(0.0, float(planned_mps))
    acted = None
    leader = snap.vehicles.get(vehicle.leader_id) if vehicle.leader_id else None
    if leader is not None and math.isfinite(vehicle.headway_front_m):
        gap = float(vehicle.headway_front_m) - float(leader.length_m) - margin_m
        safe = float(krauss_safe_speed(gap, max(0.0, float(leader.speed_mps)), params))
        if v > safe + _CHANGE_TOL_MPS:
            v, acted = safe, SAFE_FOLLOW
    dt = snap.step_length_s
    now = max(0.0, float(vehicle.speed_mps))
    lo, hi = max(0.0, now + params.a_min_mps2 * dt), now + params.a_max_mps2 * dt
    if v > hi + _CHANGE_TOL_MPS or v < lo - _CHANGE_TOL_MPS:
        v, acted = min(max(v, lo), hi), ACCEL_LIMITS
    return FailsafeResult(v, acted)
