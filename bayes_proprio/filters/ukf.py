r"""Unscented Kalman filter update with the measurement model evaluated on all sigma points at once.

It is filterpy's :class:`~filterpy.kalman.UnscentedKalmanFilter` with its sigma points
(:class:`~filterpy.kalman.MerweScaledSigmaPoints`) and :func:`~filterpy.kalman.unscented_transform`;
only ``update`` is overridden, because filterpy calls ``hx`` once per sigma point and here one
compiled chain solve evaluates all ``2n + 1`` of them, and the points and the update are one
compiled call each (:mod:`._core`, filterpy's arithmetic).  The update is the standard one
(Julier & Uhlmann 2004; Wan & van der Merwe 2000):

.. math::
    \mathcal Z_i = h(\mathcal X_i),\quad \hat z = \sum_i W^m_i \mathcal Z_i,\quad
    S = \sum_i W^c_i (\mathcal Z_i - \hat z)(\cdot)^T + R,\quad
    P_{xz} = \sum_i W^c_i (\mathcal X_i - x)(\mathcal Z_i - \hat z)^T,

.. math::  K = P_{xz} S^{-1},\quad x \leftarrow x + K (z - \hat z),\quad P \leftarrow P - K S K^T,

followed by the visible safeguards of :mod:`.safeguards` (``symmetrize``, ``pd_floor``).
``nis = y^T S^{-1} y`` is kept for consistency monitoring.  A state on a box (the friction
states) is handled by the caller: :func:`extrapolate_beyond_bounds` continues the predictions
of sigma points beyond a bound linearly instead of evaluating them at the bound.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from .._typing import FloatArray, IntArray
from . import _core
from .safeguards import guarded_cholesky

__all__ = ["BatchedUKF", "extrapolate_beyond_bounds", "merwe_sigma_points", "rows_that_move"]


class BatchedUKF(UnscentedKalmanFilter):  # type: ignore[misc,unused-ignore]  # filterpy is untyped
    """filterpy's UKF with a batched measurement function.

    Parameters
    ----------
    dim_x : int
    alpha, beta, kappa : float
        Merwe scaled sigma-point parameters.
    symmetrize_cov : bool
        Symmetrise ``P`` after every update.
    pd_floor : float or None
        Clip the eigenvalues of ``P`` at this floor (None: no guard).
    """

    x: FloatArray  #: state mean (n,)
    P: FloatArray  #: state covariance (n, n)

    def __init__(
        self,
        dim_x: int,
        alpha: float = 0.5,
        beta: float = 2.0,
        kappa: float = 0.0,
        symmetrize_cov: bool = True,
        pd_floor: float | None = 1e-12,
    ):
        points = MerweScaledSigmaPoints(dim_x, alpha=alpha, beta=beta, kappa=kappa)
        super().__init__(dim_x=dim_x, dim_z=1, dt=1.0, hx=None, fx=lambda x, dt: x, points=points)
        self.symmetrize_cov = symmetrize_cov
        self.pd_floor = pd_floor
        self.nis = float("nan")
        self.pd_guard_hits = 0
        self._spread = float(np.sqrt(points.alpha**2 * (dim_x + points.kappa)))  # sqrt(n + lambda)

    def sigma_points(self) -> np.ndarray:
        """Sigma points of the current ``(x, P)``, shape (2n + 1, n).

        filterpy's ``MerweScaledSigmaPoints.sigma_points`` (``x``, then ``x +- U_k`` with
        ``U^T U = (n + lambda) P``), written with the square root ``L`` of ``P`` that the
        positive-definiteness guard has already computed (``U_k = sqrt(n + lambda) L[:, k]``),
        so ``P`` is factorised once per update (tests/test_filters.py checks it against filterpy).
        """
        if self.pd_floor is None:
            return np.asarray(self.points_fn.sigma_points(self.x, self.P), dtype=np.float64)
        self.P, sig, hit = merwe_sigma_points(self.x, self.P, self._spread, self.pd_floor)
        self.pd_guard_hits += int(hit)
        return sig

    def update_batched(
        self,
        z: np.ndarray,
        R: np.ndarray,
        hx_batch: Callable[[np.ndarray], np.ndarray],
        sigmas: np.ndarray | None = None,
    ) -> bool:
        """Update with measurement ``z`` (m,), noise ``R`` (m, m) and ``hx_batch(sigmas) -> (N, m)``.

        Returns False (and leaves the state untouched) if any sigma point's prediction is not
        finite, e.g. a chain solve that did not converge.
        """
        sig = self.sigma_points() if sigmas is None else sigmas
        Z = np.asarray(hx_batch(sig), dtype=float)
        if not np.isfinite(Z).all():
            return False
        z = np.asarray(z, dtype=float)
        x, P, zp, S, SI, K, y, Pxz, nis = _core.ukf_correct(
            np.ascontiguousarray(self.x, dtype=float),
            np.ascontiguousarray(self.P, dtype=float),
            np.ascontiguousarray(sig, dtype=float),
            np.ascontiguousarray(Z),
            z,
            np.ascontiguousarray(R, dtype=float),
            self.Wm,
            self.Wc,
            self.symmetrize_cov,
        )
        self.sigmas_f, self.sigmas_h = sig, Z
        self.Pxz = Pxz
        self.S, self.SI, self.K, self.y, self.z = S, SI, K, y, z.copy()
        self.x, self.P = x, P
        self.nis = nis
        self.x_post, self.P_post = x.copy(), P.copy()
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        return True


def merwe_sigma_points(
    x: np.ndarray, P: np.ndarray, spread: float, pd_floor: float
) -> tuple[FloatArray, FloatArray, bool]:
    r"""Merwe's scaled sigma points of ``(x, P)`` behind the positive-definiteness guard.

    .. math::  \mathcal X_0 = x,\quad \mathcal X_{k} = x + c\,L_{:,k},\quad
        \mathcal X_{n+k} = x - c\,L_{:,k},\qquad L L^T = P,\quad c = \sqrt{n + \lambda}

    (filterpy's ``MerweScaledSigmaPoints.sigma_points``, whose ``U = c L^T``).  ``L`` is the
    compiled Cholesky factor of the symmetrised ``P`` when ``P`` passes the guard as it is, else
    the factor of :func:`~.safeguards.guarded_cholesky` (its eigenvalues clipped at ``pd_floor``).

    Parameters
    ----------
    x : ndarray (n,)  mean
    P : ndarray (n, n)  covariance
    spread : float  ``c = sqrt(n + lambda) = alpha sqrt(n + kappa)``
    pd_floor : float  the guard's eigenvalue floor

    Returns
    -------
    P : ndarray (n, n)  the covariance the points were drawn from (symmetrised, guarded)
    sigmas : ndarray (2n + 1, n)
    repaired : bool  whether the guard had to clip an eigenvalue
    """
    x = np.ascontiguousarray(x, dtype=float)
    Ps, sig, ok = _core.sigma_points(x, np.ascontiguousarray(P, dtype=float), spread, pd_floor)
    if ok:  # the compiled Cholesky passed the guard: P is only symmetrised
        return Ps, sig, False
    Pg, L, hit = guarded_cholesky(Ps, pd_floor)
    U = spread * L.T
    return Pg, np.concatenate([x[None], x + U, x - U]), hit


def rows_that_move(sigmas: FloatArray, columns: slice | IntArray) -> IntArray | None:
    """Rows of the sigma points ``sigmas`` (N, n) that differ from the mean (row 0, always kept)
    in ``columns``: the points a model that looks only at those states must evaluate (the others
    predict what the mean does).  None: every row."""
    moved = np.any(sigmas[:, columns] != sigmas[0, columns], axis=1)
    moved[0] = True
    return None if moved.all() else np.flatnonzero(moved)


def extrapolate_beyond_bounds(sigmas: np.ndarray, Z: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    r"""Predictions ``Z`` (2n + 1, m) with those of out-of-bounds sigma points extrapolated linearly.

    A model defined on a box (here ``eta`` in [-1, 1], ``s_c`` in [0, L]) evaluates a sigma point
    beyond a bound at the bound.  Where the mean sits at the bound (a sliding cable's ``eta``
    stays at +-1 after it sticks) the point ``x + U_k`` then predicts what the mean does while
    ``x - U_k`` moves, and the unscented mean and the innovation are biased by half of their
    difference, which the update makes up for by moving ``s_c`` and which raises the NIS
    (tests/test_filters.py compares both with the EKF's).  Through the mean and the partner
    inside the box, the prediction is continued linearly,

    .. math::  Z_{x + U_k} \leftarrow 2 Z_x - Z_{x - U_k}

    (and the other way round), which is the first-order model beyond the bound; a pair whose
    two points both leave the box is left at the bounds.  The sigma points are ordered as
    filterpy's ``MerweScaledSigmaPoints``: ``x``, then ``x + U_k``, then ``x - U_k``.

    Parameters
    ----------
    sigmas : ndarray (2n + 1, n)  sigma points
    Z : ndarray (2n + 1, m)  their predictions, evaluated at the sigma points clipped to the box
    lower, upper : ndarray (n,)  the box

    Returns
    -------
    ndarray (2n + 1, m): a copy of ``Z`` if any prediction changed, else ``Z`` itself.
    """
    Zc = np.array(Z, dtype=float)
    changed = _core.extrapolate_pairs(
        np.ascontiguousarray(sigmas, dtype=float), Zc, np.asarray(lower, float), np.asarray(upper, float)
    )
    return Zc if changed else Z
