"""One Newton problem of the exact chain: the kernel's arrays for a topology, a command and loads.

:class:`_Problem` lays out the unknowns ``u`` of the multiple-shooting residual (the body poses,
the friction state of every anchored cable edge, the base tension of each taut
displacement-controlled cable, the contact point ``s_c`` of each free obstacle), packs the
loads into the arrays :mod:`._kernel` reads, and solves ``r(u) = 0`` by Newton
(:meth:`_Problem.newton`) with a forward-difference Jacobian.  :class:`_History` is what a
step carries over from the previous one (friction state, unstretched cable material, slack
flags, the last shape).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._typing import BoolArray, FloatArray
from . import _kernel
from ._topology import Topology
from .loads import TipBand
from .params import ChainParams

#: A fixed load on a body: (body, axial position on it [mm], force [N] (3,), world, surface radius [mm]).
_FixedLoad = tuple[int, float, FloatArray, float]
#: An obstacle of one solve: (body, axial position [mm], point [mm], stiffness [N/mm], s_c [mm], s_c pinned).
_ObstacleSlot = tuple[int, float, FloatArray, float, float, bool]
#: Most substitution sweeps of the friction rows at one trial point (:meth:`_Problem.settle_friction`).
_SETTLE_SWEEPS = 4


@dataclass
class _History:
    z: FloatArray
    lam: FloatArray
    slack: BoolArray
    s: FloatArray
    xzt: FloatArray
    tension: FloatArray
    sig: FloatArray
    s_c: dict[int, float] = field(default_factory=dict)


class _Problem:
    """Kernel arrays for one topology, one command and one set of loads.

    ``out`` holds the kernel's outputs by name (float64 arrays, but ``ld_body``: int64); the
    solver sets ``u``, ``residual``, ``iterations`` and ``converged`` once it has solved.
    """

    out: dict[str, NDArray[Any]]
    u: FloatArray
    residual: float
    iterations: int
    converged: bool

    def __init__(
        self,
        p: ChainParams,
        topo: Topology,
        hist: _History,
        lamref: FloatArray,
        cmd: ArrayLike,
        slack: BoolArray,
        fixed: Sequence[_FixedLoad],
        obst: Sequence[_ObstacleSlot],
        bands: Sequence[TipBand],
    ) -> None:
        self.p, self.topo = p, topo
        nc, ne = p.n_cables, 2 * p.n_joints
        nb = topo.n_bodies
        self.npose = 3 * (nb - 1)
        zidx = np.zeros(nc, np.int64)
        tidx = -np.ones(nc, np.int64)
        k = self.npose
        for c in range(nc):
            zidx[c] = k
            k += 2 * p.anchor[c]
        self.cmd = np.array(cmd, float)
        self.cmd_user = self.cmd.copy()
        for c in range(nc):
            if p.control[c] == "displacement":
                if slack[c]:
                    self.cmd[c] = 0.0
                else:
                    tidx[c] = k
                    k += 1
        self.ob_sidx = -np.ones(len(obst), np.int64)
        for j, o in enumerate(obst):
            if not o[5]:  # s_c free: an unknown; pinned at an end of the robot: fixed there
                self.ob_sidx[j] = k
                k += 1
        self.s_c0 = np.array([o[4] for o in obst], float)
        self.nu = k
        self.zidx, self.tidx = zidx, tidx
        self.fl_body = np.array([f[0] for f in fixed], np.int64)
        self.fl_a = np.array([f[1] for f in fixed], float)
        self.fl_F = np.array([f[2] for f in fixed], float).reshape(-1, 3)
        self.fl_R = np.array([f[3] for f in fixed], float)
        self.ob_body = np.array([o[0] for o in obst], np.int64)
        self.ob_a = np.array([o[1] for o in obst], float)
        self.ob_o = np.array([o[2] for o in obst], float).reshape(-1, 3)
        self.ob_k = np.array([o[3] for o in obst], float)
        self.bd_anchor = np.array([b.anchor for b in bands], float).reshape(-1, 3)
        self.bd_k = np.array([b.stiffness for b in bands], float)
        self.bd_rest = np.array([b.rest_length for b in bands], float)
        self.lamref = lamref
        self.hist = hist
        self.sig = hist.sig.copy()
        nld = nc * (2 * max(p.anchor) + 1) + len(fixed) + len(obst) + len(bands)
        ni = nb - 1
        self.out = dict(
            r=np.zeros(self.nu),
            pose=np.zeros((nb, 3)),
            endpose=np.zeros((ni, 3)),
            Fint=np.zeros((ni, 2)),
            M0=np.zeros(ni),
            mend=np.zeros(ni),
            Tedge=np.zeros((nc, ne)),
            wrap=np.zeros((nc, ne)),
            lam=np.zeros((nc, ne)),
            dx=np.zeros((nc, ne)),
            zd=np.zeros((nc, ne)),
            Tm=np.zeros(nc),
            disp=np.zeros(nc),
            ld_body=np.zeros(nld, np.int64),
            ld_pt=np.zeros((nld, 2)),
            ld_f=np.zeros((nld, 2)),
            ob_pt=np.zeros((len(obst), 3)),
            ob_f=np.zeros((len(obst), 3)),
            bd_f=np.zeros((len(bands), 3)),
            fl_pt=np.zeros((len(fixed), 3)),
            dense=np.zeros((topo.n_dense, 4)),
            bs=np.zeros(nb),
            il=np.zeros(ni),
        )
        self.nld = 0
        self.args = self._args()

    def _args(self) -> tuple[Any, ...]:
        p, t, h, o = self.p, self.topo, self.hist, self.out
        return (
            t.body_s0,
            t.body_len,
            t.chan_body,
            t.int_EI,
            t.int_EA,
            t.int_n,
            t.int_d0,
            p.offset,
            p.cable_EA,
            p.cable_free_length,
            np.array(p.anchor, np.int64),
            p.guide_angle,
            p.exit_direction,
            self.tidx,
            self.zidx,
            self.cmd,
            self.lamref,
            p.edge_mu,
            p.x_ps,
            h.z,
            h.lam,
            self.sig,
            self.fl_body,
            self.fl_a,
            self.fl_F,
            self.fl_R,
            self.ob_body,
            self.ob_a,
            self.ob_o,
            self.ob_k,
            self.ob_sidx,
            self.bd_anchor,
            self.bd_k,
            self.bd_rest,
            float(p.outer_radius),
            o["r"],
            o["pose"],
            o["endpose"],
            o["Fint"],
            o["M0"],
            o["mend"],
            o["Tedge"],
            o["wrap"],
            o["lam"],
            o["dx"],
            o["zd"],
            o["Tm"],
            o["disp"],
            o["ld_body"],
            o["ld_pt"],
            o["ld_f"],
            o["ob_pt"],
            o["ob_f"],
            o["bd_f"],
            o["fl_pt"],
            o["dense"],
            o["bs"],
            o["il"],
        )

    def eval(self, u: FloatArray) -> FloatArray:
        self.nld = _kernel.residual(u, *self.args)
        return self.out["r"].copy()

    def jacobian(self, u: FloatArray, r: FloatArray, J: FloatArray) -> None:
        _kernel.jacobian(u, r, J, self.out["r"], self.args)

    def guess(self) -> FloatArray:
        """Warm start from the last shape, friction state and tensions."""
        u = np.zeros(self.nu)
        h, t = self.hist, self.topo
        for b in range(1, t.n_bodies):
            s = t.body_s0[b]
            u[3 * (b - 1) : 3 * b] = [np.interp(s, h.s, h.xzt[:, j]) for j in range(3)]
        for c in range(self.p.n_cables):
            ne = 2 * self.p.anchor[c]
            u[self.zidx[c] : self.zidx[c] + ne] = h.z[c, :ne]
            if self.tidx[c] >= 0:
                u[self.tidx[c]] = h.tension[c]
        free = self.ob_sidx >= 0
        u[self.ob_sidx[free]] = self.s_c0[free]
        return u

    def s_c(self) -> FloatArray:
        return np.where(self.ob_sidx >= 0, self.u[np.maximum(self.ob_sidx, 0)], self.s_c0)

    def foot_residual(self, j: int) -> float:
        """``(o - p(s_c)) . t(s_c)`` of obstacle ``j`` [mm]: > 0 where the foot lies distal of ``s_c``."""
        b = self.ob_body[j]
        x, z, th = self.out["pose"][b]
        a = self.s_c()[j] - self.topo.body_s0[b] if self.topo.body_len[b] > 0 else 0.0
        px, pz = x + a * np.sin(th), z + a * np.cos(th)
        return float((self.ob_o[j, 0] - px) * np.sin(th) + (self.ob_o[j, 2] - pz) * np.cos(th))

    def s_c_inside(self) -> bool:
        """Whether every obstacle's ``s_c`` is still on the body (channel) or interval (node) it was put on."""
        t = self.topo
        for j, b in enumerate(self.ob_body):
            if self.ob_sidx[j] < 0:
                continue
            s = self.u[self.ob_sidx[j]]
            if t.body_len[b] > 0:
                if not (t.body_s0[b] - 1e-12 <= s <= t.body_s0[b] + t.body_len[b] + 1e-12):
                    return False
            elif not (t.body_s0[b - 1] + t.body_len[b - 1] < s < t.body_s0[b + 1]):
                return False
        return True

    def settle_friction(
        self, u: FloatArray, r: FloatArray, sweeps: int = _SETTLE_SWEEPS
    ) -> tuple[FloatArray, FloatArray]:
        """``u`` with its friction states moved onto their Dahl update at ``u``'s shape and tensions.

        The friction rows ``r_z = z - D(z_prev, dx(u))`` are explicit in the other unknowns but
        for the small dependence of the tensions on ``z`` (through ``exp(-z mu alpha)``, zero
        when ``mu = 0``).  A Newton step predicts ``z`` from ``dx`` linearised at the current
        point, but the Dahl law curves on the scale of ``x_ps``: once a step slides an edge by a
        fair fraction of ``x_ps`` the predicted ``z`` misses its law by ``O((dx / x_ps)^2)``,
        although the shape is much closer to equilibrium.  Substituting ``z <- D(z_prev, dx(u))``
        (a nonlinear Gauss-Seidel sweep on the friction rows, repeated while it lowers them, at
        most ``sweeps`` times; exact in one sweep when ``mu = 0``) removes that miss and leaves
        Newton the rows it linearises well.

        Parameters
        ----------
        u : ndarray, shape (nu,)
            A trial point; ``r`` its residual (the kernel's outputs must be those of ``u``).

        Returns
        -------
        u, r : ndarray, shape (nu,)
            The settled point and its residual (the kernel's outputs are left at it).
        """
        rows = np.concatenate(
            [np.arange(self.zidx[c], self.zidx[c] + 2 * self.p.anchor[c]) for c in range(self.p.n_cables)]
        ).astype(np.int64)
        if rows.size == 0:
            return u, r
        cols = [(c, e) for c in range(self.p.n_cables) for e in range(2 * self.p.anchor[c])]
        ci = np.array([c for c, _ in cols], np.int64)
        ei = np.array([e for _, e in cols], np.int64)
        best_u, best_r = u, r
        for _ in range(sweeps):
            zr = float(np.max(np.abs(best_r[rows])))
            if not np.isfinite(zr) or zr == 0.0:
                break
            un = best_u.copy()
            un[rows] = self.out["zd"][ci, ei]
            rn = self.eval(un)
            if not (np.all(np.isfinite(rn)) and np.max(np.abs(rn[rows])) < zr):
                break
            best_u, best_r = un, rn
        self.eval(best_u)
        return best_u, best_r

    def newton(
        self, u: FloatArray, tol: float, max_iter: int, J: FloatArray | None = None
    ) -> tuple[FloatArray, float, int, FloatArray]:
        """Newton with a forward-difference Jacobian.  A Jacobian ``J`` of an earlier solve of the
        same structure is reused (chord steps) while each step cuts the residual by 4x; otherwise
        it is rebuilt at the current point and a backtracking line search on ``max|r|`` guards the
        step.  A trial point the search would reject is first tried with its friction states
        settled onto their Dahl law (:meth:`settle_friction`): a step that brings the shape
        toward equilibrium while sliding edges by a fraction of ``x_ps`` is otherwise cut to
        a few thousandths and Newton stalls.

        Returns ``u``, the residual max-norm, the iteration count and the last Jacobian.
        """
        r = self.eval(u)
        nrm = float(np.max(np.abs(r)))
        it = 0
        fresh = J is None or J.shape != (self.nu, self.nu)
        if J is None or fresh:
            J = np.zeros((self.nu, self.nu))
        need = fresh
        while nrm > tol and it < max_iter:
            it += 1
            if need:
                self.jacobian(u, r, J)
                fresh, need = True, False
            try:
                du = np.linalg.solve(J, -r)
            except np.linalg.LinAlgError:
                du = np.linalg.lstsq(J, -r, rcond=None)[0]
            step = 1.0
            while True:
                un = u + step * du
                rn = self.eval(un)
                nn = float(np.max(np.abs(rn)))
                if not fresh or (np.isfinite(nn) and nn < nrm):
                    break
                us, rs = self.settle_friction(un, rn)
                ns = float(np.max(np.abs(rs)))
                if np.isfinite(ns) and ns < nrm:
                    un, rn, nn = us, rs, ns
                    break
                if step < 1e-3:
                    break
                step *= 0.5
            if not fresh and not (np.isfinite(nn) and nn < 0.25 * nrm):
                need = True  # the old Jacobian no longer serves: rebuild it here
                continue
            if not np.isfinite(nn):
                break
            u, r, nrm = un, rn, nn
            fresh = False
        self.eval(u)
        return u, nrm, it, J
