"""The platoon optimal control problem (eq. 8-20) as a parametric NLP: the *OCP* object.

Radau collocation on N fixed intervals, dt = (t_f - t_0) / N an NLP parameter (one solver per
platoon structure); the cost, the hard and soft constraint families and the layout of the
decision vector are described in cloud_coordinator/README.md ("The OCP").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from .dynamics import PlatoonModel
from .feedback import clip, follow_accel, trailing_reference_headway
from .models import krauss_required_gap, trailing_gap_upper_m
from .params import Params

INACTIVE_AHEAD_M = 1.0e4
"""Rear-bumper position [m] of the "vehicle ahead" used when there is none (10 km past the stop
line, at v_max): the ``lead_ahead_gap`` rows are then inactive."""

SOFT_FAMILIES = ("guided_gap", "trailing_gap_min", "trailing_gap_max", "guided_accel",
                 "guided_speed", "trailing_safe_gap", "lead_ahead_gap")
"""Names of the softened constraint families (cloud_coordinator/README.md, "The OCP")."""


TRANSCRIPTIONS = ("collocation", "multiple_shooting")

#: width [m] of the smooth max in the trailing CAV's upper gap bound (OcpOptions.trailing_gap_band_m)
TRAILING_GAP_SMOOTHING_M = 0.5


@dataclass(frozen=True)
class OcpOptions:
    """Transcription and penalty options of :class:`PlatoonOCP`.

    Penalty weights are in objective units (the paper's, before ``cost_scale``) per unit of
    violation (m, m/s or m/s^2) per node; they must exceed the constraints' multipliers for the
    penalty to be exact (then a feasible problem has zero slack).
    """

    n_intervals: int = 50
    """Number N of control intervals (piecewise-constant CAV accelerations)."""
    collocation_degree: int = 3
    """Radau IIA collocation points per interval (order 2d-1, L-stable: fits stiff BLOV)."""
    rollout_substeps: int = 8
    """RK4 sub-steps per interval of the roll-outs used for the initial guess and checks."""
    exact_cav_states: bool = True
    """Collocation only: the controlled CAVs are double integrators with a piecewise-constant
    acceleration, so their states inside an interval are known in closed form
    (``x + v t + u t^2 / 2``, ``v + u t``), and Radau collocation of degree >= 2 reproduces
    them exactly. With True those inner states are expressions instead of NLP variables, and
    each CAV's interval end is one linear gap row instead of its collocation rows. The NLP
    (feasible set and objective, in the remaining variables) is the same problem; it has fewer
    variables and rows. False keeps every inner state a variable (the formulation before
    commit 828c9e2). Degree 1 (implicit Euler) is not exact for them, so it is never eliminated."""
    transcription: str = "collocation"
    """"collocation" (Radau, :class:`PlatoonOCP`) or "multiple_shooting" (RK4 interval maps,
    stage-wise for fatrop, :class:`shooting.ShootingOCP`)."""
    shooting_substeps: int = 2
    """RK4 sub-steps per interval of the multiple-shooting transcription."""
    shooting_symbolic: str = "MX"
    """"MX": the multiple-shooting NLP calls one interval-map Function per interval (its
    derivatives are generated once, small); "SX": everything expanded into one expression graph
    (the whole-NLP exact Hessian is then much more expensive to evaluate, measured)."""
    fuel_smooth_eps: float = 2.0
    """Smoothing width eps [kW] of the clip P_T = max(0, .) in Akcelik's model. Tractive powers
    are tens of kW, so a narrower kink (0.1 kW was tried) makes IPOPT need 2-4x the
    iterations; the error is at most beta_1 eps / 2 = 0.072 mL/s per vehicle, at the kink only,
    and each plan reports the integrated error."""
    fuel_smooth_eps_accel: float = 0.1
    """Smoothing width [m/s^2] of the a > 0 switch of the inertial term (error <= 2e-4 v mL/s)."""
    cost_scale: float = 1e4
    """The NLP minimises J / cost_scale. IPOPT's tolerances (``SolverOptions.tol``) apply to the
    scaled problem, so this also sets how far a plan is converged. Measured on the 188 problems
    of a 900 s ``1+n+1`` recording (124 of them lone CAVs, J of 20-50): with 1e4 the lone CAVs'
    planned fuel is 4.6 % above that of the converged plans; with 10 every plan is within 0.1 % of
    a tol = 1e-8 re-solve's objective, for 45 % more solve time on that replay (in closed loop the
    total solve time barely changed). 1e4 is kept as the default
    because the converged plans are not better traffic: see the method option ``cost_scale`` in
    the README."""
    accel_reg: float = 0.5
    """Weight [objective units / ((m/s^2)^2 s)] of a small ``integral u^2 dt`` regularisation of
    the CAV controls. Not in the paper: without it the fuel model is flat in u while braking
    (P_T clipped at 0), which leaves the NLP degenerate. Reported as its own objective term."""
    jerk_reg: float = 0.5
    """Weight [objective units / (m/s^2)^2] of ``sum (u_k - u_{k-1})^2`` (same purpose)."""
    rho_guided_gap: float = 1e7
    rho_trailing_gap_min: float = 1e7
    rho_trailing_gap_max: float = 1e6
    rho_guided_accel: float = 1e3
    rho_guided_speed: float = 1e6
    rho_trailing_safe_gap: float = 1e7
    rho_lead_ahead_gap: float = 1e7
    safe_gap_margin_m: float = 0.0
    """Extra gap [m] added to the Krauss safe gap of ``trailing_safe_gap`` and ``lead_ahead_gap``
    (e.g. for SUMO's discrete-time braking distances); >= 0."""
    trailing_gap_band_m: float | None = 1.0
    """Room [m] the trailing CAV's upper gap bound (eq. 16's h_c) keeps above the Krauss safe gap
    where that exceeds h_c (:func:`cloud_coordinator.models.trailing_gap_upper_m`); None = h_c alone, the paper's
    form, which conflicts with the safe gap above 11.5 m/s with Table 1."""
    rho_quadratic: float = 1e3
    """Weight of an added ``sum(slack^2)`` for every soft family (objective units per unit^2 per
    node). It does not change which violations are zero (the L1 part stays exact) but gives the
    slack directions curvature; without it IPOPT wanders along the flat L1 faces for hundreds of
    iterations when violations are unavoidable."""

    def __post_init__(self) -> None:
        if not isinstance(self.n_intervals, int) or self.n_intervals < 2:
            raise ValueError(f"OcpOptions.n_intervals: must be an integer >= 2, got {self.n_intervals!r}")
        if self.shooting_symbolic not in ("MX", "SX"):
            raise ValueError(f"OcpOptions.shooting_symbolic: expected 'MX' or 'SX', got "
                             f"{self.shooting_symbolic!r}")
        if self.transcription not in TRANSCRIPTIONS:
            raise ValueError(f"OcpOptions.transcription: expected one of {TRANSCRIPTIONS}, got "
                             f"{self.transcription!r}")
        if not isinstance(self.exact_cav_states, bool):
            raise ValueError(f"OcpOptions.exact_cav_states: expected true or false, got "
                             f"{self.exact_cav_states!r}")
        for name in ("collocation_degree", "rollout_substeps", "shooting_substeps"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"OcpOptions.{name}: must be an integer >= 1, got {value!r}")
        for name in ("fuel_smooth_eps", "fuel_smooth_eps_accel", "cost_scale", "accel_reg", "jerk_reg", "rho_guided_gap", "rho_trailing_gap_min",
                     "rho_trailing_gap_max", "rho_guided_accel", "rho_guided_speed", "rho_quadratic",
                     "rho_trailing_safe_gap", "rho_lead_ahead_gap"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"OcpOptions.{name}: must be finite and > 0, got {value!r}")

        band = self.trailing_gap_band_m
        if band is not None and (isinstance(band, bool) or not np.isfinite(band) or band < 0):
            raise ValueError(f"OcpOptions.trailing_gap_band_m: must be finite and >= 0 or None, got {band!r}")
        if not np.isfinite(self.safe_gap_margin_m) or self.safe_gap_margin_m < 0:
            raise ValueError(f"OcpOptions.safe_gap_margin_m: must be finite and >= 0, got "
                             f"{self.safe_gap_margin_m!r}")

    def rho(self, family: str) -> float:
        return float(getattr(self, f"rho_{family}"))


@dataclass(frozen=True)
class _Block:
    start: int
    size: int

    def take(self, vec: np.ndarray) -> np.ndarray:
        return vec[self.start:self.start + self.size]


@dataclass
class OcpLayout:
    """Index map of the decision vector w and of the constraint vector g."""

    x: list[_Block] = field(default_factory=list)          # X_k, k = 0..N
    z: list[list[_Block]] = field(default_factory=list)    # inner collocation states per interval
    u: list[_Block] = field(default_factory=list)          # U_k, k = 0..N-1
    s: dict[str, list[_Block]] = field(default_factory=dict)  # slacks per family, nodes 1..N
    n_w: int = 0
    n_g: int = 0


@dataclass(frozen=True)
class OcpTrajectory:
    """A primal trajectory of the OCP on its node grid.

    Attributes:
        states: (N+1, n_states) node states (positions [m] then speeds [m/s]).
        controls: (N, n_controls) CAV accelerations [m/s^2], constant on each interval.
        slacks: family -> (N, k) slack values at nodes 1..N.
        inner: (N, d-1, n_states) states at the inner collocation points, or None (then
            :meth:`PlatoonOCP.pack` interpolates linearly between the nodes).
    """

    states: np.ndarray
    controls: np.ndarray
    slacks: dict[str, np.ndarray]
    inner: np.ndarray | None = None


class NlpAssembly:
    """Decision variables and constraint rows of an NLP under construction, in order.

    Shared by the transcriptions (:class:`PlatoonOCP`, and the stage-wise layouts of
    :mod:`.shooting`), which differ only in what they add and in which order.
    """

    def __init__(self, sym: Any = ca.SX) -> None:
        self.sym = sym
        self.w: list = []
        self.g: list = []
        self.lbg: list[float] = []
        self.ubg: list[float] = []
        self.n_w = 0

    def var(self, name: str, size: int) -> tuple[Any, "_Block"]:
        """A new block of ``size`` decision variables and its place in w."""
        var = self.sym.sym(name, size)
        blk = _Block(self.n_w, size)
        self.n_w += size
        self.w.append(var)
        return var, blk

    def rows(self, rows) -> int:
        """Append constraint rows ``(expr, lower, upper)`` (bounds broadcast); returns the count."""
        count = 0
        for expr, lo, hi in rows:
            size = expr.shape[0]
            self.g.append(expr)
            self.lbg.extend(np.broadcast_to(np.asarray(lo, float), (size,)).tolist())
            self.ubg.extend(np.broadcast_to(np.asarray(hi, float), (size,)).tolist())
            count += size
        return count

    def control(self, k: int, size: int, layout: "OcpLayout", options: OcpOptions, dt,
                previous) -> tuple[Any, Any]:
        """U_k (recorded in ``layout.u``) and its regularisation ``accel_reg dt |U_k|^2 +
        jerk_reg |U_k - previous|^2`` (no jerk term when ``previous`` is None)."""
        U, blk = self.var(f"U_{k}", size)
        layout.u.append(blk)
        reg = options.accel_reg * dt * ca.sumsqr(U)
        if previous is not None:
            reg = reg + options.jerk_reg * ca.sumsqr(U - previous)
        return U, reg

    def slacks(self, families: dict[str, int], node: int, layout: "OcpLayout",
               options: OcpOptions) -> tuple[dict[str, Any], Any]:
        """The slack blocks of one node (family -> symbol, recorded in ``layout.s``) and their
        penalty: rho * sum(s) (exact L1) + rho_quadratic * sum(s^2)."""
        S, penalty = {}, 0
        for fam, size in families.items():
            S[fam], blk = self.var(f"S_{fam}_{node}", size)
            layout.s[fam].append(blk)
            penalty = penalty + options.rho(fam) * ca.sum1(S[fam]) \
                + options.rho_quadratic * ca.sumsqr(S[fam])
        return S, penalty


def parameter_vector(sym: Any, n_intervals: int) -> tuple[Any, Any, Any, Any]:
    """The NLP parameters ``P = [dt, v*, w1, w2, w3, ahead rear (N+1), ahead speed (N+1)]``
    (see :meth:`PlatoonOCP.parameters`): (P, dt, ahead rear, ahead speed)."""
    N = n_intervals
    P = sym.sym("P", 5 + 2 * (N + 1))
    return P, P[0], P[5:6 + N], P[6 + N:7 + 2 * N]


def radau_scheme(degree: int) -> tuple[list[float], np.ndarray, np.ndarray]:
    """(tau = [0, Radau points], C, B) of :func:`_collocation_matrices`."""
    tau = [0.0] + list(ca.collocation_points(degree, "radau"))
    C, B = _collocation_matrices(tau)
    return tau, C, B


def finish_nlp(ocp: "PlatoonOCP", layout: "OcpLayout", nlp: NlpAssembly, xN_state, P, fuel,
               penalty, reg, tau, families: dict[str, int]) -> None:
    """Terminal cost (eq. 9), objective J / cost_scale, and the NLP pieces every transcription
    stores on the OCP (``xN_state``: the symbol of X_N; ``P``: the parameter vector)."""
    mdl, opt = ocp.model, ocp.options
    m = mdl.n_vehicles
    v_star, w1, w2, w3 = P[1], P[2], P[3], P[4]
    xN, vN = xN_state[:m], xN_state[m:]
    term_pos = w1 * xN[0] ** 2
    term_speed = w2 * ca.sumsqr(vN - v_star)
    term_gap = w3 * (xN[0] - xN[m - 1]) ** 2 if mdl.has_trailing else 0 * xN[0]
    J = term_pos + term_speed + term_gap + fuel + penalty + reg
    layout.n_w, layout.n_g = nlp.n_w, len(nlp.lbg)
    ocp.layout = layout
    ocp._w = ca.vertcat(*nlp.w)
    ocp._p = P
    ocp._g = ca.vertcat(*nlp.g)
    ocp._f = J / opt.cost_scale
    ocp._lbg = np.array(nlp.lbg, float)
    ocp._ubg = np.array(nlp.ubg, float)
    ocp.terms_function = ca.Function(
        "ocp_terms", [ocp._w, P], [term_pos, term_speed, term_gap, fuel, penalty, reg],
        ["w", "p"], ["terminal_position", "terminal_speed", "terminal_gap", "fuel_ml",
                     "penalty", "regularisation"])
    ocp.tau = np.array(tau)
    ocp.step_function = mdl.integrator(opt.rollout_substeps, None)
    ocp.families = families


class PlatoonOCP:
    """Parametric NLP of one platoon structure; build once, solve many times.

    NLP parameters ``P = [dt, v_star, w1, w2, w3]``; the initial state enters through the
    bounds of ``X_0`` (lbx = ubx). Use :meth:`bounds`, :meth:`pack`, :meth:`unpack`.
    """

    def __init__(self, model: PlatoonModel, options: OcpOptions | None = None) -> None:
        self.model = model
        self.options = options or OcpOptions()
        self.params: Params = model.params
        self._build()

    # --- construction -----------------------------------------------------------------------
    def _families(self) -> dict[str, int]:
        """Slack count per node for each soft family present in this structure."""
        n = self.model.n_guided
        fam = {"guided_gap": n, "guided_accel": n, "guided_speed": n}
        if self.model.has_trailing:
            fam["trailing_gap_min"] = 1
            fam["trailing_gap_max"] = 1
            fam["trailing_safe_gap"] = 1
        fam["lead_ahead_gap"] = 1
        return {k: v for k, v in fam.items() if v > 0}

    @property
    def eliminates_cav_states(self) -> bool:
        """The CAVs' inner collocation states are closed-form expressions, not variables
        (``OcpOptions.exact_cav_states`` with degree >= 2)."""
        return self.options.exact_cav_states and self.options.collocation_degree >= 2

    @cached_property
    def _guided_state_indices(self) -> list[int]:
        """State indices that stay collocation variables inside an interval: all of them, or
        the guided vehicles' positions and speeds when the CAV states are eliminated."""
        mdl = self.model
        if not self.eliminates_cav_states:
            return list(range(mdl.n_states))
        m = mdl.n_vehicles
        return [*mdl.guided_indices, *(m + i for i in mdl.guided_indices)]

    def _cav_state_at(self, Xk, Uk, t):
        """Closed-form CAV components ``{state index: expression}`` at time ``t`` into an
        interval that starts at ``Xk`` under the constant controls ``Uk``."""
        m = self.model.n_vehicles
        out = {}
        for c, i in enumerate(self.model.controlled_indices):
            out[i] = Xk[i] + Xk[m + i] * t + 0.5 * Uk[c] * t ** 2
            out[m + i] = Xk[m + i] + Uk[c] * t
        return out

    def _build(self) -> None:
        mdl, opt = self.model, self.options
        N, nx, nu = opt.n_intervals, mdl.n_states, mdl.n_controls
        d = opt.collocation_degree
        fams = self._families()
        tau = radau_scheme(d)[0]
        P, dt, ahead_rear, ahead_speed = parameter_vector(ca.SX, N)
        lay = OcpLayout(s={k: [] for k in fams})
        nlp = NlpAssembly()
        penalty = fuel = reg = 0
        kept = self._guided_state_indices
        # one interval's rows and the node rows as SX Functions, built once and called on the
        # NLP's symbols in every interval (CasADi inlines them): the same expressions as
        # writing them out N times, built several times faster
        interval = self._interval_function()
        node, node_lb, node_ub = self._node_function(fams)
        Xk, blk = nlp.var("X_0", nx)
        lay.x.append(blk)
        Uprev = None
        for k in range(N):
            Uk, reg_k = nlp.control(k, nu, lay, opt, dt, Uprev)
            reg = reg + reg_k
            Uprev = Uk
            zvars, zblocks = [], []
            for j in range(1, d):
                if kept:
                    Zj, blk = nlp.var(f"Z_{k}_{j}", len(kept))
                    zvars.append(Zj)
                    zblocks.append(blk)
            Xn, blk = nlp.var(f"X_{k + 1}", nx)
            lay.z.append(zblocks)
            lay.x.append(blk)
            rows_k, fuel_k = interval(Xk, Uk, ca.vertcat(ca.SX(0, 1), *zvars), Xn, dt)
            nlp.rows([(rows_k, 0.0, 0.0)])
            fuel = fuel + fuel_k
            Xk = Xn
            # path constraints at node k+1 (soft families)
            S, pen = nlp.slacks(fams, k + 1, lay, opt)
            penalty = penalty + pen
            nlp.rows([(node(Xk, ca.vertcat(ca.SX(0, 1), *S.values()), ahead_rear[k + 1],
                            ahead_speed[k + 1]), node_lb, node_ub)])
        finish_nlp(self, lay, nlp, Xk, P, fuel, penalty, reg, tau, fams)

    def _interval_function(self) -> ca.Function:
        """``(X_k, U_k, Z_k, X_{k+1}, dt) -> (rows, fuel)``: the collocation rows of one
        interval (all 0 when satisfied) and its fuel quadrature [mL]. ``Z_k`` stacks the inner
        collocation variables (the guided vehicles' states, or every state, see
        :attr:`eliminates_cav_states`); with eliminated CAV states their interval end is one
        linear gap row per state (exact integration), after the collocation rows."""
        mdl, opt = self.model, self.options
        nx, d = mdl.n_states, opt.collocation_degree
        tau, C, B = radau_scheme(d)
        ode = mdl.ode
        fuel_rate = mdl.fuel_function(opt.fuel_smooth_eps, opt.fuel_smooth_eps_accel)
        eliminate = self.eliminates_cav_states
        kept = self._guided_state_indices
        Xk, Uk = mdl.symbols
        Zv = ca.SX.sym("Z", len(kept) * (d - 1))
        Xn = ca.SX.sym("Xn", nx)
        dt = ca.SX.sym("dt")
        pts = [Xk]
        for j in range(1, d):
            zj = Zv[(j - 1) * len(kept):j * len(kept)]
            if eliminate:
                comps = self._cav_state_at(Xk, Uk, tau[j] * dt)
                comps.update({idx: zj[q] for q, idx in enumerate(kept)})
                zj = ca.vertcat(*[comps[i] for i in range(nx)])
            pts.append(zj)
        pts.append(Xn)
        rows, fuel = [], 0
        for j in range(1, d + 1):
            xp = sum(C[r, j] * pts[r] for r in range(d + 1))
            residual = xp - dt * ode(pts[j], Uk)
            if kept:
                rows.append(residual[kept] if eliminate else residual)
            fuel = fuel + dt * B[j] * fuel_rate(pts[j], Uk)
        if eliminate:
            end = self._cav_state_at(Xk, Uk, dt)
            rows.append(ca.vertcat(*[Xn[i] - end[i] for i in sorted(end)]))
        return ca.Function("ocp_interval", [Xk, Uk, Zv, Xn, dt], [ca.vertcat(*rows), fuel])

    def _node_function(self, families: dict[str, int]) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        """``(X, S, ahead rear, ahead speed) -> rows`` of :meth:`node_rows` (``S``: the node's
        slacks stacked in the order of ``families``) and the rows' lower and upper bounds."""
        X = ca.SX.sym("X", self.model.n_states)
        Sv = ca.SX.sym("S", sum(families.values()))
        S, at = {}, 0
        for fam, size in families.items():
            S[fam] = Sv[at:at + size]
            at += size
        rear, speed = ca.SX.sym("rear"), ca.SX.sym("speed")
        rows = NlpAssembly()
        rows.rows(self.node_rows(X, S, rear, speed))
        fn = ca.Function("ocp_node_rows", [X, Sv, rear, speed], [ca.vertcat(*rows.g)])
        return fn, np.array(rows.lbg), np.array(rows.ubg)

    def node_rows(self, Xk, S: dict, ahead_rear_k, ahead_speed_k) -> list[tuple]:
        """Soft path-constraint rows ``(expr, lower, upper)`` at one node: state ``Xk``, slacks
        ``S`` (family -> symbol), the vehicle ahead's rear-bumper position and speed."""
        mdl, prm, opt = self.model, self.params, self.options
        m, n, nu = mdl.n_vehicles, mdl.n_guided, mdl.n_controls
        L, dsafe, inf = prm.vehicle_length_m, prm.d_safe_m, np.inf
        margin = opt.safe_gap_margin_m
        x, v = Xk[:m], Xk[m:2 * m]
        rows = []
        if n:
            gi = ca.vertcat(*[x[i - 1] - x[i] - L for i in mdl.guided_indices])
            rows.append((gi + S["guided_gap"], dsafe, inf))
            acc = mdl.accel_function(Xk[:2 * m], ca.DM.zeros(nu))  # guided: independent of U
            ag = acc[1:1 + n]
            rows.append((ag + S["guided_accel"], prm.a_min_mps2, inf))
            rows.append((ag - S["guided_accel"], -inf, prm.a_max_mps2))
            vg = v[1:1 + n]
            rows.append((vg + S["guided_speed"], prm.v_min_mps, inf))
            rows.append((vg - S["guided_speed"], -inf, prm.v_max_mps))
        if mdl.has_trailing:
            gt = x[m - 2] - x[m - 1]
            req = krauss_required_gap(v[m - 1], v[m - 2], prm) + margin
            rows.append((gt + S["trailing_gap_min"], dsafe + L, inf))
            upper = trailing_gap_upper_m(req, prm, opt.trailing_gap_band_m, TRAILING_GAP_SMOOTHING_M)
            rows.append((gt - upper - S["trailing_gap_max"], -inf, 0.0))
            rows.append((gt - L - req + S["trailing_safe_gap"], 0.0, inf))
        ga = ahead_rear_k - x[0]
        req = krauss_required_gap(v[0], ahead_speed_k, prm) + margin
        rows.append((ca.vertcat(ga - dsafe, ga - req) + S["lead_ahead_gap"], 0.0, inf))
        return rows

    # --- NLP access -------------------------------------------------------------------------
    @property
    def nlp(self) -> dict[str, ca.SX]:
        """``{"x", "p", "f", "g"}`` for :func:`casadi.nlpsol`."""
        return {"x": self._w, "p": self._p, "f": self._f, "g": self._g}

    @property
    def lbg(self) -> np.ndarray:
        return self._lbg

    @property
    def ubg(self) -> np.ndarray:
        return self._ubg

    def parameters(self, horizon_s: float, v_star_mps: float,
                   ahead: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """NLP parameter vector. ``ahead``: (rear-bumper positions [m], speeds [m/s]) of the
        vehicle ahead of the lead at the N+1 nodes, or None (no vehicle ahead: inactive)."""
        prm = self.params
        rear, speed = self.ahead_values(ahead)
        return np.concatenate([[horizon_s / self.options.n_intervals, v_star_mps,
                                prm.w_position, prm.w_speed, prm.w_gap], rear, speed])

    def ahead_values(self, ahead: tuple[np.ndarray, np.ndarray] | None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """``ahead`` checked and as (N+1,) arrays; the inactive values when None."""
        N = self.options.n_intervals
        if ahead is None:
            return np.full(N + 1, INACTIVE_AHEAD_M), np.full(N + 1, self.params.v_max_mps)
        rear = np.asarray(ahead[0], float).reshape(-1)
        speed = np.asarray(ahead[1], float).reshape(-1)
        if rear.size != N + 1 or speed.size != N + 1:
            raise ValueError(f"ahead: expected {N + 1} positions and speeds, got {rear.size} and "
                             f"{speed.size}")
        if not (np.all(np.isfinite(rear)) and np.all(np.isfinite(speed))):
            raise ValueError("ahead: positions and speeds must be finite")
        return rear, speed

    def bounds(self, x_init: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lbx, ubx): fixed initial state, hard CAV bounds, lead terminal window, slacks >= 0."""
        mdl, prm, lay = self.model, self.params, self.layout
        m = mdl.n_vehicles
        lbx = np.full(lay.n_w, -np.inf)
        ubx = np.full(lay.n_w, np.inf)
        x_init = np.asarray(x_init, float).reshape(-1)
        if x_init.size != mdl.n_states:
            raise ValueError(f"x_init: expected {mdl.n_states} values, got {x_init.size}")
        b0 = lay.x[0]
        lbx[b0.start:b0.start + b0.size] = x_init
        ubx[b0.start:b0.start + b0.size] = x_init
        for blk in lay.u:
            lbx[blk.start:blk.start + blk.size] = prm.a_min_mps2
            ubx[blk.start:blk.start + blk.size] = prm.a_max_mps2
        for blk in lay.x[1:]:
            for i in mdl.controlled_indices:
                lbx[blk.start + m + i] = prm.v_min_mps
                ubx[blk.start + m + i] = prm.v_max_mps
        bN = lay.x[-1]
        lbx[bN.start] = -prm.x0_max_m
        ubx[bN.start] = 0.0
        for blks in lay.s.values():
            for blk in blks:
                lbx[blk.start:blk.start + blk.size] = 0.0
        return lbx, ubx

    def pack(self, traj: OcpTrajectory) -> np.ndarray:
        lay = self.layout
        w = np.zeros(lay.n_w)
        for k, blk in enumerate(lay.x):
            w[blk.start:blk.start + blk.size] = traj.states[k]
        for k, blk in enumerate(lay.u):
            w[blk.start:blk.start + blk.size] = traj.controls[k]
        for fam, blks in lay.s.items():
            for k, blk in enumerate(blks):
                w[blk.start:blk.start + blk.size] = traj.slacks[fam][k]
        kept = self._guided_state_indices
        for k, zblks in enumerate(lay.z):
            for j, blk in enumerate(zblks):
                if traj.inner is not None:
                    val = traj.inner[k, j]
                else:
                    t = self.tau[j + 1]
                    val = (1 - t) * traj.states[k] + t * traj.states[k + 1]
                w[blk.start:blk.start + blk.size] = np.asarray(val)[kept]
        return w

    def unpack_nodes(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """(node states (N+1, n_states), controls (N, n_controls), slacks per family) of a
        decision vector: the part of :meth:`unpack` every transcription shares."""
        lay = self.layout
        w = np.asarray(w, float).reshape(-1)
        states = np.array([blk.take(w) for blk in lay.x])
        controls = np.array([blk.take(w) for blk in lay.u])
        slacks = {fam: np.array([blk.take(w) for blk in blks]) for fam, blks in lay.s.items()}
        return states, controls, slacks

    def unpack(self, w: np.ndarray) -> OcpTrajectory:
        lay = self.layout
        w = np.asarray(w, float).reshape(-1)
        states, controls, slacks = self.unpack_nodes(w)
        d = self.options.collocation_degree
        inner = np.zeros((len(lay.z), d - 1, self.model.n_states))
        kept = self._guided_state_indices
        if kept:
            inner[:, :, kept] = np.array([[blk.take(w) for blk in zb] for zb in lay.z]).reshape(
                len(lay.z), d - 1, len(kept))
        if self.eliminates_cav_states and d > 1:
            self._fill_cav_inner(states, inner)
        return OcpTrajectory(states, controls, slacks, inner)

    def _fill_cav_inner(self, states: np.ndarray, inner: np.ndarray) -> None:
        """The CAVs' inner states from the nodes alone (no dt needed): under a constant
        acceleration the speed is linear in time, and the position follows from the interval's
        mean speed ``(x_{k+1} - x_k) / dt = v_k + dv / 2``."""
        m = self.model.n_vehicles
        tau = np.asarray(self.tau[1:-1])[None, :]                    # (1, d-1)
        for i in self.model.controlled_indices:
            x0, x1 = states[:-1, i:i + 1], states[1:, i:i + 1]        # (N, 1)
            v0, v1 = states[:-1, m + i:m + i + 1], states[1:, m + i:m + i + 1]
            dv = v1 - v0
            mean = v0 + 0.5 * dv
            driven = v0 * tau + 0.5 * dv * tau ** 2                   # (N, d-1), in units of dt
            with np.errstate(invalid="ignore", divide="ignore"):
                share = np.where(np.abs(mean) > 1e-12, driven / mean, tau)
            inner[:, :, i] = x0 + (x1 - x0) * share
            inner[:, :, m + i] = v0 + dv * tau

    # --- initial guess and evaluation -------------------------------------------------------
    def rollout(self, x_init: np.ndarray, controls: np.ndarray, horizon_s: float) -> np.ndarray:
        """Node states obtained by integrating the OCP's own interval map (N+1, n_states)."""
        dt = horizon_s / self.options.n_intervals
        xs = [np.asarray(x_init, float).reshape(-1)]
        for uk in controls:
            xs.append(np.asarray(self.step_function(xs[-1], uk, dt)[0]).reshape(-1))
        return np.array(xs)

    def initial_guess(self, x_init: np.ndarray, horizon_s: float, v_star_mps: float,
                      ahead: tuple[np.ndarray, np.ndarray] | None = None) -> OcpTrajectory:
        """A dynamically consistent guess from a forward roll-out of simple feedback laws.

        Lead: a constant acceleration that brings it to ``-x0_max/2`` at ``t_f``, limited by a
        PD law keeping the Krauss safe gap (plus 1 m) to the vehicle ahead, if any (clipped to
        the hard bounds, and to speeds in [v_min, v_max]). Trailing CAV: a PD law on the
        headway to its predecessor, with the reference :func:`trailing_reference_headway`.
        """
        mdl, prm, opt = self.model, self.params, self.options
        N, m = opt.n_intervals, mdl.n_vehicles
        dt = horizon_s / N
        x = np.asarray(x_init, float).reshape(-1).copy()
        target = -0.5 * prm.x0_max_m
        a_lead = 2.0 * (target - x[0] - x[m] * horizon_s) / horizon_s ** 2
        a_lead = float(np.clip(a_lead, prm.a_min_mps2, prm.a_max_mps2))
        states, controls, inner = [x.copy()], [], []
        rear, speed = (None, None) if ahead is None else self.ahead_values(ahead)
        for k in range(N):
            xs, vs = x[:m], x[m:]
            u0 = a_lead
            if rear is not None:
                # re-aim at the target from the current state (the follow law may have slowed
                # the lead down), then keep the safe gap to the vehicle ahead
                t_rem = horizon_s - k * dt
                u0 = clip(2.0 * (target - xs[0] - vs[0] * t_rem) / t_rem ** 2,
                           prm.a_min_mps2, prm.a_max_mps2)
                u0 = min(u0, follow_accel(rear[k] - xs[0], vs[0], speed[k], prm))
            if vs[0] + u0 * dt > prm.v_max_mps:
                u0 = (prm.v_max_mps - vs[0]) / dt
            if vs[0] + u0 * dt < prm.v_min_mps:
                u0 = (prm.v_min_mps - vs[0]) / dt
            u = [u0]
            if mdl.has_trailing:
                gap = xs[m - 2] - xs[m - 1]
                gap_ref = trailing_reference_headway(vs[m - 1], vs[m - 2], prm)
                ut = 0.5 * (gap - gap_ref) + 1.0 * (vs[m - 2] - vs[m - 1])
                vt = vs[m - 1]
                ut = clip(ut, max(prm.a_min_mps2, (prm.v_min_mps - vt) / dt),
                           min(prm.a_max_mps2, (prm.v_max_mps - vt) / dt))
                u.append(ut)
            u = np.array([clip(uc, prm.a_min_mps2, prm.a_max_mps2) for uc in u])
            controls.append(u)
            points = self._guess_points(x, u, dt)   # (n_states, len(tau) - 1)
            inner.append(list(points[:, :-1].T))
            x = points[:, -1].copy()
            states.append(x.copy())
        states_arr, controls_arr = np.array(states), np.array(controls)
        viol = self.violations(states_arr, ahead)
        slacks = {fam: np.maximum(viol[fam], 0.0) + 1e-3 for fam in self.families}
        inner_arr = np.array(inner).reshape(N, len(self.tau) - 2, mdl.n_states)
        return OcpTrajectory(states_arr, controls_arr, slacks, inner_arr)

    def violations(self, states: np.ndarray, ahead: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> dict[str, np.ndarray]:
        """Per-node (nodes 1..N) violation of each soft family, >= 0, computed from states
        (``ahead`` as in :meth:`parameters`). Gap families in m."""
        mdl, prm = self.model, self.params
        m, n = mdl.n_vehicles, mdl.n_guided
        xs, vs = mdl.split(states[1:])
        L = prm.vehicle_length_m
        out: dict[str, np.ndarray] = {}
        if n:
            gaps = xs[:, 0:n] - xs[:, 1:n + 1] - L
            out["guided_gap"] = np.maximum(prm.d_safe_m - gaps, 0.0)
            acc = self._mapped(mdl.accel_function, len(states) - 1)(
                states[1:].T, np.zeros((mdl.n_controls, 1)))
            acc = np.asarray(acc).T[:, 1:1 + n]
            out["guided_accel"] = np.maximum.reduce([prm.a_min_mps2 - acc, acc - prm.a_max_mps2,
                                                     np.zeros_like(acc)])
            vg = vs[:, 1:1 + n]
            out["guided_speed"] = np.maximum.reduce([prm.v_min_mps - vg, vg - prm.v_max_mps,
                                                     np.zeros_like(vg)])
        if mdl.has_trailing:
            gt = (xs[:, m - 2] - xs[:, m - 1])[:, None]
            out["trailing_gap_min"] = np.maximum(prm.d_safe_m + L - gt, 0.0)
            req = krauss_required_gap(vs[:, m - 1], vs[:, m - 2], prm) + self.options.safe_gap_margin_m
            upper = trailing_gap_upper_m(req, prm, self.options.trailing_gap_band_m, TRAILING_GAP_SMOOTHING_M)
            out["trailing_gap_max"] = np.maximum(gt - upper[:, None], 0.0)
            out["trailing_safe_gap"] = np.maximum(req + L - gt[:, 0], 0.0)[:, None]
        rear, speed = self.ahead_values(ahead)
        ga = rear[1:] - xs[:, 0]
        req = krauss_required_gap(vs[:, 0], speed[1:], prm) + self.options.safe_gap_margin_m
        out["lead_ahead_gap"] = np.maximum.reduce([prm.d_safe_m - ga, req - ga,
                                                   np.zeros_like(ga)])[:, None]
        return out

    def hard_violations(self, traj: OcpTrajectory, x_init: np.ndarray,
                        horizon_s: float) -> dict[str, float]:
        """Largest violation of each hard family, and the one-interval roll-out mismatch."""
        mdl, prm = self.model, self.params
        m = mdl.n_vehicles
        u = traj.controls
        v_cav = traj.states[1:, [m + i for i in mdl.controlled_indices]]
        x0N = traj.states[-1, 0]
        defect = self.rollout_defect(traj, horizon_s)
        return {
            "cav_accel": float(max(np.max(prm.a_min_mps2 - u, initial=0.0),
                                   np.max(u - prm.a_max_mps2, initial=0.0))),
            "cav_speed": float(max(np.max(prm.v_min_mps - v_cav, initial=0.0),
                                   np.max(v_cav - prm.v_max_mps, initial=0.0))),
            "lead_terminal": float(max(x0N - 0.0, -prm.x0_max_m - x0N, 0.0)),
            "initial_state": float(np.max(np.abs(traj.states[0] - np.asarray(x_init).reshape(-1)))),
            "rollout_mismatch_m": defect,
        }

    def rollout_defect(self, traj: OcpTrajectory, horizon_s: float) -> float:
        """Largest one-interval difference between the collocation nodes and an RK4 roll-out."""
        dt = horizon_s / self.options.n_intervals
        nxt = self._mapped(self.step_function, len(traj.controls))(
            traj.states[:-1].T, np.asarray(traj.controls).T, dt)[0]
        return float(np.max(np.abs(np.asarray(nxt).T - traj.states[1:]), initial=0.0))

    def _guess_points(self, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """The states at the collocation points of one interval from ``x`` under ``u``,
        ``(n_states, d)``: the RK4 roll-out (:attr:`_interval_points`), or without guided
        vehicles the closed-form CAV motion, which that roll-out reproduces (RK4 is exact for
        a double integrator) without a CasADi call per interval."""
        if self.model.n_guided:
            return np.asarray(self._interval_points(x, u, dt))
        out = np.empty((self.model.n_states, len(self.tau) - 1))
        for j, t in enumerate(self.tau[1:]):
            for i, value in self._cav_state_at(x, u, t * dt).items():
                out[i, j] = value
        return out

    @cached_property
    def _interval_points(self) -> ca.Function:
        """``(X, U, dt) -> [X(tau_1 dt), ..., X(tau_d dt)]``: the roll-out (:attr:`step_function`)
        to each collocation point of one interval in one call; the last point is the interval's
        end (tau_d = 1)."""
        X, U = self.model.symbols
        dt = ca.SX.sym("dt")
        return ca.Function("interval_points", [X, U, dt],
                           [ca.horzcat(*[self.step_function(X, U, t * dt)[0]
                                         for t in self.tau[1:]])])

    def _mapped(self, function: ca.Function, count: int) -> ca.Function:
        """``function.map(count)``, built once per (function, count): one call evaluates all
        nodes (inputs of the original size are broadcast)."""
        cache = self.__dict__.setdefault("_mapped_functions", {})
        key = (function.name(), count)
        if key not in cache:
            cache[key] = function.map(count)
        return cache[key]


def _collocation_matrices(tau: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """C[r, j] = derivative of Lagrange basis r at tau_j; B[j] = integral of basis j on [0, 1]."""
    d = len(tau) - 1
    C = np.zeros((d + 1, d + 1))
    B = np.zeros(d + 1)
    for r in range(d + 1):
        coeff = np.poly1d([1.0])
        for s in range(d + 1):
            if s != r:
                coeff *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        deriv = np.polyder(coeff)
        for j in range(d + 1):
            C[r, j] = deriv(tau[j])
        integ = np.polyint(coeff)
        B[r] = integ(1.0) - integ(0.0)
    return C, B
