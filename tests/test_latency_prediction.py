"""The state a plan with a latency is computed for (``plan_latency_s``): a member's running plan
predicts it only while the plan still describes it (pure logic, no SUMO, no solver)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cloud_coordinator.params import Params
from cloud_coordinator.platoon import PlanVehicle, PlatoonSnapshot
from controller.methods.platoon_options import PLATOON_DEFAULTS
from controller.methods.prediction import PLAN_HOLDS_M, ApproachPredictor, plan_holds
from controller.signal import SignalInfo
from controller.snapshot import CAV, CZ, SnapshotVehicle

T_F = 20.0          # the lead's plan: from 200 m before the line at 10 m/s, at the line at 20 s
PLAN = SimpleNamespace(lead_id="lead", trailing_id=None, guided_ids=(),
                       t_grid=np.linspace(0.0, T_F, 21), lead_position=np.linspace(-200.0, 0.0, 21),
                       lead_speed=np.full(21, 10.0))


def _lead(dist_m: float, speed_mps: float) -> SnapshotVehicle:
    return SnapshotVehicle("lead", CAV, "N2C_0", 1400.0, dist_m, speed_mps, 0.0, CZ, "N2C_0", "",
                           float("inf"), "", float("inf"), 5.0, 2.5, "cav")


def _predictor(red_until_s: float) -> ApproachPredictor:
    windows = SignalInfo("C", 0, 0.0, ((red_until_s, red_until_s + 30.0),), 70.0)
    return ApproachPredictor(Params(), PLATOON_DEFAULTS, 11.6, 150.0, 0.0,
                             plan_of=lambda vid: PLAN if vid == "lead" else None,
                             signal_windows=lambda vid: windows)


def _predicted_lead(lead: SnapshotVehicle, now_s: float, at_s: float, red_until_s: float) -> PlanVehicle:
    snap = SimpleNamespace(time_s=now_s, vehicles={"lead": lead})
    psnap = PlatoonSnapshot(PlanVehicle("lead", CAV, -lead.dist_to_stop_m, lead.speed_mps, 0.0), (), None)
    return _predictor(red_until_s).platoon_at(snap, psnap, None, at_s).lead


def test_a_lead_on_its_plan_is_predicted_by_the_plan():
    lead = _lead(100.0, 10.0)                       # where the plan has it at 10 s
    assert plan_holds(PLAN, lead, 10.0, 11.0)
    assert _predicted_lead(lead, 10.0, 11.0, red_until_s=15.0).position_m == pytest.approx(-90.0)


def test_a_lead_that_missed_its_window_is_not_predicted_past_the_line():
    # 3 s after its plan's t_f the lead stands 30 m before the line at a red; its plan, held at v*
    # past t_f, would put it 40 m past the line one latency later
    lead = _lead(30.0, 0.0)
    assert not plan_holds(PLAN, lead, T_F + 3.0, T_F + 4.0)
    x = _predicted_lead(lead, T_F + 3.0, T_F + 4.0, red_until_s=60.0).position_m
    assert -30.0 <= x < -25.0                        # it starts from where it is, before the line


def test_a_plan_is_not_used_off_its_state_or_beyond_its_end():
    on_plan = _lead(100.0, 10.0)
    assert not plan_holds(PLAN, on_plan, 10.0, T_F + 0.5)          # the plan ends before
    behind = _lead(100.0 + PLAN_HOLDS_M + 0.5, 10.0)
    assert not plan_holds(PLAN, behind, 10.0, 11.0)
    slower = _lead(100.0, 8.5)
    assert not plan_holds(PLAN, slower, 10.0, 11.0)
    assert plan_holds(PLAN, _lead(100.0 + PLAN_HOLDS_M - 0.5, 10.5), 10.0, 11.0)


def _vehicle(vid: str, kind: str, dist_m: float, speed_mps: float, back_m: float = float("inf")):
    return SnapshotVehicle(vid, kind, "N2C_0", 1400.0, dist_m, speed_mps, 0.0, CZ, "N2C_0", "",
                           float("inf"), "", back_m, 5.0, 2.5, kind.lower())


def _platoon(vehicles, now_s, at_s, blov_kinds, red_until_s=60.0):
    snap = SimpleNamespace(time_s=now_s, step_length_s=0.1, vehicles={v.id: v for v in vehicles})
    pvs = [PlanVehicle(v.id, v.kind, -v.dist_to_stop_m, v.speed_mps, 0.0) for v in vehicles]
    psnap = PlatoonSnapshot(pvs[0], tuple(pvs[1:-1]), pvs[-1])
    pred = ApproachPredictor(Params(), PLATOON_DEFAULTS, 11.6, 150.0, 0.0, plan_of=lambda vid: None,
                             signal_windows=lambda vid: SignalInfo("C", 0, 0.0, ((red_until_s, red_until_s + 30.0),), 70.0))
    return pred.platoon_at(snap, psnap, None, at_s, blov_kinds).vehicles


def test_guided_vehicles_are_rolled_out_by_the_blov_step_the_run_applies():
    from controller.blov import blov_speed_commands

    # an HDV 12 m behind the lead (BLOV slows it), one 40 m behind that (it closes up), a trailing CAV
    vehicles = [_vehicle("lead", CAV, 300.0, 10.0), _vehicle("h1", "HDV", 312.0, 10.0),
                _vehicle("h2", "HDV", 352.0, 8.0), _vehicle("trail", CAV, 372.0, 8.0, back_m=30.0)]
    predicted = _platoon(vehicles, 10.0, 11.0, {"HDV", "CAV"})
    # the same law stepped by hand: every member under BLOV, the lead free, the last one's follower
    # 30 m behind it throughout
    params = Params()
    x = np.array([-v.dist_to_stop_m for v in vehicles])
    v = np.array([u.speed_mps for u in vehicles])
    for _ in range(10):
        front = np.r_[np.inf, x[:-1] - x[1:]]
        back = np.r_[x[:-1] - x[1:], 30.0]
        _, v = blov_speed_commands(v, front, back, params, 0.1)
        x = x + v * 0.1
    assert [p.position_m for p in predicted] == pytest.approx(x.tolist(), abs=1e-9)
    assert [p.speed_mps for p in predicted] == pytest.approx(v.tolist(), abs=1e-9)
    assert predicted[1].speed_mps < 10.0          # too close to the lead: it slows, not to v*


def test_without_blov_the_free_prediction_is_kept_and_a_red_still_holds():
    vehicles = [_vehicle("lead", CAV, 300.0, 10.0), _vehicle("h1", "HDV", 312.0, 10.0),
                _vehicle("trail", CAV, 340.0, 10.0)]
    free = _platoon(vehicles, 10.0, 11.0, ())
    # the lead by the free-vehicle model, towards v* = 11.6, not BLOV's free speed (2p - 1) v_max
    rolled = _platoon(vehicles, 10.0, 11.0, {"HDV", "CAV"})
    assert 10.0 < free[0].speed_mps <= 11.6 < rolled[0].speed_mps
    # a lead 3 m before the line at a red: BLOV alone would drive it across, the red holds it
    near = [_vehicle("lead", CAV, 3.0, 10.0), _vehicle("h1", "HDV", 20.0, 10.0), _vehicle("trail", CAV, 40.0, 10.0)]
    held = _platoon(near, 10.0, 11.0, {"HDV", "CAV"})
    assert held[0].position_m <= 0.0
