"""Storage check of plans on short approaches (cloud_coordinator.storage; pure numpy)."""

import numpy as np
import pytest

from cloud_coordinator import Params
from cloud_coordinator.models import equilibrium_speed
from cloud_coordinator.storage import (BLOV_CREEP_SPEED_MPS, blov_spacing_m, krauss_spacing_m,
                                       plan_fits_storage, storage_needed_m)

P = Params()
STAND = P.vehicle_length_m + P.d_safe_m          # 7.5 m with Table 1


def test_blov_spacing_is_eq_14_where_it_exceeds_sumo_and_sumo_s_own_elsewhere():
    v = np.array([0.0, 0.4, 5.0, 11.0])
    h = blov_spacing_m(v, P)
    # a BLOV vehicle at the spacing drives the column's speed (eq. 14), down to the creep speed
    assert equilibrium_speed(h[1], P) == pytest.approx(0.4, rel=1e-9)
    assert equilibrium_speed(h[0], P) == pytest.approx(BLOV_CREEP_SPEED_MPS, rel=1e-9)
    assert np.all(np.diff(h) > 0)
    assert np.all(h >= krauss_spacing_m(v, P))
    assert 15.0 < h[0] < 20.0                  # about 17.6 m standing, measured 15-19 m in SUMO
    assert krauss_spacing_m(np.array([0.0]), P)[0] == pytest.approx(STAND)


def test_the_column_counts_each_kind_with_its_spacing_and_the_arrivals_join_it():
    t = np.array([0.0, 10.0])
    d, v = np.array([60.0, 30.0]), np.array([5.0, 5.0])
    need = storage_needed_m(d, v, t, P, behind_blov=2, behind_krauss=1, arrivals_blov_per_s=0.1,
                            arrivals_krauss_per_s=0.2)
    hb, hk = blov_spacing_m(np.array([5.0]), P)[0], krauss_spacing_m(np.array([5.0]), P)[0]
    assert need[0] == pytest.approx(60.0 + 2 * hb + 1 * hk)
    assert need[1] == pytest.approx(30.0 + (2 + 1.0) * hb + (1 + 2.0) * hk)


def test_a_slow_lead_on_a_short_approach_does_not_fit_but_the_same_on_a_long_one_does():
    t = np.linspace(0.0, 20.0, 21)
    slow_d, slow_v = np.linspace(50.0, 0.0, 21), np.full(21, 2.5)      # 50 m in 20 s
    slow = plan_fits_storage(slow_d, slow_v, t, 98.0, P, behind_blov=3, arrivals_blov_per_s=0.1,
                             slow_speed_mps=6.0)
    assert not slow.fits
    assert slow.max_needed_m > slow.available_m == pytest.approx(98.0 - STAND)
    assert plan_fits_storage(slow_d, slow_v, t, 300.0, P, behind_blov=3, arrivals_blov_per_s=0.1,
                             slow_speed_mps=6.0).fits
    # with CAVs that SUMO drives behind it, the same plan fits the short approach
    assert plan_fits_storage(slow_d, slow_v, t, 98.0, P, behind_krauss=3, arrivals_krauss_per_s=0.1,
                             slow_speed_mps=6.0).fits


def test_only_slow_moments_count():
    fast_t = np.linspace(0.0, 7.0, 8)
    d, v = np.linspace(90.0, 0.0, 8), np.full(8, 12.9)
    # at speed the column reaches back beyond the approach, but it is moving traffic
    assert plan_fits_storage(d, v, fast_t, 98.0, P, behind_blov=5, slow_speed_mps=6.0).fits
    assert not plan_fits_storage(d, v, fast_t, 98.0, P, behind_blov=5).fits


def test_the_worst_moment_is_reported():
    t = np.array([0.0, 5.0, 10.0])
    d, v = np.array([50.0, 40.0, 0.0]), np.array([2.0, 2.0, 12.0])
    chk = plan_fits_storage(d, v, t, 80.0, P, behind_blov=1, arrivals_blov_per_s=0.5)
    need = storage_needed_m(d, v, t, P, behind_blov=1, arrivals_blov_per_s=0.5)
    assert chk.max_needed_m == pytest.approx(need.max())
    assert chk.at_s == t[int(np.argmax(need))]


