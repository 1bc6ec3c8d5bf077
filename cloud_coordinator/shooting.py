"""Stage-wise multiple-shooting transcription of the platoon OCP (for fatrop, or IPOPT).

Same problem as :class:`~cloud_coordinator.ocp.PlatoonOCP` (cost, soft families, hard bounds,
parameters, initial guess and checks are inherited); only the transcription differs:

* one explicit RK4 interval map per interval (``OcpOptions.shooting_substeps`` equal sub-steps,
  controls held), with the smoothed fuel rate integrated as an extra RK4 quadrature state;
* the stage state is ``z_k = [X_k, U_{k-1}]`` (the previous control is carried so that the jerk
  regularisation stays stage-wise), stage controls ``[U_k, S_k]`` (CAV accelerations, then the
  slacks of node k: none at node 0, no U at node N);
* decision vector ``z_0, u_0, z_1, u_1, ..., z_N, u_N``; constraints stage by stage: the
  gap-closing ``z_{k+1} - [F(X_k, U_k), U_k] = 0`` then the soft path rows of node k.

This is the layout fatrop's Riccati-based interior-point method needs (per-stage sizes are
given to it explicitly, :meth:`ShootingOCP.fatrop_structure`); the KKT cost per iteration is then
linear in N and cubic in the stage size, instead of MUMPS' general sparse factorisation.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .dynamics import PlatoonModel, rk4_step
from .ocp import (NlpAssembly, OcpLayout, OcpOptions, OcpTrajectory, PlatoonOCP, _Block,
                  finish_nlp, parameter_vector, radau_scheme)


class ShootingOCP(PlatoonOCP):
    """The platoon OCP by multiple shooting; see the module docstring."""

    eliminates_cav_states = False
    """Every state is a variable at the nodes here (no inner states to eliminate)."""

    def __init__(self, model: PlatoonModel, options: OcpOptions | None = None) -> None:
        super().__init__(model, options)

    def interval_map(self) -> ca.Function:
        """``F(X, U, dt) -> (X_next, fuel_mL)``: RK4 with the smoothed fuel rate as quadrature."""
        mdl, opt = self.model, self.options
        X, U = ca.SX.sym("X", mdl.n_states), ca.SX.sym("U", mdl.n_controls)
        dt = ca.SX.sym("dt")
        q = opt.shooting_substeps
        h = dt / q
        ode = mdl.ode
        fuel_rate = mdl.fuel_function(opt.fuel_smooth_eps, opt.fuel_smooth_eps_accel)

        def f(y):                      # y = (X, fuel): the fuel as an RK4 quadrature
            return ode(y[0], U), fuel_rate(y[0], U)

        xk, fuel = X, 0
        for _ in range(q):
            xk, fuel = rk4_step(f, (xk, fuel), h)
        return ca.Function("platoon_shoot", [X, U, dt], [xk, fuel], ["X", "U", "dt"],
                           ["X_next", "fuel"])

    def _first_stage(self, nlp: NlpAssembly, lay: OcpLayout) -> tuple:
        """Stage 0's state z_0 = [X_0, U_{-1}] (the carried control, fixed to 0 by :meth:`bounds`);
        starts ``self._uprev``."""
        nx, nu = self.model.n_states, self.model.n_controls
        Xk, blk = nlp.var("X_0", nx)
        lay.x.append(blk)
        Up, blk = nlp.var("Uprev_0", nu)
        self._uprev: list[_Block] = [blk]
        return Xk, Up

    def _build(self) -> None:
        mdl, opt = self.model, self.options
        N, nx, nu = opt.n_intervals, mdl.n_states, mdl.n_controls
        fams = self._families()
        F = self.interval_map()
        sym = ca.MX if opt.shooting_symbolic == "MX" else ca.SX
        # the soft rows of one node as a Function of (X, slacks, ahead rear, ahead speed)
        Xs, Ss = ca.SX.sym("X", nx), ca.SX.sym("S", sum(fams.values()))
        ar, av = ca.SX.sym("ar"), ca.SX.sym("av")
        S_sx, off = {}, 0
        for fam_name, size in fams.items():
            S_sx[fam_name] = Ss[off:off + size]
            off += size
        rows_sx = self.node_rows(Xs, S_sx, ar, av)
        node_fn = ca.Function("platoon_node", [Xs, Ss, ar, av],
                              [ca.vertcat(*[r[0] for r in rows_sx])])
        node_lo, node_hi = [], []
        for expr, lo, hi in rows_sx:
            node_lo.extend(np.broadcast_to(lo, (expr.shape[0],)).tolist())
            node_hi.extend(np.broadcast_to(hi, (expr.shape[0],)).tolist())
        P, dt, ahead_rear, ahead_speed = parameter_vector(sym, N)
        lay = OcpLayout(s={k: [] for k in fams})
        nlp = NlpAssembly(sym)
        nx_stage, nu_stage, ng_stage = [], [], []
        fuel = penalty = reg = 0
        Xk, Up = self._first_stage(nlp, lay)
        for k in range(N + 1):
            nx_stage.append(nx + nu)
            n_u = 0
            Uk = None
            if k < N:
                Uk, reg_k = nlp.control(k, nu, lay, opt, dt, Up if k > 0 else None)
                reg = reg + reg_k
                n_u += nu
            S = {}
            if k > 0:
                S, pen = nlp.slacks(fams, k, lay, opt)
                penalty = penalty + pen
                n_u += sum(fams.values())
            nu_stage.append(n_u)
            if k < N:
                Xn_expr, fuel_k = F(Xk, Uk, dt)
                fuel = fuel + fuel_k
                Xn, blk = nlp.var(f"X_{k + 1}", nx)
                lay.x.append(blk)
                Upn, blk = nlp.var(f"Uprev_{k + 1}", nu)
                self._uprev.append(blk)
                nlp.rows([(ca.vertcat(Xn - Xn_expr, Upn - Uk), 0.0, 0.0)])
            rows = [] if k == 0 else [
                (node_fn(Xk, ca.vertcat(*S.values()), ahead_rear[k], ahead_speed[k]), node_lo,
                 node_hi)]
            ng_stage.append(nlp.rows(rows))
            if k < N:
                Xk, Up = Xn, Upn
        lay.z = [[] for _ in range(N)]
        finish_nlp(self, lay, nlp, Xk, P, fuel, penalty, reg, [0.0, 1.0], fams)
        self._structure = {"N": N, "nx": nx_stage, "nu": nu_stage, "ng": ng_stage}

    # --- structure and vectors ---------------------------------------------------------------
    def fatrop_structure(self) -> dict:
        """``{"N", "nx", "nu", "ng"}`` per stage (lists of length N+1) for fatrop's manual mode."""
        s = self._structure
        return {"N": s["N"], "nx": list(s["nx"]), "nu": list(s["nu"]), "ng": list(s["ng"])}

    @property
    def equality(self) -> list[bool]:
        return [bool(lo == hi) for lo, hi in zip(self._lbg, self._ubg)]

    def bounds(self, x_init: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lbx, ubx = PlatoonOCP.bounds(self, x_init)
        b0 = self._uprev[0]
        lbx[b0.start:b0.start + b0.size] = 0.0       # no jerk term at k = 0: fix the carry
        ubx[b0.start:b0.start + b0.size] = 0.0
        return lbx, ubx

    def pack(self, traj: OcpTrajectory) -> np.ndarray:
        w = PlatoonOCP.pack(self, traj)          # states, controls, slacks
        for k, blk in enumerate(self._uprev[1:]):  # the carried previous controls
            w[blk.start:blk.start + blk.size] = traj.controls[k]
        return w

    def unpack(self, w: np.ndarray) -> OcpTrajectory:
        return OcpTrajectory(*self.unpack_nodes(w), None)


class StagewiseCollocationOCP(PlatoonOCP):
    """Radau collocation laid out stage-wise for fatrop (same NLP as :class:`PlatoonOCP`).

    Stage k: state ``z_k = [X_k, U_{k-1}]``; controls ``[U_k, Z_k1 .. Z_kd, S_k]`` (the
    collocation states of interval k, the last one being the end point, then the slacks of
    node k); gap-closing ``z_{k+1} - [Z_kd, U_k] = 0``; path rows: the collocation equations of
    interval k, then the soft rows of node k. Stage N: ``z_N`` and ``S_N``, the soft rows of N.
    """

    eliminates_cav_states = False
    """fatrop's stage-wise layout keeps every inner state a variable."""

    def _build(self) -> None:
        mdl, opt = self.model, self.options
        N, nx, nu = opt.n_intervals, mdl.n_states, mdl.n_controls
        d = opt.collocation_degree
        fams = self._families()
        tau, C, B = radau_scheme(d)
        ode = mdl.ode
        P, dt, ahead_rear, ahead_speed = parameter_vector(ca.SX, N)
        fuel_rate = mdl.fuel_function(opt.fuel_smooth_eps, opt.fuel_smooth_eps_accel)
        lay = OcpLayout(s={k: [] for k in fams})
        self._zend: list[_Block] = []
        nlp = NlpAssembly()
        nx_stage, nu_stage, ng_stage = [], [], []
        fuel = penalty = reg = 0
        Xk, Up = ShootingOCP._first_stage(self, nlp, lay)
        for k in range(N + 1):
            nx_stage.append(nx + nu)
            n_u = 0
            path = []
            if k < N:
                Uk, reg_k = nlp.control(k, nu, lay, opt, dt, Up if k > 0 else None)
                reg = reg + reg_k
                n_u += nu
                Z, zblocks = [], []
                for j in range(1, d + 1):
                    Zj, blk = nlp.var(f"Z_{k}_{j}", nx)
                    Z.append(Zj)
                    zblocks.append(blk)
                    n_u += nx
                lay.z.append(zblocks[:-1])
                self._zend.append(zblocks[-1])
                pts = [Xk] + Z
                for j in range(1, d + 1):
                    xp = sum(C[r, j] * pts[r] for r in range(d + 1))
                    path.append((xp - dt * ode(pts[j], Uk), 0.0, 0.0))
                    fuel = fuel + dt * B[j] * fuel_rate(pts[j], Uk)
            if k > 0:
                S, pen = nlp.slacks(fams, k, lay, opt)
                penalty = penalty + pen
                n_u += sum(fams.values())
                path.extend(self.node_rows(Xk, S, ahead_rear[k], ahead_speed[k]))
            nu_stage.append(n_u)
            if k < N:
                Xn, blk = nlp.var(f"X_{k + 1}", nx)
                lay.x.append(blk)
                Upn, blk = nlp.var(f"Uprev_{k + 1}", nu)
                self._uprev.append(blk)
                nlp.rows([(ca.vertcat(Xn - Z[-1], Upn - Uk), 0.0, 0.0)])
            ng_stage.append(nlp.rows(path))
            if k < N:
                Xk, Up = Xn, Upn
        finish_nlp(self, lay, nlp, Xk, P, fuel, penalty, reg, tau, fams)
        self._structure = {"N": N, "nx": nx_stage, "nu": nu_stage, "ng": ng_stage}

    fatrop_structure = ShootingOCP.fatrop_structure
    equality = ShootingOCP.equality
    bounds = ShootingOCP.bounds

    def pack(self, traj: OcpTrajectory) -> np.ndarray:
        w = ShootingOCP.pack(self, traj)
        for k, zblks in enumerate(self.layout.z):
            for j, blk in enumerate(zblks):
                if traj.inner is not None:
                    val = traj.inner[k, j]
                else:
                    t = self.tau[j + 1]
                    val = (1 - t) * traj.states[k] + t * traj.states[k + 1]
                w[blk.start:blk.start + blk.size] = val
        for k, blk in enumerate(self._zend):
            w[blk.start:blk.start + blk.size] = traj.states[k + 1]
        return w

    def unpack(self, w: np.ndarray) -> OcpTrajectory:
        w = np.asarray(w, float).reshape(-1)
        d = self.options.collocation_degree
        inner = np.array([[blk.take(w) for blk in zb] for zb in self.layout.z]).reshape(
            len(self.layout.z), d - 1, self.model.n_states)
        return OcpTrajectory(*self.unpack_nodes(w), inner)
