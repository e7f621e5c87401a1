r"""The BCM measurement factor: one keyframe's aggregated measurements on one state key.

The factor compares the keyframe's block-mean measurement ``z`` (encoder displacements, the
decoupled contact force and moment, :mod:`bayes_proprio.models.measurement`) with the prediction of
the shared measurement model ``h(x; T)`` at the keyframe's tensions ``T``:

.. math::  e(x) = z - h(x; T), \qquad
           \tfrac12 \lVert e(x) \rVert^2_{R} = \tfrac12 e^T R^{-1} e ,

with ``R`` the full (correlated) covariance of :meth:`MeasurementModel.noise`, wrapped in a
``gtsam.noiseModel.Gaussian`` so GTSAM whitens the error and the Jacobian itself
(Dellaert & Kaess 2017, *Factor Graphs for Robot Perception*, Sec. 2.3).  The Jacobian is
``d e / d x = -H`` with ``H = dh/dx`` of :meth:`MeasurementModel.jacobian` (forward
differences of one batched chain solve); nothing of the model is re-derived here.

The error function follows GTSAM's ``CustomFactor`` protocol (``python/CustomFactors.md``): it
returns the *unwhitened* 1-D error and fills ``jacobians[0]`` only when GTSAM passes a list
(``linearize``); ``error()`` passes ``None`` and then only ``h(x)`` is solved.  A
:class:`BCMLinearization` object caches the last evaluation, keyed on the exact state, so the
repeated ``error``/``linearize`` calls an optimiser makes at one linearisation point (e.g.
Levenberg-Marquardt's error check before and after a step) cost one chain solve, and each
solve is warm-started from the previous one.

A chain solve that does not converge must not hand NaN to GTSAM (the optimiser would fail
without saying why).  The cache then retries cold; if that fails too it extrapolates from
the last good linearisation (``h_0 + H_0 (x - x_0)``), or, if there is none yet, the factor
contributes nothing at that point (zero error and Jacobian), and the failure is counted in
:attr:`BCMLinearization.failures`, which the smoother reports in its status.

References
----------
* F. Dellaert and M. Kaess, "Factor Graphs for Robot Perception", Foundations and Trends in
  Robotics 6(1-2), 2017.
* GTSAM, ``python/CustomFactors.md`` and ``python/gtsam/examples/CustomFactorExample.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields
from functools import partial

import gtsam
import numpy as np

from ..errors import InputError, ShapeError
from ..mechanics.chain import ChainBatch, ChainSolution
from ..models.measurement import MeasurementModel

__all__ = [
    "BCMLinearization",
    "bcm_error",
    "bcm_measurement_factor",
    "gaussian_noise",
    "linearization_counts",
    "linearize_batch",
]


def gaussian_noise(cov: np.ndarray, name: str = "measurement") -> gtsam.noiseModel.Base:
    """A full-covariance ``gtsam.noiseModel.Gaussian`` from ``cov`` (m, m), checked first.

    Raises
    ------
    ShapeError
        ``cov`` is not square.
    InputError
        ``cov`` is not finite, not symmetric or not positive definite.
    """
    C = np.asarray(cov, dtype=float)
    if C.ndim != 2 or C.shape[0] != C.shape[1] or C.shape[0] == 0:
        raise ShapeError(f"{name} covariance must be a non-empty square matrix, got shape {C.shape}")
    scale = float(np.abs(C).max())
    if not np.isfinite(scale):
        raise InputError(f"{name} covariance contains NaN or inf: {C.tolist()}")
    if float(np.abs(C - C.T).max()) > 1e-9 * scale:
        raise InputError(f"{name} covariance is not symmetric; pass (C + C.T) / 2")
    C = 0.5 * (C + C.T)
    try:
        np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        raise InputError(
            f"{name} covariance is not positive definite (eigenvalues {np.linalg.eigvalsh(C).tolist()})"
        ) from None
    return gtsam.noiseModel.Gaussian.Covariance(C)


class BCMLinearization:
    """``h(x)`` and ``H(x)`` of one keyframe, with a one-entry cache and a warm start.

    Parameters
    ----------
    model : MeasurementModel
        The shared measurement model.
    tensions : ndarray, shape (n_cab,)
        The keyframe's tensions (the model's input) [N].
    streams : sequence of str
        Measurement blocks in ``z`` (see :data:`bayes_proprio.models.measurement.STREAMS`).
    in_contact : bool
        Whether the contact acts at this keyframe.
    warm : ChainSolution, optional
        Warm start of the first chain solve.
    rows : ndarray of bool, optional
        Rows of the blocks kept in the measurement (e.g. without a slack cable's
        displacement, which is the commanded pay-out, not the shape); default all.
    reuse_within : ndarray (dim,), optional
        Reuse the last good linearisation ``(x_0, h_0, H_0)`` at any ``x`` with
        ``|x - x_0| <= reuse_within`` (per component), to first order,
        ``h(x) = h_0 + H_0 (x - x_0)``, ``H(x) = H_0``, without a chain solve: the policy of
        iSAM2's relinearisation threshold, for optimisers that relinearise every factor at every
        iteration.  Default None: every new point is solved.

    Attributes
    ----------
    solves : int
        Chain-solve calls made (a Jacobian call counts once).
    hits : int
        Evaluations answered from the cache.
    failures : int
        Evaluations whose chain solve did not converge even from a cold start (answered by
        extrapolating the last good linearisation).
    primed : int
        Linearisations entered from a batched solve (:meth:`prime`, :func:`linearize_batch`).
    reused : int
        Evaluations answered to first order from a linearisation within ``reuse_within``.
    """

    def __init__(
        self,
        model: MeasurementModel,
        tensions: np.ndarray,
        streams: Sequence[str],
        in_contact: bool,
        warm: ChainSolution | None = None,
        rows: np.ndarray | None = None,
        reuse_within: np.ndarray | None = None,
    ):
        self.model = model
        self.tensions = np.asarray(tensions, dtype=float)
        if self.tensions.shape != (model.chain.n_cables,):
            raise ShapeError(f"tensions must have shape ({model.chain.n_cables},), got {self.tensions.shape}")
        self.streams = model.streams(streams)
        self.in_contact = bool(in_contact)
        m_full = model.dim(self.streams)
        if rows is None:
            self.rows = None
            self.m = m_full
        else:
            r = np.asarray(rows, dtype=bool)
            if r.shape != (m_full,) or not r.any():
                raise ShapeError(
                    f"rows must be a boolean mask of shape ({m_full},) for blocks {self.streams} "
                    f"keeping at least one row, got {r.shape} with {int(r.sum())} kept"
                )
            self.rows = None if r.all() else r
            self.m = int(r.sum())
        self.warm: ChainSolution | None = warm
        self._warm_rows: ChainBatch | None = None  # the last Jacobian batch: row-wise warm start of the next one
        self._x: np.ndarray | None = None
        self._h: np.ndarray | None = None
        self._H: np.ndarray | None = None
        self._good: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # last (x, h, H) that solved
        self.solves = 0
        self.hits = 0
        self.failures = 0
        self.primed = 0
        self.reused = 0
        self.reuse_within = None
        if reuse_within is not None:
            tol = np.asarray(reuse_within, dtype=float)
            if tol.shape != (model.layout.dim,) or not np.all(tol >= 0):
                raise InputError(
                    f"reuse_within must be {model.layout.dim} tolerances >= 0 "
                    f"({', '.join(model.layout.labels)}), got {np.ravel(tol).tolist()}"
                )
            self.reuse_within = tol
        rows_all = model.block_rows(self.streams)  # this factor's rows among every block's
        self._select = rows_all if self.rows is None else rows_all[self.rows]

    @property
    def last_good(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``(x, h(x), H(x))`` of the last linearisation that solved (kept rows), or None."""
        return self._good

    @property
    def last_batch(self) -> ChainBatch | None:
        """The chain solutions of the last successful Jacobian (``ChainBatch``, rows ``x`` and
        ``x + h_i e_i``), or None: e.g. the Jacobian of other functions of the shape (the tip)
        at the same linearisation point, without another solve."""
        return self._warm_rows

    def prime(self, x: np.ndarray, h_all: np.ndarray, H_all: np.ndarray, batch: ChainBatch) -> bool:
        """Enter a linearisation at ``x`` solved elsewhere (:func:`linearize_batch`).

        ``h_all`` (m_all,) and ``H_all`` (m_all, dim) hold every block of the model
        (:meth:`MeasurementModel.jacobian_batch`); this factor's blocks and kept rows are taken
        from them.  ``batch`` holds the ``dim + 1`` chain solutions (warm starts of the next
        solves).  Returns False, leaving the cache as it was, if the solve did not converge.
        """
        sel = self._select
        h, H = h_all[sel], H_all[sel]
        if not (np.all(np.isfinite(h)) and np.all(np.isfinite(H))):
            return False
        x = np.array(x, dtype=float)
        self._x, self._h, self._H = x, h, H
        self._good = (x.copy(), h, H)
        self.warm = batch[0]
        self._warm_rows = batch
        self.primed += 1
        return True

    def evaluate(self, x: np.ndarray, jacobian: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(h(x) (m,), H (m, dim) or None)``; ``H`` only when ``jacobian`` is True.

        ``(None, None)`` if the chain did not converge and no earlier linearisation exists
        (counted in :attr:`failures`; the factor then contributes nothing at ``x``).
        """
        x = np.asarray(x, dtype=float)
        if self._x is not None and np.array_equal(x, self._x) and (self._H is not None or not jacobian):
            self.hits += 1
            return self._h, (self._H if jacobian else None)
        if self.reuse_within is not None and self._good is not None:
            x0, h0, H0 = self._good
            if np.all(np.abs(x - x0) <= self.reuse_within):
                self.reused += 1
                return h0 + H0 @ (x - x0), (H0 if jacobian else None)
        h, H = self._solve(x, jacobian)
        if h is not None:
            self._x, self._h, self._H = x.copy(), h, H
        return h, H

    def _solve(self, x: np.ndarray, jacobian: bool) -> tuple[np.ndarray | None, np.ndarray | None]:
        m = self.model
        r = self.rows
        first: ChainBatch | ChainSolution | None = self.warm
        if jacobian and self._warm_rows is not None:
            first = self._warm_rows
        for warm in (first, None):
            self.solves += 1
            if jacobian:
                h, H, batch = m.jacobian(x, self.tensions, self.streams, self.in_contact, warm)
                if r is not None:
                    h, H = h[r], H[r]
                ok = bool(np.all(np.isfinite(h)) and np.all(np.isfinite(H)))
            else:
                Z, batch = m.predict(x[None], self.tensions, self.streams, self.in_contact, warm)
                h, H = (Z[0] if r is None else Z[0][r]), None
                ok = bool(np.all(np.isfinite(h)))
            if ok:
                self.warm = batch[0]
                if H is not None:
                    self._warm_rows = batch
                    self._good = (x.copy(), h, H)
                return h, H
            if warm is None:
                break
        self.failures += 1
        if self._good is None:
            return None, None
        x0, h0, H0 = self._good
        return h0 + H0 @ (m.layout.clip(x) - x0), (H0.copy() if jacobian else None)


def linearization_counts(linearizations: Sequence[BCMLinearization | None]) -> dict[str, int]:
    """The counters of many measurement caches, summed: ``chain_solves`` (one factor at a time),
    ``cache_hits``, ``chain_jacobians_batched`` (:func:`linearize_batch`), ``linearizations_reused``
    (first order within ``reuse_within``) and ``chain_failures``."""
    lins = [lin for lin in linearizations if lin is not None]
    return {
        "chain_solves": sum(lin.solves for lin in lins),
        "cache_hits": sum(lin.hits for lin in lins),
        "chain_jacobians_batched": sum(lin.primed for lin in lins),
        "linearizations_reused": sum(lin.reused for lin in lins),
        "chain_failures": sum(lin.failures for lin in lins),
    }


def _rows(batch: ChainBatch, start: int, stop: int) -> ChainBatch:
    """Rows ``[start, stop)`` of ``batch`` as a ChainBatch of views."""
    kw = {f.name: getattr(batch, f.name)[start:stop] for f in fields(ChainBatch) if f.name not in ("model", "inputs")}
    B = len(batch)
    inputs = {
        k: v[start:stop] if isinstance(v, np.ndarray) and v.ndim and v.shape[0] == B else v
        for k, v in batch.inputs.items()
    }
    return ChainBatch(model=batch.model, inputs=inputs, **kw)


def linearize_batch(
    model: MeasurementModel, linearizations: Sequence[BCMLinearization | None], states: Sequence[np.ndarray]
) -> int:
    """Linearise many measurement factors at once: one batched chain solve for all their Jacobians.

    Each factor's ``h(x)`` and ``H(x)`` at ``states[i]`` come from
    :meth:`MeasurementModel.jacobian_batch` (forward differences, ``dim + 1`` solves per state,
    all in one compiled call, each row warm-started from the shape ``q`` of the same row of the
    factor's last Jacobian, or of its last solution) and are
    entered into its cache (:meth:`BCMLinearization.prime`): GTSAM's linearisation of the factor
    at that exact state then costs no chain solve.  A factor whose solve did not converge is
    left to solve on its own (with its retries) when GTSAM asks.

    Parameters
    ----------
    model : MeasurementModel   the factors' model
    linearizations : sequence of BCMLinearization or None   (None: a keyframe without measurement)
    states : sequence of ndarray (dim,)   the points, e.g. the new keyframes' initial values

    Returns
    -------
    int   factors primed
    """
    pairs = [(lin, np.asarray(x, float)) for lin, x in zip(linearizations, states) if lin is not None]
    if not pairs:
        return 0
    for lin, _ in pairs:
        if lin.model is not model:
            raise InputError("linearize_batch: every factor must use the model it is given")
    d = model.layout.dim
    X = np.array([x for _, x in pairs])
    T = np.array([lin.tensions for lin, _ in pairs])
    on = np.array([lin.in_contact for lin, _ in pairs])
    q0 = np.zeros((d + 1, model.chain.n_elements, 3))
    rows = []
    for lin, _ in pairs:
        last = lin.last_batch  # row-wise: the state and each step from the last Jacobian's own
        if last is not None and len(last) == d + 1:
            rows.append(last.q)
        else:
            rows.append(q0 if lin.warm is None else np.broadcast_to(lin.warm.q, q0.shape))
    warm = np.concatenate(rows)
    h, H, batch = model.jacobian_batch(X, T, on, warm)
    primed = 0
    for n, (lin, x) in enumerate(pairs):
        primed += lin.prime(x, h[n], H[n], _rows(batch, n * (d + 1), (n + 1) * (d + 1)))
    return primed


def bcm_error(
    measurement: np.ndarray,
    linearization: BCMLinearization,
    this: gtsam.CustomFactor,
    values: gtsam.Values,
    jacobians: list[np.ndarray] | None,
) -> np.ndarray:
    """Unwhitened error ``z - h(x)`` of the BCM factor; ``jacobians[0] = -H`` when asked.

    Bind ``measurement`` and ``linearization`` with :func:`functools.partial` (measurement
    first) and hand the result to ``gtsam.CustomFactor``.
    """
    x = values.atVector(this.keys()[0])
    h, H = linearization.evaluate(x, jacobians is not None)
    if h is None:  # the chain never solved here: no information (counted as a failure)
        if jacobians is not None:
            jacobians[0] = np.zeros((len(measurement), len(x)))
        return np.zeros(len(measurement))
    if jacobians is not None:
        if H is None:
            raise RuntimeError("BCMLinearization.evaluate(x, jacobian=True) returned no Jacobian with h(x)")
        jacobians[0] = -H
    e: np.ndarray = measurement - h
    return e


def bcm_measurement_factor(
    key: int,
    measurement: np.ndarray,
    model: MeasurementModel,
    tensions: np.ndarray,
    streams: Sequence[str],
    in_contact: bool,
    covariance: np.ndarray,
    warm: ChainSolution | None = None,
    rows: np.ndarray | None = None,
    reuse_within: np.ndarray | None = None,
) -> tuple[gtsam.CustomFactor, BCMLinearization]:
    """The BCM measurement factor on state key ``key``.

    Parameters
    ----------
    key : int
        GTSAM key of the state ``x = [F (3) N, s_c mm, eta (n_cab)]`` (a ``gtsam`` Vector).
    measurement : ndarray, shape (m,)
        Block-mean measurement, blocks in the order of ``streams`` (mm; N; N*mm), only the
        kept ``rows``.
    model : MeasurementModel
    tensions : ndarray, shape (n_cab,)
        The keyframe's tensions [N].
    streams : sequence of str
        The blocks in ``measurement``.
    in_contact : bool
    covariance : ndarray, shape (m, m)
        Noise covariance of ``measurement`` (:meth:`MeasurementModel.noise` with the counts).
    warm : ChainSolution, optional
        Warm start of the first solve.
    rows : ndarray of bool, optional
        Kept rows of the blocks (see :class:`BCMLinearization`).
    reuse_within : ndarray (dim,), optional
        First-order reuse of the last linearisation (see :class:`BCMLinearization`).

    Returns
    -------
    factor : gtsam.CustomFactor
    linearization : BCMLinearization
        Its cache (solve counters, failures, the last warm start).

    Raises
    ------
    ShapeError
        ``measurement`` or ``covariance`` do not match the blocks.
    InputError
        The measurement is not finite or the covariance is not positive definite.
    """
    lin = BCMLinearization(model, tensions, streams, in_contact, warm, rows, reuse_within)
    z = np.asarray(measurement, dtype=float)
    if z.shape != (lin.m,):
        raise ShapeError(f"measurement must have shape ({lin.m},) for blocks {lin.streams} (kept rows), got {z.shape}")
    if not np.all(np.isfinite(z)):
        raise InputError(f"measurement {z.tolist()} contains NaN or inf; leave a block without samples out")
    C = np.asarray(covariance, dtype=float)
    if C.shape != (lin.m, lin.m):
        raise ShapeError(f"covariance must have shape ({lin.m}, {lin.m}) for blocks {lin.streams}, got {C.shape}")
    noise = gaussian_noise(C, "measurement")
    return gtsam.CustomFactor(noise, [key], partial(bcm_error, z, lin)), lin