@pytest.mark.parametrize("kwargs, field", [
    ({"behind_blov": -1}, "behind_blov"),
    ({"behind_krauss": 1.5}, "behind_krauss"),
    ({"arrivals_blov_per_s": float("nan")}, "arrivals_blov_per_s"),
    ({"arrivals_krauss_per_s": -0.1}, "arrivals_krauss_per_s"),
])
def test_nonsense_inputs_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        storage_needed_m(np.zeros(2), np.zeros(2), np.zeros(2), P, **kwargs)


def test_a_nonsense_approach_length_or_slow_speed_is_refused():
    with pytest.raises(ValueError, match="approach_length_m"):
        plan_fits_storage(np.zeros(2), np.zeros(2), np.zeros(2), 0.0, P)
    with pytest.raises(ValueError, match="slow_speed_mps"):
        plan_fits_storage(np.zeros(2), np.zeros(2), np.zeros(2), 50.0, P, slow_speed_mps=0.0)


# --- the controller's side: storage groups, arrival rates, the check of a plan (pure logic) ------

import math
from types import SimpleNamespace

from controller.methods.short_approaches import StorageGuard
from controller.snapshot import SnapshotVehicle, ZoneLayout, ZoneSpec


def _zone(lane: str, upstream: str, length: float | None, truncated: bool) -> ZoneSpec:
    return ZoneSpec(lane, lane.rsplit("_", 1)[0], None, f"CZ_{lane}", (), (upstream, lane), length, truncated)


LAYOUT = ZoneLayout("J", (
    _zone("W.t_0", "W_0", 98.0, True),
    _zone("W.t_1", "W_1", 98.0, True),        # W_1 splits into W.t_1 and W.t_2: one storage
    _zone("W.t_2", "W_1", 96.0, True),
    _zone("E_0", "E_0", 300.0, False),         # a full CZ: not guarded
))


def _veh(vid: str, kind: str, approach: str, dist: float, zone: str = "CZ") -> SnapshotVehicle:
    return SnapshotVehicle(vid, kind, approach, 0.0, dist, 5.0, 0.0, zone, approach, "", math.inf, "",
                           math.inf, 5.0, 2.5, kind)


def _snap(t: float, *vehicles: SnapshotVehicle, arrived: tuple[str, ...] = ()) -> SimpleNamespace:
    return SimpleNamespace(time_s=t, vehicles={v.id: v for v in vehicles}, arrived=arrived)


def test_lanes_that_share_their_upstream_lane_share_one_storage_and_full_czs_are_not_guarded():
    guard = StorageGuard(LAYOUT, P, slow_speed_mps=5.9)
    assert guard.active
    assert guard.group_of == {"W.t_0": "W_0", "W.t_1": "W_1", "W.t_2": "W_1"}
    assert guard.length_m == {"W_0": 98.0, "W_1": 96.0}
    assert not StorageGuard(ZoneLayout("J", (_zone("E_0", "E_0", 300.0, False),)), P, 5.9).active


def test_arrival_rates_count_each_vehicle_once_per_kind_and_forget_old_entries():
    guard = StorageGuard(LAYOUT, P, slow_speed_mps=5.9, window_s=60.0)
    guard.observe(_snap(0.0))
    for k in range(30):                       # one HDV every 2 s on W_1 (two lanes), seen 3 steps each
        for step in range(3):
            t = 2.0 * k + 0.1 * step
            lane = "W.t_1" if k % 2 else "W.t_2"
            guard.observe(_snap(t, _veh(f"h{k}", "HDV", lane, 90.0 - step)))
    t_end = 2.0 * 29 + 0.2
    assert guard.arrivals_per_s("W_1", "HDV", t_end) == pytest.approx(30 / 58.2, rel=0.05)
    assert guard.arrivals_per_s("W_1", "CAV", t_end) == 0.0
    assert guard.arrivals_per_s("W_0", "HDV", t_end) == 0.0
    guard.observe(_snap(200.0))               # a minute later with nobody entering: forgotten
    assert guard.arrivals_per_s("W_1", "HDV", 200.0) == 0.0


def _plan(d0: float, speed: float, horizon: float, t0: float = 0.0) -> SimpleNamespace:
    t = np.linspace(t0, t0 + horizon, 26)
    return SimpleNamespace(t_grid=t, lead_position=-np.linspace(d0, 0.0, 26), lead_speed=np.full(26, speed),
                           guided_ids=("g",), trailing_id="tr")


