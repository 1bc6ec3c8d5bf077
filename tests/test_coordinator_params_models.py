"""Parameters, models, terminal velocity and fuel (cloud_coordinator, no solver)."""

import math
import subprocess
import sys

import numpy as np
import pytest

import casadi as ca

from cloud_coordinator import (
    ParameterError, Params, akcelik_fuel_rate, blov_acceleration, equilibrium_headway,
    equilibrium_speed, terminal_velocity,
)
from cloud_coordinator.params import TABLE1_W_GAP
from cloud_coordinator.models import (akcelik_fuel_ml, cav_derivative, ov_backward, ov_backward_free,
                                      ov_forward, ov_forward_free)


# --- parameters ---------------------------------------------------------------------------

def test_table1_defaults():
    p = Params()
    assert (p.v_min_mps, p.v_max_mps, p.a_max_mps2, p.a_min_mps2) == (0.0, 15.0, 3.0, -6.0)
    assert (p.h_c_m, p.p, p.sensitivity_per_s, p.vehicle_length_m) == (20.0, 0.9, 0.85, 5.0)
    assert (p.w_position, p.w_speed, TABLE1_W_GAP) == (1e5, 1e4, 1e2)
    assert p.w_gap == 0.0        # the tool's default drops omega_3 (measured; the paper study sets 1e2)
    assert (p.fuel_idle_mlps, p.fuel_beta1_ml_per_kj, p.fuel_beta2_ml_per_kj_mps2) == (0.666, 0.072, 0.0344)
    assert (p.drag_d1_kn, p.drag_d2_kn_per_mps, p.drag_d3_kn_s2_per_m2, p.mass_kg) == (0.0269, 0.0171, 0.000672, 1680.0)


@pytest.mark.parametrize("key, where", [("cz_length_m", "run config's cz_length_m"),
                                        ("oz_length_m", "run config's oz_length_m"),
                                        ("dt_s", "n_intervals"),
                                        ("drag_d3_kn_per_mps2", "drag_d3_kn_s2_per_m2")])
def test_table1_entries_that_are_not_model_parameters_are_refused_with_a_pointer(key, where):
    # the zone lengths and the time step were once Params fields that nothing read
    with pytest.raises(ParameterError, match="unknown parameter key") as err:
        Params.from_mapping({key: 1.0}, source="cfg.json")
    assert where in str(err.value) and "cfg.json" in str(err.value)
    assert not hasattr(Params(), key)


def test_params_frozen():
    with pytest.raises(Exception):
        Params().p = 0.8  # type: ignore[misc]


@pytest.mark.parametrize("field,value", [
    ("p", 0.5), ("p", 0.3), ("p", 1.01), ("vehicle_length_m", -1.0), ("a_min_mps2", 0.0),
    ("a_min_mps2", 1.0), ("h_c_m", float("nan")), ("mass_kg", float("inf")), ("d_safe_m", -0.1),
    ("v_max_mps", 0.0),
])
def test_invalid_params_name_the_field(field, value):
    with pytest.raises(ParameterError, match=field):
        Params(**{field: value})


def test_params_p_one_allowed_and_replace_revalidates():
    assert Params(p=1.0).p == 1.0
    with pytest.raises(ParameterError, match="p"):
        Params().replace(p=0.2)


def test_from_mapping_rejects_unknown_key():
    with pytest.raises(ParameterError, match="bogus"):
        Params.from_mapping({"bogus": 1.0})


# --- OV / BLOV ------------------------------------------------------------------------------

def test_ov_functions_hand_values():
    p = Params()
    # V_F(h_c) = p vmax/2 * tanh(h_c); V_B(h_c) = -(1-p) vmax/2 * tanh(h_c)
    assert ov_forward(20.0, p) == pytest.approx(0.9 * 7.5 * math.tanh(20.0))
    assert ov_backward(20.0, p) == pytest.approx(-0.1 * 7.5 * math.tanh(20.0))
    h = 23.0
    expected = 0.85 * (0.9 * 7.5 * (math.tanh(3.0) + math.tanh(20.0))
                       - 0.1 * 7.5 * (math.tanh(h - 20) + math.tanh(20.0)) - 10.0)
    assert blov_acceleration(10.0, 23.0, h, p) == pytest.approx(expected, rel=1e-12)


