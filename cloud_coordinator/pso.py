"""Particle-swarm baseline (the paper's solver family) on the CAV control sequence.

:class:`PenaltyObjective` evaluates the OCP's objective for many control sequences at once
(numpy, vectorised over particles): an RK4 roll-out of the same prediction model (BLOV guided
vehicles, double-integrator CAVs, piecewise-constant accelerations), the same terminal cost
(eq. 9), smoothed Akcelik fuel, regularisation and exact-L1 (+ quadratic) penalties of the soft
families with the OCP's weights, plus a large penalty ``rho_hard`` on what the NLP treats as hard
(CAV speeds (17), the lead's terminal window (19)); CAV accelerations (18) are box bounds of the
swarm. The same evaluator scores an NLP plan's controls, so the two are compared on one scale.

:func:`particle_swarm` is a plain global-best PSO (inertia 0.729, c1 = c2 = 1.494, velocity
clamp) with a wall-clock budget.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from .dynamics import rk4_step
from .models import akcelik_fuel_rate, krauss_required_gap, ov_backward, ov_backward_free, ov_forward
from .ocp import PlatoonOCP

log = logging.getLogger(__name__)


class PenaltyObjective:
    """J(U) for control sequences U of shape (P, N, n_controls) [m/s^2]; returns (P,) values
    in the paper's objective units (before ``cost_scale``)."""

    def __init__(self, ocp: PlatoonOCP, x_init: np.ndarray, horizon_s: float, v_star_mps: float,
                 substeps: int = 4, rho_hard: float = 1e8,
                 ahead: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        if substeps < 1:
            raise ValueError(f"substeps: must be >= 1, got {substeps!r}")
        self.ocp, self.model, self.params = ocp, ocp.model, ocp.params
        self.x_init = np.asarray(x_init, float).reshape(-1)
        self.horizon_s, self.v_star = float(horizon_s), float(v_star_mps)
        self.N = ocp.options.n_intervals
        self.dt = self.horizon_s / self.N
        self.substeps, self.rho_hard = substeps, rho_hard
        self.ahead_rear, self.ahead_speed = ocp.ahead_values(ahead)
        self.evaluations = 0

    # --- model, vectorised over the first axis -------------------------------------------------
    def _acc(self, x: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        mdl, prm = self.model, self.params
        m = mdl.n_vehicles
        acc = np.empty_like(v)
        acc[:, 0] = u[:, 0]
        for i in mdl.guided_indices:
            vf = ov_forward(x[:, i - 1] - x[:, i], prm)
            vb = ov_backward(x[:, i] - x[:, i + 1], prm) if i + 1 < m else ov_backward_free(prm)
            acc[:, i] = prm.sensitivity_per_s * (vf + vb - v[:, i])
        if mdl.has_trailing:
            acc[:, m - 1] = u[:, 1]
        return acc

    def _fuel_rate(self, v: np.ndarray, acc: np.ndarray) -> np.ndarray:
        o = self.ocp.options
        return np.sum(akcelik_fuel_rate(v, acc, self.params, o.fuel_smooth_eps,
                                        o.fuel_smooth_eps_accel), axis=1)

    def rollout(self, U: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions (P, N+1, m), speeds (P, N+1, m), fuel (P,) [mL]) of control sequences."""
        U = np.asarray(U, float)
        P = U.shape[0]
        m = self.model.n_vehicles
        x = np.repeat(self.x_init[None, :m], P, axis=0)
        v = np.repeat(self.x_init[None, m:], P, axis=0)
        xs, vs = [x], [v]
        fuel = np.zeros(P)
        h = self.dt / self.substeps
        for k in range(self.N):
            u = U[:, k, :]

            def f(y):                  # y = (positions, speeds, fuel): fuel as an RK4 quadrature
                _, v, _ = y
                acc = self._acc(y[0], v, u)
                return v, acc, self._fuel_rate(v, acc)

            for _ in range(self.substeps):
                x, v, fuel = rk4_step(f, (x, v, fuel), h)
            xs.append(x)
            vs.append(v)
        return np.stack(xs, axis=1), np.stack(vs, axis=1), fuel

    def violations(self, xs: np.ndarray, vs: np.ndarray) -> dict[str, np.ndarray]:
        """Soft-family violations (P, N, k) at nodes 1..N, as :meth:`PlatoonOCP.violations`."""
        mdl, prm, opt = self.model, self.params, self.ocp.options
        m, n, L = mdl.n_vehicles, mdl.n_guided, prm.vehicle_length_m
        x, v = xs[:, 1:], vs[:, 1:]
        out: dict[str, np.ndarray] = {}
        if n:
            out["guided_gap"] = np.maximum(prm.d_safe_m - (x[..., :n] - x[..., 1:n + 1] - L), 0.0)
            P, K = x.shape[0], x.shape[1]
            acc = self._acc(x.reshape(P * K, m), v.reshape(P * K, m),
                            np.zeros((P * K, mdl.n_controls))).reshape(P, K, m)[..., 1:1 + n]
            out["guided_accel"] = np.maximum(np.maximum(prm.a_min_mps2 - acc, acc - prm.a_max_mps2), 0.0)
            vg = v[..., 1:1 + n]
            out["guided_speed"] = np.maximum(np.maximum(prm.v_min_mps - vg, vg - prm.v_max_mps), 0.0)
        if mdl.has_trailing:
            gt = x[..., m - 2] - x[..., m - 1]
            out["trailing_gap_min"] = np.maximum(prm.d_safe_m + L - gt, 0.0)[..., None]
            out["trailing_gap_max"] = np.maximum(gt - prm.h_c_m, 0.0)[..., None]
            req = krauss_required_gap(v[..., m - 1], v[..., m - 2], prm) + opt.safe_gap_margin_m
            out["trailing_safe_gap"] = np.maximum(req + L - gt, 0.0)[..., None]
        ga = self.ahead_rear[None, 1:] - x[..., 0]
        req = krauss_required_gap(v[..., 0], self.ahead_speed[None, 1:], prm) + opt.safe_gap_margin_m
        out["lead_ahead_gap"] = np.maximum(np.maximum(prm.d_safe_m - ga, req - ga), 0.0)[..., None]
        return out

    def terms(self, U: np.ndarray) -> dict[str, np.ndarray]:
        """Objective terms (P,) each: terminal_*, fuel_ml, penalty, regularisation, hard."""
        U = np.asarray(U, float)
        self.evaluations += U.shape[0]
        mdl, prm, opt = self.model, self.params, self.ocp.options
        m = mdl.n_vehicles
        xs, vs, fuel = self.rollout(U)
        xN, vN = xs[:, -1], vs[:, -1]
        terms = {
            "terminal_position": prm.w_position * xN[:, 0] ** 2,
            "terminal_speed": prm.w_speed * np.sum((vN - self.v_star) ** 2, axis=1),
            "terminal_gap": (prm.w_gap * (xN[:, 0] - xN[:, m - 1]) ** 2 if mdl.has_trailing
                             else np.zeros(U.shape[0])),
            "fuel_ml": fuel,
        }
        pen = np.zeros(U.shape[0])
        for fam, viol in self.violations(xs, vs).items():
            pen = pen + opt.rho(fam) * viol.sum(axis=(1, 2)) + opt.rho_quadratic * (viol ** 2).sum(axis=(1, 2))
        terms["penalty"] = pen
        terms["regularisation"] = (opt.accel_reg * self.dt * np.sum(U ** 2, axis=(1, 2))
                                   + opt.jerk_reg * np.sum(np.diff(U, axis=1) ** 2, axis=(1, 2)))
        v_cav = vs[:, 1:, list(mdl.controlled_indices)]
        hard = (np.maximum(prm.v_min_mps - v_cav, 0.0).sum(axis=(1, 2))
                + np.maximum(v_cav - prm.v_max_mps, 0.0).sum(axis=(1, 2))
                + np.maximum(xN[:, 0], 0.0) + np.maximum(-prm.x0_max_m - xN[:, 0], 0.0))
        terms["hard"] = self.rho_hard * hard
        return terms

    def __call__(self, U: np.ndarray) -> np.ndarray:
        return sum(self.terms(U).values())


@dataclass(frozen=True)
class SwarmResult:
    """Best control sequence (N, n_controls) [m/s^2], its objective, and the effort spent."""

    controls: np.ndarray
    objective: float
    iterations: int
    evaluations: int
    wall_time_s: float


def particle_swarm(objective: PenaltyObjective, lower: float, upper: float, budget_s: float,
                   particles: int = 200, seed: int = 0, init: np.ndarray | None = None,
                   init_spread: float = 1.0, max_iterations: int | None = None) -> SwarmResult:
    """Global-best PSO over the control sequence within a wall-clock budget ``budget_s`` [s].

    ``init`` (N, n_controls), if given, seeds particle 0 and is the centre of the others
    (Gaussian spread ``init_spread`` [m/s^2]); otherwise uniform in the box.
    """
    if budget_s <= 0 or particles < 2:
        raise ValueError("particle_swarm: budget_s must be > 0 and particles >= 2")
    rng = np.random.default_rng(seed)
    N, nu = objective.N, objective.model.n_controls
    shape = (particles, N, nu)
    if init is None:
        pos = rng.uniform(lower, upper, shape)
    else:
        pos = np.clip(init[None] + init_spread * rng.standard_normal(shape), lower, upper)
        pos[0] = np.clip(init, lower, upper)
    vmax = 0.2 * (upper - lower)
    vel = rng.uniform(-vmax, vmax, shape) * 0.1
    t0 = time.perf_counter()
    val = objective(pos)
    pbest, pbest_val = pos.copy(), val.copy()
    g = int(np.argmin(val))
    gbest, gbest_val = pos[g].copy(), float(val[g])
    it = 0
    while time.perf_counter() - t0 < budget_s and (max_iterations is None or it < max_iterations):
        r1, r2 = rng.random(shape), rng.random(shape)
        vel = 0.729 * vel + 1.494 * r1 * (pbest - pos) + 1.494 * r2 * (gbest[None] - pos)
        vel = np.clip(vel, -vmax, vmax)
        pos = np.clip(pos + vel, lower, upper)
        val = objective(pos)
        better = val < pbest_val
        pbest[better], pbest_val[better] = pos[better], val[better]
        g = int(np.argmin(pbest_val))
        if pbest_val[g] < gbest_val:
            gbest, gbest_val = pbest[g].copy(), float(pbest_val[g])
        it += 1
    wall = time.perf_counter() - t0
    log.debug("PSO: %d iterations, best %.6g, %.2f s", it, gbest_val, wall)
    return SwarmResult(gbest, gbest_val, it, objective.evaluations, wall)
