"""The shape of a solved chain and its internals (private; a base of
:class:`~bayes_proprio.mechanics.chain.ChainModel`).

:meth:`ChainShape.planar_nodes` chains the element frames of a design-layout solution (M9),
:meth:`ChainShape.backbone` samples the backbone between them (straight channels, Hermite
beams), and :meth:`ChainShape.element_loads` recomputes the call-layout internals of a solution
(the loads on every element, the cable spans, the contact points, the residual) for
diagnostics and tests.  Lengths in mm, forces in N, moments in N*mm, angles in rad.
"""

from __future__ import annotations

import numpy as np

from .._typing import FloatArray, IntArray
from ..design import RobotDesign
from . import _kernel, external
from ._design_arrays import DesignArrays
from .kinematics import hermite_points
from .solution import ChainSolution

__all__ = ["ChainShape"]


class ChainShape:
    """The shape methods of :class:`~bayes_proprio.mechanics.chain.ChainModel`, which sets the
    attributes declared here."""

    design: RobotDesign
    n_cables: int
    n_elements: int
    n_joints: int
    _arrays: DesignArrays
    _el: FloatArray

    def planar_nodes(self, q: FloatArray) -> FloatArray:
        """Planar node frames ``(x, z, phi)`` from design-layout ``q``, shape (n_el + 2, 3)."""
        el = self._el
        out = np.zeros((self.n_elements + 2, 3))
        x = z = ph = 0.0
        for j in range(self.n_elements):
            L, pre = el[j, 0], el[j, 1]
            c, s = np.cos(ph), np.sin(ph)
            x, z = x + s * pre, z + c * pre
            r, zz = q[j, 0] * L, L * (1.0 + q[j, 2])
            x, z, ph = x + c * r + s * zz, z - s * r + c * zz, ph + q[j, 1]
            out[j + 1] = (x, z, ph)
        c, s = np.cos(ph), np.sin(ph)
        out[-1] = (x + s * self.design.tip_length, z + c * self.design.tip_length, ph)
        return out

    def backbone(self, q: FloatArray, points_per_element: int = 5) -> FloatArray:
        """Backbone points (n, 3) [mm] from design-layout ``q``: channels straight, beams Hermite."""
        nodes = self.planar_nodes(q)
        pts = [np.zeros(2)]
        for j in range(self.n_elements):
            L, pre = self._el[j, 0], self._el[j, 1]
            x0, z0, ph = nodes[j]
            c, s = np.cos(ph), np.sin(ph)
            bx, bz = x0 + s * pre, z0 + c * pre
            if pre > 0:
                pts.append(np.array([bx, bz]))
            loc = hermite_points(L, q[j, 0] * L, L * (1 + q[j, 2]), q[j, 1], points_per_element + 1)[1:]
            pts.extend(np.column_stack([bx + c * loc[:, 0] + s * loc[:, 1], bz - s * loc[:, 0] + c * loc[:, 1]]))
        pts.append(nodes[-1, :2])
        p = np.asarray(pts)
        return np.column_stack([p[:, 0], np.zeros(len(p)), p[:, 1]])

    def element_loads(self, solution: ChainSolution) -> dict[str, FloatArray | IntArray]:
        """Recompute the call-layout internals of a solution (for diagnostics and tests).

        Returns a dict with ``kin`` (ncall, 10), ``span`` (n_cab, n_joints, 7), ``tch``, ``tsp``,
        ``pc`` (K, 4), ``eload`` (ncall, 3), the layout ``cl`` (ncall, 7), ``fidx``, ``body`` and
        ``zl`` (K,), the BCM ``residual``, and ``external`` (6,), the resultant of the tip wrench,
        the weights and the removed disk-normal forces about the base origin (base frame).
        """
        b, i = solution._batch, solution._i
        inp = b.inputs
        nc, nj = self.n_cables, self.n_joints
        K = inp["force"].shape[1]
        cl = np.zeros((self.n_elements + K, 7))
        fidx = np.zeros((nj, 2), np.int64)
        body = np.zeros(K, np.int64)
        zl = np.zeros(K)
        ncall = _kernel.layout(
            self._el,
            self.n_elements,
            nj,
            self.design.tip_length,
            inp["in_contact"][i],
            inp["s_c"][i],
            cl,
            fidx,
            body,
            zl,
        )
        x = b.call_unknowns[i].copy()
        res = np.zeros_like(x)
        kin = np.zeros((self.n_elements + K, 10))
        span = np.zeros((nc, nj, 7))
        tch = np.zeros((nc, nj + 1))
        tsp = np.zeros((nc, nj))
        pc = np.zeros((K, 4))
        cab_out = np.zeros((nc, 4))
        eload = np.zeros((self.n_elements + K, 3))
        ext_out = np.zeros(6)
        crad = np.zeros(K)
        _kernel.contact_radii(self._arrays.bod, inp["s_c"][i], inp["in_contact"][i], crad)
        F = np.where(inp["in_contact"][i][:, None], inp["force"][i], 0.0)
        tw = inp["tip_wrench"][i if len(inp["tip_wrench"]) > 1 else 0]
        extra = bool(external.has_extra_loads(self._arrays.opts, tw))
        xl = np.zeros((self.n_elements + K, 3)) if extra else None
        _kernel.residual(
            x,
            0,
            ncall,
            cl,
            fidx,
            nj,
            self._arrays.ch_len,
            self._arrays.cab,
            self._arrays.mu,
            self._arrays.comp,
            self._arrays.xi,
            self.design.material.E_A,
            self.design.material.E_M,
            b.tensions[i],
            inp["eta"][i],
            F,
            body,
            zl,
            crad,
            inp["side"][i],
            np.zeros(nc),
            self._arrays.opts,
            self._arrays.bod,
            tw,
            extra,
            res,
            kin,
            span,
            tch,
            tsp,
            pc,
            cab_out,
            eload,
            xl,
            ext_out,
        )
        return dict(
            kin=kin[:ncall],
            span=span,
            tch=tch,
            tsp=tsp,
            pc=pc,
            eload=eload[:ncall],
            cl=cl[:ncall],
            body=body,
            zl=zl,
            residual=res[: 3 * ncall],
            fidx=fidx,
            external=ext_out,
        )
