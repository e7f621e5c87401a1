r"""Weighted least-squares fits of one and of two contacts to one measurement.

Both hypotheses are fitted to the same measurement ``z`` (m,) with the same covariance ``R``
(m, m) and the same Gaussian prior on the friction state,

.. math::  \chi^2_k = \min_{p} \; (z - h_k(p))^T R^{-1} (z - h_k(p))
    + (\eta - \bar\eta)^T \Sigma_\eta^{-1} (\eta - \bar\eta),

``h_1`` the single-contact model ``x = [F (3), s_c, eta]``
(:class:`~bayes_proprio.models.measurement.MeasurementModel`) and ``h_2`` the two-contact model
``p = [F1x, F1z, s1, F2x, F2z, s2, eta]`` (:class:`~bayes_proprio.models.two_contact.TwoContactModel`).
The minimiser is Levenberg-Marquardt on the chain's forward-difference Jacobian with the
parameters projected on their bounds (``s`` in ``[0, L]``, ``eta`` in ``[-1, 1]``); its
covariance is the inverse Gauss-Newton information at the optimum (pseudo-inverse where the
data leave a direction undetermined).  A fit that does not converge says so
(``FitResult.converged``); its ``chi2`` is then an upper bound of the minimum.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from .measurement import MeasurementModel
from .two_contact import MIN_SEPARATION_MM, N_THETA, TwoContactModel

__all__ = ["FitResult", "fit_one_contact", "fit_two_contacts"]


@dataclass(frozen=True)
class FitResult:
    """A weighted least-squares fit.

    Attributes
    ----------
    p : ndarray (n,)  the fitted parameters
    cov : ndarray (n, n)  their covariance (inverse Gauss-Newton information, pseudo-inverse)
    information : ndarray (n, n)  the Gauss-Newton information ``A^T A`` at the optimum (data
        and prior), for a rank test (:func:`~.two_contact.crlb`)
    chi2 : float  the minimised cost (data and prior)
    iterations : int
    converged : bool  the cost's relative decrease fell below the tolerance within the limit
    """

    p: np.ndarray
    cov: np.ndarray
    information: np.ndarray
    chi2: float
    iterations: int
    converged: bool


def _check_measurement(z: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = np.asarray(z, float)
    R = np.asarray(R, float)
    if z.ndim != 1 or R.shape != (z.size, z.size):
        raise ShapeError(f"measurement z (m,) and covariance R (m, m) must match, got {z.shape} and {R.shape}")
    if not (np.isfinite(z).all() and np.isfinite(R).all()):
        raise InputError("measurement or its covariance contains NaN or inf; pass finite block means")
    try:
        W = np.linalg.cholesky(np.linalg.inv(R))
    except np.linalg.LinAlgError as exc:
        raise InputError("measurement covariance R is not positive definite; check the noise model") from exc
    return z, W


def _levenberg_marquardt(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    z: np.ndarray,
    W: np.ndarray,
    p0: np.ndarray,
    project: Callable[[np.ndarray], np.ndarray],
    prior_index: np.ndarray,
    prior_mean: np.ndarray,
    prior_sqrt_info: np.ndarray,
    max_iterations: int,
    rtol: float,
) -> FitResult:
    """Minimise ``|W^T (z - h(p))|^2 + |S (m - p[idx])|^2`` from ``p0``; ``fun(p) -> h``
    (trial steps), ``jac(p) -> (h, H)`` (once per accepted step); ``S`` (k, k) the prior's
    square-root information."""
    n = p0.size
    Lp = np.zeros((len(prior_index), n))
    Lp[np.arange(len(prior_index)), prior_index] = 1.0
    SL = prior_sqrt_info @ Lp

    def residual(h: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.concatenate([W.T @ (z - h), prior_sqrt_info @ (prior_mean - p[prior_index])])

    p = project(p0.copy())
    h, H = jac(p)
    r = residual(h, p)
    cost = float(r @ r)
    lam = 1e-3
    converged = False
    it = 0
    rel = np.inf
    while it < max_iterations:
        it += 1
        A = np.vstack([W.T @ H, SL])
        g = A.T @ r
        N = A.T @ A
        d = np.diag(N).copy()
        d[d <= 0] = 1.0
        improved = False
        for _ in range(8):
            try:
                step = np.linalg.solve(N + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            q = project(p + step)
            try:
                hq = fun(q)
            except InputError:
                lam *= 10.0
                continue
            rq = residual(hq, q)
            cq = float(rq @ rq)
            if np.isfinite(cq) and cq <= cost:
                try:
                    hq, Hq = jac(q)
                except InputError:
                    lam *= 10.0
                    continue
                improved = True
                rel = (cost - cq) / max(cost, 1e-12)
                p, h, H, r, cost = q, hq, Hq, rq, cq
                lam = max(lam / 3.0, 1e-9)
                break
            lam *= 10.0
        if not improved or rel < rtol:
            converged = True
            break
    A = np.vstack([W.T @ H, SL])
    N = A.T @ A
    cov = np.linalg.pinv(N, rcond=1e-12, hermitian=True)
    return FitResult(p=p, cov=cov, information=N, chi2=cost, iterations=it, converged=converged)


def _rows_map(C: np.ndarray | None, k: int) -> np.ndarray | None:
    if C is None:
        return None
    C = np.asarray(C, float)
    if C.ndim != 2 or C.shape[0] != k or not np.isfinite(C).all():
        raise ShapeError(f"rows_map must be a finite ({k}, m) matrix for a measurement of {k} rows, got {C.shape}")
    return C


def _prior(
    eta_mean: np.ndarray | None, eta_std: np.ndarray | float | None, n_cab: int, start: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if eta_mean is None:
        return np.zeros(0, int), np.zeros(0), np.zeros((0, 0))
    m = np.asarray(eta_mean, float).reshape(n_cab)
    s = np.broadcast_to(np.asarray(eta_std, float), (n_cab,)).astype(float)
    if not (np.isfinite(m).all() and np.isfinite(s).all()) or (s <= 0).any():
        raise InputError(f"eta prior needs finite means and positive std, got mean {m}, std {s}")
    return start + np.arange(n_cab), m, np.diag(1.0 / s)


def fit_one_contact(
    model: MeasurementModel,
    z: np.ndarray,
    tensions: np.ndarray,
    R: np.ndarray,
    x0: np.ndarray,
    streams: Sequence[str] | None = None,
    eta_mean: np.ndarray | None = None,
    eta_std: np.ndarray | float | None = None,
    max_iterations: int = 20,
    rtol: float = 1e-6,
    rows_map: np.ndarray | None = None,
    fixed: Sequence[int] = (),
) -> FitResult:
    """The single-contact fit ``x = [F (3) N, s_c mm, eta]`` (module docstring).

    ``z`` and ``R`` in the layout of ``streams`` (default: all blocks of ``model``);
    ``tensions`` (n_cab,) [N]; ``x0`` (4 + n_cab,) the start (e.g. the filter's mean);
    ``eta_mean``/``eta_std`` the prior on the friction state (omitted: ``eta`` only bounded);
    ``rows_map`` (k, m): fit ``C h`` to ``z`` (k,) with ``R`` (k, k) instead, e.g. a rotation and a
    selection of rows (the blocks' rows ``m`` in the layout of ``streams``); ``fixed``: indices
    of ``x`` held at ``x0`` (e.g. ``F_y`` where only in-plane rows are fitted).
    """
    z, W = _check_measurement(z, R)
    lay = model.layout
    x0 = np.asarray(x0, float)
    if x0.shape != (lay.dim,):
        raise ShapeError(f"x0 must have shape ({lay.dim},) [F, s_c, eta], got {x0.shape}")

    C = _rows_map(rows_map, z.size)

    def fun(x: np.ndarray) -> np.ndarray:
        h = model.predict(x[None], tensions, streams)[0][0]
        if not np.isfinite(h).all():
            raise InputError("single-contact chain solve did not converge")
        return np.asarray(h if C is None else C @ h, dtype=np.float64)

    def jac(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, H, b = model.jacobian(x, tensions, streams, True)
        if not np.isfinite(H).all() or not np.isfinite(h).all():
            raise InputError("single-contact chain solve did not converge")
        return (h, H) if C is None else (C @ h, C @ H)

    idx, m, info = _prior(eta_mean, eta_std, model.chain.n_cables, lay.eta.start)
    hold = np.asarray(fixed, int)
    x_held = x0[hold].copy()

    def project(x: np.ndarray) -> np.ndarray:
        x = lay.clip(x)
        x[hold] = x_held
        return x

    def jac_held(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, H = jac(x)
        H = H.copy()
        H[:, hold] = 0.0  # held: no step, no information
        return h, H

    return _levenberg_marquardt(fun, jac_held, z, W, x0, project, idx, m, info, max_iterations, rtol)


def fit_two_contacts(
    model: TwoContactModel,
    z: np.ndarray,
    tensions: np.ndarray,
    R: np.ndarray,
    p0: np.ndarray,
    streams: Sequence[str] | None = None,
    eta_mean: np.ndarray | None = None,
    eta_std: np.ndarray | float | None = None,
    max_iterations: int = 20,
    rtol: float = 1e-6,
    known: np.ndarray | None = None,
    known_cov: np.ndarray | None = None,
    known_contact: int = 0,
    rows_map: np.ndarray | None = None,
) -> FitResult:
    """The two-contact fit ``p = [F1x, F1z, s1, F2x, F2z, s2, eta]`` (module docstring); the
    first contact is kept distal of the second by at least :data:`MIN_SEPARATION_MM`.

    ``known`` (3,) ``[Fx N, Fz N, s mm]`` and ``known_cov`` (3, 3): a Gaussian prior on contact
    ``known_contact`` (0 the distal, 1 the proximal), one known from before the other appeared;
    its cost enters ``chi2``.  ``rows_map`` as :func:`fit_one_contact`.
    """
    z, W = _check_measurement(z, R)
    p0 = np.asarray(p0, float)
    if p0.shape != (model.dim,):
        raise ShapeError(f"p0 must have shape ({model.dim},) [F1x, F1z, s1, F2x, F2z, s2, eta], got {p0.shape}")
    L = model.chain.length

    def project(p: np.ndarray) -> np.ndarray:
        q = p.copy()
        gap = MIN_SEPARATION_MM + 0.1  # room for the Jacobian's step on s2
        q[2] = np.clip(q[2], gap, L)
        q[5] = np.clip(q[5], 0.0, q[2] - gap)
        q[N_THETA:] = np.clip(q[N_THETA:], -1.0, 1.0)
        return q

    C = _rows_map(rows_map, z.size)

    def fun(p: np.ndarray) -> np.ndarray:
        h = model.predict(p[None], tensions, streams)[0][0]
        if not np.isfinite(h).all():
            raise InputError("two-contact chain solve did not converge")
        return np.asarray(h if C is None else C @ h, dtype=np.float64)

    def jac(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, H, _ = model.jacobian(p, tensions, streams)
        return (h, H) if C is None else (C @ h, C @ H)

    idx, m, info = _prior(eta_mean, eta_std, model.n_cables, N_THETA)
    if known is not None:
        if known_contact not in (0, 1):
            raise InputError(f"known_contact = {known_contact!r} must be 0 (distal) or 1 (proximal)")
        fm = np.asarray(known, float).reshape(3)
        fc = np.asarray(known_cov, float).reshape(3, 3)
        try:
            S1 = np.linalg.cholesky(np.linalg.inv(fc)).T  # S^T S = inv(known_cov)
        except np.linalg.LinAlgError as exc:
            raise InputError(f"known contact's covariance is not positive definite: {fc.tolist()}") from exc
        if not (np.isfinite(fm).all() and np.isfinite(S1).all()):
            raise InputError(f"known contact's prior needs a finite mean and covariance, got {fm}")
        k = len(idx)
        S = np.zeros((3 + k, 3 + k))
        S[:3, :3], S[3:, 3:] = S1, info
        first = [0, 1, 2] if known_contact == 0 else [3, 4, 5]
        idx, m, info = np.r_[first, idx].astype(int), np.r_[fm, m], S
    return _levenberg_marquardt(fun, jac, z, W, p0, project, idx, m, info, max_iterations, rtol)