def test_blov_numpy_casadi_agree_and_vectorise():
    p = Params()
    v = np.array([8.0, 10.0, 12.0])
    hf = np.array([18.0, 21.0, 30.0])
    hb = np.array([25.0, 19.0, 22.0])
    a_np = blov_acceleration(v, hf, hb, p)
    V, HF, HB = ca.SX.sym("v"), ca.SX.sym("hf"), ca.SX.sym("hb")
    f = ca.Function("f", [V, HF, HB], [blov_acceleration(V, HF, HB, p)])
    a_ca = np.array([float(f(a, b, c)) for a, b, c in zip(v, hf, hb)])
    np.testing.assert_allclose(a_np, a_ca, rtol=1e-12)
    # missing neighbours: free-road limits
    free = blov_acceleration(10.0, np.inf, np.inf, p)
    assert free == pytest.approx(0.85 * (0.9 * 7.5 * (1 + math.tanh(20)) - 0.1 * 7.5 * (1 + math.tanh(20)) - 10))
    # exactly the free-road limits, also element-wise
    assert free == p.sensitivity_per_s * (ov_forward_free(p) + ov_backward_free(p) - 10.0)
    mixed = blov_acceleration(np.array([10.0, 10.0]), np.array([np.inf, 22.0]), np.array([5.0, np.inf]), p)
    assert mixed[0] == blov_acceleration(10.0, np.inf, 5.0, p) == \
        p.sensitivity_per_s * (ov_forward_free(p) + ov_backward(5.0, p) - 10.0)
    assert mixed[1] == p.sensitivity_per_s * (ov_forward(22.0, p) + ov_backward_free(p) - 10.0)


def test_p_one_has_no_backward_effect():
    p = Params(p=1.0)
    assert blov_acceleration(10.0, 22.0, 5.0, p) == pytest.approx(blov_acceleration(10.0, 22.0, 80.0, p))


def test_cav_double_integrator():
    assert cav_derivative(-100.0, 10.0, 1.5) == (10.0, 1.5)


def test_equilibrium_roundtrip():
    p = Params()
    d = np.array([19.0, 21.0, 22.5])
    np.testing.assert_allclose(equilibrium_headway(equilibrium_speed(d, p), p), d, rtol=1e-9)
    assert np.isnan(equilibrium_headway(12.5, p))  # above (2p-1) vmax = 12


# --- terminal velocity (eq. 13-14) ----------------------------------------------------------

@pytest.mark.parametrize("pp,v_exp", [(0.85, 10.260), (0.9, 11.726), (0.95, 13.191)])
def test_terminal_velocity_values(pp, v_exp):
    tv = terminal_velocity(Params(p=pp))
    assert tv.v_star_mps == pytest.approx(v_exp, abs=2e-3)
    assert tv.d_star_m == pytest.approx(21.878, abs=2e-3)
    prm = Params(p=pp)
    # it is the equilibrium (F(d*, 0, v*) = 0) ...
    assert blov_acceleration(tv.v_star_mps, tv.d_star_m, tv.d_star_m, prm) == pytest.approx(0, abs=1e-9)
    # ... and it maximises n = v T / d: first-order condition and local maximum
    ratio = lambda d: equilibrium_speed(d, prm) / d  # noqa: E731
    h = 1e-4
    assert (ratio(tv.d_star_m + h) - ratio(tv.d_star_m - h)) / (2 * h) == pytest.approx(0, abs=1e-7)
    assert ratio(tv.d_star_m) > ratio(tv.d_star_m - 0.5)
    assert ratio(tv.d_star_m) > ratio(tv.d_star_m + 0.5)


