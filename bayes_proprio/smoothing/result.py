r"""What the smoother hands back: the smoothed states, their marginals and the shape's bounds.

* :class:`SmootherResult` - per keyframe the posterior mean and marginal covariance, the
  contact and regime flags, the tip and backbone bounds; :meth:`SmootherResult.write` stores
  them into the session file.
* :func:`floor_s_c_std` - the reported ``s_c`` standard deviation floored in contact.
* :func:`tip_contact_segments` - the test that places a contact segment at the tip.
* :class:`SmootherError` - the graph could not be solved.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._typing import FloatArray
from ..errors import BayesProprioError, InputError
from ..estimates import Estimate
from ..models.regime import Regime
from ..models.state import StateLayout
from .uncertainty import Z95, ShapeBounds

__all__ = [
    "SmootherError",
    "SmootherResult",
    "floor_s_c_std",
    "jsonable",
    "place_tip_contacts",
    "tip_contact_segments",
]


class SmootherError(BayesProprioError, RuntimeError):
    """The smoother could not solve the graph (e.g. an indeterminate linear system)."""


@dataclass
class SmootherResult:
    """Smoothed states of every keyframe with their marginals and the shape's 95% bounds.

    Attributes
    ----------
    t : ndarray (K,)   keyframe times [s]
    mean : ndarray (K, dim)   posterior means ``[F (3) N base frame, s_c mm, eta]``, on the bounds
    cov : ndarray (K, dim, dim)   marginal covariances
    layout : StateLayout
    in_contact, onset : ndarray (K,) bool
    regime : ndarray (K, n_cab) int8   :class:`~bayes_proprio.models.regime.CableRegime` codes
    regimes : list of Regime
    streams : list of tuple of str   measurement blocks per keyframe
    shape : ShapeBounds   tip and backbone nodes with 95% bounds
    method : str   the back end
    status : str   ``"ok"`` or ``;``-separated problems (see :attr:`converged`)
    converged : bool   the optimiser met its tolerance and every chain solve converged
    diagnostics : dict   timings [s], iterations, chain solves, cache hits, counters
    settings : dict   the smoother's settings (JSON-serialisable)
    at_tip : ndarray (K,) bool   keyframes of contacts placed at the tip by the tip test
        (:func:`tip_contact_segments`; their ``s_c`` is ``L``, their covariance the marginal's)
    """

    t: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    layout: StateLayout
    in_contact: np.ndarray
    onset: np.ndarray
    regime: np.ndarray
    regimes: list[Regime]
    streams: list[tuple[str, ...]]
    shape: ShapeBounds
    method: str
    status: str = "ok"
    converged: bool = True
    diagnostics: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    at_tip: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def std(self) -> np.ndarray:
        """(K, dim) marginal standard deviations."""
        sd: FloatArray = np.sqrt(np.maximum(np.diagonal(self.cov, axis1=1, axis2=2), 0.0))
        return sd

    def bounds95(self) -> tuple[np.ndarray, np.ndarray]:
        """Marginal 95% intervals (K, dim): mean -/+ 1.96 std, clipped to the state bounds."""
        s = self.std
        return self.layout.clip(self.mean - Z95 * s), self.layout.clip(self.mean + Z95 * s)

    def estimates(self) -> list[Estimate]:
        """One :class:`~bayes_proprio.estimates.Estimate` per keyframe."""
        return [
            Estimate(
                t=float(self.t[k]),
                mean=self.mean[k].copy(),
                cov=self.cov[k].copy(),
                layout=self.layout,
                in_contact=bool(self.in_contact[k]),
                regime=self.regimes[k],
                updates=(("smoothed", "baseline-init") if self.onset[k] else ("smoothed",))
                + (("tip-contact",) if len(self.at_tip) and self.at_tip[k] else ())
                + self.streams[k],
                tip_position=self.shape.tip[k].copy(),
                status="ok" if not self.shape.failed[k] else "shape-solve-failed",
            )
            for k in range(len(self))
        ]

    def write(self, path: str | os.PathLike[str], name: str = "smoother", overwrite: bool = False) -> None:
        """Store into ``/estimates/<name>`` of a finished session file (:func:`~bayes_proprio.session.write_estimates`).

        Besides ``t, mean, cov`` the set holds ``tip_pos, tip_lo95, tip_hi95`` (K, 3) [mm],
        ``in_contact, onset, at_tip`` (K,), ``regime`` (K, n_cab), ``bounds95_lo, bounds95_hi``
        (K, dim), ``backbone, backbone_lo95, backbone_hi95`` (K, P, 3) [mm] (design nodes),
        and the status, method, settings and diagnostics in its metadata.
        """
        from ..session import write_estimates

        lo, hi = self.bounds95()
        extra = {
            "tip_pos": self.shape.tip,
            "tip_lo95": self.shape.tip_lo95,
            "tip_hi95": self.shape.tip_hi95,
            "in_contact": self.in_contact.astype(bool),
            "onset": self.onset.astype(bool),
            "regime": self.regime,
            "at_tip": (self.at_tip if len(self.at_tip) else np.zeros(len(self), bool)).astype(bool),
            "bounds95_lo": lo,
            "bounds95_hi": hi,
            "backbone": self.shape.nodes,
            "backbone_lo95": self.shape.nodes_lo95,
            "backbone_hi95": self.shape.nodes_hi95,
        }
        meta = {
            "estimator": "smoother",
            "method": self.method,
            "status": self.status,
            "converged": self.converged,
            "shape_method": self.shape.method,
            "settings": self.settings,
            "diagnostics": jsonable(self.diagnostics),
        }
        write_estimates(
            path, name, self.t, self.mean, self.cov, self.layout.labels, extra=extra, meta=meta, overwrite=overwrite
        )


def floor_s_c_std(cov: np.ndarray, in_contact: np.ndarray, index: int, floor: float) -> np.ndarray:
    """Covariances (K, dim, dim) with the ``s_c`` variance raised to ``floor^2`` in contact.

    The shortfall is added to the diagonal (as the online filter does), which keeps every
    covariance positive semi-definite and leaves the other components' marginals unchanged.

    Parameters
    ----------
    cov : ndarray (K, dim, dim)   marginal covariances
    in_contact : ndarray (K,) bool
    index : int   the ``s_c`` component
    floor : float   standard deviation [mm]; 0 leaves ``cov`` unchanged
    """
    if floor <= 0:
        return cov
    out = np.array(cov, dtype=float, copy=True)
    short = np.where(np.asarray(in_contact, bool), np.maximum(floor**2 - out[:, index, index], 0.0), 0.0)
    out[:, index, index] += short
    return out


def tip_contact_segments(
    mean: np.ndarray, cov: np.ndarray, in_contact: np.ndarray, index: int, length: float, z: float
) -> list[tuple[int, int, float]]:
    r"""Contact segments whose data cannot tell their contact from one at the tip ``s_c = L``.

    A contact at the distal end is a case of its own (tip loads, a probe's tip on tissue): the
    point ``s_c = L`` is the bound of the state, where the MAP of a contact at the tip lies
    inside by the noise and by what the design's error moves it (the online filter projects
    its state on the bound after every update, which keeps it there).  Per contact segment
    (a run of contact keyframes) the test statistic is the segment's mean distance from the
    tip in units of its median reported standard deviation,

    .. math::  d = \overline{(L - \hat s_c)} \,/\, \operatorname{median}(\sigma_{s_c}),

    and the tip hypothesis is kept when ``d < z`` (the tip lies inside the segment's
    ``z``-interval: at 1.96 the 95 % one).  A body contact a few standard deviations from the
    tip is never moved; one closer is, which is the price: the threshold is a prior on tip
    contacts.  Against a body contact uniform over ``[0, L]`` the Bayes factor of the tip is
    about ``L / (sqrt(2 pi) sigma) exp(-d^2 / 2)``, so with even prior odds and
    ``sigma = 0.63`` mm the tip is the more probable hypothesis up to ``d = 2.3``.  The caller
    passes ``cov`` without heuristic floors: the data's marginal and the design's consider
    term.

    Parameters
    ----------
    mean : ndarray (K, dim)   smoothed states (``s_c`` [mm] at ``index``)
    cov : ndarray (K, dim, dim)   their reported covariances
    in_contact : ndarray (K,) bool
    index : int   the ``s_c`` component
    length : float   backbone length ``L`` [mm]
    z : float   threshold of the test (> 0)

    Returns
    -------
    list of (start, stop, d)
        Keyframe ranges ``[start, stop)`` that pass the test, with their statistic.
    """
    if not (np.isfinite(z) and z > 0):
        raise InputError(f"tip test threshold z = {z!r} must be a positive number of standard deviations")
    on = np.asarray(in_contact, bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2]):
        sd = np.sqrt(np.maximum(cov[a:b, index, index], 0.0))
        med = float(np.median(sd))
        if not med > 0:
            continue
        d = float(np.mean(length - mean[a:b, index])) / med
        if d < z:
            out.append((int(a), int(b), d))
    return out


def place_tip_contacts(
    mean: np.ndarray,
    cov: np.ndarray,
    in_contact: np.ndarray,
    layout: StateLayout,
    tip_test_z: float | None,
    s_c_std_floor: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int, float]]]:
    """The tip test (:func:`tip_contact_segments`, on the covariances the data and the design's
    error give) and then the ``s_c`` floor (:func:`floor_s_c_std`, which is neither).

    Returns the means with the segments at the tip placed at ``s_c = L``, the floored
    covariances, the (K,) flags of those keyframes and the segments ``(start, stop, d)``.
    """
    on = np.asarray(in_contact, bool)
    tips = [] if tip_test_z is None else tip_contact_segments(mean, cov, on, layout.s_c, layout.length, tip_test_z)
    cov = floor_s_c_std(cov, on, layout.s_c, s_c_std_floor)
    mean = np.array(mean, dtype=float, copy=True)
    at_tip = np.zeros(len(on), bool)
    for a, b, _ in tips:
        mean[a:b, layout.s_c] = layout.length
        at_tip[a:b] = True
    return mean, cov, at_tip, tips


def jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into Python numbers and lists (for JSON metadata)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj
