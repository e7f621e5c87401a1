"""Algorithm 1 by grid-and-zoom bracketing: the reference of :class:`~.baseline.Algorithm1`'s search.

The cost and the contact test are :class:`~.baseline.Algorithm1`'s; the search over ``s_c``,
its warm starts (each batch from the same batch of the previous estimate) and its chain
tolerance (1e-7) are the grid-and-zoom search's.  The grid over ``[0, L]`` is solved in one batch, its best
``candidates`` points (at least two grid steps apart) are zoomed together, ``rounds`` times with
``zoom`` points over their bracket (one batch per round; each round halves the spacing), and a
parabola through the best zoomed point and its neighbours gives the final point, kept when its
cost is lower.  With the defaults that is 33 chain solves in four batched calls per estimate,
against the two calls of :class:`~.baseline.Algorithm1`'s model steps in a stream; the tests
compare the two estimators and ``bench baseline`` counts their solves and times them.

Reference: Zhang et al., Cable-driven Continuum Robotics: Proprioception via
Proximal-integrated Force Sensing, Algorithm 1.
"""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np

from .._typing import FloatArray
from ..errors import InputError
from ..mechanics.chain import ChainBatch, ChainSolution
from .baseline import Algorithm1, _Problem
from .measurement import MeasurementModel

__all__ = ["GridZoomAlgorithm1"]


class GridZoomAlgorithm1(Algorithm1):
    """Algorithm 1 with the grid-and-zoom search.

    Parameters
    ----------
    model, use_torques, grid, threshold_sigma, candidates, tol
        As :class:`~.baseline.Algorithm1`.
    zoom : int, rounds : int
        Points per zoom round (>= 3) and number of rounds (>= 1); the bracket shrinks from the
        grid step to ``2^-rounds`` of it, and the parabola through the last three points does
        the rest.
    """

    def __init__(
        self,
        model: MeasurementModel,
        use_torques: bool = False,
        grid: int = 12,
        zoom: int = 5,
        rounds: int = 2,
        threshold_sigma: float = 5.0,
        candidates: int = 2,
        tol: float = 1e-7,
    ):
        super().__init__(model, use_torques, grid, threshold_sigma, candidates, tol)
        if int(zoom) < 3 or int(rounds) < 1:
            raise InputError(f"zoom = {zoom!r} and rounds = {rounds!r}: use zoom >= 3 points and rounds >= 1")
        self.zoom = int(zoom)
        self.rounds = int(rounds)

    def _search(self, p: _Problem) -> tuple[float, float, ChainSolution, int, bool]:
        m = self.model
        lay = m.layout

        def evaluate(s: FloatArray, slot: Hashable) -> tuple[FloatArray, ChainBatch]:
            # each batch starts from the same batch of the previous estimate (a stream changes slowly)
            X = np.repeat(lay.pack(p.force, 0.0, p.eta)[None], len(s), axis=0)
            X[:, lay.s_c] = s
            prev = self._warm_batches.get(slot)
            b = m.solve(X, p.tensions, True, prev if prev is not None and len(prev) == len(s) else self._warm)
            self._warm_batches[slot] = b
            return self._residuals(b, p)[1], b

        L = m.chain.length
        s = np.linspace(0.0, L, self.grid)
        c, b = evaluate(s, "grid")
        n_eval = len(s)
        # the best points of the grid (two by default), zoomed together: one batch per round
        order = np.argsort(c)
        cands: list[int] = []
        for i in order:
            if len(cands) == self.candidates or not np.isfinite(c[i]):
                break
            if all(abs(i - j) > 1 for j in cands):
                cands.append(int(i))
        if not cands:
            cands = [int(order[0])]
        lo = np.array([s[max(i - 1, 0)] for i in cands])
        hi = np.array([s[min(i + 1, len(s) - 1)] for i in cands])
        nz = self.zoom
        for r in range(self.rounds):
            zs = np.linspace(lo, hi, nz).T  # (n_cand, nz)
            zc, zb = evaluate(zs.ravel(), ("zoom", r, len(cands)))
            n_eval += zs.size
            zc = zc.reshape(zs.shape)
            k = np.argmin(zc, axis=1)
            step = zs[:, 1] - zs[:, 0]
            best_s = zs[np.arange(len(cands)), k]
            lo, hi = np.maximum(best_s - step, 0.0), np.minimum(best_s + step, L)
        # the best candidate, and a parabola through its best point and neighbours
        ci = int(np.argmin(zc[np.arange(len(cands)), k]))
        kk = int(k[ci])
        row_s, row_c = zs[ci], zc[ci]
        s_best, c_best, sol = row_s[kk], row_c[kk], zb[ci * nz + kk]
        if 0 < kk < nz - 1 and np.all(np.isfinite(row_c[kk - 1 : kk + 2])):
            x0, x1, x2 = row_s[kk - 1 : kk + 2]
            y0, y1, y2 = row_c[kk - 1 : kk + 2]
            den = (x0 - x1) * (x0 - x2) * (x1 - x2)
            a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den
            bb = (x2**2 * (y0 - y1) + x1**2 * (y2 - y0) + x0**2 * (y1 - y2)) / den
            if a > 0:
                sv = float(np.clip(-bb / (2 * a), x0, x2))
                vc, vb = evaluate(np.array([sv]), "vertex")
                n_eval += 1
                if vc[0] <= c_best:
                    s_best, c_best, sol = sv, vc[0], vb[0]
        if not np.isfinite(c_best):  # no candidate solved
            return float("nan"), float("inf"), b[0], n_eval, False
        return float(s_best), float(c_best), sol, n_eval, True