def test_terminal_velocity_table1():
    v, d = terminal_velocity(Params())
    assert v == pytest.approx(11.73, abs=0.01) and d == pytest.approx(21.88, abs=0.01)
    assert (v + 15.0) / 2 == pytest.approx(13.36, abs=0.01)


# --- Akcelik fuel (eq. 11-12) -----------------------------------------------------------------

def _hand_rate(v, a):
    # P_T [kW] = d1 v + d2 v^2 + d3 v^3 + m a v / 1000 (clipped at 0); G = alpha + b1 P_T + b2 (m/1000) a^2 v (a > 0)
    pt = max(0.0, 0.0269 * v + 0.0171 * v ** 2 + 0.000672 * v ** 3 + 1680.0 * a * v / 1000.0)
    inertial = 0.0344 * 1.68 * a * a * v if a > 0 else 0.0
    return 0.666 + 0.072 * pt + inertial


def test_fuel_hand_trajectory():
    p = Params()
    v = np.array([0.0, 5.0, 10.0, 10.0, 8.0])
    a = np.array([2.0, 1.0, 0.0, -1.0, -3.0])
    # hand values: at v=10, a=0: P_T = 0.269 + 1.71 + 0.672 = 2.651 kW -> G = 0.666 + 0.190872
    assert akcelik_fuel_rate(10.0, 0.0, p) == pytest.approx(0.666 + 0.072 * 2.651, rel=1e-12)
    rates = akcelik_fuel_rate(v, a, p)
    assert rates.shape == v.shape
    np.testing.assert_allclose(rates, [_hand_rate(x, y) for x, y in zip(v, a)], rtol=1e-12)
    assert rates[0] == pytest.approx(0.666)          # standing: idle only
    assert rates[-1] == pytest.approx(0.666)         # hard braking: P_T clipped to 0
    assert akcelik_fuel_ml(v, a, 0.5, p) == pytest.approx(0.5 * sum(_hand_rate(x, y) for x, y in zip(v, a)))


def test_fuel_smoothing_error_bound():
    p = Params()
    eps = 0.1
    v = np.linspace(0, 15, 61)[:, None] * np.ones((1, 81))
    a = np.linspace(-6, 3, 81)[None, :] * np.ones((61, 1))
    err = akcelik_fuel_rate(v, a, p, smooth_eps=eps) - akcelik_fuel_rate(v, a, p)
    bound = p.fuel_beta1_ml_per_kj * eps / 2 + p.fuel_beta2_ml_per_kj_mps2 * 1.68 * (eps / 2) ** 2 * v
    assert np.all(err >= -1e-12)
    assert np.all(err <= bound + 1e-12)
    assert err.max() > 0.5 * bound.min()  # the bound is attained near the kinks, not vacuous


def test_package_does_not_import_sumo():
    code = ("import sys, cloud_coordinator as c; c.Coordinator; "
            "bad = [m for m in ('traci', 'libsumo', 'sumolib', 'sumo') if m in sys.modules]; "
            "print(','.join(bad)); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"SUMO modules imported: {r.stdout} {r.stderr}"


def test_krauss_safe_speed_scalar_path_equals_the_array_path():
    """The float fast path (one CAV's failsafe per step) gives the numpy path's numbers bit for bit,
    including a negative root (0) and NaN."""
    from cloud_coordinator.models import krauss_safe_speed
    p = Params()
    rng = np.random.default_rng(3)
    gaps = np.concatenate([rng.uniform(-30.0, 200.0, 4000), [p.d_safe_m, 0.0, -1e9, np.nan]])
    leaders = np.concatenate([rng.uniform(0.0, 16.0, 4000), [0.0, 0.0, 5.0, 1.0]])
    arrays = krauss_safe_speed(gaps, leaders, p)
    scalars = np.array([krauss_safe_speed(float(g), float(v), p) for g, v in zip(gaps, leaders)])
    assert all(type(krauss_safe_speed(float(g), 1.0, p)) is float for g in gaps[:5])
    np.testing.assert_array_equal(scalars, arrays)
    assert np.count_nonzero(arrays == 0.0) > 0        # the clipped branch was exercised
