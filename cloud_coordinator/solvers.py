"""NLP solver back-ends for :class:`~cloud_coordinator.ocp.PlatoonOCP`: the *solver* objects.

A back-end takes an OCP (built once), an initial state, a horizon and v*, and an optional warm
start (primal and dual vectors), and returns a :class:`SolveResult`. It never raises for a
numerical failure: the status says so. :class:`FatropBackend` implements the same ``solve``
signature on a stage-wise layout (:mod:`.shooting`); the particle-swarm baseline is in
:mod:`.pso`. :func:`make_backend` picks OCP class and back-end from the options.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from .interrupts import raise_if_interrupted
from .ocp import PlatoonOCP
from .shooting import ShootingOCP, StagewiseCollocationOCP

log = logging.getLogger(__name__)

SUCCESS_STATUSES = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})
BACKENDS = ("ipopt", "fatrop")


@dataclass(frozen=True)
class SolverOptions:
    """IPOPT settings of :class:`IpoptBackend`."""

    tol: float = 1e-4
    """IPOPT tol (on the scaled NLP: the objective is J / cost_scale)."""
    constr_viol_tol: float = 1e-4
    """Absolute constraint violation tolerance [m, m/s, m/s^2]."""
    acceptable_tol: float = 1e-3
    max_iter: int = 300
    max_wall_time_s: float = 2.0
    """IPOPT's own wall-clock limit [s] (the coordinator also checks its time budget)."""
    backend: str = "ipopt"
    """"ipopt" (:class:`IpoptBackend`) or "fatrop" (:class:`FatropBackend`, on a stage-wise
    layout of the OCP: multiple shooting or stage-wise collocation, by ``OcpOptions``)."""
    linear_solver: str = "mumps"
    mu_strategy: str = "adaptive"
    """IPOPT mu_strategy of the warm-started solves (and of cold ones if cold_mu_strategy is None)."""
    cold_mu_strategy: str | None = "monotone"
    """mu_strategy of the cold solves. Measured (n = 4 and 10, 25 s): "monotone" needs about half
    the iterations of "adaptive" from the roll-out guess, while "adaptive" re-solves a warm
    start in 2-4 iterations where "monotone" needs 8-50."""
    warm_mu_init: float = 1e-4
    """IPOPT mu_init of the warm-started solves. IPOPT reads mu_init only with mu_strategy
    "monotone"; with the default "adaptive" its oracle picks the first barrier parameter and this
    has no effect (measured: the same iterations on 755 recorded warm re-solves with 1e-3, 1e-4
    and 1e-6)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """More IPOPT options, passed through unchanged."""

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"SolverOptions.backend: expected one of {BACKENDS}, got {self.backend!r}")


@dataclass(frozen=True)
class SolveResult:
    """Raw outcome of one NLP solve.

    Attributes:
        w, lam_x, lam_g: primal solution and multipliers (for a warm start).
        objective: NLP objective (J / cost_scale).
        status: solver return status (IPOPT's ``return_status``, or an exception name).
        success: status is one of :data:`SUCCESS_STATUSES`.
        iterations: iteration count.
        wall_time_s: wall-clock time of the solver call [s] (measured around it).
        solver_wall_time_s: the solver's own ``t_wall_total`` [s] (NaN if unknown).
    """

    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    objective: float
    status: str
    success: bool
    iterations: int
    wall_time_s: float
    solver_wall_time_s: float
    warm_started: bool


class IpoptBackend:
    """IPOPT (MUMPS, exact Hessian) on the SX-built NLP of an OCP; two nlpsol instances.

    The cold instance starts from the given primal guess; the warm one (created on first use,
    from the cold one's derivative functions) additionally takes multipliers
    (``warm_start_init_point``) and a small initial barrier. ``warm_build_time_s`` is the time
    the warm instance took to build (0 until then).
    """

    def __init__(self, ocp: PlatoonOCP, options: SolverOptions | None = None) -> None:
        self.ocp = ocp
        self.options = options or SolverOptions()
        t0 = time.perf_counter()
        self._cold = self._make(warm=False)
        self._warm: ca.Function | None = None
        self.build_time_s = time.perf_counter() - t0
        self.warm_build_time_s = 0.0
        log.debug("built IPOPT solver for n=%d trailing=%s in %.2f s", ocp.model.n_guided,
                  ocp.model.has_trailing, self.build_time_s)

    def _make(self, warm: bool) -> ca.Function:
        o = self.options
        ipopt = {
            "print_level": 0, "sb": "yes", "tol": o.tol, "acceptable_tol": o.acceptable_tol,
            "acceptable_iter": 5, "max_iter": o.max_iter, "constr_viol_tol": o.constr_viol_tol,
            "acceptable_constr_viol_tol": 10 * o.constr_viol_tol,
            # MUMPS: its automatic scaling and the default pivot tolerance cost more than they
            # help on these KKT systems (measured: 3-5x faster per iteration without them);
            # AMD ordering (0) was the fastest of MUMPS' orderings here
            "mumps_scaling": 0, "mumps_pivtol": 1e-8, "mumps_pivot_order": 0, "max_wall_time": o.max_wall_time_s,
            "linear_solver": o.linear_solver,
            "mu_strategy": o.mu_strategy if warm or o.cold_mu_strategy is None
            else o.cold_mu_strategy,
            "fixed_variable_treatment": "make_parameter",
        }
        if warm:
            ipopt.update({"warm_start_init_point": "yes", "mu_init": o.warm_mu_init,
                          "warm_start_bound_push": 1e-6, "warm_start_slack_bound_push": 1e-6,
                          "warm_start_mult_bound_push": 1e-6})
        ipopt.update(o.extra)
        opts: dict[str, Any] = {"ipopt": ipopt, "print_time": False, "error_on_fail": False}
        if warm and getattr(self, "_cold", None) is not None:
            # the same NLP: hand over the cold instance's derivative functions instead of
            # generating them again (measured at n = 10: 1.23 s -> 0.48 s for this build)
            for option, name in (("grad_f", "nlp_grad_f"), ("jac_g", "nlp_jac_g"),
                                 ("hess_lag", "nlp_hess_l")):
                opts[option] = self._cold.get_function(name)
        return ca.nlpsol("platoon_ipopt_warm" if warm else "platoon_ipopt", "ipopt", self.ocp.nlp,
                         opts)

    def solve(self, x_init: np.ndarray, horizon_s: float, v_star_mps: float,
              w0: np.ndarray, lam_x0: np.ndarray | None = None,
              lam_g0: np.ndarray | None = None, *,
              ahead: tuple[np.ndarray, np.ndarray] | None = None) -> SolveResult:
        """Solve from ``w0`` (and multipliers, if both given: warm). ``ahead``: the vehicle
        ahead of the lead at the nodes, see :meth:`PlatoonOCP.parameters`."""
        ocp = self.ocp
        lbx, ubx = ocp.bounds(x_init)
        p = ocp.parameters(horizon_s, v_star_mps, ahead)
        w0 = np.clip(np.asarray(w0, float), lbx, ubx)
        warm = lam_x0 is not None and lam_g0 is not None
        args = dict(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=ocp.lbg, ubg=ocp.ubg)
        if warm:
            if self._warm is None:
                t0 = time.perf_counter()
                self._warm = self._make(warm=True)
                self.warm_build_time_s = time.perf_counter() - t0
            solver = self._warm
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        else:
            solver = self._cold
        return _run_nlpsol("IPOPT", solver, args, lambda st: str(st.get("return_status", "unknown")),
                           ocp.layout.n_g, warm)


@contextlib.contextmanager
def _signals_passed_through():
    """Deliver a SIGINT or SIGTERM that arrives during a solve once the solve has returned.

    CasADi checks for signals inside the solver and turns the KeyboardInterrupt raised by Python's
    handler into a failed solve (IPOPT: ``NonIpopt_Exception_Thrown``): a Ctrl-C would then only
    make one plan fall back and the run go on. The signals are noted here and raised again after
    the call. Only in the main thread, where Python runs signal handlers.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    noted: list[int] = []
    previous: dict[int, Any] = {}

    def note(signum, frame):
        noted.append(signum)
        raise KeyboardInterrupt      # what CasADi expects from a signal: it stops the solver

    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(sig) not in (signal.SIG_IGN, None):   # ignored stays ignored
                previous[sig] = signal.signal(sig, note)
        try:
            yield
        except KeyboardInterrupt:
            if not noted:
                raise
            # ours, escaped outside CasADi's call: delivered below as the signal it was
        except Exception:
            if not noted:
                raise
            # ours, turned by the extension into an error of its own: delivered below
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if noted:
        signal.raise_signal(noted[0])


def _run_nlpsol(name: str, solver: Any, args: dict[str, Any], status_of, n_g: int,
                warm: bool) -> SolveResult:
    """Call a CasADi nlpsol; a crash becomes an ``exception:<Type>`` status, never an exception.

    A SIGINT or SIGTERM during the call is raised again after it (not a failed solve)."""
    w0 = args["x0"]
    t0 = time.perf_counter()
    try:
        with _signals_passed_through():
            sol = solver(**args)
        stats = solver.stats()
        status = status_of(stats)
        iters = int(stats.get("iter_count", -1))
        t_solver = float(stats.get("t_wall_total", np.nan))
        w = np.asarray(sol["x"]).reshape(-1)
        lam_x = np.asarray(sol["lam_x"]).reshape(-1)
        lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        f = float(sol["f"])
    except Exception as exc:  # noqa: BLE001 - a solver crash becomes a status
        raise_if_interrupted(exc)
        log.warning("%s raised %s: %s", name, type(exc).__name__, exc)
        status, iters, t_solver = f"exception:{type(exc).__name__}", -1, np.nan
        w, lam_x, lam_g, f = w0, np.zeros_like(w0), np.zeros(n_g), np.nan
    wall = time.perf_counter() - t0
    ok = status in SUCCESS_STATUSES and bool(np.all(np.isfinite(w)))
    return SolveResult(w, lam_x, lam_g, f, status, ok, iters, wall, t_solver, warm)


class FatropBackend:
    """fatrop (structure-exploiting interior point, Riccati recursion) on a stage-wise OCP:
    :class:`~cloud_coordinator.shooting.ShootingOCP` or
    :class:`~cloud_coordinator.shooting.StagewiseCollocationOCP` (they give the per-stage sizes).

    Same ``solve`` signature as :class:`IpoptBackend`; multipliers are not passed on (fatrop
    starts from the primal guess only), so ``warm_started`` reports a primal warm start.
    Measured on this problem it is not faster than IPOPT (see scripts/benchmark.py), because the
    exact Hessian of the RK4 interval maps dominates (multiple shooting) or the stages are
    large (stage-wise collocation).
    """

    def __init__(self, ocp, options: SolverOptions | None = None) -> None:
        self.ocp = ocp
        self.options = options or SolverOptions()
        t0 = time.perf_counter()
        o = self.options
        opts: dict[str, Any] = dict(ocp.fatrop_structure())
        opts.update(structure_detection="manual", equality=ocp.equality, print_time=False,
                    error_on_fail=False,
                    fatrop={"print_level": 0, "tol": o.tol, "max_iter": o.max_iter,
                            **o.extra})
        self._solver = ca.nlpsol("platoon_fatrop", "fatrop", ocp.nlp, opts)
        self.build_time_s = time.perf_counter() - t0

    def solve(self, x_init: np.ndarray, horizon_s: float, v_star_mps: float,
              w0: np.ndarray, lam_x0: np.ndarray | None = None,
              lam_g0: np.ndarray | None = None, *,
              ahead: tuple[np.ndarray, np.ndarray] | None = None) -> SolveResult:
        ocp = self.ocp
        lbx, ubx = ocp.bounds(x_init)
        p = ocp.parameters(horizon_s, v_star_mps, ahead)
        w0 = np.clip(np.asarray(w0, float), lbx, ubx)
        args = dict(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=ocp.lbg, ubg=ocp.ubg)
        return _run_nlpsol("fatrop", self._solver, args,
                           lambda st: ("Solve_Succeeded" if st.get("success", False)
                                       else f"fatrop:{st.get('return_status')}"),
                           ocp.layout.n_g, lam_x0 is not None)


def make_backend(model, ocp_options, solver_options: SolverOptions):
    """OCP and back-end for a model: the transcription from ``ocp_options.transcription``; fatrop
    needs a stage-wise layout, so collocation is then laid out by
    :class:`~cloud_coordinator.shooting.StagewiseCollocationOCP`."""
    if ocp_options.transcription == "multiple_shooting":
        ocp = ShootingOCP(model, ocp_options)
    elif solver_options.backend == "fatrop":
        ocp = StagewiseCollocationOCP(model, ocp_options)
    else:
        ocp = PlatoonOCP(model, ocp_options)
    if solver_options.backend == "fatrop":
        return FatropBackend(ocp, solver_options)
    return IpoptBackend(ocp, solver_options)
