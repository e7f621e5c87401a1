"""The measurement update of the online estimator (private; a base of :class:`~.online.OnlineEstimator`).

One update (:meth:`MeasurementUpdate._measurement_update`) on the measured blocks ``z`` with the
model's input ``T``:

* UKF: the sigma points of the prior (without contact only those that move ``eta``), the mean
  with each tension nudged, solved through the chain in one warm-started batch; predictions
  beyond the friction bounds extrapolated (:func:`~.ukf.extrapolate_beyond_bounds`); the tip
  covariance by the unscented transform of the same points, conditioned on the update, and the
  statistical linearisation ``H = P_xz^T (P^-)^{-1}`` (:func:`._core.unscented_tip_cov`);
* EKF: ``h(x)`` and ``H`` by forward differences in one batch; the tip covariance by the
  unscented transform of the shape on the posterior (:class:`~.tip_covariance.PosteriorTipTransform`)
  or its linearisation (:attr:`~.options.FilterOptions.tip_covariance`);
* both: the noise ``R`` with the tension sensors' share through ``dDelta/dT`` (refreshed every
  ``sensitivity_every`` updates), the design's consider term in contact
  (:mod:`bayes_proprio.models.consider`), the NIS against the sensors' noise
  (:func:`~.nis.reference_nis`) and the tension sensors' share of the tip covariance
  (:func:`~.tip_covariance.tension_tip_sensitivity`).
"""

from __future__ import annotations

import numpy as np

from .._typing import BoolArray, FloatArray, IntArray
from ..mechanics.chain import ChainBatch, ChainModel, ChainSolution
from ..models.consider import DesignConsider
from ..models.contact import ContactDetector
from ..models.measurement import MeasurementModel
from ..models.state import StateLayout
from . import _core
from .ekf import GuardedEKF
from .nis import reference_nis
from .options import Counters, FilterOptions
from .tip_covariance import (
    PosteriorTipTransform,
    linearised_tip_covariance,
    tension_tip_sensitivity,
    unscented_tip_covariance,
)
from .ukf import BatchedUKF, extrapolate_beyond_bounds, rows_that_move

__all__ = ["MeasurementUpdate"]


