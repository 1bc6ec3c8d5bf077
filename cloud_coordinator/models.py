"""The paper's models, one definition each, evaluated by numpy or by CasADi from the same code.

Every function here takes plain floats, numpy arrays or CasADi symbols (SX/MX/DM). The math
primitives are picked from the argument type, so the SUMO-side BLOV step and the optimiser's
prediction model are literally the same expressions.

Conventions: positions x [m] grow in the direction of travel; the headway of vehicle i is the
front-bumper difference ``x[i-1] - x[i]`` (vehicle length included), as in eq. 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from .params import Params

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


def _is_symbolic(*args: Any) -> bool:
    return any(isinstance(a, _CASADI_TYPES) for a in args)


def _tanh(x: Any) -> Any:
    return ca.tanh(x) if _is_symbolic(x) else np.tanh(x)


def _sqrt(x: Any) -> Any:
    return ca.sqrt(x) if _is_symbolic(x) else np.sqrt(x)


def _fmax(x: Any, y: Any) -> Any:
    return ca.fmax(x, y) if _is_symbolic(x, y) else np.maximum(x, y)


# --- OV functions and BLOV (eq. 3-5) -----------------------------------------------------

def ov_forward(headway_m: Any, params: Params) -> Any:
    """Forward-looking OV function V_F [m/s] of the headway to the leader (eq. 4)."""
    return params.p * params.v_max_forward_mps / 2.0 * (
        _tanh(headway_m - params.h_c_m) + np.tanh(params.h_c_m))


def ov_backward(headway_m: Any, params: Params) -> Any:
    """Backward-looking OV function V_B [m/s] of the headway to the follower (eq. 5); <= 0."""
    return -(1.0 - params.p) * params.v_max_backward_mps / 2.0 * (
        _tanh(headway_m - params.h_c_m) + np.tanh(params.h_c_m))


def ov_forward_free(params: Params) -> float:
    """Limit of V_F for an infinite headway (no leader in range) [m/s]."""
    return params.p * params.v_max_forward_mps / 2.0 * (1.0 + np.tanh(params.h_c_m))


def ov_backward_free(params: Params) -> float:
    """Limit of V_B for an infinite headway (no follower in range) [m/s]."""
    return -(1.0 - params.p) * params.v_max_backward_mps / 2.0 * (1.0 + np.tanh(params.h_c_m))


def blov_acceleration(speed_mps: Any, headway_front_m: Any, headway_back_m: Any,
                      params: Params) -> Any:
    """BLOV acceleration [m/s^2] (eq. 3).

    ``headway_front_m`` = x_{i-1} - x_i and ``headway_back_m`` = x_i - x_{i+1}, both front-bumper
    differences [m]. Pass ``np.inf`` for a missing leader or follower: the OV function then takes
    its free-road limit (numpy only; symbolic callers always have both neighbours).
    """
    if _is_symbolic(speed_mps, headway_front_m, headway_back_m):
        vf = ov_forward(headway_front_m, params)
        vb = ov_backward(headway_back_m, params)
    else:
        # tanh(inf) = 1 exactly, so an inf headway gives ov_*_free bit for bit
        vf = ov_forward(np.asarray(headway_front_m, dtype=float), params)
        vb = ov_backward(np.asarray(headway_back_m, dtype=float), params)
        if np.ndim(vf) == 0 and np.ndim(vb) == 0 and np.ndim(speed_mps) == 0:
            vf, vb = float(vf), float(vb)
    return params.sensitivity_per_s * (vf + vb - speed_mps)


def equilibrium_speed(headway_m: Any, params: Params) -> Any:
    """BLOV equilibrium speed [m/s] of a uniform platoon with this headway (F(d, 0, v) = 0)."""
    return ov_forward(headway_m, params) + ov_backward(headway_m, params)


def equilibrium_headway(speed_mps: Any, params: Params) -> Any:
    """Inverse of :func:`equilibrium_speed` (eq. 14) [m]; NaN where no equilibrium exists.

    With v_max^F = v_max^B = v_max, eq. 14 reads
    ``d = artanh(v / ((2p-1) v_max/2) - tanh(h_c)) + h_c``. The general form with different
    forward and backward maxima uses K = (p v_max^F - (1-p) v_max^B)/2.
    """
    k = _equilibrium_gain(params)
    arg = np.asarray(speed_mps, dtype=float) / k - np.tanh(params.h_c_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(np.abs(arg) < 1.0, np.arctanh(np.clip(arg, -1 + 1e-300, 1 - 1e-16)), np.nan)
    out = out + params.h_c_m
    return float(out) if np.ndim(out) == 0 else out


def _equilibrium_gain(params: Params) -> float:
    k = (params.p * params.v_max_forward_mps - (1.0 - params.p) * params.v_max_backward_mps) / 2.0
    if k <= 0:
        raise ValueError("BLOV has no positive equilibrium speed for these parameters "
                         f"(p={params.p}, v_max^F={params.v_max_forward_mps}, "
                         f"v_max^B={params.v_max_backward_mps})")
    return k


class TerminalVelocity(NamedTuple):
    v_star_mps: float
    """Optimal equilibrium (terminal) speed v* [m/s] of eq. 13."""
    d_star_m: float
    """Equilibrium headway d* [m] at v* (front-bumper difference)."""


def terminal_velocity(params: Params) -> TerminalVelocity:
    """v* and d* of eq. 13-14: the equilibrium maximising vehicles per green, n = v T / d.

    T_green is a constant factor, so the argmax maximises v(d)/d with v(d) = K [tanh(d-h_c) +
    tanh(h_c)]. The first-order condition v'(d) d = v(d) reads
    ``g(d) = d sech^2(d-h_c) - tanh(d-h_c) - tanh(h_c) = 0``; it does not depend on K (hence d*
    is the same for every p). g is positive at d = 0 and decreasing past its root, which is found
    by bisection to machine precision (no scanning).
    """
    k = _equilibrium_gain(params)
    hc = params.h_c_m
    th_hc = np.tanh(hc)

    def g(d: float) -> float:
        t = np.tanh(d - hc)
        return d * (1.0 - t * t) - t - th_hc

    lo, hi = max(hc, 1e-9), hc + 50.0   # g(hc) = hc - tanh(hc) > 0 for hc > 0; g(hc+50) < 0
    if g(lo) <= 0:
        lo = 1e-9
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-13:
            break
    d_star = 0.5 * (lo + hi)
    v_star = k * (np.tanh(d_star - hc) + th_hc)
    return TerminalVelocity(float(v_star), float(d_star))


# --- SUMO's Krauss safe gap (not in the paper) ----------------------------------------------

def krauss_required_gap(follower_speed_mps: Any, leader_speed_mps: Any, params: Params) -> Any:
    """Bumper-to-bumper gap [m] a CAV needs behind a leader so that SUMO's Krauss safe speed does
    not override it: ``d_safe + tau v_f + (v_f^2 - v_l^2) / (2 b)``, with tau =
    ``params.cav_time_gap_s`` (the vType's tau), b = ``|a_min|`` (its decel) and d_safe its
    minGap. Equivalent to ``v_f <= v_safe = -b tau + sqrt(b^2 tau^2 + v_l^2 + 2 b (gap - minGap))``.
    """
    b = -params.a_min_mps2
    vf, vl = follower_speed_mps, leader_speed_mps
    return params.d_safe_m + params.cav_time_gap_s * vf + (vf * vf - vl * vl) / (2.0 * b)


def trailing_gap_upper_m(required_gap_m: Any, params: Params, band_m: float | None,
                         smoothing_m: float = 0.5) -> Any:
    """Upper bound [m] of a trailing CAV's distance to the vehicle ahead of it (front to front, as
    eq. 16's ``h_c``): ``h_c``, raised to ``L + required_gap_m + band_m`` where SUMO's safe gap
    (``required_gap_m``, bumper to bumper, :func:`krauss_required_gap` plus any margin) needs more,
    through a smooth max ``smoothing_m`` wide; ``band_m`` None gives ``h_c`` alone (the paper's).
    With Table 1 a CAV following at tau = 1 s needs more than h_c = 20 m above 11.5 m/s, where
    eq. 16 alone and the safe gap admit no common gap. numpy or CasADi arguments."""
    hc = params.h_c_m
    if band_m is None:
        return hc + 0.0 * required_gap_m
    floor = params.vehicle_length_m + required_gap_m + band_m
    return 0.5 * (hc + floor + ((hc - floor) ** 2 + smoothing_m * smoothing_m) ** 0.5)


def krauss_safe_speed(gap_m: Any, leader_speed_mps: Any, params: Params) -> Any:
    """Highest follower speed [m/s] that :func:`krauss_required_gap` allows at bumper-to-bumper gap
    ``gap_m`` behind a leader at ``leader_speed_mps``: ``-b tau + sqrt(b^2 tau^2 + v_l^2 + 2 b (gap -
    d_safe))`` (0 where the root's argument is negative). The continuous form of SUMO's Krauss safe
    speed; SUMO's own (Euler-discretised) bound is slightly lower, so a CAV commanded at this speed
    needs a margin (see ``controller.methods.failsafes``)."""
    b = -params.a_min_mps2
    bt = b * params.cav_time_gap_s
    root = bt * bt + leader_speed_mps * leader_speed_mps + 2.0 * b * (gap_m - params.d_safe_m)
    if type(root) is float:         # one CAV's failsafe, every step: the same numbers without numpy
        if root != root:
            return root
        speed = -bt + math.sqrt(root if root > 0.0 else 0.0)
        return speed if speed > 0.0 else 0.0
    return np.maximum(0.0, -bt + np.sqrt(np.maximum(root, 0.0)))


# --- CAV double integrator (eq. 6-7) ------------------------------------------------------

def cav_derivative(position_m: Any, speed_mps: Any, accel_mps2: Any) -> tuple[Any, Any]:
    """(dx/dt, dv/dt) of a CAV: x' = v, v' = u (eq. 6-7)."""
    del position_m
    return speed_mps, accel_mps2


# --- Akcelik fuel model (eq. 11-12) -------------------------------------------------------

def _smooth_pos(x: Any, eps: float) -> Any:
    """Smooth max(0, x): 0.5 (x + sqrt(x^2 + eps^2)); error in [0, eps/2]."""
    return 0.5 * (x + _sqrt(x * x + eps * eps))


def tractive_power_kw(speed_mps: Any, accel_mps2: Any, params: Params,
                      smooth_eps_kw: float | None = None) -> Any:
    """Total tractive power P_T [kW] of eq. 12, clipped at zero.

    d1 v + d2 v^2 + d3 v^3 are kN * m/s = kW; m a v is in W and is divided by 1000.
    With ``smooth_eps_kw`` the clip at zero is replaced by a smooth maximum whose error is at most
    ``smooth_eps_kw / 2`` (for the optimiser; the plant uses the exact clip).
    """
    v, a = speed_mps, accel_mps2
    raw = (params.drag_d1_kn * v + params.drag_d2_kn_per_mps * v * v
           + params.drag_d3_kn_s2_per_m2 * v * v * v + params.mass_kg * a * v / 1000.0)
    if smooth_eps_kw is None:
        return _fmax(raw, 0.0)
    return _smooth_pos(raw, smooth_eps_kw)


def akcelik_fuel_rate(speed_mps: Any, accel_mps2: Any, params: Params,
                      smooth_eps: float | None = None,
                      smooth_eps_accel: float | None = None) -> Any:
    """Akcelik's instantaneous fuel rate G [mL/s] (eq. 11), vectorised over numpy arrays.

    G = alpha + beta_1 P_T + beta_2 (m/1000) a^2 v  (the last term only while a > 0),
    with P_T in kW (eq. 12) and m in kg (m/1000 in tonnes makes beta_2 m a^2 v a rate in mL/s).
    ``smooth_eps`` (same number for kW and m/s^2) replaces both one-sided terms by smooth
    maxima; see :func:`tractive_power_kw`. ``smooth_eps_accel`` [m/s^2], if given, is used for
    the a > 0 switch instead (a_+^2 is already C^1, so a small width suffices there).
    Smoothing error per vehicle: at most ``beta_1 eps/2 + beta_2 (m/1000) (eps_a/2)^2 v``.
    """
    v, a = speed_mps, accel_mps2
    p_t = tractive_power_kw(v, a, params, smooth_eps)
    if smooth_eps is None:
        a_pos = _fmax(a, 0.0)
    else:
        a_pos = _smooth_pos(a, smooth_eps if smooth_eps_accel is None else smooth_eps_accel)
    inertial = params.fuel_beta2_ml_per_kj_mps2 * (params.mass_kg / 1000.0) * a_pos * a_pos * v
    if not _is_symbolic(v, a):
        inertial = np.where(np.asarray(a) > 0, inertial, 0.0) if smooth_eps is None else inertial
    return params.fuel_idle_mlps + params.fuel_beta1_ml_per_kj * p_t + inertial


# --- SUMO's HBEFA4 fuel rate, fitted (an alternative OCP cost, not the paper's) ------------

@dataclass(frozen=True)
class Hbefa4FuelFit:
    """SUMO's HBEFA4 fuel rate of one emission class on level road, as fitted to SUMO's own
    ``emissionsMap`` by ``scripts/fit_hbefa_fuel.py`` (which prints these numbers):

    rate [mg/s] = c0 + c1 v + c3 v^3 + a (g0 + g1 v + g2 v^2) while a > a_cut(v), else 0 (the
    engine's fuel cut-off while coasting), with a_cut(v) = -(k0 + k1 v) [m/s^2].

    The map is linear in the acceleration where it is not cut off (the fit's error there is
    below 0.01 mg/s); the cut-off line is fitted for v >= 2 m/s. This is the fuel SUMO reports
    (tripinfo ``fuel_abs``) for vehicles of this class, unlike Akcelik's model (eq. 11-12), which
    keeps the idle rate while coasting.
    """

    emission_class: str = "HBEFA4/PC_petrol_Euro-4"
    c0_mgps: float = 493.1
    """Rate at standstill [mg/s]."""
    c1_mg_per_m: float = 5.054
    """Linear speed term [mg/s per m/s]."""
    c3_mg_s2_per_m3: float = 0.03887
    """Cubic speed term [mg/s per (m/s)^3]."""
    g0_mg_per_m: float = 225.3
    """Acceleration term at standstill [mg/s per m/s^2]."""
    g1_mg_per_m2_s: float = 42.96
    """Acceleration term's speed factor [mg/s per (m/s^2 * m/s)]."""
    g2_mg_s_per_m3: float = 1.113
    """Acceleration term's speed^2 factor [mg/s per (m/s^2 * (m/s)^2)]."""
    cut_k0_mps2: float = 0.1034
    """Fuel cut-off below a = -(k0 + k1 v): k0 [m/s^2]."""
    cut_k1_per_s: float = 0.01323
    """Fuel cut-off: k1 [1/s]."""
    fuel_density_g_per_l: float = 745.0
    """Gasoline density [g/L] that turns SUMO's fuel mass into the OCP's mL."""

    def __post_init__(self) -> None:
        if self.fuel_density_g_per_l <= 0 or not np.isfinite(self.fuel_density_g_per_l):
            raise ValueError(f"Hbefa4FuelFit.fuel_density_g_per_l: must be finite and > 0, got "
                             f"{self.fuel_density_g_per_l!r}")


HBEFA4_PC_PETROL_EURO4 = Hbefa4FuelFit()
"""SUMO 1.28's default passenger car (``DEFAULT_VEHTYPE``), the class of every bundled vType."""


def hbefa4_fuel_rate_mgps(speed_mps: Any, accel_mps2: Any, fit: Hbefa4FuelFit = HBEFA4_PC_PETROL_EURO4,
                          gate_width_mps2: float | None = None) -> Any:
    """Fuel rate [mg/s] of :class:`Hbefa4FuelFit`; numpy or CasADi.

    Without ``gate_width_mps2`` the cut-off is the exact step (as SUMO); with it the step becomes
    0.5 (1 + tanh((a - a_cut) / width)), smooth for the optimiser.
    """
    v, a = speed_mps, accel_mps2
    on = (fit.c0_mgps + fit.c1_mg_per_m * v + fit.c3_mg_s2_per_m3 * v * v * v
          + a * (fit.g0_mg_per_m + fit.g1_mg_per_m2_s * v + fit.g2_mg_s_per_m3 * v * v))
    margin = a + fit.cut_k0_mps2 + fit.cut_k1_per_s * v
    if gate_width_mps2 is not None:
        return on * 0.5 * (1.0 + _tanh(margin / gate_width_mps2))
    if _is_symbolic(v, a):
        return ca.if_else(margin > 0, on, 0.0)
    return np.where(np.asarray(margin) > 0, on, 0.0)


#: how far past the fitted cut-off line [m/s^2] :func:`coasting_decel_mps2` decelerates, so that
#: SUMO's own map cuts the fuel too (above 2 m/s its cut-off is at most 0.011 m/s^2 past the fitted
#: line, on a 0.01 m/s^2 grid)
COASTING_MARGIN_MPS2 = 0.02


def coasting_decel_mps2(speed_mps: float, fit: Hbefa4FuelFit = HBEFA4_PC_PETROL_EURO4,
                        margin_mps2: float = COASTING_MARGIN_MPS2) -> float:
    """The gentlest deceleration [m/s^2, > 0] at ``speed_mps`` under which :class:`Hbefa4FuelFit`
    cuts the fuel: ``k0 + k1 v + margin`` (0.31 m/s^2 at 14 m/s, 0.23 at 8): coasting, the way an
    eco-driver lifts off the throttle early instead of braking later."""
    return fit.cut_k0_mps2 + fit.cut_k1_per_s * max(0.0, float(speed_mps)) + margin_mps2


def hbefa4_fuel_rate(speed_mps: Any, accel_mps2: Any, fit: Hbefa4FuelFit = HBEFA4_PC_PETROL_EURO4,
                     gate_width_mps2: float | None = None) -> Any:
    """:func:`hbefa4_fuel_rate_mgps` in mL/s (the unit of the OCP's fuel term)."""
    return hbefa4_fuel_rate_mgps(speed_mps, accel_mps2, fit, gate_width_mps2) / fit.fuel_density_g_per_l


def akcelik_fuel_ml(speed_mps: np.ndarray, accel_mps2: np.ndarray, dt_s: float,
                    params: Params) -> float:
    """Fuel [mL] of a sampled trajectory: the rectangle-rule integral of eq. 11 over dt_s steps."""
    rate = akcelik_fuel_rate(np.asarray(speed_mps, float), np.asarray(accel_mps2, float), params)
    return float(np.sum(rate) * dt_s)
