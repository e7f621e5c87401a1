"""The paper's Algorithm 1: contact location by a 1-D search over ``s_c`` (B9, B10).

Given the measured tensions, the decoupled contact force ``F^C`` (step 1,
:mod:`bayes_proprio.models.decoupling`) and the encoder displacements, the force-mode chain is solved
for candidate contact locations, and ``s_c`` minimises the cable-length mismatch

.. math::  J(s_c) = |r(s_c)|^2 = \\sum_a w_a \\, (L^s_a - L^c_a(s_c))^2
           \\quad (\\text{slack cables drop out}),

optionally plus the mismatch of the contact moment about the sensor (the torque channels,
``use_torques=True``), ``w`` the inverse noise variances.  The cost can have several minima along
the backbone, so it is bracketed globally: evaluated on a grid over ``[0, L]`` in one batched
solve, whose local minima (the best ``candidates`` of them) each bracket a minimiser between their
grid neighbours.  Each bracket is then refined by successive quadratic models of the residual
*vector* ``r`` (:func:`~.residual_search.quadratic_residual_minimum`), all candidates in one
batched solve per step, until the model's minimiser lies within ``s_tol`` of the best solved point.
In a stream the search also solves, in the grid's batch, a three-point stencil about the previous
estimate: when that estimate lies in the new best bracket (the contact moved less than a grid
step), one more solve usually closes the search.  Below a force threshold derived from the
decoupling's noise the contact is reported absent and only the shape is returned (``s_c``
undefined).

Reference: Zhang et al., Cable-driven Continuum Robotics: Proprioception via
Proximal-integrated Force Sensing, Algorithm 1.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..mechanics.chain import ChainBatch, ChainModel, ChainSolution, SolveStatus
from .decoupling import cable_jacobian
from .measurement import MeasurementModel
from .residual_search import quadratic_residual_minimum

__all__ = ["Algorithm1", "BaselineEstimate", "OnsetPrior", "onset_prior"]

#: Half-width of the three-point stencil that starts a refinement [mm]: wide against the chain's
#: solve error (displacements to ~1e-5 mm), narrow against the element lengths (~1 mm).
STENCIL_MM = 0.1
_CONVERGED = int(SolveStatus.CONVERGED)
#: Two contact locations closer than this [mm] are the same point of the search.
_SAME_MM = 1e-6


@dataclass(frozen=True)
class BaselineEstimate:
    """Output of :class:`Algorithm1`.

    Attributes
    ----------
    in_contact : bool
    force : (3,)   contact force [N], base frame (the decoupled F^C)
    s_c : float    contact location [mm] (NaN without contact, or when no chain solve of the
        search converged)
    theta_c : float  contact direction about the backbone [rad]
    cost : float   the minimised mismatch (weighted, dimensionless)
    solution : ChainSolution  the shape at the estimate
    evaluations : int  chain solves used
    search_converged : bool  the search's last model step was within ``s_tol`` of ``s_c``
        (always true without contact)
    """

    in_contact: bool
    force: np.ndarray
    s_c: float
    theta_c: float
    cost: float
    solution: ChainSolution
    evaluations: int
    search_converged: bool = True


@dataclass(frozen=True)
class _Problem:
    """One estimate's data: tensions (n_cab,) [N], force (3,) base frame [N], friction state
    (n_cab,), encoder displacements (n_cab,) [mm], decoupled contact moment (3,) [N*mm], slack
    mask (n_cab,)."""

    tensions: np.ndarray
    force: np.ndarray
    eta: np.ndarray
    displacements: np.ndarray
    moment: np.ndarray
    slack: np.ndarray
    any_slack: bool


class Algorithm1:
    """The baseline estimator.

    Parameters
    ----------
    model : MeasurementModel
        Its chain, contact side and noise are used (the decoupling noise sets the threshold).
    use_torques : bool
        Add the contact-moment mismatch to the cost.
    grid : int
        Grid points over the backbone for the global bracketing (>= 3).
    threshold_sigma : float
        Contact threshold: the Mahalanobis norm of ``F^C`` under the decoupled force's noise
        covariance (F/T noise plus the tension noise through the cable exits), in sigmas.
    candidates : int
        How many local minima of the grid are refined (in the same batches).
    tol : float
        Residual tolerance of the search's chain solves (default 1e-6: displacements to about
        1e-5 mm, a five-hundredth of the displacement noise of the presets, 5e-3 mm, and ``s_c``
        to about 1e-3 mm).
    s_tol : float
        The search stops when the residual model's minimiser lies within ``s_tol`` [mm] of the
        best solved point, which is returned (default 0.01 mm, a tenth of the estimate's spread
        under the presets' sensor noise; see docs/baseline.md).
    max_steps : int
        Refinement steps after the grid; a search that has not met ``s_tol`` by then returns its
        best point with ``search_converged = False``.

    Notes
    -----
    Every solve is warm-started: the grid's batch from the previous estimate's grid batch, a
    refinement from the nearest solved point.  The estimator keeps this state between calls, so
    one instance serves one stream.
    """

    def __init__(
        self,
        model: MeasurementModel,
        use_torques: bool = False,
        grid: int = 12,
        threshold_sigma: float = 5.0,
        candidates: int = 2,
        tol: float = 1e-6,
        s_tol: float = 1e-2,
        max_steps: int = 8,
    ):
        if int(grid) < 3:
            raise InputError(f"Algorithm1 grid = {grid!r} points cannot bracket a minimum; use at least 3")
        if int(candidates) < 1:
            raise InputError(f"Algorithm1 candidates = {candidates!r}; refine at least 1 grid minimum")
        if not (np.isfinite(s_tol) and s_tol > 0):
            raise InputError(f"Algorithm1 s_tol = {s_tol!r} mm must be a positive length, e.g. 0.01 mm")
        if int(max_steps) < 1:
            raise InputError(f"Algorithm1 max_steps = {max_steps!r}; allow at least 1 refinement step")
        # its own chain: the search's tolerance and a Jacobian cache that the search's jumps
        # along the backbone do not share with a filter's sigma points
        model = MeasurementModel(
            ChainModel(
                model.design, tol=tol, max_iterations=model.chain.max_iterations, max_contacts=model.chain.max_contacts
            ),
            use_torques=model.use_torques,
            side=model.side,
            noise=model.noise_model,
        )
        self.model = model
        self.use_torques = bool(use_torques) and model.use_torques
        self.grid = int(grid)
        self.candidates = int(candidates)
        self.s_tol = float(s_tol)
        self.max_steps = int(max_steps)
        R = model.noise(("displacement", "force", "moment") if model.use_torques else ("displacement", "force"))
        nc = model.chain.n_cables
        self._w_disp = 1.0 / np.diag(R)[:nc]
        self._w_mom = 1.0 / np.diag(R)[nc + 3 : nc + 6] if self.use_torques else None
        self._sqrt_w_disp = np.sqrt(self._w_disp)
        self._sqrt_w_mom = None if self._w_mom is None else np.sqrt(self._w_mom)
        # the cables' moments about the sensor (decoupling): moment of F^C = M - J_M T
        self._J_moment = cable_jacobian(model.design)[3:]
        # the contact test is a Mahalanobis distance under the decoupled force's noise
        self._force_info = np.linalg.inv(R[nc : nc + 3, nc : nc + 3])
        self.threshold_sigma = float(threshold_sigma)
        self._grid_s = np.linspace(0.0, model.chain.length, self.grid)
        self._grid_list = self._grid_s.tolist()
        self._R_s = np.asarray(model.design.ft_sensor.rotation, float)
        self._ones = np.ones(nc)
        self._warm: ChainSolution | None = None
        self._warm_batches: dict[Hashable, ChainBatch] = {}  # warm starts per batch size or search stage
        self._s_prev = float("nan")

    # ------------------------------------------------------------------ the cost
    def _residuals(self, batch: ChainBatch, p: _Problem) -> tuple[np.ndarray, np.ndarray]:
        """Weighted residuals (B, m) and costs (B,) of solved states; a solve that did not
        converge costs infinity (its residual row is NaN)."""
        nc = len(self._sqrt_w_disp)
        r = np.empty((len(batch), nc + (3 if self._sqrt_w_mom is not None else 0)))
        np.multiply(batch.displacements - p.displacements, self._sqrt_w_disp, out=r[:, :nc])
        if p.any_slack:
            r[:, :nc][:, p.slack] = 0.0
        if self._sqrt_w_mom is not None:
            # every entry has the same (measured) tensions, so the cables' moment is one row
            moment = p.moment + self._J_moment @ batch.tensions[0]
            np.multiply(batch.wrench[:, 3:] - moment, self._sqrt_w_mom, out=r[:, nc:])
        c = np.einsum("ij,ij->i", r, r)
        ok = batch.status == _CONVERGED
        if not ok.all():
            r[~ok] = np.nan
            c[~ok] = np.inf
        return r, c

    def _solve(self, p: _Problem, s: np.ndarray, warm: ChainSolution | ChainBatch | np.ndarray | None) -> ChainBatch:
        B = len(s)
        return self.model.chain.solve_force_arrays(
            np.repeat(p.tensions[None], B, axis=0),
            np.repeat(p.force[None], B, axis=0),
            s,
            np.repeat(p.eta[None], B, axis=0),
            np.ones(B, dtype=bool),
            self.model.side,
            warm,
        )

    def _stencil(self, s: float) -> list[float]:
        """Three points ``s - d, s, s + d`` [mm] (``d`` = :data:`STENCIL_MM`), shifted into ``[0, L]``."""
        d = STENCIL_MM
        lo = min(max(s - d, 0.0), self.model.chain.length - 2.0 * d)
        return [lo, lo + d, lo + 2.0 * d]

    def _lead_stencil(self) -> list[float]:
        """The stencil about the previous estimate (none before the first), without the points
        the grid has already."""
        if not math.isfinite(self._s_prev):
            return []
        return [t for t in self._stencil(self._s_prev) if min([abs(g - t) for g in self._grid_list]) > _SAME_MM]

    # ------------------------------------------------------------------ estimate
    def estimate(
        self, tensions: np.ndarray, contact_wrench: np.ndarray, displacements: np.ndarray, eta: np.ndarray | None = None
    ) -> BaselineEstimate:
        """One estimate.

        Parameters
        ----------
        tensions : (n_cab,) [N]
        contact_wrench : (6,) decoupled contact wrench, sensor frame [N, N*mm]
        displacements : (n_cab,) encoder displacements [mm]
        eta : (n_cab,) friction state to assume (default +1; the regime detector's pinned values
            with 0 for stuck cables is the usual choice), clipped to [-1, 1]
        """
        chain = self.model.chain
        wc = np.asarray(contact_wrench, float)
        Fs = wc[:3]
        eta = self._ones if eta is None else np.clip(np.asarray(eta, float), -1.0, 1.0)
        disp = np.asarray(displacements, float)
        T = np.asarray(tensions, float)
        slack = T <= 0.0
        if float(Fs @ self._force_info @ Fs) < self.threshold_sigma * abs(self.threshold_sigma):
            sol = chain.solve_force(T, eta=eta, warm=self._warm)
            self._warm = sol
            return BaselineEstimate(
                False,
                np.zeros(3),
                float("nan"),
                float("nan"),
                float(((sol.displacements - disp) ** 2 * self._w_disp)[~slack].sum()),
                sol,
                1,
            )
        p = _Problem(T, self._R_s.T @ Fs, eta, disp, wc[3:], slack, bool(slack.any()))
        s_best, c_best, sol, n_eval, converged = self._search(p)
        self._warm = sol
        if np.isfinite(c_best):
            self._s_prev = s_best
        return BaselineEstimate(True, p.force, s_best, float(sol.theta_c[0]), c_best, sol, n_eval, converged)

    def _search(self, p: _Problem) -> tuple[float, float, ChainSolution, int, bool]:
        """The global bracketing and the refinement: ``(s_c, cost, solution, solves, converged)``.

        All solved points are kept in flat lists (location, cost, batch and entry) and one array
        of residuals; a bracket is an interval over them.
        """
        sg = self._grid_s
        G = len(sg)
        s0 = np.array(self._grid_list + self._lead_stencil())
        prev = self._warm_batches.get(len(s0))
        b = self._solve(p, s0, prev if prev is not None else self._warm)
        self._warm_batches[len(s0)] = b
        Rm, c0 = self._residuals(b, p)
        S, C = s0.tolist(), c0.tolist()
        where = [(b, k) for k in range(len(S))]
        brackets = self._grid_brackets(C[:G])
        if not brackets:  # no grid point solved
            return float("nan"), float("inf"), b[0], len(S), False
        done = [False] * len(brackets)
        converged = [False] * len(brackets)
        for _ in range(self.max_steps):
            new: list[float] = []
            warm_from: list[int] = []
            for j, (lo, hi) in enumerate(brackets):
                if done[j]:
                    continue
                pts, src, ok = self._next_points(S, Rm, C, lo, hi)
                if pts is None:
                    done[j], converged[j] = True, ok
                    continue
                new.extend(pts)
                warm_from.extend([src] * len(pts))
            if not new:
                break
            warm: ChainSolution | np.ndarray
            if len(new) == 1:
                wb, wk = where[warm_from[0]]
                warm = wb[wk]
            else:
                warm = np.stack([where[i][0].q[where[i][1]] for i in warm_from])
            b = self._solve(p, np.asarray(new), warm)
            Rn, cn = self._residuals(b, p)
            where.extend((b, k) for k in range(len(new)))
            S.extend(new)
            C.extend(cn.tolist())
            Rm = np.concatenate([Rm, Rn])
        # the best point over the brackets (the grid's best if every refinement failed)
        ib = min(range(len(C)), key=C.__getitem__)
        sb = S[ib]
        jb = min(range(len(brackets)), key=lambda j: max(brackets[j][0] - sb, sb - brackets[j][1], 0.0))
        wb, wk = where[ib]
        return sb, C[ib], wb[wk], len(S), converged[jb] and math.isfinite(C[ib])

    def _grid_brackets(self, c: list[float]) -> list[tuple[float, float]]:
        """The best ``candidates`` local minima of the grid costs ``c`` (the ends count), each
        with its bracket ``(lo, hi)`` [mm] between its grid neighbours."""
        sg = self._grid_list
        G = len(sg)
        inf = math.inf
        minima = [
            i
            for i in range(G)
            if c[i] < inf and c[i] <= (c[i - 1] if i > 0 else inf) and c[i] <= (c[i + 1] if i < G - 1 else inf)
        ]
        minima.sort(key=c.__getitem__)
        return [(sg[max(i - 1, 0)], sg[min(i + 1, G - 1)]) for i in minima[: self.candidates]]

    def _next_points(
        self, S: list[float], Rm: np.ndarray, C: list[float], lo: float, hi: float
    ) -> tuple[list[float] | None, int, bool]:
        """The next points to solve in the bracket ``[lo, hi]`` and the index of the solved point
        to warm-start them from; ``(None, _, converged)`` when the bracket is done.

        The model goes through the best solved point and its neighbours along the backbone; where
        the best point has a neighbour on each side, the minimiser lies between them (the cost
        being unimodal in a grid bracket), which bounds the step as in Brent's method.  A model
        step onto an already solved point falls back to a golden-section step.
        """
        m_lo, m_hi = lo - 2.0 * STENCIL_MM, hi + 2.0 * STENCIL_MM
        idx = sorted([i for i, x in enumerate(S) if m_lo <= x <= m_hi and C[i] < math.inf], key=S.__getitem__)
        # a location solved twice (a grid point reached again) counts once, with its lower cost
        keep = [idx[0]] if idx else []
        for i in idx[1:]:
            if S[i] - S[keep[-1]] > _SAME_MM:
                keep.append(i)
            elif C[i] < C[keep[-1]]:
                keep[-1] = i
        idx = keep
        n = len(idx)
        if n == 0:
            return None, -1, False
        ib = min(idx, key=C.__getitem__)
        k = idx.index(ib)
        s_b = S[ib]
        if n < 3:
            # too few points for a model (a bracket at the grid's end): a stencil at the best one
            pts = [t for t in self._stencil(s_b) if min([abs(x - t) for x in S]) > _SAME_MM]
            return (pts, ib, False) if pts else (None, -1, False)
        left = max(lo, S[idx[k - 1]]) if k > 0 else lo
        right = min(hi, S[idx[k + 1]]) if k < n - 1 else hi
        j0 = min(max(k - 1, 0), n - 3)
        three = idx[j0 : j0 + 3]
        s_min, _ = quadratic_residual_minimum([S[i] for i in three], Rm[three], left, right)
        if abs(s_min - s_b) <= self.s_tol:
            return None, -1, True
        d = [abs(x - s_min) for x in S]
        j = d.index(min(d))
        if d[j] <= 0.5 * self.s_tol:
            # the model points at a solved point that is not the best (a kink between elements):
            # a golden-section step into the larger side of the bracket instead
            far = right if right - s_b >= s_b - left else left
            s_min = s_b + 0.381966 * (far - s_b)
            if abs(s_min - s_b) <= self.s_tol:
                return None, -1, True
            d = [abs(x - s_min) for x in S]
            j = d.index(min(d))
        if d[j] > 4.0 * STENCIL_MM:
            # far from every solved point (a bracket from the grid alone): a fresh stencil there
            return self._stencil(s_min), j, False
        return [s_min], j, False


@dataclass(frozen=True)
class OnsetPrior:
    """The state's restart at a contact onset from Algorithm 1 (the filters' and the smoother's).

    Attributes
    ----------
    force : ndarray (3,)   Algorithm 1's force, base frame [N]
    force_cov : ndarray (3, 3)   its covariance [N^2]: the decoupled force's single-sample
        noise, rotated into the base frame, plus ``force_var`` on the diagonal
    s_c : float   Algorithm 1's contact location [mm]
    s_c_var : float   its variance [mm^2]
    """

    force: np.ndarray
    force_cov: np.ndarray
    s_c: float
    s_c_var: float


def onset_prior(
    model: MeasurementModel, estimate: BaselineEstimate, force_var: float = 1e-4, s_c_sigma: float | None = None
) -> OnsetPrior:
    """The prior a contact starts from, given Algorithm 1's ``estimate`` (in contact).

    At onset the force is just above the noise and Algorithm 1's ``s_c`` weakly determined: the
    force starts with the single F/T sample's covariance ``R_s^T R_F(1) R_s + force_var I`` (``R_s``
    the F/T sensor's rotation), ``s_c`` by default with the spread of a uniform distribution over
    the backbone, ``L^2 / 12`` (``s_c_sigma`` [mm] replaces it).
    """
    R_s = model.design.ft_sensor.rotation
    cov = R_s.T @ model.noise(("force",), n_ft=1) @ R_s + np.eye(3) * force_var
    L = model.layout.length
    s_var = L**2 / 12.0 if s_c_sigma is None else float(s_c_sigma) ** 2
    return OnsetPrior(np.asarray(estimate.force, float), cov, float(estimate.s_c), s_var)
