"""The process model: random walks whose noise depends on the friction regime.

.. math::  x_{k+1} = x_k + w_k, \\qquad w_k \\sim \\mathcal N(0, Q(\\Delta t, \\text{regime}))

* contact force: ``sigma_force`` [N/sqrt(s)], one per axis of the state's force frame (the
  robot base frame: ``x, y`` lateral, ``z`` along the backbone at the base, the cables' pull),
  or one for all; contact location: ``sigma_s_c`` [mm/sqrt(s)];
* friction state ``eta`` of a cable: free (``sigma_eta_stuck`` [1/sqrt(s)]) while the cable
  sticks, because a changing load redistributes static friction; *pinned* while it slides: the
  prediction pulls ``eta`` to the regime's target (:meth:`~.regime.Regime.pinned_eta`: the Dahl
  zones' state driven by the cable's encoder, or by the paper's sign rule +1 pulling in, -1
  paying out; :mod:`bayes_proprio.models.friction`) with a small residual uncertainty
  ``sigma_eta_pinned``.  A slack cable's ``eta`` has no effect and
  keeps its value.
* without contact, the force is held at zero and ``s_c`` is unobservable: its variance is reset
  to that of a uniform distribution over the backbone, ``L^2/12``.

Why the lateral force walks faster than the axial one (``sigma_force = (0.5, 0.5, 0.1)``).
For a random walk with intensity ``q`` per update against a measurement of variance ``r``, the
steady-state gain ``K`` solves ``K^2 / (1 - K) = q / r``; when the true force holds still the
error variance is ``K r / (2 - K)`` while the filter reports ``K r``, so the 95% interval covers
more than 95% (sd ratio ``1/sqrt(2 - K)``).  The F/T measures ``F_x, F_y`` directly and with
little noise: a fast walk gives ``K`` near 1, the filter follows the sensor and its interval is
the sensor's (ratio near 1).  ``F_z`` carries the tension noise of every cable through the
decoupling: it needs the filtering (a small ``K``), and its interval stays conservative (ratio
towards ``1/sqrt(2)``).  ``docs/filters.md`` gives the gains and ratios for the presets'
sensors.  A scalar ``sigma_force`` applies to all three axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._typing import BoolArray, FloatArray, IntArray
from ..errors import InputError
from .regime import Regime
from .state import StateLayout

__all__ = ["RegimeRandomWalk"]


@dataclass(frozen=True)
class RegimeRandomWalk:
    """Random-walk process model with regime-dependent noise (see the module docstring)."""

    layout: StateLayout
    sigma_force: float | tuple[float, float, float] = (0.5, 0.5, 0.1)
    sigma_s_c: float = 1.0
    sigma_eta_stuck: float = 0.5
    sigma_eta_pinned: float = 0.02
    pin_time_s: float = 0.01  # time constant with which a sliding cable's eta goes to +-1
    _q_force: FloatArray = field(init=False, repr=False, compare=False)
    _last: tuple[Regime | None, tuple[IntArray, FloatArray, BoolArray] | None] = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        sf = np.asarray(self.sigma_force, float)
        if sf.shape not in ((), (3,)) or not (np.isfinite(sf).all() and (sf > 0).all()):
            raise InputError(
                f"sigma_force = {self.sigma_force!r} must be one positive intensity [N/sqrt(s)] or "
                "one per force axis (3,), e.g. (0.5, 0.5, 0.1)"
            )
        object.__setattr__(self, "_q_force", np.broadcast_to(sf**2, (3,)).copy())
        object.__setattr__(self, "_last", (None, None))  # the last regime and its parts (hot path)

    def _parts(self, regime: Regime) -> tuple[IntArray, FloatArray, BoolArray]:
        """State indices of the pinned ``eta`` and their targets, and the stuck cables' mask (a
        regime is an immutable object, reused while it does not change: one entry suffices)."""
        last, parts = self._last
        if regime is last and parts is not None:
            return parts
        pin = regime.pinned_eta()
        pinned = np.flatnonzero(np.isfinite(pin))
        parts = (4 + pinned, pin[pinned], regime.code() == 0)  # 0: CableRegime.STUCK
        object.__setattr__(self, "_last", (regime, parts))
        return parts

    def Q(self, dt: float, regime: Regime) -> np.ndarray:
        """Process noise covariance over ``dt`` [s]."""
        return np.diag(self._q_diag(dt, regime))

    def _q_diag(self, dt: float, regime: Regime) -> np.ndarray:
        lay = self.layout
        q = np.zeros(lay.dim)
        q[:3] = self._q_force * dt
        q[lay.s_c] = self.sigma_s_c**2 * dt
        q[4:] = np.where(self._parts(regime)[2], self.sigma_eta_stuck**2 * dt, 0.0)
        return q

    def _pin_weight(self, dt: float) -> float:
        return 1.0 - math.exp(-dt / self.pin_time_s)

    def error_gain(self, dt: float, regime: Regime, in_contact: bool) -> np.ndarray:
        """Diagonal (dim,) of :meth:`predict`'s Jacobian ``d x_pred / d x``: 1 for a random walk,
        ``exp(-dt / pin_time_s)`` for a pinned ``eta``, 0 for the force and ``s_c`` without
        contact (reset).  How a bias of the estimate carries over a prediction."""
        g = np.ones(self.layout.dim)
        i = self._parts(regime)[0]
        if i.size and dt > 0:
            g[i] = 1.0 - self._pin_weight(dt)
        if not in_contact:
            g[:4] = 0.0
        return g

    def predict_mean(self, x: np.ndarray, dt: float, regime: Regime, in_contact: bool) -> np.ndarray:
        """The mean after ``dt`` (dim,): pinned ``eta`` pulled towards +-1 by the weight
        ``w = 1 - exp(-dt / pin_time_s)``, the force and ``s_c`` reset without contact (zero,
        ``L / 2``), projected on the bounds."""
        lay = self.layout
        x = np.array(x, dtype=float)
        i, target, _ = self._parts(regime)
        if i.size and dt > 0:
            w = self._pin_weight(dt)
            x[i] = (1 - w) * x[i] + w * target
        if not in_contact:
            x[:3] = 0.0
            x[lay.s_c] = lay.length / 2.0
        return lay.clip(x)

    def predict(
        self, x: FloatArray, P: FloatArray, dt: float, regime: Regime, in_contact: bool
    ) -> tuple[FloatArray, FloatArray]:
        """Mean (:meth:`predict_mean`) and covariance after ``dt``: random walk, then pinning and
        the no-contact reset."""
        lay = self.layout
        P = P.copy()
        P.flat[:: lay.dim + 1] += self._q_diag(dt, regime)
        i = self._parts(regime)[0]
        if i.size and dt > 0:
            w = self._pin_weight(dt)
            # shrink the variance and the correlations towards the pinned value
            keep = np.sqrt(1.0 - w)
            P[i, :] *= keep
            P[:, i] *= keep
            P[i, i] += w * self.sigma_eta_pinned**2
        if not in_contact:
            idx = [0, 1, 2, lay.s_c]
            P[idx, :] = 0.0
            P[:, idx] = 0.0
            P[0, 0] = P[1, 1] = P[2, 2] = 1e-10
            P[lay.s_c, lay.s_c] = lay.length**2 / 12.0
        return self.predict_mean(x, dt, regime, in_contact), P