class MeasurementUpdate:
    """The measurement update of :class:`~.online.OnlineEstimator`, which sets the attributes
    declared here."""

    kind: str
    options: FilterOptions
    chain: ChainModel
    model: MeasurementModel
    layout: StateLayout
    core: BatchedUKF | GuardedEKF
    contact: ContactDetector
    counters: Counters
    consider: DesignConsider | None
    _parameter_cov: np.ndarray
    _G: FloatArray | None  #: dz/dp for all blocks in contact (DesignConsider.measurement_jacobian)
    _warm: ChainBatch | None  #: the last update's batch (row i starts from its row i)
    _tip_warm: ChainBatch | None  #: the EKF's last batch of posterior sigma points
    _tip_transform: PosteriorTipTransform | None
    _tip_cov: np.ndarray  #: tip covariance of the last update [mm^2]
    _tip_sens: np.ndarray | None  #: dp_tip/dT [mm/N] at the mean
    _sens: np.ndarray | None  #: dDelta/dT [mm/N] at the mean
    _dT: float  #: step of the tension sensitivity [N]
    _lower: np.ndarray  #: the friction states' box
    _upper: np.ndarray
    _model_scale: float
    _nis_white: float

    @property
    def in_contact(self) -> bool:
        """Whether a contact is on (detected, and located by Algorithm 1)."""
        return self.contact.in_contact

    def _consider_rows(
        self, x_prior: FloatArray, T: FloatArray, streams: list[str], keep: BoolArray, nominal: ChainSolution
    ) -> FloatArray | None:
        """This update's rows of ``G = dz/dp`` in contact (None if it cannot be had); ``G`` for
        every block at the prior mean, computed at the contact's first update and refreshed every
        ``consider_every`` updates (it varies slowly)."""
        consider = self.consider
        if consider is None:
            return None
        if self._G is None or self.counters.updates % self.options.consider_every == 0:
            G = consider.measurement_jacobian(
                self.layout.clip(x_prior), T, self.model.streams(), True, self.model.side, nominal
            )
            if G is not None:
                self._G = G
            elif self._G is None:
                return None  # a perturbed solve failed and this contact has no sensitivity yet
        rows = self.model.block_rows(streams)
        G_rows: FloatArray = self._G[rows if keep.all() else rows[keep]]
        return G_rows

    def _solved_sigma_points(self, sig: FloatArray, in_contact: bool) -> IntArray | None:
        """Rows of ``sig`` whose prediction needs a chain solve (the mean is row 0; None: all).

        Without contact the model does not look at the force or ``s_c`` (the process model
        holds them apart, with no correlation to ``eta``), so a sigma point that differs from
        the mean only there predicts what the mean does: it is not solved (8 of the 13 sigma
        points of a two-cable robot; tests/test_filters.py checks the estimates against solving
        every one).
        """
        if in_contact or not self.options.skip_inert_sigma_points:
            return None
        return rows_that_move(sig, self.layout.eta)

    def _noises(
        self, streams: list[str], n_ft: int, n_enc: int, batch: ChainBatch, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The update's noise ``R`` and the sensors' one the NIS monitor tests against."""
        # a slack cable's input is 0 whatever its sensor reads: its noise does not enter the model
        sens = self._sens if self._sens is None or T.all() else self._sens * (T > 0.0)
        return self.model.noise_with_reference(
            streams, n_ft, n_enc, sens, batch.displacements[0], T, self.core.x[:3], self._model_scale
        )

    def _tension_rows(
        self, batch: ChainBatch, first: int, nudged: ChainBatch | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """``dDelta/dT`` (n_cab, n_cab) [mm/N] and ``dp_tip/dT`` (3, n_cab) [mm/N] at the mean by
        forward differences of ``_dT``: ``batch`` row 0 is the mean, and the rows from ``first``
        on (or those of ``nudged``) the mean with each tension raised by ``_dT`` in turn.  A row
        that did not converge gives NaN (the tip's share is then left out)."""
        rows = batch if nudged is None else nudged
        i = slice(first, None) if nudged is None else slice(None)
        dT = self._dT
        sens = (rows.displacements[i] - batch.displacements[0]).T / dT
        tp = rows.tip_positions()[i] - batch.tip_positions()[0]
        tp[~(rows.converged[i] & batch.converged[0])] = np.nan
        return sens, tp.T / dT

    def _measurement_update(
        self, z: FloatArray, T: FloatArray, streams: list[str], n_ft: int, n_enc: int, keep: BoolArray
    ) -> tuple[bool, FloatArray]:
        """Update with the measured blocks ``z`` of ``streams`` (the rows ``keep`` of them) under the
        model's input ``T`` (n_cab,) [N], ``n_ft`` F/T and ``n_enc`` encoder samples in the blocks;
        returns whether it succeeded and the prior mean's tip position (3,) [mm]."""
        m = self.model
        on = self.in_contact
        nc = self.chain.n_cables
        x_prior, P_prior = self.core.x.copy(), self.core.P.copy()
        # dDelta/dT for R changes slowly: refresh it every `sensitivity_every` updates
        refresh = self._sens is None or self.counters.updates % self.options.sensitivity_every == 0
        if self.kind == "ukf":
            sig = self.core.sigma_points()
            ns = len(sig)
            solve = self._solved_sigma_points(sig, on)  # without contact F and s_c do not act
            Xs = sig if solve is None else sig[solve]
            nsol = len(Xs)
            if refresh:  # the sigma points, and the mean with each tension nudged, in one solve
                X = np.vstack([Xs, np.repeat(sig[:1], nc, axis=0)])
                Tb = np.vstack([np.repeat(T[None], nsol, axis=0), T + np.eye(nc) * self._dT])
            else:
                X, Tb = Xs, T
            warm = self._warm
            w: ChainBatch | ChainSolution | None = warm
            if warm is not None and len(warm) != len(X):
                w = warm[0]  # a batch of another size: start every row from its mean's solution
            # the mean (row 0) first; every other row from its last solution moved as the mean's
            Zall, batch = m.predict(X, Tb, streams, on, w, shift_warm=True)
            if solve is None:
                Z = Zall[:ns]
            else:  # a sigma point that differs from the mean only where the model does not look
                Z = np.repeat(Zall[:1], ns, axis=0)
                Z[solve] = Zall[:nsol]
            if not np.isfinite(Z).all():
                return False, np.full(3, np.nan)
            if self.options.extrapolate_beyond_bounds:
                Z = extrapolate_beyond_bounds(sig, Z, self._lower, self._upper)
            if refresh:  # dDelta/dT and the tip's dp/dT from the mean's rows with each tension nudged
                self._sens, self._tip_sens = self._tension_rows(batch, nsol)
            R, Rw = self._noises(streams, n_ft, n_enc, batch, T)
            if not keep.all():
                k = np.flatnonzero(keep)
                z, Z, R, Rw = z[k], Z[:, k], R[k[:, None], k], Rw[k[:, None], k]
            ok = self.core.update_batched(z, R, lambda s: Z, sigmas=sig)
            if ok:  # the tip of every sigma point (an unsolved one's is the mean's)
                tp = batch.tip_positions()
                tips = tp[:ns] if solve is None else np.repeat(tp[:1], ns, axis=0)
                if solve is not None:
                    tips[solve] = tp[:nsol]
                # and the statistical linearisation H = Pxz^T P^-1 from the same factor of P^-
                self._tip_cov, H, factored = _core.unscented_tip_cov(
                    sig, np.ascontiguousarray(tips), self.core.Wm, self.core.Wc, P_prior, self.core.P, self.core.Pxz
                )
                if not factored:  # a prior the guard had to repair: solve with it as it was
                    W = (self.core.Wm, self.core.Wc)
                    self._tip_cov = unscented_tip_covariance(sig, tips, *W, P_prior, self.core.P)
                    H = np.asarray(np.linalg.solve(P_prior, self.core.Pxz).T, dtype=np.float64)
        else:
            hx, H, batch = m.jacobian(self.core.x, T, streams, on, self._warm, shift_warm=True)  # dim + 1 rows
            if not (np.isfinite(hx).all() and np.isfinite(H).all()):
                return False, np.full(3, np.nan)
            if refresh:  # the mean with each tension nudged: dDelta/dT and dp_tip/dT from one solve
                lay = self.layout
                nc = self.chain.n_cables
                x = lay.clip(self.core.x)
                Xn = np.repeat(x[None], nc, axis=0)
                nudged = self.chain.solve_force_arrays(
                    T + np.eye(nc) * self._dT,
                    Xn[:, :3],
                    Xn[:, lay.s_c],
                    Xn[:, lay.eta],
                    np.full(nc, on),
                    m.side,
                    batch[0],
                )
                self._sens, self._tip_sens = self._tension_rows(batch, 0, nudged)
            R, Rw = self._noises(streams, n_ft, n_enc, batch, T)
            if not keep.all():
                k = np.flatnonzero(keep)
                z, hx, H, R, Rw = z[k], hx[k], H[k], R[k[:, None], k], Rw[k[:, None], k]
            ok = self.core.update_linearised(z, R, hx, H)
            if ok:
                C = None
                if self._tip_transform is not None:  # the shape's unscented transform on the posterior
                    warm_tip = batch[0] if self._tip_warm is None else self._tip_warm
                    C, self._tip_warm = self._tip_transform.tip_covariance(
                        m, self.core.x, self.core.P, T, on, warm_tip, self.options.skip_inert_sigma_points
                    )
                if C is None or not np.isfinite(C).all():  # the tip's Jacobian from the same forward differences
                    inp = batch.inputs
                    Xd = np.column_stack([inp["force"][:, 0], inp["s_c"][:, 0], inp["eta"]])
                    C = linearised_tip_covariance(batch.tip_positions(), np.diag(Xd[1:] - Xd[0]), self.core.P)
                self._tip_cov = C
        if ok:
            Gk = None
            consider = self.consider
            if on:
                # the UKF's H is its statistical linearisation Pxz^T P^-1 (unscented_tip_cov)
                # the prior's spread of the directly measured force counts (a force that follows
                # its F/T sample carries the last sample's noise); without contact it is zero
                Hf = H[:, :3]
                Rw = Rw + Hf @ P_prior[:3, :3] @ Hf.T
                if consider is not None:  # the design's consider term, in contact
                    Gk = self._consider_rows(x_prior, T, streams, keep, batch[0])
                if consider is not None and Gk is not None:  # the innovation's part from the design's constant error
                    D = Gk - H @ consider.S
                    Rw = Rw + D @ self._parameter_cov @ D.T
            self._nis_white = reference_nis(self.core.y, Rw)
            if consider is not None and Gk is not None:
                consider.update(self.core.K, H, Gk)
        if ok:  # the tension sensors' share of the tip's uncertainty
            if self._tip_sens is None:
                self._tip_sens = tension_tip_sensitivity(self.chain, self.layout, x_prior, T, on, m.side, batch[0])
            S = self._tip_sens * (T > 0.0)
            if np.isfinite(S).all():
                self._tip_cov = self._tip_cov + m.noise_model.tension_std**2 * (S @ S.T)
        # next time, row i starts from this update's row i (sigma point i, or the i-th step)
        self._warm = batch
        tip = batch.tip[0]
        return ok, np.array([tip[0], 0.0, tip[1]])
