"""The Coordinator: from a platoon snapshot and the signal timing to a plan for the CAVs.

``Coordinator(params, method, options).plan(snapshot, signal, t_now_s, warm_start=None, *,
ahead=None) -> Plan``: v* and t_f, the OCP solved by IPOPT (cold or warm), or a *fallback* plan
for a numerical or timing problem (``plan`` never raises for those). The steps, the two methods
and the fallback laws: cloud_coordinator/README.md ("Coordinator.plan").
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from bisect import bisect_right
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Mapping

import numpy as np

from .ahead import AheadTrajectory
from .dynamics import FUEL_MODELS, PlatoonModel
from .models import terminal_velocity
from .feedback import follow_accel, trailing_reference_headway
from .interrupts import raise_if_interrupted
from .ocp import OcpOptions, OcpTrajectory, PlatoonOCP
from .params import Params
from .platoon import PlatoonSnapshot
from .solvers import IpoptBackend, SolveResult, SolverOptions, make_backend
from .timing import SignalWindow, terminal_time

log = logging.getLogger(__name__)


def interp_scalar(x: float, xp: list[float], fp: list[float]) -> float:
    """``float(np.interp(x, xp, fp))`` for one finite ``x`` and increasing ``xp`` (Python lists),
    bit for bit: the same search and the same arithmetic as numpy's ``interp`` (slope of the
    interval times the distance from its left node, plus its left value), without numpy's call
    overhead."""
    if x < xp[0]:
        return fp[0]
    last = len(xp) - 1
    if x >= xp[last]:
        return fp[last]
    j = bisect_right(xp, x) - 1
    xj = xp[j]
    if xj == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xj)
    out = slope * (x - xj) + fp[j]
    if out != out:                  # numpy's NaN rule: from the right node, then the flat value
        out = slope * (x - xp[j + 1]) + fp[j + 1]
        if out != out and fp[j] == fp[j + 1]:
            out = fp[j]
    return out

METHODS = ("1+n+1", "1+n")


class CoordinatorError(ValueError):
    """Bad coordinator configuration (names the field)."""


@dataclass(frozen=True)
class CoordinatorOptions:
    """Options of :class:`Coordinator`."""

    ocp: OcpOptions = field(default_factory=OcpOptions)
    solver: SolverOptions = field(default_factory=SolverOptions)
    time_budget_s: float = 2.0
    """A solve that takes longer [s] is replaced by the fallback plan."""
    min_horizon_s: float = 2.0
    """Shorter horizons t_f - t_now [s] are not optimised (fallback)."""
    max_horizon_s: float = 150.0
    """Longer horizons [s] are not optimised (fallback)."""
    hard_tol: float = 1e-3
    """Largest accepted violation of a hard constraint (m/s^2, m/s, m)."""
    fallback_horizon_s: float = 20.0
    """Horizon [s] of a fallback plan when t_f is unknown."""
    one_plus_n_uses_plant_p: bool = False
    """"1+n" predicts its guided vehicles with p = 1 (no backward-looking effect, the paper's
    benchmark); True predicts them with the plant's p, so that an ablation can show the effect of
    the trailing CAV apart from the effect of the prediction model."""
    short_platoon_intervals: int | None = None
    """Number N of control intervals for platoons of at most ``short_platoon_max_guided`` guided
    vehicles (None: ``ocp.n_intervals`` for every platoon). N is then a function of the structure,
    so each structure still has one solver. Measured (docs/performance.md): with N = 25 the short
    platoons of one hour of flows solve 20-40 % faster with the same traffic outcome, while ten
    guided vehicles at N = 25 burned 6.7 % more fuel over the paper's phase sweep."""
    short_platoon_max_guided: int = 1
    """Largest number of guided vehicles that ``short_platoon_intervals`` applies to."""
    rescue_intervals: int | None = 25
    """After a solve that the solver ends without success (e.g. IPOPT's
    Maximum_Iterations_Exceeded), the platoon is solved once more, cold, with this number N of
    control intervals before the fallback plan is taken (None: no second solve). Where the
    structure's N already is this, the rescue is the same grid solved cold with ``rescue_max_iter``;
    it is skipped when that would repeat the first solve (a cold first solve and no larger limit),
    and after a solve that used up ``time_budget_s`` (the two solves together must fit the budget,
    else the plan is the fallback with reason "time_budget"). The rescue's solver is cached per
    structure beside the main one. Measured (docs/methods.md, "Rescue solves"): the 12-vehicle platoons of the paper's
    phase sweep that ran out of iterations at N = 50 converge at N = 25 in 240-270 iterations."""
    rescue_max_iter: int | None = 1000
    """IPOPT's iteration limit of the rescue solve (None: the main solver's ``max_iter``). Measured:
    the first plan of the sweep's 12-vehicle platoon at phase 10 s (seed 2) needs 529 iterations at
    N = 25 (320 at N = 50), more than the main limit of 300."""
    fuel_model: str = "akcelik"
    """Fuel rate of the plans' cost (:attr:`dynamics.PlatoonModel.fuel_model`): "akcelik", eq.
    11-12 as in the paper, or "hbefa4", SUMO's own HBEFA4 rate of its default car fitted
    (:class:`models.Hbefa4FuelFit`), which cuts the fuel while coasting."""
    max_cached_solvers: int | None = None
    """Most platoon structures whose built solvers are kept (the least recently used is dropped
    first and rebuilt when needed again); None keeps all. Each costs memory (a cold and a warm
    IPOPT instance: measured 15-80 MB for n = 0-5), and the receding modes meet many structures."""

    def __post_init__(self) -> None:
        for name in ("time_budget_s", "min_horizon_s", "max_horizon_s", "hard_tol",
                     "fallback_horizon_s"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise CoordinatorError(f"CoordinatorOptions.{name}: must be finite and > 0, got {v!r}")
        if self.min_horizon_s >= self.max_horizon_s:
            raise CoordinatorError("CoordinatorOptions.min_horizon_s: must be < max_horizon_s")
        for name, low, nullable in (("short_platoon_intervals", 2, True), ("rescue_intervals", 2, True),
                                    ("rescue_max_iter", 0, True), ("short_platoon_max_guided", 0, False),
                                    ("max_cached_solvers", 1, True)):
            v = getattr(self, name)
            if v is None and nullable:
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise CoordinatorError(f"CoordinatorOptions.{name}: must be an integer >= {low}"
                                       f"{' or None' if nullable else ''}, got {v!r}")
        if self.fuel_model not in FUEL_MODELS:
            raise CoordinatorError(f"CoordinatorOptions.fuel_model: expected one of {FUEL_MODELS}, "
                                   f"got {self.fuel_model!r}")


@dataclass(frozen=True)
class Diagnostics:
    """Per-solve diagnostics.

    Attributes:
        status: solver return status, or the fallback's cause if no solve ran.
        success: the solver reported success (independent of the checks done afterwards).
        iterations: solver iterations (-1 if no solve ran).
        wall_time_s: wall time of the solver call [s].
        solver_wall_time_s: the solver's own t_wall_total [s].
        total_time_s: wall time of the whole ``plan`` call [s] (guess, solve, checks).
        build_time_s: time spent building a new OCP/solver in this call [s] (0 if cached;
            includes the first warm-start instance of a back-end).
        warm_started: multipliers were passed to the solver.
        objective_terms: terminal_position, terminal_speed, terminal_gap (eq. 9 terms),
            fuel_ml (smoothed running cost), penalty (L1 slack penalties), regularisation.
        violations: largest violation per soft family over the nodes 1..N (from the states).
        hard_violations: largest violation per hard family, and the one-interval RK4
            roll-out mismatch of the collocation nodes [m or m/s].
        fuel_smoothing_error_ml: |smoothed - exact| fuel of the planned trajectory [mL]
            (rectangle rule on the nodes).
        fallback_reason: why the fallback plan was returned (None for an optimised plan).
        rescued_from: for a plan of a rescue solve (:attr:`CoordinatorOptions.rescue_intervals`),
            the first solve's status and iterations; ``iterations``, ``wall_time_s`` and
            ``solver_wall_time_s`` then add up both solves. None otherwise.
    """

    status: str
    success: bool
    iterations: int
    wall_time_s: float
    solver_wall_time_s: float
    total_time_s: float
    build_time_s: float
    warm_started: bool
    objective_terms: Mapping[str, float]
    violations: Mapping[str, float]
    hard_violations: Mapping[str, float]
    fuel_smoothing_error_ml: float
    fallback_reason: str | None = None
    rescued_from: str | None = None


@dataclass(frozen=True)
class WarmStart:
    """What a later solve of the same platoon needs to start warm (opaque to callers)."""

    key: tuple
    vehicle_ids: tuple[str, ...]
    t_grid: np.ndarray
    trajectory: OcpTrajectory
    lam_x: np.ndarray
    lam_g: np.ndarray


@dataclass(frozen=True)
class Plan:
    """A plan on the node grid ``t_grid`` (absolute s, N+1 nodes).

    Accelerations are per interval (length N, held constant between nodes); speeds [m/s] and
    positions [m, x = -(distance to the stop line)] are per node (N+1). ``trailing_*`` is None
    when no trailing CAV is controlled. ``guided_positions`` / ``guided_speeds`` are (N+1, n)
    predictions of the guided vehicles ``guided_ids``. ``v_star`` is the terminal speed the plan
    used (eq. 13's v*, unless :meth:`Coordinator.plan` was given another).
    """

    method: str
    lead_id: str
    trailing_id: str | None
    guided_ids: tuple[str, ...]
    t_grid: np.ndarray
    lead_accel: np.ndarray
    lead_speed: np.ndarray
    lead_position: np.ndarray
    trailing_accel: np.ndarray | None
    trailing_speed: np.ndarray | None
    trailing_position: np.ndarray | None
    guided_positions: np.ndarray
    guided_speeds: np.ndarray
    v_star: float
    t_f: float
    diagnostics: Diagnostics
    fallback: bool
    warm_start: WarmStart | None = None
    ahead_id: str | None = None
    """Id of the vehicle ahead of the lead that the plan accounted for (None: none given)."""

    @property
    def controlled_ids(self) -> tuple[str, ...]:
        return (self.lead_id,) if self.trailing_id is None else (self.lead_id, self.trailing_id)

    @property
    def control_variation_mps2(self) -> float:
        """Mean |u_k - u_(k-1)| [m/s^2] of the controlled CAVs' planned accelerations: near 0 for
        a smooth plan, several m/s^2 for one that chatters between its bounds (a symptom of soft
        rows that cannot all be met, e.g. eq. 16 against the safe gap)."""
        steps = [np.abs(np.diff(np.asarray(u, float))) for u in (self.lead_accel, self.trailing_accel)
                 if u is not None and len(u) > 1]
        return float(np.mean(np.concatenate(steps))) if steps else 0.0

    def commanded_speed(self, vehicle_id: str, t_abs_s: float) -> float:
        """Planned speed [m/s] of a controlled CAV at absolute time ``t_abs_s``.

        Linear between nodes (exact for the piecewise-constant acceleration); before the grid
        the first node's speed, after ``t_f`` the terminal speed. Raises KeyError for a vehicle
        this plan does not control.
        """
        if vehicle_id == self.lead_id:
            v = self._speed_lists[1]
        elif self.trailing_id is not None and vehicle_id == self.trailing_id:
            v = self._speed_lists[2]
        else:
            raise KeyError(f"vehicle {vehicle_id!r} is not controlled by this plan "
                           f"(controlled: {self.controlled_ids})")
        return interp_scalar(float(t_abs_s), self._speed_lists[0], v)

    @cached_property
    def _speed_lists(self) -> tuple[list[float], list[float], list[float] | None]:
        """(node times, lead speeds, trailing speeds) as Python lists, for :meth:`commanded_speed`,
        which runs once per controlled CAV and step: a scalar ``np.interp`` costs several times the
        arithmetic."""
        trailing = None if self.trailing_speed is None else np.asarray(self.trailing_speed, float).tolist()
        return (np.asarray(self.t_grid, float).tolist(), np.asarray(self.lead_speed, float).tolist(),
                trailing)

    def commanded_accel(self, vehicle_id: str, t_abs_s: float) -> float:
        """Planned acceleration [m/s^2] of a controlled CAV at ``t_abs_s`` (0 outside the grid)."""
        if vehicle_id == self.lead_id:
            a = self.lead_accel
        elif self.trailing_id is not None and vehicle_id == self.trailing_id:
            a = self.trailing_accel
        else:
            raise KeyError(f"vehicle {vehicle_id!r} is not controlled by this plan")
        if t_abs_s < self.t_grid[0] or t_abs_s >= self.t_grid[-1]:
            return 0.0
        k = int(np.searchsorted(self.t_grid, t_abs_s, side="right") - 1)
        return float(a[min(k, len(a) - 1)])


class Coordinator:
    """Plans "1+n+1" (or the "1+n" benchmark) platoons; caches one OCP and solver per structure."""

    def __init__(self, params: Params | None = None, method: str = "1+n+1",
                 options: CoordinatorOptions | None = None) -> None:
        if method not in METHODS:
            raise CoordinatorError(f"method: expected one of {METHODS}, got {method!r}")
        self.params = params or Params()
        self.method = method
        self.options = options or CoordinatorOptions()
        self.v_star, self.d_star = terminal_velocity(self.params)
        self._cache: OrderedDict[tuple, IpoptBackend] = OrderedDict()   # least recently used first
        self._rescue_cache: OrderedDict[tuple, IpoptBackend] = OrderedDict()
        """The rescue solvers (``rescue_intervals``), same keys and limit as the main cache."""
        self.solvers_dropped = 0
        """Solvers dropped from the cache (``max_cached_solvers``) so far."""

    # --- structure ----------------------------------------------------------------------------
    @property
    def prediction_params(self) -> Params:
        """The parameters of the guided vehicles' prediction: p = 1 for "1+n" (unless
        ``one_plus_n_uses_plant_p``), the plant's otherwise."""
        if self.method == "1+n" and not self.options.one_plus_n_uses_plant_p:
            return self.params.replace(p=1.0)
        return self.params

    def model_for(self, snapshot: PlatoonSnapshot) -> PlatoonModel:
        """The prediction model this coordinator uses for a snapshot."""
        fuel = self.options.fuel_model
        if self.method == "1+n":
            return PlatoonModel(snapshot.n, False, self.prediction_params, fuel)
        return PlatoonModel(snapshot.n, snapshot.trailing is not None, self.params, fuel)

    def _key(self, model: PlatoonModel) -> tuple:
        return (self.method, model.n_guided, model.has_trailing)

    def solver_for(self, model: PlatoonModel, *, rescue: bool = False) -> tuple[IpoptBackend, float]:
        """The cached solver of a structure (building it on first use) and the build time [s];
        ``rescue``: the structure's rescue solver (N = ``rescue_intervals``)."""
        key = self._key(model)
        cache = self._rescue_cache if rescue else self._cache
        if key in cache:
            cache.move_to_end(key)
            return cache[key], 0.0
        t0 = time.perf_counter()
        solver_opts = self.options.solver
        budget = min(solver_opts.max_wall_time_s, self.options.time_budget_s)
        if budget != solver_opts.max_wall_time_s:
            solver_opts = replace(solver_opts, max_wall_time_s=budget)
        ocp_opts = self.ocp_options_for(model)
        if rescue:
            ocp_opts = replace(ocp_opts, n_intervals=int(self.options.rescue_intervals))
            if self.options.rescue_max_iter is not None:
                solver_opts = replace(solver_opts, max_iter=int(self.options.rescue_max_iter))
        backend = make_backend(model, ocp_opts, solver_opts)
        cache[key] = backend
        limit = self.options.max_cached_solvers
        while limit is not None and len(cache) > limit:
            dropped, _ = cache.popitem(last=False)
            self.solvers_dropped += 1
            log.debug("dropped the %ssolver of structure %s (max_cached_solvers=%d)",
                      "rescue " if rescue else "", dropped, limit)
        return backend, time.perf_counter() - t0

    def ocp_options_for(self, model: PlatoonModel) -> OcpOptions:
        """The OCP options of a structure: ``options.ocp``, with ``short_platoon_intervals`` as N for
        a platoon of at most ``short_platoon_max_guided`` guided vehicles."""
        o = self.options
        if o.short_platoon_intervals is not None and model.n_guided <= o.short_platoon_max_guided:
            return replace(o.ocp, n_intervals=o.short_platoon_intervals)
        return o.ocp

    @property
    def cached_structures(self) -> tuple[tuple, ...]:
        """Keys ``(method, n, has_trailing)`` of the cached solvers, least recently used first."""
        return tuple(self._cache)

    def prepare(self, n_values, with_trailing: bool = True) -> None:
        """Build the solvers for these platoon sizes ahead of time (optional)."""
        for n in n_values:
            has_t = with_trailing and self.method == "1+n+1"
            self.solver_for(PlatoonModel(int(n), has_t, self.prediction_params,
                                         self.options.fuel_model))

    @staticmethod
    def _members(snapshot: PlatoonSnapshot, model: PlatoonModel):
        vehicles = (snapshot.lead, *snapshot.guided)
        if model.has_trailing:
            vehicles = (*vehicles, snapshot.trailing)
        return vehicles

    # --- planning -----------------------------------------------------------------------------
    def ahead_on_grid(self, ahead: AheadTrajectory | None, t_grid: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray] | None:
        """(rear-bumper positions [m], speeds [m/s]) of the vehicle ahead at the nodes."""
        if ahead is None:
            return None
        if not isinstance(ahead, AheadTrajectory):
            raise CoordinatorError(f"ahead: expected an AheadTrajectory or None, got "
                                   f"{type(ahead).__name__}")
        x, v = ahead.at(t_grid)
        length = self.params.vehicle_length_m if ahead.length_m is None else ahead.length_m
        return x - length, v

    def plan(self, snapshot: PlatoonSnapshot, signal: SignalWindow, t_now_s: float,
             warm_start: WarmStart | None = None, *, ahead: AheadTrajectory | None = None,
             terminal_speed_mps: float | None = None) -> Plan:
        """Plan the platoon's CAVs from ``t_now_s`` to t_f (steps: cloud_coordinator/README.md, "Coordinator.plan").

        ``ahead``: predicted trajectory of the vehicle directly ahead of the lead, or None.
        ``terminal_speed_mps``: the terminal speed of eq. 9 and 21-22 for this plan (None: v* of
        eq. 13, the paper's; :attr:`Plan.v_star` records the one used).
        Raises :class:`CoordinatorError` only for an ``ahead`` of the wrong type, or a terminal
        speed that is not in (0, v_max]."""
        t_start = time.perf_counter()
        if ahead is not None and not isinstance(ahead, AheadTrajectory):
            raise CoordinatorError(f"ahead: expected an AheadTrajectory or None, got "
                                   f"{type(ahead).__name__}")
        v_term = self.v_star if terminal_speed_mps is None else float(terminal_speed_mps)
        if not (0.0 < v_term <= self.params.v_max_mps + 1e-9):
            raise CoordinatorError(f"terminal_speed_mps: must be in (0, v_max = "
                                   f"{self.params.v_max_mps:g}], got {terminal_speed_mps!r}")
        model = self.model_for(snapshot)
        members = self._members(snapshot, model)
        x_init = np.concatenate([[v.position_m for v in members], [v.speed_mps for v in members]])
        t_f = np.nan
        build_time = 0.0
        try:
            tt = terminal_time(-snapshot.lead.position_m, t_now_s, signal, v_term, self.params)
            t_f = tt.t_f_s
            horizon = t_f - t_now_s
            if horizon < self.options.min_horizon_s:
                return self._fallback(snapshot, model, x_init, t_now_s, t_f, "horizon_too_short",
                                      t_start, ahead=ahead, v_term=v_term)
            if horizon > self.options.max_horizon_s:
                return self._fallback(snapshot, model, x_init, t_now_s, t_f, "horizon_too_long",
                                      t_start, ahead=ahead, v_term=v_term)
            backend, build_time = self.solver_for(model)
            ocp = backend.ocp
            key = self._key(model)
            t_grid = t_now_s + np.linspace(0.0, horizon, ocp.options.n_intervals + 1)
            ahead_xv = self.ahead_on_grid(ahead, t_grid)
            lam_x = lam_g = None
            if (warm_start is not None and warm_start.key == key
                    and warm_start.vehicle_ids == tuple(v.vehicle_id for v in members)):
                guess = _shift(ocp, warm_start, t_grid, x_init, ahead_xv)
                lam_x, lam_g = warm_start.lam_x, warm_start.lam_g
            else:
                guess = ocp.initial_guess(x_init, horizon, v_term, ahead_xv)
            warm_built = getattr(backend, "warm_build_time_s", 0.0)
            res = backend.solve(x_init, horizon, v_term, ocp.pack(guess), lam_x, lam_g,
                                ahead=ahead_xv)
            # a back-end that built its warm-start instance in this call
            build_time += getattr(backend, "warm_build_time_s", 0.0) - warm_built
            # not when the first solve already used the time budget: both together must fit it
            if (not res.success and self._rescue_differs(ocp, res)
                    and res.wall_time_s < self.options.time_budget_s
                    and "walltime" not in res.status.lower()):
                return self._rescue(snapshot, model, res, x_init, horizon, t_now_s, t_f,
                                    build_time, t_start, ahead, v_term)
            return self._finish(snapshot, model, ocp, res, x_init, t_grid, t_f, build_time,
                                t_start, ahead, ahead_xv, v_term)
        except Exception as exc:  # noqa: BLE001 - never propagate into the simulation loop
            raise_if_interrupted(exc)       # a Ctrl-C inside a C call: not a failed plan
            log.warning("plan for platoon %s failed: %s: %s", snapshot.lead.vehicle_id,
                        type(exc).__name__, exc)
            return self._fallback(snapshot, model, x_init, t_now_s, t_f,
                                  f"exception:{type(exc).__name__}: {exc}", t_start,
                                  build_time=build_time, ahead=ahead, v_term=v_term)

    def _rescue_differs(self, ocp: PlatoonOCP, first: SolveResult) -> bool:
        """Whether a rescue solve would be a different solve from the failed first one: another N, a
        larger iteration limit, or a cold start after a warm-started first solve."""
        rescue_n = self.options.rescue_intervals
        if rescue_n is None:
            return False
        if rescue_n != ocp.options.n_intervals:
            return True
        limit = self.options.rescue_max_iter
        return bool(first.warm_started) or (limit is not None and limit > self.options.solver.max_iter)

    def _rescue(self, snapshot, model, first: SolveResult, x_init, horizon, t_now_s, t_f,
                build_time, t_start, ahead, v_term) -> Plan:
        """Solve once more, cold, on the coarser grid of ``rescue_intervals`` (the first solve
        ended without success); the plan's diagnostics add up both solves."""
        log.info("platoon %s: solve ended with %s after %d iterations; rescue solve at N = %d",
                 snapshot.lead.vehicle_id, first.status, first.iterations,
                 self.options.rescue_intervals)
        backend, rescue_build = self.solver_for(model, rescue=True)
        ocp = backend.ocp
        t_grid = t_now_s + np.linspace(0.0, horizon, ocp.options.n_intervals + 1)
        ahead_xv = self.ahead_on_grid(ahead, t_grid)
        guess = ocp.initial_guess(x_init, horizon, v_term, ahead_xv)
        res = backend.solve(x_init, horizon, v_term, ocp.pack(guess), None, None, ahead=ahead_xv)
        res = replace(res, iterations=res.iterations + first.iterations,
                      wall_time_s=res.wall_time_s + first.wall_time_s,
                      solver_wall_time_s=res.solver_wall_time_s + first.solver_wall_time_s)
        return self._finish(snapshot, model, ocp, res, x_init, t_grid, t_f,
                            build_time + rescue_build, t_start, ahead, ahead_xv, v_term,
                            rescued_from=f"{first.status} after {first.iterations} iterations",
                            rescue=True)

    def _finish(self, snapshot, model, ocp: PlatoonOCP, res: SolveResult, x_init, t_grid, t_f,
                build_time, t_start, ahead=None, ahead_xv=None, v_term=None, *,
                rescued_from: str | None = None, rescue: bool = False) -> Plan:
        v_term = self.v_star if v_term is None else v_term
        horizon = t_grid[-1] - t_grid[0]
        traj = ocp.unpack(res.w)
        p = ocp.parameters(horizon, v_term, ahead_xv)
        terms = {k: float(v) for k, v in ocp.terms_function(w=res.w, p=p).items()}
        soft = {k: float(np.max(v, initial=0.0))
                for k, v in ocp.violations(traj.states, ahead_xv).items()}
        hard = ocp.hard_violations(traj, x_init, horizon)
        smooth_err = _fuel_smoothing_error(model, traj, horizon, ocp.options.fuel_smooth_eps,
                                           ocp.options.fuel_smooth_eps_accel)
        reason = None
        if not res.success:
            reason = f"solver:{res.status}"
        elif res.wall_time_s > self.options.time_budget_s:
            reason = "time_budget"
        elif max(hard["cav_accel"], hard["cav_speed"], hard["lead_terminal"],
                 hard["initial_state"]) > self.options.hard_tol:
            reason = "hard_constraint_violation"
        elif not np.all(np.isfinite(traj.states)):
            reason = "non_finite"
        diag = Diagnostics(res.status, res.success, res.iterations, res.wall_time_s,
                           res.solver_wall_time_s, time.perf_counter() - t_start, build_time,
                           res.warm_started, terms, soft, hard, smooth_err, reason, rescued_from)
        if reason is not None:
            log.info("platoon %s: fallback (%s)", snapshot.lead.vehicle_id, reason)
            return self._fallback(snapshot, model, x_init, t_grid[0], t_f, reason, t_start,
                                  diag=diag, ahead=ahead, v_term=v_term)
        # a rescue plan's multipliers belong to the rescue grid: the next solve of the main
        # solver starts cold (the key differs)
        key = self._key(model) + (("rescue",) if rescue else ())
        warm = WarmStart(key, tuple(v.vehicle_id for v in self._members(snapshot, model)),
                         t_grid, traj, res.lam_x, res.lam_g)
        return self._make_plan(snapshot, model, t_grid, traj.states, traj.controls, t_f, diag,
                               False, warm, ahead, v_term)

    def _make_plan(self, snapshot, model, t_grid, states, controls, t_f, diag, fallback,
                   warm, ahead=None, v_term=None) -> Plan:
        xs, vs = model.split(states)
        m, n = model.n_vehicles, model.n_guided
        trailing = model.has_trailing
        return Plan(
            method=self.method, lead_id=snapshot.lead.vehicle_id,
            trailing_id=snapshot.trailing.vehicle_id if trailing else None,
            guided_ids=tuple(v.vehicle_id for v in snapshot.guided), t_grid=np.asarray(t_grid),
            lead_accel=controls[:, 0].copy(), lead_speed=vs[:, 0].copy(),
            lead_position=xs[:, 0].copy(),
            trailing_accel=controls[:, 1].copy() if trailing else None,
            trailing_speed=vs[:, m - 1].copy() if trailing else None,
            trailing_position=xs[:, m - 1].copy() if trailing else None,
            guided_positions=xs[:, 1:1 + n].copy(), guided_speeds=vs[:, 1:1 + n].copy(),
            v_star=self.v_star if v_term is None else v_term, t_f=float(t_f), diagnostics=diag,
            fallback=fallback,
            warm_start=warm, ahead_id=None if ahead is None else ahead.vehicle_id)

    def _fallback(self, snapshot, model, x_init, t_now_s, t_f, reason, t_start, diag=None,
                  build_time=0.0, ahead=None, v_term=None) -> Plan:
        prm = self.params
        horizon = (t_f - t_now_s) if np.isfinite(t_f) and t_f - t_now_s > 0 else np.nan
        if not np.isfinite(horizon) or horizon < self.options.min_horizon_s or \
                horizon > self.options.max_horizon_s:
            horizon = self.options.fallback_horizon_s
        N = self.options.ocp.n_intervals
        dt = horizon / N
        m = model.n_vehicles
        dist = -x_init[0]
        v0 = x_init[m]
        if dist > 1.0:
            a_lead = -v0 * v0 / (2.0 * (dist - 1.0))
        elif dist > 0:
            a_lead = prm.a_min_mps2
        else:
            a_lead = 0.0
        a_lead = float(np.clip(a_lead, prm.a_min_mps2, 0.0))
        states, controls = [np.asarray(x_init, float)], []
        x = states[0].copy()
        t_grid = t_now_s + np.linspace(0.0, horizon, N + 1)
        try:
            ahead_xv = self.ahead_on_grid(ahead, t_grid)
        except Exception as exc:  # noqa: BLE001 - a bad ahead must not break the fallback
            raise_if_interrupted(exc)
            ahead_xv = None
        for k in range(N):
            v = x[m:]
            u0 = max(a_lead, -v[0] / dt) if v[0] > 0 else 0.0
            if ahead_xv is not None:
                u_follow = follow_accel(ahead_xv[0][k] - x[0], v[0], ahead_xv[1][k], prm)
                u0 = max(min(u0, u_follow), prm.a_min_mps2, -v[0] / dt)
            u = [u0]
            if model.has_trailing:
                gap = x[m - 2] - x[m - 1]
                ref = trailing_reference_headway(v[m - 1], v[m - 2], prm)
                ut = 0.5 * (gap - ref) + (v[m - 2] - v[m - 1])
                ut = float(np.clip(ut, max(prm.a_min_mps2, (prm.v_min_mps - v[m - 1]) / dt),
                                   min(prm.a_max_mps2, (prm.v_max_mps - v[m - 1]) / dt)))
                u.append(ut)
            u = np.array(u)
            controls.append(u)
            x = model.step(x, u, dt, 8)
            states.append(x.copy())
        states_arr, controls_arr = np.array(states), np.array(controls)
        if diag is None:
            diag = Diagnostics(reason, False, -1, 0.0, float("nan"), 0.0, build_time, False, {},
                               {}, {}, float("nan"), reason)
        diag = Diagnostics(**{**diag.__dict__, "fallback_reason": reason,
                              "total_time_s": time.perf_counter() - t_start})
        return self._make_plan(snapshot, model, t_grid, states_arr, controls_arr,
                               t_f if np.isfinite(t_f) else t_grid[-1], diag, True, None, ahead, v_term)


def _fuel_smoothing_error(model: PlatoonModel, traj: OcpTrajectory, horizon: float,
                          eps: float, eps_a: float) -> float:
    dt = horizon / len(traj.controls)
    states, controls = traj.states[:-1].T, np.asarray(traj.controls).T  # one column per node
    smooth = model.fuel_rate(states, controls, eps, eps_a)
    exact = model.fuel_rate(states, controls, None)
    return float(np.sum(np.abs(smooth - exact)) * dt)


def _shift(ocp: PlatoonOCP, warm: WarmStart, t_grid: np.ndarray, x_init: np.ndarray,
           ahead_xv=None) -> OcpTrajectory:
    """Interpolate a previous solution onto a new node grid (states linear, controls held)."""
    old_t = warm.t_grid
    tr = warm.trajectory
    states = np.column_stack([np.interp(t_grid, old_t, tr.states[:, j])
                              for j in range(tr.states.shape[1])])
    states[0] = x_init
    mids = 0.5 * (t_grid[:-1] + t_grid[1:])
    idx = np.clip(np.searchsorted(old_t, mids, side="right") - 1, 0, len(tr.controls) - 1)
    controls = tr.controls[idx]
    slacks = {fam: np.maximum(v, 0.0) + 1e-6
              for fam, v in ocp.violations(states, ahead_xv).items()}
    same = len(old_t) == len(t_grid) and np.allclose(old_t, t_grid)
    inner = tr.inner if same else None
    if same:
        states = tr.states.copy()
        states[0] = x_init
        controls = tr.controls
        slacks = tr.slacks
    return OcpTrajectory(states, controls, slacks, inner)
