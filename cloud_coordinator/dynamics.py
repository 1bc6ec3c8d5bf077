"""Prediction model of a mixed platoon: the *model* object of the model / OCP / solver split.

A :class:`PlatoonModel` describes one platoon structure: the lead CAV (vehicle 0, double
integrator, eq. 6), ``n`` guided vehicles (BLOV, eq. 3-5; guided CAVs are modelled as HDVs, as
in the paper) and optionally the trailing CAV (vehicle n+1, double integrator, eq. 7).

State layout ``X = [x_0 .. x_{m-1}, v_0 .. v_{m-1}]`` (positions [m] then speeds [m/s], front to
back, ``m`` vehicles); controls ``U = [u_lead]`` or ``[u_lead, u_trailing]`` [m/s^2].

The same model serves both benchmark variants:

* "1+n+1": guided vehicles use BLOV with the given ``p``; the trailing CAV is controlled.
* "1+n" (Chen et al.): the prediction model ignores the backward-looking effect (``p = 1``) and
  has no trailing vehicle; only the lead is controlled.

A guided vehicle without a follower in the model (the last one when there is no trailing CAV)
gets the free-road limit of V_B, exactly like :func:`models.blov_acceleration` with ``inf``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from .models import (HBEFA4_PC_PETROL_EURO4, akcelik_fuel_rate, hbefa4_fuel_rate, ov_backward,
                     ov_backward_free, ov_forward)
from .params import Params


FUEL_MODELS = ("akcelik", "hbefa4")
"""Fuel rates the OCP's cost can use (:attr:`PlatoonModel.fuel_model`)."""

#: width [m/s^2] of the smoothed HBEFA4 cut-off when smoothing is asked for without a width
HBEFA4_DEFAULT_GATE_WIDTH_MPS2 = 0.05


def rk4_step(f, y, h):
    """One classical Runge-Kutta (RK4) step of ``y' = f(y)`` of length ``h``.

    The one RK4 of the package: the same code for numpy arrays and CasADi expressions. ``y``
    (and ``f(y)``) may also be a tuple of them, integrated part by part, e.g. positions, speeds
    and fuel of many particles at once. A quadrature (a part nothing depends on, e.g. the fuel
    used) is integrated with the same weights by adding it to ``y``.
    """
    k1 = f(y)
    k2 = f(_plus(y, h / 2, k1))
    k3 = f(_plus(y, h / 2, k2))
    k4 = f(_plus(y, h, k3))
    if isinstance(y, tuple):
        return tuple(yi + h / 6 * (a + 2 * b + 2 * c + d) for yi, a, b, c, d in zip(y, k1, k2, k3, k4))
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _plus(y, c, k):
    """``y + c * k`` (part by part for a tuple)."""
    if isinstance(y, tuple):
        return tuple(yi + c * ki for yi, ki in zip(y, k))
    return y + c * k


