r"""Two in-plane contacts: the measurement model, its Jacobian and the Fisher information.

Two point contacts in the bending plane carry six unknowns,

.. math::  \theta = [F_{1x}, F_{1z}, s_1, F_{2x}, F_{2z}, s_2]
    \quad [\mathrm{N}, \mathrm{N}, \mathrm{mm}, \mathrm{N}, \mathrm{N}, \mathrm{mm}],

forces in the robot base frame, locations along the backbone from the base, plus the friction
state ``eta`` (n_cab) as a nuisance.  The base sensors give the cable displacements, the
decoupled contact wrench ``W^C`` (force [N] and moment [N*mm], sensor frame) and the tensions,
which are the chain's input.  The prediction is the BCM chain in force mode with two contacts
(:meth:`~bayes_proprio.mechanics.chain.ChainModel.solve_force_batch`, ``K = 2``), in the same
measurement layout ``[displacement (n_cab), force (3), moment (3)]`` and with the same noise
(:meth:`~bayes_proprio.models.measurement.MeasurementModel.noise`) as the single-contact model,
so the two hypotheses are compared on equal terms.

Fisher information of one update with Jacobian ``H = dh/dp`` (m, 6 + n_cab) and covariance ``R``:

.. math::  J = H^T R^{-1} H, \qquad \mathrm{Cov}(\hat p) \succeq J^{-1},

and over ``N`` updates of a static segment ``J_N = N J`` (white noise; a model error that
repeats itself is not averaged down, so it enters ``R`` with the ``model_scale`` of
:class:`~bayes_proprio.models.measurement.NoiseModel`).  Where ``J`` is singular the
configuration is not identifiable: :func:`crlb` reports the rank, the unidentifiable
directions and infinite bounds instead of an inverse of a singular matrix.

Why a single update cannot identify two contacts: in the plane the contact wrench has three
informative components (``F_x``, ``F_z``, ``M_y``), and any in-plane wrench is reproduced by
one force on its line of action (the *equivalent single point*); what distinguishes two loads
from their equivalent point is only the bending between them, seen through the cable
displacements (n_cab rows, with ``eta`` unknown).  With two cables that is at most 5 rows for
6 + 2 unknowns.  A sequence of *different* configurations (the robot bending while the loads
stay at their material points) adds rows; :func:`segment_information` sums them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from ..mechanics.chain import ChainBatch
from .measurement import MeasurementModel

__all__ = ["CRLB", "N_THETA", "TwoContactModel", "crlb", "segment_information", "theta_information"]

#: Number of in-plane two-contact parameters ``[F1x, F1z, s1, F2x, F2z, s2]``.
N_THETA = 6
#: Forward-difference steps of the Jacobian: 1e-3 N on the forces, 1e-2 mm on the locations,
#: 1e-3 on ``eta`` (as :meth:`MeasurementModel.jacobian`).
_STEP_FORCE, _STEP_S, _STEP_ETA = 1e-3, 1e-2, 1e-3
#: Locations closer than this are one contact for the chain [mm] (the solver splits elements).
MIN_SEPARATION_MM = 0.5


class TwoContactModel:
    """``h(p; T)`` for two in-plane contacts, ``p = [theta (6), eta (n_cab)]``.

    Parameters
    ----------
    model : MeasurementModel
        The single-contact measurement model: its chain (``max_contacts >= 2``), contact side,
        blocks and noise are used as they are.
    """

    def __init__(self, model: MeasurementModel):
        if model.chain.max_contacts < 2:
            raise InputError(
                f"the chain carries at most {model.chain.max_contacts} contact(s); build the ChainModel "
                "with max_contacts >= 2 for a two-contact model"
            )
        self.model = model
        self.chain = model.chain
        self.n_cables = model.chain.n_cables
        self.dim = N_THETA + self.n_cables
        self._steps = np.array(
            [_STEP_FORCE, _STEP_FORCE, _STEP_S, _STEP_FORCE, _STEP_FORCE, _STEP_S] + [_STEP_ETA] * self.n_cables
        )

    # ------------------------------------------------------------------ checks
    def check(self, P: np.ndarray) -> np.ndarray:
        """``P`` as a (B, 6 + n_cab) float array, checked: finite, ``s`` in ``[0, length]``, the two
        locations at least :data:`MIN_SEPARATION_MM` apart, ``eta`` in ``[-1, 1]``."""
        P = np.atleast_2d(np.asarray(P, dtype=float))
        if P.ndim != 2 or P.shape[1] != self.dim:
            raise ShapeError(
                f"two-contact parameters must have {self.dim} columns [F1x, F1z, s1, F2x, F2z, s2, eta x "
                f"{self.n_cables}], got shape {np.shape(P)}"
            )
        if not np.isfinite(P).all():
            raise InputError("two-contact parameters contain NaN or inf; pass finite forces [N], locations [mm], eta")
        L = self.chain.length
        s = P[:, [2, 5]]
        if (s < 0).any() or (s > L).any():
            raise InputError(f"contact locations {s[(s < 0) | (s > L)][:3]} mm lie outside [0, {L}] mm")
        sep = np.abs(s[:, 0] - s[:, 1])
        if (sep < MIN_SEPARATION_MM).any():
            raise InputError(
                f"contact locations {s[sep < MIN_SEPARATION_MM][0]} mm are {sep.min():.3g} mm apart, less than "
                f"{MIN_SEPARATION_MM} mm: that is one contact; use the single-contact model"
            )
        eta = P[:, N_THETA:]
        if (np.abs(eta) > 1.0 + 1e-12).any():
            raise InputError(f"friction states eta must lie in [-1, 1], got {eta[np.abs(eta) > 1][:3]}")
        return P

    def _tensions(self, tensions: np.ndarray, B: int) -> np.ndarray:
        T = np.asarray(tensions, dtype=float)
        if T.ndim == 1:
            T = np.repeat(T[None], B, axis=0)
        if T.shape != (B, self.n_cables):
            raise ShapeError(
                f"tensions must have shape ({self.n_cables},) or ({B}, {self.n_cables}) [N], got {T.shape}"
            )
        if not np.isfinite(T).all():
            raise InputError("tensions contain NaN or inf [N]; pass the measured tensions")
        return T

    # ------------------------------------------------------------------ function
    def solve(self, P: np.ndarray, tensions: np.ndarray, warm: ChainBatch | None = None) -> ChainBatch:
        """Chain solves of the parameters ``P`` (B, 6 + n_cab) with ``tensions`` (n_cab,) or (B, n_cab) [N]."""
        P = self.check(P)
        B = P.shape[0]
        T = self._tensions(tensions, B)
        F = np.zeros((B, 2, 3))
        F[:, 0, 0], F[:, 0, 2] = P[:, 0], P[:, 1]
        F[:, 1, 0], F[:, 1, 2] = P[:, 3], P[:, 4]
        s = P[:, [2, 5]]
        on = np.ones((B, 2), bool)
        return self.chain.solve_force_batch(T, F, s, P[:, N_THETA:], on, self.model.side, warm)

    def predict(
        self,
        P: np.ndarray,
        tensions: np.ndarray,
        streams: Sequence[str] | None = None,
        warm: ChainBatch | None = None,
    ) -> tuple[np.ndarray, ChainBatch]:
        """Predicted measurements (B, m) of the blocks ``streams`` and the chain solutions; rows
        whose solve did not converge are NaN."""
        batch = self.solve(P, tensions, warm)
        Z = self.model.from_batch(batch, streams)
        Z[~batch.converged] = np.nan
        return Z, batch

    def jacobian(
        self, p: np.ndarray, tensions: np.ndarray, streams: Sequence[str] | None = None, central: bool = False
    ) -> tuple[np.ndarray, np.ndarray, ChainBatch]:
        """``h(p)`` (m,), ``dh/dp`` (m, 6 + n_cab) and the nominal solve, in one batch.

        Forward differences (steps as :meth:`MeasurementModel.jacobian`, taken inwards at a
        bound), or central differences with ``central=True`` (a check of the former).

        Raises
        ------
        InputError
            If a solve of the batch did not converge (the Jacobian would be garbage).
        """
        p = self.check(p)[0]
        h = self._steps.copy()
        L = self.chain.length
        lo = np.concatenate([[-np.inf, -np.inf, 0.0, -np.inf, -np.inf, 0.0], -np.ones(self.n_cables)])
        hi = np.concatenate([[np.inf, np.inf, L, np.inf, np.inf, L], np.ones(self.n_cables)])
        if central:
            h = np.minimum(h, 0.999 * np.minimum(p - lo, hi - p))
            if (h <= 0).any():
                raise InputError(f"central differences need p strictly inside its bounds, got {p}")
            X = np.repeat(p[None], 2 * self.dim + 1, axis=0)
            X[1 : self.dim + 1] += np.diag(h)
            X[self.dim + 1 :] -= np.diag(h)
        else:
            h = np.where(p + h > hi, -h, h)
            X = np.repeat(p[None], self.dim + 1, axis=0)
            X[1:] += np.diag(h)
        Z, batch = self.predict(X, tensions, streams)
        if not batch.converged.all():
            raise InputError(
                f"{int((~batch.converged).sum())} chain solve(s) of the two-contact Jacobian at p = {np.round(p, 4)} "
                "did not converge; the configuration is outside the model's reach"
            )
        if central:
            H = (Z[1 : self.dim + 1] - Z[self.dim + 1 :]).T / (2 * h)
        else:
            H = (Z[1:] - Z[0]).T / h
        return Z[0], H, batch

    # ------------------------------------------------------------------ information
    def information(
        self,
        p: np.ndarray,
        tensions: np.ndarray,
        streams: Sequence[str] | None = None,
        n_ft: int = 1,
        n_encoder: int = 1,
        model_scale: float = 1.0,
        slack_n: float = 1e-3,
    ) -> np.ndarray:
        """Fisher information ``H^T R^-1 H`` (6 + n_cab, 6 + n_cab) of one update.

        ``R`` is :meth:`MeasurementModel.noise` at the solved state (the tension noise through
        the model and the decoupling, the model error times ``model_scale``, the moment's error
        from the offsets and the contact point with the *resultant* force).  The displacement
        of a slack cable (tension below ``slack_n`` [N]) is dropped, as the filters do.
        """
        streams = self.model.streams(streams)
        _, H, b = self.jacobian(p, tensions, streams)
        T = np.asarray(tensions, float)
        p = np.asarray(p, float)
        x1 = self.model.layout.pack(np.array([p[0] + p[3], 0.0, p[1] + p[4]]), p[2], p[N_THETA:])
        sens = self.model.tension_sensitivity(b, T, x1, 0, True)
        F = np.array([p[0] + p[3], 0.0, p[1] + p[4]])
        R = self.model.noise(streams, n_ft, n_encoder, sens, b.displacements[0], T, F, model_scale)
        keep = np.ones(H.shape[0], bool)
        if "displacement" in streams:
            keep[: self.n_cables] = T > slack_n
        Hk, Rk = H[keep], R[np.ix_(keep, keep)]
        J = Hk.T @ np.linalg.solve(Rk, Hk)
        return np.asarray(0.5 * (J + J.T), dtype=np.float64)


@dataclass(frozen=True)
class CRLB:
    """Cramer-Rao bound of a set of parameters from a Fisher information.

    Attributes
    ----------
    std : ndarray (n,)
        Bound on the standard deviation of every parameter (units of the parameter); ``inf``
        where the information leaves it undetermined.
    cov : ndarray (n, n)
        ``inv(J)`` (pseudo-inverse on the identifiable subspace; ``inf`` rows for the rest).
    rank : int
        Numerical rank of ``J`` (singular values above ``rtol`` times the largest, after scaling
        every parameter to unit information on the diagonal).
    null : ndarray (n, n - rank)
        Unidentifiable directions (in the scaled parameters, one column per direction).
    identifiable : bool
        ``rank == n``.
    """

    std: np.ndarray
    cov: np.ndarray
    rank: int
    null: np.ndarray
    identifiable: bool


def crlb(J: np.ndarray, rtol: float = 1e-9) -> CRLB:
    """The bound ``inv(J)`` with an honest rank test.

    The information is scaled to a unit diagonal (``D^-1/2 J D^-1/2``) before its singular
    values are compared with ``rtol``, so parameters in N and mm compare fairly.  A parameter
    with a component along an unidentifiable direction has an infinite bound.
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2 or J.shape[0] != J.shape[1]:
        raise ShapeError(f"Fisher information must be square (n, n), got shape {J.shape}")
    if not np.isfinite(J).all():
        raise InputError("Fisher information contains NaN or inf; a Jacobian or a noise covariance failed")
    n = J.shape[0]
    d = np.sqrt(np.clip(np.diag(J), 0.0, None))
    dead = d <= 0
    d[dead] = 1.0
    Js = J / np.outer(d, d)
    Js[dead, :] = 0.0
    Js[:, dead] = 0.0
    U, sv, _ = np.linalg.svd(Js)
    good = sv > rtol * max(sv[0], np.finfo(float).tiny)
    rank = int(good.sum())
    null = U[:, ~good]
    cov_s = (U[:, good] / sv[good]) @ U[:, good].T
    cov = cov_s / np.outer(d, d)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    undetermined = dead | (np.abs(null) > 1e-6).any(axis=1) if null.size else dead
    std = np.where(undetermined, np.inf, std)
    cov = cov.copy()
    cov[undetermined, :] = np.inf
    cov[:, undetermined] = np.inf
    return CRLB(std=std, cov=cov, rank=rank, null=null, identifiable=rank == n)


