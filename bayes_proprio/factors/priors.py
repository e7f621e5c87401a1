r"""Unary factors on one keyframe state: friction-regime priors, contact priors and the bounds.

All are ``gtsam.CustomFactor`` error functions with Jacobians filled only when asked.

*Masked Gaussian priors* (:func:`masked_prior_factor`) on a subset ``S`` of the components,

.. math::  e(x) = S x - \mu, \qquad \tfrac12 \lVert e \rVert^2_{\Sigma}, \qquad de/dx = S,

give the regime and contact priors:

* :func:`eta_pin_factor` - a sliding cable's friction state pinned towards the sign of its
  motion, ``eta ~ N(+-1, sigma_pin^2)`` (together with the random walk of :mod:`.motion` this
  is the filter's pinning);
* :func:`zero_force_factor` - no contact: ``F ~ N(0, sigma_0^2 I)`` (the filter holds the
  force at zero with variance 1e-10 N^2);
* :func:`free_location_factor` - no contact: ``s_c`` is unobservable; the prior
  ``N(L/2, L^2/12)`` (the uniform distribution's moments, as the filter resets it) keeps the
  graph determined, and because ``s_c`` is not linked between contact-free keyframes the
  marginal there *is* that prior: the bounds show the unobservability;
* :func:`contact_onset_factor` - at a contact onset, the paper's Algorithm 1 result with the
  filter's re-initialisation covariance;
* :func:`state_prior_factor` - a full Gaussian prior (the first keyframe).

*Bounds* ``s_c in [0, L]``, ``eta in [-1, 1]`` (:func:`bounds_factor`) are one-sided hinge
penalties with a dead band of width ``w`` beyond each bound,

.. math::  e_i(x) = \min(x_i - (l_i - w_i), 0) + \max(x_i - (u_i + w_i), 0), \qquad \sigma_i \text{ small},

zero with a zero Jacobian inside ``[l - w, u + w]`` and a quadratic wall of stiffness
``1/sigma_i^2`` beyond.  Why a hinge and not clipping inside the error functions: a clipped
error is flat outside the bounds, so the (unconstrained) Gauss-Newton and Levenberg-Marquardt
steps of GTSAM get no restoring force there and a variable can run away.  The hinge keeps the
cost C^1 and pulls a variable back.  Why the dead band: an estimate often sits *at* a bound (a
sliding cable's ``eta`` is pinned to +-1); a wall right at the bound would make the
information of that component jump from that of the data to ``1/sigma^2`` depending on which
side of the bound the linearisation point happens to be - iSAM2 relinearises only past a
threshold, so the fixed-lag and batch marginals would disagree by factors of ten.  With the
band the wall is inactive at and just beyond the bound, the marginal there is that of the data
(the untruncated Gaussian, conservative), and the wall only stops excursions of more than
``w``.  Inside the bounds nothing is biased and no information added.  The measurement model
clips its input (:mod:`bayes_proprio.models.measurement`) and the smoother projects the final means
onto the bounds (:meth:`StateLayout.clip`).

References
----------
F. Dellaert and M. Kaess, "Factor Graphs for Robot Perception", Foundations and Trends in
Robotics 6(1-2), 2017, Sec. 2 (priors as unary factors).
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import partial

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from ..errors import InputError, ShapeError
from ..models.regime import Regime
from ..models.state import StateLayout
from .measurement import gaussian_noise

__all__ = [
    "PriorTerm",
    "bounds_error",
    "bounds_factor",
    "combined_prior_factor",
    "contact_onset_factor",
    "contact_onset_term",
    "eta_pin_factor",
    "eta_pin_term",
    "free_location_factor",
    "free_location_term",
    "masked_prior_error",
    "masked_prior_factor",
    "state_prior_factor",
    "zero_force_factor",
    "zero_force_term",
]


def _selection(idx: np.ndarray, dim: int) -> np.ndarray:
    S = np.zeros((len(idx), dim))
    S[np.arange(len(idx)), idx] = 1.0
    return S


def masked_prior_error(
    mean: np.ndarray,
    idx: np.ndarray,
    this: gtsam.CustomFactor,
    values: gtsam.Values,
    jacobians: list[np.ndarray] | None,
) -> np.ndarray:
    """Unwhitened error ``x[idx] - mean``; Jacobian ``S`` (the selection) when asked."""
    x = values.atVector(this.keys()[0])
    if jacobians is not None:
        jacobians[0] = _selection(idx, len(x))
    e: np.ndarray = x[idx] - mean
    return e


def masked_prior_factor(
    key: int, idx: ArrayLike, mean: ArrayLike, cov: ArrayLike, name: str = "prior"
) -> gtsam.CustomFactor:
    """Gaussian prior ``x[idx] ~ N(mean, cov)``.

    Parameters
    ----------
    key : int
    idx : array of int, shape (p,)
        Components the prior acts on.
    mean : array, shape (p,)
    cov : array, shape (p, p) or (p,)
        Full covariance, or variances (diagonal).
    """
    idx = np.atleast_1d(np.asarray(idx, dtype=int))
    mu = np.atleast_1d(np.asarray(mean, dtype=float))
    if idx.ndim != 1 or len(idx) == 0 or mu.shape != idx.shape:
        raise ShapeError(f"{name}: mean shape {mu.shape} must match the {len(idx)} components {idx.tolist()}")
    if idx.min() < 0 or len(set(idx.tolist())) != len(idx):
        raise InputError(f"{name}: components {idx.tolist()} must be distinct non-negative indices")
    if not np.all(np.isfinite(mu)):
        raise InputError(f"{name}: mean {mu.tolist()} must be finite")
    C = np.asarray(cov, dtype=float)
    if C.ndim == 1:
        if C.shape != idx.shape or not np.all(np.isfinite(C)) or np.any(C <= 0):
            raise InputError(f"{name}: variances {C.tolist()} must be finite, > 0, one per component")
        noise: gtsam.noiseModel.Base = gtsam.noiseModel.Diagonal.Variances(C)
    else:
        if C.shape != (len(idx), len(idx)):
            raise ShapeError(f"{name}: covariance must have shape ({len(idx)}, {len(idx)}), got {C.shape}")
        noise = gaussian_noise(C, name)
    return gtsam.CustomFactor(noise, [key], partial(masked_prior_error, mu, idx))


def state_prior_factor(key: int, mean: np.ndarray, cov: np.ndarray) -> gtsam.CustomFactor:
    """Full prior ``x ~ N(mean, cov)`` (cov (dim, dim) or variances (dim,))."""
    mean = np.asarray(mean, dtype=float)
    return masked_prior_factor(key, np.arange(len(mean)), mean, cov, "state prior")


#: A prior on some components: (indices (p,), mean (p,), covariance (p, p)).
PriorTerm = tuple[np.ndarray, np.ndarray, np.ndarray]


def combined_prior_factor(
    key: int, terms: Iterable[PriorTerm | None], name: str = "priors"
) -> gtsam.CustomFactor | None:
    """One masked prior from several :data:`PriorTerm` on distinct components (block-diagonal).

    The same information as one factor per term, in one ``CustomFactor``: fewer Python
    callbacks per relinearisation.  None if there is no term.
    """
    kept = [t for t in terms if t is not None]
    if not kept:
        return None
    idx = np.concatenate([np.asarray(t[0], int) for t in kept])
    mean = np.concatenate([np.asarray(t[1], float) for t in kept])
    C: np.ndarray = np.zeros((len(idx), len(idx)))
    a = 0
    for t in kept:
        p = len(t[0])
        C[a : a + p, a : a + p] = t[2]
        a += p
    if np.count_nonzero(C - np.diag(np.diag(C))) == 0:
        C = np.diag(C)
    return masked_prior_factor(key, idx, mean, C, name)


def eta_pin_term(layout: StateLayout, regime: Regime, sigma: float) -> PriorTerm | None:
    """The pin ``eta_a ~ N(eta*_a, sigma^2)`` of every sliding cable (None when none slides): ``eta*``
    the regime's target (:meth:`Regime.pinned_eta`: +-1 by the sign rule, the Dahl zones' mean by
    the Dahl rule, :mod:`bayes_proprio.models.friction`)."""
    pin = regime.pinned_eta()
    if len(pin) != layout.n_cables:
        raise ShapeError(f"regime has {len(pin)} cables, the state {layout.n_cables}")
    sliding = np.flatnonzero(np.isfinite(pin))
    if len(sliding) == 0:
        return None
    return layout.eta.start + sliding, pin[sliding], np.eye(len(sliding)) * float(sigma) ** 2


def zero_force_term(layout: StateLayout, sigma: float = 1e-5) -> PriorTerm:
    """No contact: ``F ~ N(0, sigma^2 I)`` [N]."""
    return np.arange(3), np.zeros(3), np.eye(3) * float(sigma) ** 2


def free_location_term(layout: StateLayout) -> PriorTerm:
    """No contact: ``s_c ~ N(L/2, L^2/12)`` [mm]."""
    L = layout.length
    return np.array([layout.s_c]), np.array([L / 2.0]), np.array([[L**2 / 12.0]])


def contact_onset_term(
    layout: StateLayout, force: np.ndarray, force_cov: np.ndarray, s_c: float, s_c_var: float
) -> PriorTerm:
    """At an onset: ``[F, s_c] ~ N([force, s_c], blockdiag(force_cov, s_c_var))`` (N, mm)."""
    C = np.zeros((4, 4))
    C[:3, :3] = np.asarray(force_cov, dtype=float)
    C[3, 3] = float(s_c_var)
    return np.array([0, 1, 2, layout.s_c]), np.concatenate([np.asarray(force, dtype=float).ravel(), [float(s_c)]]), C


def eta_pin_factor(key: int, layout: StateLayout, regime: Regime, sigma: float) -> gtsam.CustomFactor | None:
    """Pin the friction state of every sliding cable: ``eta_a ~ N(eta*_a, sigma^2)`` (:func:`eta_pin_term`).

    Returns None when no cable slides.  ``sigma`` is ``RegimeRandomWalk.sigma_eta_pinned``.
    """
    term = eta_pin_term(layout, regime, sigma)
    return None if term is None else masked_prior_factor(key, term[0], term[1], np.diag(term[2]), "eta pin")


def zero_force_factor(key: int, layout: StateLayout, sigma: float = 1e-5) -> gtsam.CustomFactor:
    """No contact: ``F ~ N(0, sigma^2 I)`` [N]."""
    i, m, C = zero_force_term(layout, sigma)
    return masked_prior_factor(key, i, m, np.diag(C), "zero force")


def free_location_factor(key: int, layout: StateLayout) -> gtsam.CustomFactor:
    """No contact: ``s_c ~ N(L/2, L^2/12)`` [mm], the moments of the uniform distribution on [0, L]."""
    i, m, C = free_location_term(layout)
    return masked_prior_factor(key, i, m, np.diag(C), "free contact location")


def contact_onset_factor(
    key: int, layout: StateLayout, force: np.ndarray, force_cov: np.ndarray, s_c: float, s_c_var: float
) -> gtsam.CustomFactor:
    """At an onset: ``[F, s_c] ~ N([force, s_c], blockdiag(force_cov, s_c_var))`` (N, mm)."""
    i, m, C = contact_onset_term(layout, force, force_cov, s_c, s_c_var)
    return masked_prior_factor(key, i, m, C, "contact onset")


def bounds_error(
    lower: np.ndarray,
    upper: np.ndarray,
    idx: np.ndarray,
    this: gtsam.CustomFactor,
    values: gtsam.Values,
    jacobians: list[np.ndarray] | None,
) -> np.ndarray:
    """Hinge error ``min(x - l, 0) + max(x - u, 0)`` on ``x[idx]``; Jacobian 1 outside, 0 inside.

    ``lower`` and ``upper`` are where the walls start (the bounds widened by the dead band).
    """
    x = values.atVector(this.keys()[0])
    v = x[idx]
    below, above = v < lower, v > upper
    if jacobians is not None:
        J = np.zeros((len(idx), len(x)))
        out = np.flatnonzero(below | above)
        J[out, idx[out]] = 1.0
        jacobians[0] = J
    return np.where(below, v - lower, 0.0) + np.where(above, v - upper, 0.0)


def bounds_factor(
    key: int,
    layout: StateLayout,
    sigma_s_c: float = 0.05,
    sigma_eta: float = 0.005,
    width_s_c: float = 0.5,
    width_eta: float = 0.05,
) -> gtsam.CustomFactor:
    """One-sided penalties keeping ``s_c`` in ``[0, L]`` [mm] and every ``eta`` in ``[-1, 1]``.

    ``sigma_s_c`` [mm] and ``sigma_eta`` set the walls' stiffness, ``width_s_c`` [mm] and
    ``width_eta`` the dead band beyond each bound before a wall starts (see the module
    docstring).
    """
    if not (sigma_s_c > 0 and sigma_eta > 0):
        raise InputError(f"bound stiffness sigma_s_c = {sigma_s_c!r} mm and sigma_eta = {sigma_eta!r} must be > 0")
    if not (width_s_c >= 0 and width_eta >= 0):
        raise InputError(f"bound dead bands width_s_c = {width_s_c!r} mm and width_eta = {width_eta!r} must be >= 0")
    idx = np.concatenate([[layout.s_c], np.arange(layout.eta.start, layout.eta.stop)])
    w = np.concatenate([[width_s_c], np.full(layout.n_cables, width_eta)])
    lo, hi = layout.lower()[idx] - w, layout.upper()[idx] + w
    sig = np.concatenate([[sigma_s_c], np.full(layout.n_cables, sigma_eta)])
    return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(sig), [key], partial(bounds_error, lo, hi, idx))
