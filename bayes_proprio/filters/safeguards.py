"""Numerical safeguards of the covariance update, each an explicit, tested option.

* :func:`symmetrize` - ``P <- (P + P^T) / 2`` (rounding makes ``P - K S K^T`` drift from
  symmetry; filterpy issue #62's advice);
* :func:`guard_positive_definite` - clip the eigenvalues of ``P`` at ``floor`` (Stone Soup's
  ``force_positive_definite_covariance``), so the next Cholesky of the sigma points cannot fail;
* the Joseph form ``(I - KH) P (I - KH)^T + K R K^T`` is what filterpy's EKF uses, and
  :class:`~bayes_proprio.filters.ekf.GuardedEKF` keeps it.
"""

from __future__ import annotations

import numpy as np

from .._typing import FloatArray

__all__ = ["guard_positive_definite", "guarded_cholesky", "symmetrize"]


def symmetrize(P: FloatArray) -> FloatArray:
    """The symmetric part of ``P``."""
    return 0.5 * (P + P.T)


def guard_positive_definite(P: np.ndarray, floor: float = 1e-12) -> tuple[np.ndarray, bool]:
    """``P`` with its eigenvalues clipped at ``floor``; also whether anything was clipped."""
    P, _, hit = guarded_cholesky(P, floor)
    return P, hit


def guarded_cholesky(P: np.ndarray, floor: float = 1e-12) -> tuple[np.ndarray, np.ndarray, bool]:
    """The guard of :func:`guard_positive_definite` and a square root ``L`` of the guarded
    ``P`` (``L L^T = P``: the lower Cholesky factor, or ``V sqrt(w)`` from the eigenvalues where
    the guard had to look at them), so that a caller that needs the factor (the sigma points)
    does not factorise twice; also whether anything was clipped."""
    P = symmetrize(P)
    try:
        L = np.linalg.cholesky(P)
        if np.min(np.diag(P)) >= floor:
            return P, L, False
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(P)
    hit = bool(np.any(w < floor))
    S = V * np.sqrt(np.maximum(w, floor))
    return (S @ S.T if hit else P), S, hit
