r"""Consider covariance of the design: what a constant error of its uncertain parameters does to the estimate.

The cable offsets (the cables' distances from the neutral axis), the backbone's stiffness and
the cables' modulus are known to a few percent.  Their error is a constant, not noise: the update
counts the model's error in ``R`` once per ``NoiseModel.model_correlation_s``, as if it
decorrelated, so over a contact of seconds the posterior of ``s_c`` shrinks below what the design
allows, most of all without contact-free data to calibrate the offsets (a contact from the first
sample on).

The Schmidt-Kalman *consider* analysis (Schmidt 1966; Gelb, *Applied Optimal Estimation*, 1974,
ch. 7) keeps the parameters ``p`` out of the state and tracks the estimate's sensitivity
``S = d x_hat / d p`` (dim, n_p) to their error ``delta_p``.  With the data decoupled and
predicted with the design's parameters,

.. math::
    z = h(x; p_m) + G\,\delta p + v, \qquad G = \partial W^M_{pred} / \partial p
    \;(\text{displacements and base wrench}),

(for the offsets the decoupled wrench's ``dW^in/do`` and the model's ``dh/do`` add up to the raw
base wrench's sensitivity), an update ``x += K (z - h)`` and a prediction with the transition's
Jacobian ``Phi`` (:meth:`~.process.RegimeRandomWalk.error_gain`) give

.. math::
    S \leftarrow (I - K H)\, S + K G, \qquad S \leftarrow \Phi S,
    \qquad P_{reported} = P + S\, C_p\, S^T,

with ``C_p`` (:meth:`DesignConsider.parameter_covariance`) the offsets' error, one common
relative error of all offsets as the moment's model error in ``R`` assumes (the prior
``model_offset_rel``, or the online calibration's posterior, :mod:`.offsets`), and the stiffness
and cable-modulus factors' (``model_stiffness_rel``, ``model_cable_modulus_rel``).  The filter
itself is unchanged; the model error already in ``R`` is kept, so the reported covariance errs
on the safe side.  ``G`` comes from one chain solve per parameter (forward differences).  The
smoother uses the steady state of the recursion, :func:`gls_sensitivity`, per keyframe.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from ..errors import InputError
from ..mechanics.chain import ChainBatch, ChainModel, ChainSolution
from .measurement import MeasurementModel

__all__ = ["DesignConsider", "gls_sensitivity"]


def gls_sensitivity(H: np.ndarray, R: np.ndarray, G: np.ndarray, free: np.ndarray) -> np.ndarray:
    r"""Steady-state sensitivity (dim, n_p) of an estimate to the design's parameters from one measurement.

    Where the same measurement repeats (a held contact), the estimate that the updates or a
    smoother converge to solves the generalised least squares of the free states, so

    .. math::  S_f = (H_f^T R^{-1} H_f)^{+} H_f^T R^{-1} G,

    zero for the other states (held by their priors, e.g. a sliding cable's pinned ``eta``).  On
    a held contact it agrees with the filter's recursion (tests/test_consider.py); the smoother
    uses it per keyframe.

    Parameters
    ----------
    H : (m, dim) measurement Jacobian;  R : (m, m) its noise;  G : (m, n_p) ``dz/dp``;
    free : (k,) indices of the states the data determine.
    """
    Hf = H[:, free]
    WH = np.linalg.solve(R, Hf)
    S = np.zeros((H.shape[1], G.shape[1]))
    S[free] = np.linalg.pinv(Hf.T @ WH) @ (WH.T @ G)
    return S


def raw_rows(batch: ChainBatch | ChainSolution, streams: Sequence[str]) -> np.ndarray:
    """The chain's displacements and raw base wrench (not decoupled) in the blocks' layout (B, m)."""
    disp, w = np.atleast_2d(batch.displacements), np.atleast_2d(batch.wrench)
    parts = [disp if s == "displacement" else w[:, :3] if s == "force" else w[:, 3:] for s in streams]
    return np.concatenate(parts, axis=1)


class DesignConsider:
    """Sensitivity ``S`` (dim, n_p) of the estimate to a constant error of the design's uncertain
    parameters ``p``: the cable offsets (n_cab) [mm], the backbone's stiffness factor and the
    cables' modulus factor [-] (``n_p = n_cab + 2``).

    Parameters
    ----------
    chain : ChainModel
        The estimator's mechanics model; :meth:`rebuild` after its design changes.
    dim : int
        State dimension.
    step_mm, step_rel : float
        Steps of the forward differences: offsets [mm], factors [-].
    """

    def __init__(self, chain: ChainModel, dim: int, step_mm: float = 1e-3, step_rel: float = 1e-4):
        for name, v in (("step_mm", step_mm), ("step_rel", step_rel)):
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} = {v!r} must be a positive finite-difference step")
        self.steps = np.concatenate([np.full(chain.n_cables, float(step_mm)), [float(step_rel)] * 2])
        self.S = np.zeros((dim, chain.n_cables + 2))
        self.rebuild(chain)

    def rebuild(self, chain: ChainModel) -> None:
        """Perturbed chains of ``chain``'s design (one per parameter); ``S`` is kept."""
        d = chain.design
        designs = []
        for j in range(chain.n_cables):
            cables = tuple(
                dataclasses.replace(c, offset=c.offset + (self.steps[j] if i == j else 0.0))
                for i, c in enumerate(d.cables)
            )
            designs.append(dataclasses.replace(d, cables=cables))
        designs.append(d.scaled(stiffness=1.0 + self.steps[-2]))
        designs.append(d.scaled(cable_modulus=1.0 + self.steps[-1]))
        self._chains = [chain.with_design(x) for x in designs]

    @staticmethod
    def parameter_covariance(model: MeasurementModel) -> FloatArray:
        """``C_p`` (n_p, n_p): the offsets'
        (:meth:`~bayes_proprio.models.measurement.MeasurementModel.offset_covariance`),
        then the stiffness and cable-modulus factors' variances (``NoiseModel.model_stiffness_rel``,
        ``model_cable_modulus_rel``), independent of each other."""
        nc = model.chain.n_cables
        nm = model.noise_model
        C = np.zeros((nc + 2, nc + 2))
        C[:nc, :nc] = model.offset_covariance()
        C[nc, nc] = nm.model_stiffness_rel**2
        C[nc + 1, nc + 1] = nm.model_cable_modulus_rel**2
        return C

    def measurement_jacobian(
        self,
        x: np.ndarray,
        tensions: np.ndarray,
        streams: Sequence[str],
        in_contact: bool,
        side: float,
        nominal: ChainSolution,
    ) -> np.ndarray | None:
        """``G = dz/dp`` (m, n_p) at the state ``x`` (layout ``[F, s_c, eta]``, on its bounds)
        from ``nominal``, the solution at ``x`` (also the warm start); None if a perturbed
        solve did not converge."""
        G = self.measurement_jacobian_batch(
            np.asarray(x, float)[None],
            np.asarray(tensions, float)[None],
            streams,
            np.array([bool(in_contact)]),
            side,
            nominal,
        )[0]
        return None if not np.isfinite(G).all() else G

    def measurement_jacobian_batch(
        self,
        X: FloatArray,
        tensions: FloatArray,
        streams: Sequence[str],
        in_contact: ArrayLike,
        side: float,
        nominal: ChainBatch | ChainSolution,
    ) -> FloatArray:
        """``G`` (B, m, n_p) for states ``X`` (B, dim) with tensions (B, n_cab) [N]; ``nominal``
        is their solution (a ``ChainBatch`` of B rows, or one ``ChainSolution`` for B = 1),
        also the warm start.  NaN where a perturbed solve did not converge."""
        X = np.atleast_2d(np.asarray(X, float))
        T = np.atleast_2d(np.asarray(tensions, float))
        on = np.asarray(in_contact, bool)
        z0 = raw_rows(nominal, streams)
        G = np.empty((len(X), z0.shape[1], len(self._chains)))
        for j, ch in enumerate(self._chains):
            b = ch.solve_force_arrays(T, X[:, :3], X[:, 3], X[:, 4:], on, side, nominal)
            G[:, :, j] = (raw_rows(b, streams) - z0) / self.steps[j]
            G[~b.converged, :, j] = np.nan
        return G

    def update(self, K: np.ndarray, H: np.ndarray, G: np.ndarray) -> None:
        """After a measurement update with gain ``K`` (dim, m) and Jacobian ``H`` (m, dim)."""
        self.S = self.S - K @ (H @ self.S - G)

    def predict(self, gain: np.ndarray) -> None:
        """After a prediction whose Jacobian is ``diag(gain)`` (dim,)."""
        self.S = self.S * np.asarray(gain, float)[:, None]

    def reset(self, index: int | slice | Sequence[int] | np.ndarray) -> None:
        """Rows of states that restart without memory (e.g. at a contact onset)."""
        self.S[index] = 0.0

    def covariance(self, parameter_cov: np.ndarray) -> np.ndarray:
        """``S C_p S^T`` (dim, dim) for the parameters' error covariance ``C_p`` (n_p, n_p)
        (:meth:`parameter_covariance`)."""
        cov: FloatArray = self.S @ np.asarray(parameter_cov, float) @ self.S.T
        return cov