@dataclass(frozen=True)
class PlatoonModel:
    """Structure and dynamics of one platoon (see module docstring).

    Attributes:
        n_guided: number of guided vehicles n (>= 0).
        has_trailing: whether a controlled trailing CAV closes the platoon.
        params: model parameters; ``params.p`` is the BLOV factor used for prediction.
        fuel_model: the fuel rate L of the cost (eq. 10): "akcelik" (eq. 11-12, the paper's) or
            "hbefa4" (:func:`models.hbefa4_fuel_rate`, the fuel SUMO reports for its default car;
            not in the paper).
    """

    n_guided: int
    has_trailing: bool
    params: Params
    fuel_model: str = "akcelik"

    def __post_init__(self) -> None:
        if self.fuel_model not in FUEL_MODELS:
            raise ValueError(f"PlatoonModel.fuel_model: expected one of {FUEL_MODELS}, got "
                             f"{self.fuel_model!r}")
        if not isinstance(self.n_guided, (int, np.integer)) or self.n_guided < 0:
            raise ValueError(f"PlatoonModel.n_guided: must be an integer >= 0, got {self.n_guided!r}")

    # --- layout ---------------------------------------------------------------------------
    @property
    def n_vehicles(self) -> int:
        return 1 + self.n_guided + (1 if self.has_trailing else 0)

    @property
    def n_states(self) -> int:
        return 2 * self.n_vehicles

    @property
    def n_controls(self) -> int:
        return 2 if self.has_trailing else 1

    @property
    def guided_indices(self) -> range:
        """Vehicle indices of the guided vehicles (1..n)."""
        return range(1, 1 + self.n_guided)

    @property
    def controlled_indices(self) -> tuple[int, ...]:
        """Vehicle indices of the controlled CAVs, in control order."""
        return (0, self.n_vehicles - 1) if self.has_trailing else (0,)

    # --- dynamics (symbolic or numeric, same code) ----------------------------------------
    def accelerations(self, state, control):
        """All vehicles' accelerations [m/s^2] for state X and controls U (CasADi or numpy)."""
        m, prm = self.n_vehicles, self.params
        x, v = state[:m], state[m:]
        acc = [control[0]]
        for i in self.guided_indices:
            vf = ov_forward(x[i - 1] - x[i], prm)
            if i + 1 < m:
                vb = ov_backward(x[i] - x[i + 1], prm)
            else:
                vb = ov_backward_free(prm)
            acc.append(prm.sensitivity_per_s * (vf + vb - v[i]))
        if self.has_trailing:
            acc.append(control[1])
        return acc

    def fuel_rate(self, state, control, smooth_eps: float | None,
                  smooth_eps_accel: float | None = None):
        """Platoon fuel rate L of eq. 10 [mL/s] by :attr:`fuel_model` (smoothed when
        ``smooth_eps`` [kW] is given; ``smooth_eps_accel`` [m/s^2] for the acceleration switch:
        Akcelik's a > 0, HBEFA4's fuel cut-off)."""
        m = self.n_vehicles
        acc = self.accelerations(state, control)
        total = 0
        if self.fuel_model == "hbefa4":
            width = None if smooth_eps is None else (
                HBEFA4_DEFAULT_GATE_WIDTH_MPS2 if smooth_eps_accel is None else smooth_eps_accel)
            for i in range(m):
                total = total + hbefa4_fuel_rate(state[m + i], acc[i], HBEFA4_PC_PETROL_EURO4, width)
            return total
        for i in range(m):
            total = total + akcelik_fuel_rate(state[m + i], acc[i], self.params, smooth_eps,
                                              smooth_eps_accel)
        return total

    @cached_property
    def symbols(self) -> tuple[ca.SX, ca.SX]:
        return ca.SX.sym("X", self.n_states), ca.SX.sym("U", self.n_controls)

    @cached_property
    def ode(self) -> ca.Function:
        """``f(X, U) -> Xdot`` as an SX Function."""
        X, U = self.symbols
        m = self.n_vehicles
        xdot = ca.vertcat(X[m:], *self.accelerations(X, U))
        return ca.Function("platoon_ode", [X, U], [xdot], ["X", "U"], ["Xdot"])

    def fuel_function(self, smooth_eps: float | None,
                      smooth_eps_accel: float | None = None) -> ca.Function:
        """``L(X, U) -> fuel rate [mL/s]`` (:meth:`fuel_rate`) as an SX Function, cached per
        smoothing. Calling it on symbols inlines the expression in C++, which builds an OCP's
        graph several times faster than evaluating :meth:`fuel_rate` on symbols in Python."""
        key = (smooth_eps, smooth_eps_accel)
        cache = self.__dict__.setdefault("_fuel_functions", {})
        if key not in cache:
            X, U = self.symbols
            cache[key] = ca.Function("platoon_fuel", [X, U],
                                     [self.fuel_rate(X, U, smooth_eps, smooth_eps_accel)],
                                     ["X", "U"], ["fuel_rate"])
        return cache[key]

    @cached_property
    def accel_function(self) -> ca.Function:
        X, U = self.symbols
        return ca.Function("platoon_acc", [X, U], [ca.vertcat(*self.accelerations(X, U))])

    def integrator(self, substeps: int, smooth_eps: float | None) -> ca.Function:
        """One control interval: ``F(X, U, dt) -> (X_next, fuel_mL)``.

        :func:`rk4_step` with ``substeps`` equal sub-steps of length dt/substeps, the control
        held constant (zero-order hold). The fuel integral uses the rectangle rule at each
        sub-step's start. ``dt`` is symbolic so one NLP serves every horizon length.
        """
        if substeps < 1:
            raise ValueError(f"substeps: must be >= 1, got {substeps!r}")
        X, U = self.symbols
        dt = ca.SX.sym("dt")
        h = dt / substeps
        xk = X
        fuel = 0
        ode = self.ode
        fuel_rate = self.fuel_function(smooth_eps)
        for _ in range(substeps):
            fuel = fuel + h * fuel_rate(xk, U)
            xk = rk4_step(lambda s: ode(s, U), xk, h)
        return ca.Function("platoon_step", [X, U, dt], [xk, fuel], ["X", "U", "dt"],
                           ["X_next", "fuel"])

    def step(self, state: np.ndarray, control: np.ndarray, dt: float,
             substeps: int) -> np.ndarray:
        """Numeric twin of :meth:`integrator`'s state (no fuel): the state after ``dt`` [s]
        under the constant ``control``, by ``substeps`` RK4 sub-steps (no CasADi call)."""
        m = self.n_vehicles

        def f(s):
            return np.concatenate([s[m:], np.asarray(self.accelerations(s, control), float)])

        x = np.asarray(state, float)
        h = dt / substeps
        for _ in range(substeps):
            x = rk4_step(f, x, h)
        return x

    # --- numpy helpers --------------------------------------------------------------------
    def split(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions [m], speeds [m/s]) of a numeric state (last axis = state)."""
        m = self.n_vehicles
        state = np.asarray(state, float)
        return state[..., :m], state[..., m:]
