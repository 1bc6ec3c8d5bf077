"""Eq. 16's upper gap h_c against SUMO's Krauss safe gap: a plan that can meet neither chatters.

With Table 1 a CAV following at tau = 1 s needs L + d_safe + v + margin > h_c = 20 m above
11.5 m/s, so the paper's rows admit no common gap; on a two-CAV platoon from the bundled flows the
solver met both soft rows with +-3 m/s^2 every interval (HBEFA fuel +22 g per lead). The upper
bound now keeps ``trailing_gap_band_m`` above the safe gap where that exceeds h_c. Real IPOPT.
"""

from __future__ import annotations

import numpy as np
import pytest

from cloud_coordinator import Coordinator, CoordinatorOptions, Params, PlanVehicle, PlatoonSnapshot, SignalWindow
from cloud_coordinator.models import krauss_required_gap
from cloud_coordinator.ocp import OcpOptions
from cloud_coordinator.platoon import VehicleKind


def _two_cavs_in_krauss_following() -> PlatoonSnapshot:
    # measured in the bundled flows (seed 1, f_S_0009 and f_S_0010): both at 12.64 m/s, 20.14 m
    # apart front to front, the lead 299 m before the line with 25.4 s to its window
    lead = PlanVehicle("lead", VehicleKind.CAV, -299.10, 12.64, 0.0)
    trailing = PlanVehicle("trailing", VehicleKind.CAV, -319.25, 12.64, 0.0)
    return PlatoonSnapshot(lead, (), trailing)


def _plan(ocp: OcpOptions):
    coord = Coordinator(Params(), "1+n+1", CoordinatorOptions(ocp=ocp))
    return coord.plan(_two_cavs_in_krauss_following(), SignalWindow(25.41, 26.21, 70.0), 0.0)


def test_table_1_puts_the_safe_gap_above_h_c_at_the_measured_speed():
    prm = Params()
    need = prm.vehicle_length_m + krauss_required_gap(12.64, 12.64, prm)
    assert need > prm.h_c_m        # the reason for the band: eq. 16 alone is infeasible here


def test_the_trailing_cav_plan_is_smooth_with_the_band():
    plan = _plan(OcpOptions(safe_gap_margin_m=1.0))
    assert not plan.fallback and plan.diagnostics.success
    assert plan.control_variation_mps2 < 0.5
    assert np.max(np.abs(plan.lead_accel)) < 3.0
    # the band's bound is met: no slack on the upper gap row
    assert plan.diagnostics.violations.get("trailing_gap_max", 0.0) < 1e-3


def test_the_papers_form_is_still_available_and_the_band_is_checked():
    plan = _plan(OcpOptions(safe_gap_margin_m=1.0, trailing_gap_band_m=None))
    assert not plan.fallback                     # it plans; its rows conflict (soft)
    assert plan.diagnostics.violations.get("trailing_gap_max", 0.0) > 0.5
    with pytest.raises(ValueError, match="trailing_gap_band_m"):
        OcpOptions(trailing_gap_band_m=-1.0)


def test_a_plan_can_be_given_its_own_terminal_speed():
    from cloud_coordinator import CoordinatorError
    coord = Coordinator(Params(), "1+n", CoordinatorOptions())
    lone = PlatoonSnapshot(PlanVehicle("lone", VehicleKind.CAV, -300.0, 13.5, 0.0), (), None)
    window = SignalWindow(60.0, 30.0, 90.0)             # green now until 30 s
    default = coord.plan(lone, window, 0.0)
    own = coord.plan(lone, window, 0.0, terminal_speed_mps=13.5)
    assert not default.fallback and not own.fallback
    assert default.v_star == pytest.approx(coord.v_star) and own.v_star == 13.5
    assert default.lead_speed[-1] == pytest.approx(coord.v_star, abs=0.2)
    assert own.lead_speed[-1] == pytest.approx(13.5, abs=0.2)
    assert own.t_f < default.t_f               # eq. 21-22 with the faster terminal speed
    with pytest.raises(CoordinatorError, match="terminal_speed_mps"):
        coord.plan(lone, window, 0.0, terminal_speed_mps=99.0)
