"""The failsafes between a plan's speed and a CAV's command (controller/methods/failsafes.py), as pure
logic on hand-made snapshots; the closed-loop effect is checked in tests/test_closed_loop.py."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from cloud_coordinator.models import krauss_required_gap, krauss_safe_speed
from cloud_coordinator.params import Params
from controller.methods.failsafes import ACCEL_LIMITS, SAFE_FOLLOW, apply_failsafes
from controller.snapshot import SnapshotVehicle

PRM = Params()


def _vehicle(vid: str, pos: float, speed: float, leader: str = "", headway: float = math.inf) -> SnapshotVehicle:
    return SnapshotVehicle(vid, "CAV", "N2C_0", pos, 1000.0 - pos, speed, 0.0, "CZ", "N2C_0", leader,
                           headway, "", math.inf, 5.0, 2.5, "CAV")


def _snap(*vehicles: SnapshotVehicle, step: float = 0.1) -> SimpleNamespace:
    return SimpleNamespace(vehicles={v.id: v for v in vehicles}, step_length_s=step)


@pytest.mark.parametrize("vf,vl", [(0.0, 0.0), (5.0, 3.0), (12.0, 12.0), (14.0, 2.0), (3.0, 14.0)])
def test_safe_speed_inverts_the_required_gap(vf, vl):
    gap = float(krauss_required_gap(vf, vl, PRM))
    if gap >= PRM.d_safe_m:
        assert float(krauss_safe_speed(gap, vl, PRM)) == pytest.approx(vf, abs=1e-9)
    # a larger gap allows a higher speed, a smaller one a lower speed
    assert krauss_safe_speed(gap + 1.0, vl, PRM) > krauss_safe_speed(gap, vl, PRM)


def test_safe_speed_is_zero_at_or_below_the_standstill_gap_behind_a_stopped_leader():
    assert float(krauss_safe_speed(PRM.d_safe_m, 0.0, PRM)) == 0.0
    assert float(krauss_safe_speed(0.0, 0.0, PRM)) == 0.0
    assert np.all(krauss_safe_speed(np.array([0.0, 10.0, 30.0]), np.array([0.0, 0.0, 5.0]), PRM) >= 0)


def test_a_plan_the_leader_allows_passes_unchanged():
    lead = _vehicle("ahead", 500.0, 10.0)
    cav = _vehicle("cav", 450.0, 10.0, "ahead", 50.0)
    out = apply_failsafes(10.1, cav, _snap(lead, cav), PRM, 0.5)
    assert out.speed_mps == pytest.approx(10.1) and out.acted is None


def test_safe_follow_caps_the_plan_behind_a_slow_leader():
    lead = _vehicle("ahead", 500.0, 3.0)
    cav = _vehicle("cav", 480.0, 8.0, "ahead", 20.0)
    out = apply_failsafes(8.2, cav, _snap(lead, cav), PRM, 0.5)
    expected = float(krauss_safe_speed(20.0 - 5.0 - 0.5, 3.0, PRM))
    assert expected < 8.2
    assert out.acted == SAFE_FOLLOW and out.speed_mps == pytest.approx(expected)
    # a larger margin commands less
    assert apply_failsafes(8.2, cav, _snap(lead, cav), PRM, 2.0).speed_mps < out.speed_mps


def test_accel_limits_clip_to_one_step_of_a_max_and_a_min():
    cav = _vehicle("cav", 100.0, 10.0)
    up = apply_failsafes(12.0, cav, _snap(cav), PRM, 0.5)
    assert up.acted == ACCEL_LIMITS and up.speed_mps == pytest.approx(10.0 + PRM.a_max_mps2 * 0.1)
    down = apply_failsafes(5.0, cav, _snap(cav), PRM, 0.5)
    assert down.acted == ACCEL_LIMITS and down.speed_mps == pytest.approx(10.0 + PRM.a_min_mps2 * 0.1)


def test_a_leader_outside_the_snapshot_is_left_to_sumo():
    cav = _vehicle("cav", 480.0, 8.0, "unseen", 10.0)
    out = apply_failsafes(8.1, cav, _snap(cav), PRM, 0.5)
    assert out.acted is None and out.speed_mps == pytest.approx(8.1)
