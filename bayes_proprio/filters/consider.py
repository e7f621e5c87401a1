r"""Consider covariance of the cable offsets: what a constant offset error does to the estimate.

The cable offsets (the cables' distances from the neutral axis) enter every flexure's bending
moment and the cables' own moment on the F/T sensor.  Their error is a constant, not noise: the
update counts it in ``R`` once per ``NoiseModel.model_correlation_s``, as if it decorrelated, so
over a contact of seconds the posterior of ``s_c`` shrinks below what the offsets allow.  Without
contact-free data to calibrate them (a contact from the first sample on) the ``s_c`` error is
then several posterior standard deviations.

The Schmidt-Kalman *consider* analysis (Schmidt 1966; Gelb, *Applied Optimal Estimation*, 1974,
ch. 7) keeps the offsets out of the state and tracks the estimate's sensitivity
``S = d x_hat / d o`` (dim, n_cab) to their error ``delta_o``.  With the data decoupled and
predicted with the design's offsets ``o_m``,

.. math::
    z = h(x; o_m) + G\,\delta o + v, \qquad G = \partial W^M_{pred} / \partial o
    \;(\text{displacements and base wrench}),

(the decoupled wrench's ``dW^in/do`` and the model's ``dh/do`` add up to the raw base wrench's
sensitivity), an update ``x += K (z - h)`` and a prediction with the transition's Jacobian
``Phi`` (:meth:`~.process.RegimeRandomWalk.error_gain`) give

.. math::
    S \leftarrow (I - K H)\, S + K G, \qquad S \leftarrow \Phi S,
    \qquad P_{reported} = P + S\, C_o\, S^T, \quad C_o = \mathrm{diag}(\sigma_o^2),

with ``sigma_o`` the offsets' standard deviations in use (the prior ``model_offset_rel`` or the
online calibration's posterior, :mod:`.offsets`).  The filter itself is unchanged; the offsets'
part already in ``R`` is kept, so the reported covariance errs on the safe side.  ``G`` comes
from one chain solve per cable with its offset moved by ``step_mm`` (forward differences).
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from ..mechanics.chain import ChainBatch, ChainModel, ChainSolution

__all__ = ["OffsetConsider"]


def raw_rows(batch: ChainBatch | ChainSolution, streams: Sequence[str]) -> np.ndarray:
    """The chain's displacements and raw base wrench (not decoupled) in the blocks' layout (B, m)."""
    disp, w = np.atleast_2d(batch.displacements), np.atleast_2d(batch.wrench)
    parts = [disp if s == "displacement" else w[:, :3] if s == "force" else w[:, 3:] for s in streams]
    return np.concatenate(parts, axis=1)


class OffsetConsider:
    """Sensitivity ``S`` (dim, n_cab) of the estimate to a constant error of the cable offsets.

    Parameters
    ----------
    chain : ChainModel
        The estimator's mechanics model; :meth:`rebuild` after its design changes.
    dim : int
        State dimension.
    step_mm : float
        Offset step of the forward differences [mm].
    """

    def __init__(self, chain: ChainModel, dim: int, step_mm: float = 1e-3):
        if not (np.isfinite(step_mm) and step_mm > 0):
            raise ValueError(f"step_mm = {step_mm!r} must be a positive offset step [mm]")
        self.step = float(step_mm)
        self.S = np.zeros((dim, chain.n_cables))
        self.rebuild(chain)

    def rebuild(self, chain: ChainModel) -> None:
        """Perturbed chains of ``chain``'s design (one per cable); ``S`` is kept."""
        d = chain.design
        self._chains = []
        for j in range(chain.n_cables):
            cables = tuple(dataclasses.replace(c, offset=c.offset + (self.step if i == j else 0.0))
                           for i, c in enumerate(d.cables))
            self._chains.append(chain.with_design(dataclasses.replace(d, cables=cables)))

    def measurement_jacobian(self, x: np.ndarray, tensions: np.ndarray, streams: Sequence[str],
                             in_contact: bool, side: float, nominal: ChainSolution) -> np.ndarray | None:
        """``G = dz/do`` (m, n_cab) at the state ``x`` (layout ``[F, s_c, eta]``, on its bounds)
        from ``nominal``, the solution at ``x`` (also the warm start); None if a perturbed
        solve did not converge."""
        lay_sc = 3
        T = np.asarray(tensions, float)[None]
        F, s, eta = x[None, :3], x[None, lay_sc], x[None, lay_sc + 1:]
        on = np.array([bool(in_contact)])
        z0 = raw_rows(nominal, streams)[0]
        G = np.empty((len(z0), len(self._chains)))
        for j, ch in enumerate(self._chains):
            b = ch.solve_force_arrays(T, F, s, eta, on, side, nominal)
            if not b.converged.all():
                return None
            G[:, j] = (raw_rows(b, streams)[0] - z0) / self.step
        return G

    def update(self, K: np.ndarray, H: np.ndarray, G: np.ndarray) -> None:
        """After a measurement update with gain ``K`` (dim, m) and Jacobian ``H`` (m, dim)."""
        self.S = self.S - K @ (H @ self.S - G)

    def predict(self, gain: np.ndarray) -> None:
        """After a prediction whose Jacobian is ``diag(gain)`` (dim,)."""
        self.S = self.S * np.asarray(gain, float)[:, None]

    def reset(self, index) -> None:
        """Rows of states that restart without memory (e.g. at a contact onset)."""
        self.S[index] = 0.0

    def covariance(self, offset_std: np.ndarray) -> np.ndarray:
        """``S C_o S^T`` (dim, dim) for offsets with standard deviations ``offset_std`` (n_cab,) [mm]."""
        Ss = self.S * np.asarray(offset_std, float)[None, :]
        return Ss @ Ss.T
