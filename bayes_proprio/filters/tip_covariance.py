r"""Covariance of the tip position after a filter update, from the shape the update solved.

The tip ``p = g(x)`` is a function of the state through the chain (the same solves that
predict the measurements give it).  Treated as an unobserved output of the update, its
posterior covariance follows from the joint Gaussian of state and tip:

UKF (the unscented transform of the shape, on the update's prior sigma points
:math:`\mathcal X_i` with weights :math:`W^m, W^c`):

.. math::
    \bar p = \sum_i W^m_i\, g(\mathcal X_i),\quad
    P_{pp} = \sum_i W^c_i (g(\mathcal X_i) - \bar p)(\cdot)^T,\quad
    P_{xp} = \sum_i W^c_i (\mathcal X_i - x^-)(g(\mathcal X_i) - \bar p)^T,

.. math::
    G = P_{xp}^T (P^-)^{-1},\qquad P_{pp}^+ = P_{pp} - G\,(P^- - P^+)\,G^T

(the conditioning on the measurement removes from the tip what it removes from the state it
depends on; with the tip appended to the measured outputs this is exactly the Kalman
conditional, Sarkka 2013, Sec. 5.5).

EKF (the unscented transform of the shape on its posterior, :class:`PosteriorTipTransform`:
the sigma points :math:`\mathcal X_i^+` of :math:`(x^+, P^+)`, solved through the chain in one
batch, and the same sums with nothing left to condition on):

.. math::
    \bar p = \sum_i W^m_i\, g(\mathcal X^+_i),\qquad
    P_{pp}^+ = \sum_i W^c_i (g(\mathcal X^+_i) - \bar p)(\cdot)^T,

or, with ``FilterOptions(tip_covariance="linearised")``, its own linearisation, the Jacobian of
the tip by the update's forward differences:

.. math::  P_{pp}^+ = J_p P^+ J_p^T.

Both are conditional on the measured tensions, the model's input and not a state.  The tension
sensors' noise moves the tip too; the filter adds its share

.. math::  P_{pp} \mathrel{+}= S_T\, \sigma_T^2\, S_T^T,\qquad S_T = \partial p / \partial T

(forward differences at the mean, refreshed with the displacement sensitivity; a slack cable's
input is 0 whatever its sensor reads and adds nothing).

Units: mm^2, base frame; shape (3, 3).  The chain is planar (x-z), so the y row and column
are zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints

from .._typing import FloatArray
from ..errors import InputError
from ..mechanics.chain import ChainBatch, ChainModel, ChainSolution
from .ukf import merwe_sigma_points, rows_that_move

if TYPE_CHECKING:
    from ..models.measurement import MeasurementModel
    from ..models.state import StateLayout

__all__ = [
    "PosteriorTipTransform",
    "linearised_tip_covariance",
    "tension_tip_sensitivity",
    "unscented_tip_covariance",
]


def unscented_tip_covariance(
    sigmas: FloatArray,
    tips: FloatArray,
    Wm: FloatArray,
    Wc: FloatArray,
    P_prior: FloatArray | None = None,
    P_post: FloatArray | None = None,
) -> FloatArray:
    """Posterior tip covariance (3, 3) [mm^2] from sigma points (N, n) and their tips (N, 3).

    With ``P_prior`` and ``P_post`` the points are the update's prior ones and the tip is
    conditioned on what the update learnt (``P_pp - G (P^- - P^+) G^T``); without them the
    points are the posterior's own and the answer is their ``P_pp``.
    """
    pm = Wm @ tips
    dp = tips - pm
    Ppp = (Wc[:, None] * dp).T @ dp
    if P_prior is None or P_post is None:
        if not (P_prior is None and P_post is None):
            raise InputError("unscented_tip_covariance: give both P_prior and P_post (prior points), or neither")
        return 0.5 * (Ppp + Ppp.T)
    dx = sigmas - sigmas[0]
    Pxp = (Wc[:, None] * dx).T @ dp
    G = np.linalg.solve(P_prior, Pxp).T  # (3, n): P_xp^T P^-1 (P symmetric)
    C = Ppp - G @ (P_prior - P_post) @ G.T
    return 0.5 * (C + C.T)


@dataclass(frozen=True)
class PosteriorTipTransform:
    """The unscented transform of the shape on a posterior ``(x, P)``: the tip covariance.

    Merwe's scaled sigma points of ``(x, P)`` (:func:`~.ukf.merwe_sigma_points`, the UKF's),
    solved through the chain in one batch (:meth:`MeasurementModel.solve`: the mean first, every
    other point warm-started from its last solution moved as the mean's), and
    :func:`unscented_tip_covariance` of their tips.

    Without contact the chain does not look at the force or ``s_c``: a sigma point that differs
    from the mean only there has the mean's tip and is not solved (``skip_inert``).

    Attributes
    ----------
    Wm, Wc : ndarray (2n + 1,)  the weights of the mean and of the covariance
    spread : float  ``c = sqrt(n + lambda)``
    pd_floor : float  the sigma points' positive-definiteness guard (:mod:`.safeguards`)
    """

    Wm: FloatArray
    Wc: FloatArray
    spread: float
    pd_floor: float

    @classmethod
    def merwe(
        cls, dim: int, alpha: float = 0.5, beta: float = 2.0, kappa: float = 0.0, pd_floor: float = 1e-12
    ) -> PosteriorTipTransform:
        """The transform of ``dim`` states with filterpy's ``MerweScaledSigmaPoints(alpha, beta,
        kappa)`` (the UKF's defaults)."""
        pts = MerweScaledSigmaPoints(dim, alpha=alpha, beta=beta, kappa=kappa)
        spread = float(np.sqrt(alpha**2 * (dim + kappa)))
        return cls(np.asarray(pts.Wm, dtype=np.float64), np.asarray(pts.Wc, dtype=np.float64), spread, pd_floor)

    def tip_covariance(
        self,
        model: MeasurementModel,
        x: FloatArray,
        P: FloatArray,
        tensions: FloatArray,
        in_contact: bool,
        warm: ChainBatch | ChainSolution | None = None,
        skip_inert: bool = True,
    ) -> tuple[FloatArray, ChainBatch]:
        """The tip covariance (3, 3) [mm^2] of the state ``x`` (n,) with covariance ``P`` (n, n)
        under the model's input ``tensions`` (n_cab,) [N]; also the batch of the solved points
        (the next call's ``warm``; a batch of another size warm-starts every row from its mean's).

        NaN if a sigma point's solve did not converge.
        """
        lay = model.layout
        _, sig, _ = merwe_sigma_points(x, P, self.spread, self.pd_floor)
        rows = rows_that_move(sig, lay.eta) if skip_inert and not in_contact else None
        X = sig if rows is None else sig[rows]
        if isinstance(warm, ChainBatch) and len(warm) != len(X):
            warm = warm[0]
        batch = model.solve(X, tensions, in_contact, warm, shift_warm=True)
        tp = batch.tip_positions()
        if not batch.converged.all():
            return np.full((3, 3), np.nan), batch
        if rows is None:
            tips = tp
        else:
            tips = np.repeat(tp[:1], len(sig), axis=0)
            tips[rows] = tp
        return unscented_tip_covariance(sig, tips, self.Wm, self.Wc), batch


def linearised_tip_covariance(tips: FloatArray, steps: FloatArray, P_post: FloatArray) -> FloatArray:
    """``J P J^T`` (3, 3) [mm^2] with ``J`` from forward differences: ``tips`` (n + 1, 3) of the
    state and of each of its ``n`` components moved by ``steps`` (n,)."""
    J: FloatArray = (tips[1:] - tips[0]).T / steps
    C: FloatArray = J @ P_post @ J.T
    return 0.5 * (C + C.T)


def tension_tip_sensitivity(
    chain: ChainModel,
    layout: StateLayout,
    x: FloatArray,
    tensions: FloatArray,
    in_contact: bool,
    side: float,
    warm: ChainBatch | ChainSolution | None = None,
    step: float = 1e-3,
) -> FloatArray:
    """``dp_tip / dT`` (3, n_cab) [mm/N] at the state ``x`` by forward differences of ``step`` [N]
    (one batch of ``n_cab + 1`` chain solves; NaN where a solve fails)."""
    nc = chain.n_cables
    T = np.vstack([tensions, np.asarray(tensions, float)[None] + np.eye(nc) * step])
    X = np.repeat(layout.clip(x)[None], nc + 1, axis=0)
    b = chain.solve_force_batch(T, X[:, layout.force], X[:, layout.s_c], X[:, layout.eta], in_contact, side, warm)
    tp = b.tip_positions()
    tp[~b.converged] = np.nan
    S: FloatArray = (tp[1:] - tp[0]).T / step
    return S