def theta_information(J: np.ndarray, eta_known: bool = False) -> np.ndarray:
    """Information (6, 6) on ``theta`` from the information (6 + n_cab, 6 + n_cab) on ``[theta, eta]``.

    ``eta`` unknown: the Schur complement ``J_tt - J_te J_ee^+ J_et`` (the information left on
    ``theta`` once the friction state has explained what it can); ``eta`` known: ``J_tt``.
    """
    J = np.asarray(J, float)
    if J.ndim != 2 or J.shape[0] != J.shape[1] or J.shape[0] < N_THETA:
        raise ShapeError(f"information must be square with at least {N_THETA} rows, got shape {J.shape}")
    Jtt = J[:N_THETA, :N_THETA]
    if eta_known or J.shape[0] == N_THETA:
        return Jtt.copy()
    Jte, Jee = J[:N_THETA, N_THETA:], J[N_THETA:, N_THETA:]
    out = Jtt - Jte @ np.linalg.pinv(Jee, rcond=1e-12, hermitian=True) @ Jte.T
    return np.asarray(0.5 * (out + out.T), dtype=np.float64)


def segment_information(
    model: TwoContactModel,
    params: np.ndarray,
    tensions: np.ndarray,
    updates_per_state: float,
    streams: Sequence[str] | None = None,
    n_ft: int = 1,
    model_scale: float = 1.0,
    eta_known: bool = False,
) -> np.ndarray:
    """Information (6, 6) on ``theta`` from ``B`` states held ``updates_per_state`` updates each.

    The contacts stay at their material points with constant forces (``theta`` shared) while
    the robot moves through the states' tensions; every state has its own friction state
    (the rows' ``eta``), unknown and eliminated per state (:func:`theta_information`) unless
    ``eta_known``.  ``params`` (B, 6 + n_cab), ``tensions`` (B, n_cab) [N].
    """
    P = model.check(params)
    T = np.atleast_2d(np.asarray(tensions, float))
    if T.shape[0] != P.shape[0]:
        raise ShapeError(f"params ({P.shape[0]} rows) and tensions ({T.shape[0]} rows) must match")
    if not np.isfinite(updates_per_state) or updates_per_state <= 0:
        raise InputError(f"updates_per_state = {updates_per_state!r} must be a positive number of updates")
    J = np.zeros((N_THETA, N_THETA))
    for p, t in zip(P, T):
        Jp = model.information(p, t, streams, n_ft=n_ft, model_scale=model_scale)
        J += updates_per_state * theta_information(Jp, eta_known)
    return J
