r"""Random-walk factors between consecutive keyframe states, with regime-dependent noise.

The process model of the online filter (:class:`~bayes_proprio.models.process.RegimeRandomWalk`)
as a factor between ``X(k)`` and ``X(k+1)``:

.. math::  e(x_k, x_{k+1}) = S\,(x_{k+1} - x_k), \qquad
           \tfrac12 \lVert e \rVert^2_{Q_S}, \quad Q_S = S\,Q(\Delta t, \text{regime})\,S^T ,

where the selection ``S`` keeps the *linked* components: the friction states always, the
contact force and location only while the same contact lasts (at an onset or an offset the
link is cut, the contact re-initialised by priors, :mod:`.priors`).  ``d e / d x_k = -S`` and
``d e / d x_{k+1} = S`` (Dellaert & Kaess 2017, Sec. 4.2, "odometry" factors).

The variances come from ``RegimeRandomWalk.Q`` (:func:`random_walk_variances`) with two
replacements where ``Q`` is zero:

* a **sliding** cable's ``eta`` is pinned by a unary prior ``N(+-1, sigma_pin^2)`` on
  ``X(k+1)`` (:func:`~bayes_proprio.factors.priors.eta_pin_factor`).  With a random-walk
  variance ``q`` the conditional mean of ``eta_{k+1}`` given ``eta_k`` is
  ``(1 - w) eta_k + w (+-1)`` with ``w = q / (q + sigma_pin^2)``; the choice
  ``q = sigma_pin^2 (exp(dt / tau) - 1)`` gives ``w = 1 - exp(-dt / tau)`` and the added
  variance ``w sigma_pin^2``: the filter's pinning (:meth:`RegimeRandomWalk.predict`, time
  constant ``tau = pin_time_s``) reproduced by the pair of factors;
* a **slack** cable's ``eta`` keeps its value: the variance floor (default 1e-10, the
  filter's "held" variance).

One replacement goes the other way, where ``Q`` is *too tight* for a two-sided estimator: at
the **start of a slide** (a cable that stuck, was slack or slid the other way is detected
sliding) its ``eta`` link gets the variance ``release_var`` (:func:`regime_random_walk_factor`;
the graph uses the spread of a uniform distribution over the static band, ``2^2/12``).
Physically, ``eta`` crosses the band over a slip length of cable *travel* after the motion
starts (a Dahl-type transition, :mod:`bayes_proprio.twin.friction`), which takes tens of ms at
the usual speeds, while the pin pulls it to +-1 within ``pin_time_s`` (10 ms) of the
detection: a causal filter only lags by the difference, but a smoother propagates the rigid
pin *backwards* through the stuck random walk (a Brownian bridge from the stuck value to +-1)
and moves ``eta`` - and, to explain the data with the wrong ``eta``, ``s_c`` and the tip -
towards the new sign over the whole hold before a reversal (0.4 s and 2 mm of ``s_c`` in
``active_contact``).  Releasing the link confines the pin's effect to the slide.

References
----------
F. Dellaert and M. Kaess, "Factor Graphs for Robot Perception", Foundations and Trends in
Robotics 6(1-2), 2017.
"""

from __future__ import annotations

from functools import lru_cache, partial

import gtsam
import numpy as np

from ..errors import InputError, ShapeError
from ..models.process import RegimeRandomWalk
from ..models.regime import CableRegime, Regime

__all__ = ["random_walk_error", "random_walk_factor", "random_walk_variances", "regime_random_walk_factor"]


def random_walk_variances(
    process: RegimeRandomWalk,
    dt: float,
    regime: Regime,
    floor: float = 1e-10,
    released: np.ndarray | None = None,
    release_var: float = 1.0 / 3.0,
) -> np.ndarray:
    """Per-component random-walk variances (dim,) over ``dt`` [s] in ``regime``.

    ``diag(process.Q(dt, regime))``, with a sliding cable's ``eta`` variance replaced by
    ``sigma_eta_pinned^2 (exp(dt / pin_time_s) - 1)`` (see the module docstring) and every
    variance floored at ``floor``.  Units: N^2, mm^2, 1.  (Cached: keyframes repeat the same
    few ``(dt, regime)`` pairs.)

    Parameters
    ----------
    released : array of bool (n_cab,), optional
        Cables whose slide starts at this step: their ``eta`` variance is ``release_var``
        (see the module docstring).
    release_var : float
        That variance (1; default ``2^2 / 12``, uniform over the static band).
    """
    if not np.isfinite(dt) or dt < 0:
        raise InputError(f"dt = {dt!r} s must be finite and >= 0 (keyframes out of time order?)")
    if len(regime.cables) != process.layout.n_cables:
        raise ShapeError(f"regime has {len(regime.cables)} cables, the state {process.layout.n_cables}")
    q = np.array(_variances(process, round(float(dt), 12), regime.cables, float(floor)))
    if released is not None:
        rel = np.asarray(released, dtype=bool)
        if rel.shape != (process.layout.n_cables,):
            raise ShapeError(f"released must have shape ({process.layout.n_cables},), got {rel.shape}")
        if not (np.isfinite(release_var) and release_var > 0):
            raise InputError(f"release_var = {release_var!r} must be a positive variance")
        q[process.layout.eta.start + np.flatnonzero(rel)] = release_var
    return q


