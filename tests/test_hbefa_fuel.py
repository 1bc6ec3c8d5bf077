"""The HBEFA4 fuel model of the OCP (method option ``fuel_model: "hbefa4"``): the fit against SUMO's
own ``emissionsMap`` (the tool shipped with eclipse-sumo), the numpy and CasADi forms, and a real
IPOPT plan with it."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from cloud_coordinator.coordinator import Coordinator, CoordinatorError, CoordinatorOptions
from cloud_coordinator.dynamics import PlatoonModel
from cloud_coordinator.models import (HBEFA4_PC_PETROL_EURO4, Hbefa4FuelFit, coasting_decel_mps2,
                                      hbefa4_fuel_rate, hbefa4_fuel_rate_mgps)
from cloud_coordinator.params import Params
from cloud_coordinator.platoon import PlanVehicle, PlatoonSnapshot
from cloud_coordinator.timing import SignalWindow

ROOT = Path(__file__).resolve().parent.parent


def _fit_script():
    spec = importlib.util.spec_from_file_location("fit_hbefa_fuel", ROOT / "scripts" / "fit_hbefa_fuel.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.sumo
def test_the_fit_reproduces_sumos_own_fuel_map_of_the_default_car():
    fit_mod = _fit_script()
    table = fit_mod.emissions_map(HBEFA4_PC_PETROL_EURO4.emission_class, v_step=1.0, a_step=0.02)
    v, a, sumo = table.T
    ours = hbefa4_fuel_rate_mgps(v, a)
    moving = v >= 2.0
    err = np.abs(ours - sumo)[moving]
    assert np.median(err) < 0.05                      # mg/s, of rates of 400-5000 mg/s
    assert np.mean(err > 1.0) < 0.01                  # cut-off placed right on 99 % of the grid
    assert np.all(sumo[moving & (a < -0.6)] == 0)     # SUMO cuts the fuel while coasting ...
    assert np.all(ours[moving & (a < -0.6)] == 0)     # ... and so does the fit
    # coasting (the advice's "coast") is past SUMO's own cut-off at every speed from 2 m/s
    coast = np.array([coasting_decel_mps2(s) for s in v])
    assert np.all(sumo[moving & (a <= -coast)] == 0)
    assert np.any(sumo[moving & (a > -coast + 0.05)] > 0)
    # the defaults are what the script fits today (a changed SUMO map fails here)
    coef = fit_mod.fit(table)
    for name, value in coef.items():
        assert getattr(HBEFA4_PC_PETROL_EURO4, name) == pytest.approx(value, rel=0.02, abs=2e-3), name


@pytest.mark.sumo
def test_an_unknown_emission_class_is_a_clear_error():
    with pytest.raises(RuntimeError, match="NoSuchClass"):
        _fit_script().emissions_map("HBEFA4/NoSuchClass")


def test_numpy_and_casadi_give_the_same_rate():
    v, a = ca.SX.sym("v"), ca.SX.sym("a")
    for width in (None, 0.1):
        f = ca.Function("f", [v, a], [hbefa4_fuel_rate(v, a, HBEFA4_PC_PETROL_EURO4, width)])
        for vv, aa in [(0.0, 0.0), (5.0, -0.2), (14.0, 1.0), (14.0, -0.25), (14.0, -0.35), (20.0, -2.0)]:
            assert float(f(vv, aa)) == pytest.approx(float(hbefa4_fuel_rate(vv, aa, HBEFA4_PC_PETROL_EURO4, width)),
                                                     rel=1e-12, abs=1e-12)


def test_the_smoothed_cut_off_tends_to_the_exact_one_away_from_it():
    v = np.full(5, 14.0)
    a = np.array([-1.0, -0.5, 0.0, 0.5, 1.5])     # a_cut(14) = -0.29
    exact = hbefa4_fuel_rate(v, a)
    smooth = hbefa4_fuel_rate(v, a, gate_width_mps2=0.02)
    assert np.allclose(smooth, exact, rtol=1e-6, atol=1e-6)
    assert exact[0] == 0 and exact[1] == 0 and exact[2] > 0
    # mL/s from mg/s by the density
    assert exact[3] == pytest.approx(float(hbefa4_fuel_rate_mgps(14.0, 0.5)) / 745.0)


def test_the_platoon_model_sums_its_vehicles_rates_by_the_chosen_model():
    prm = Params()
    model = PlatoonModel(1, True, prm, "hbefa4")
    X = np.array([-100.0, -120.0, -140.0, 12.0, 12.0, 12.0])
    U = np.array([0.5, -1.0])
    acc = model.accelerations(X, U)
    expected = sum(float(hbefa4_fuel_rate(X[3 + i], acc[i])) for i in range(3))
    assert float(model.fuel_rate(X, U, None)) == pytest.approx(expected)
    assert float(PlatoonModel(1, True, prm).fuel_rate(X, U, None)) != pytest.approx(expected)


@pytest.mark.parametrize("bad", ["HBEFA4", "copert", None])
def test_unknown_fuel_models_are_refused(bad):
    with pytest.raises(ValueError, match="fuel_model"):
        PlatoonModel(0, False, Params(), bad)
    with pytest.raises(CoordinatorError, match="fuel_model"):
        CoordinatorOptions(fuel_model=bad)
    with pytest.raises(ValueError, match="fuel_density_g_per_l"):
        Hbefa4FuelFit(fuel_density_g_per_l=0.0)


def test_a_plan_charged_with_hbefa4_solves_and_meets_its_terminal_conditions():
    snap = PlatoonSnapshot(PlanVehicle("lead", "CAV", -300.0, 14.0),
                           (PlanVehicle("g1", "HDV", -320.0, 13.0),), None)
    coord = Coordinator(Params(), "1+n+1", CoordinatorOptions(fuel_model="hbefa4"))
    plan = coord.plan(snap, SignalWindow(35.0, 65.0, 70.0), 0.0)
    assert not plan.fallback and plan.diagnostics.success
    assert plan.lead_position[-1] == pytest.approx(0.0, abs=0.5)
    assert plan.lead_speed[-1] == pytest.approx(plan.v_star, abs=0.2)
    assert coord.model_for(snap).fuel_model == "hbefa4"