def test_a_plan_is_checked_with_the_vehicles_behind_its_lead_by_kind():
    guard = StorageGuard(LAYOUT, P, slow_speed_mps=5.9)
    lead = _veh("L", "CAV", "W.t_1", 40.0)
    behind = [_veh("g", "CAV", "W.t_1", 58.0), _veh("tr", "CAV", "W.t_2", 76.0), _veh("h", "HDV", "W.t_2", 94.0)]
    snap = _snap(0.0, lead, *behind, _veh("far", "HDV", "W.t_0", 95.0), _veh("ahead", "HDV", "W.t_1", 10.0))
    guard.observe(snap)
    slow = guard.check(snap, lead, _plan(40.0, 2.0, 20.0))
    # 3 BLOV-spaced vehicles behind (the guided CAV and the trailing CAV are members); W.t_0's
    # vehicle and the one ahead do not count
    expected = 40.0 + 3 * blov_spacing_m(np.array([2.0]), P)[0]
    assert slow.max_needed_m >= expected - 1e-9 and not slow.fits
    # the same vehicles as CAVs that SUMO drives (not members of this plan) fit
    plan = _plan(40.0, 2.0, 20.0)
    plan.guided_ids, plan.trailing_id = (), None
    cavs = _snap(0.0, lead, *(v._replace(kind="CAV") for v in behind))
    assert guard.check(cavs, lead, plan).fits
    # a lead on a full CZ is not guarded
    assert guard.check(snap, _veh("L2", "CAV", "E_0", 40.0), plan) is None


# --- the first plan on approaches without an OZ (pure) ----------------------------------------

from controller.methods.short_approaches import NOBODY_TO_GUIDE, STOPS_ANYWAY, first_plan_wait_s

BLIND = _zone("W.t_0", "W_0", 98.0, True)                      # no OZ detector
SEEN = ZoneSpec("N_0", "N", "OZ_N_0", "CZ_N_0", ("N_0",), ("N_0",), 300.0, False)


def test_formation_on_a_blind_approach_waits_for_the_guidance_range():
    # just entered: 2 m into the CZ, followers in 30 m are not seen yet
    assert first_plan_wait_s(BLIND, 96.0, False, 30.0, 30.0, "with_oz") == (0.5, None)
    # 30 m in: a platoon with members plans now
    assert first_plan_wait_s(BLIND, 68.0, False, 30.0, 30.0, "with_oz") == (None, None)
    # close to the minimum planning distance it does not wait any more
    assert first_plan_wait_s(BLIND, 30.5, False, 30.0, 30.0, "with_oz") == (None, None)
    # with an OZ nobody waits
    assert first_plan_wait_s(SEEN, 296.0, False, 30.0, 30.0, "with_oz") == (None, None)


@pytest.mark.parametrize("mode, blind_lone, seen_lone", [
    ("with_oz", (1.0, NOBODY_TO_GUIDE), (None, None)),
    ("always", (None, None), (None, None)),
    ("never", (1.0, NOBODY_TO_GUIDE), (1.0, NOBODY_TO_GUIDE)),
])
def test_lone_cavs_are_planned_where_lone_cav_plans_allows(mode, blind_lone, seen_lone):
    assert first_plan_wait_s(BLIND, 60.0, True, 30.0, 30.0, mode) == blind_lone
    assert first_plan_wait_s(SEEN, 200.0, True, 30.0, 30.0, mode) == seen_lone
    # a platoon with members is never held back as lone
    assert first_plan_wait_s(BLIND, 60.0, False, 30.0, 30.0, mode) == (None, None)


def test_a_lead_that_stops_anyway_is_left_to_sumo_where_there_is_no_oz():
    # 60 m before the line with its green 15 s away: it would average 4 m/s < 5 m/s, so it stops
    # at the line whatever a plan does; 8 s away (7.5 m/s) it is planned
    assert first_plan_wait_s(BLIND, 60.0, False, 30.0, 30.0, "with_oz", 15.0, 5.0) == (1.0, STOPS_ANYWAY)
    assert first_plan_wait_s(BLIND, 60.0, False, 30.0, 30.0, "with_oz", 8.0, 5.0) == (None, None)
    # with an OZ (its advice absorbs the wait upstream), or with the rule off, it is planned
    assert first_plan_wait_s(SEEN, 60.0, False, 30.0, 30.0, "with_oz", 15.0, 5.0) == (None, None)
    assert first_plan_wait_s(BLIND, 60.0, False, 30.0, 30.0, "with_oz", 15.0, None) == (None, None)