@lru_cache(maxsize=1024)
def _variances(
    process: RegimeRandomWalk, dt: float, cables: tuple[CableRegime, ...], floor: float
) -> tuple[float, ...]:
    regime = Regime(cables)
    q = np.diag(process.Q(dt, regime)).astype(float).copy()
    pin = regime.pinned_eta()
    sliding = np.isfinite(pin)
    if np.any(sliding):
        idx = np.flatnonzero(sliding) + process.layout.eta.start
        q[idx] = process.sigma_eta_pinned**2 * np.expm1(dt / process.pin_time_s)
    return tuple(np.maximum(q, floor).tolist())


def random_walk_error(
    linked: np.ndarray, this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None
) -> np.ndarray:
    """Unwhitened error ``(x_{k+1} - x_k)[linked]``; Jacobians ``-S`` and ``S`` when asked.

    Bind ``linked`` (the kept component indices) with :func:`functools.partial`.
    """
    k0, k1 = this.keys()
    x0, x1 = values.atVector(k0), values.atVector(k1)
    if jacobians is not None:
        S = np.zeros((len(linked), len(x0)))
        S[np.arange(len(linked)), linked] = 1.0
        jacobians[0] = -S
        jacobians[1] = S
    e: np.ndarray = (x1 - x0)[linked]
    return e


def random_walk_factor(
    key_from: int, key_to: int, variances: np.ndarray, linked: np.ndarray | None = None
) -> gtsam.CustomFactor:
    """Random walk ``x_to - x_from ~ N(0, diag(variances))`` on the ``linked`` components.

    Parameters
    ----------
    key_from, key_to : int
        Keys of ``X(k)`` and ``X(k+1)``.
    variances : ndarray, shape (dim,)
        Random-walk variances of every component (N^2, mm^2, 1), > 0.
    linked : array of int, optional
        Components linked by the factor (default all).
    """
    q = np.asarray(variances, dtype=float)
    if q.ndim != 1:
        raise ShapeError(f"variances must be 1-D (one per state component), got shape {q.shape}")
    idx = np.arange(len(q)) if linked is None else np.asarray(linked, dtype=int)
    if idx.ndim != 1 or len(idx) == 0 or idx.min() < 0 or idx.max() >= len(q) or len(set(idx.tolist())) != len(idx):
        raise InputError(f"linked = {idx.tolist()} must be distinct component indices in [0, {len(q)})")
    if not np.all(np.isfinite(q[idx])) or np.any(q[idx] <= 0):
        raise InputError(f"random-walk variances {q[idx].tolist()} must be finite and > 0")
    noise = gtsam.noiseModel.Diagonal.Variances(q[idx])
    return gtsam.CustomFactor(noise, [key_from, key_to], partial(random_walk_error, idx))


def regime_random_walk_factor(
    key_from: int,
    key_to: int,
    process: RegimeRandomWalk,
    dt: float,
    regime: Regime,
    link_contact: bool,
    floor: float = 1e-10,
    released: np.ndarray | None = None,
    release_var: float = 1.0 / 3.0,
) -> gtsam.CustomFactor:
    """The process-model factor of one keyframe step.

    Parameters
    ----------
    process : RegimeRandomWalk
        Noise densities (the online filter's process model).
    dt : float
        Time between the keyframes [s].
    regime : Regime
        Friction regime at ``key_to``.
    link_contact : bool
        Link the contact force and location too (both keyframes in the same contact); else
        only the friction states are linked.
    floor : float
        Variance floor (see :func:`random_walk_variances`).
    released, release_var
        Cables whose slide starts at ``key_to`` and their ``eta`` link variance
        (:func:`random_walk_variances`, the module docstring).
    """
    lay = process.layout
    q = random_walk_variances(process, dt, regime, floor, released, release_var)
    linked = np.arange(lay.dim) if link_contact else np.arange(lay.eta.start, lay.eta.stop)
    return random_walk_factor(key_from, key_to, q, linked)
