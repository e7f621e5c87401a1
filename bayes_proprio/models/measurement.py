"""The measurement model shared by the UKF, the EKF and the GTSAM factors.

Given a state ``x = [F, s_c, eta]`` (:class:`~bayes_proprio.models.state.StateLayout`) and the measured
cable tensions ``T`` as input, the BCM chain in force-constraint mode predicts

* ``displacement`` (n_cab) - the encoder cable displacements [mm];
* ``force`` (3) - the contact force on the F/T sensor, sensor frame [N];
* ``moment`` (3) - the contact force's moment about the sensor origin [N*mm] (the torque
  channels once the cables' own moments are removed, :mod:`bayes_proprio.models.decoupling`).

The measurement it is compared with is the encoder reading and the decoupled F/T wrench
``W^C = W^M - W^in(T) - b``.  The model owns its function (:meth:`MeasurementModel.predict`,
batched over states, e.g. all sigma points in one compiled call), its Jacobian
(:meth:`MeasurementModel.jacobian`, forward differences of the batched chain solve, warm-started
from the nominal solution, with one-sided steps at the state bounds) and its noise
(:meth:`MeasurementModel.noise`: sensor noise, the tension noise propagated through the
decoupling and the model's own error).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray, IntArray
from ..errors import InputError, ShapeError
from ..mechanics.chain import ChainBatch, ChainModel, ChainSolution
from .decoupling import cable_jacobian
from .sensors import ENCODER, MLP_10LB_TENSION, NANO17
from .state import StateLayout

__all__ = ["MeasurementModel", "NoiseModel", "STREAMS"]

#: Measurement blocks and their widths (n = number of cables).
STREAMS = ("displacement", "force", "moment")

#: A warm start of the chain solves (as :meth:`ChainModel.solve_force_arrays` takes it).
_Warm: TypeAlias = "ChainBatch | ChainSolution | ArrayLike | None"
#: The noise cache's key: the blocks (None: all of them), the F/T and encoder sample counts.
_NoiseKey: TypeAlias = tuple[tuple[str, ...] | None, int, int]
#: Sensor and constant model-error covariances, the selected rows, whether the displacement
#: block is present and where the moment block starts (-1: absent).
_NoiseBlocks: TypeAlias = tuple[FloatArray, FloatArray, IntArray, bool, int]


@dataclass(frozen=True)
class NoiseModel:
    """Standard deviations of the measurements and of the model's own error.

    Attributes
    ----------
    ft_std : (6,)  F/T noise per sample [N, N*mm]
    tension_std : float  tension noise per sample [N]
    encoder_std : float  encoder noise [mm] (quantisation: resolution / sqrt(12))
    model_displacement_std : float  model error of the predicted displacement [mm]
    model_displacement_rel : float  model error proportional to the displacement [-] (a design
        a few percent off, in stiffness, offsets or cable modulus, errs in proportion to the pull)
    model_force_std : float  white model error of the decoupled contact force [N] (default 0).
        The decoupling is linear and exact in the tensions given the design's exit directions;
        its real errors (an F/T calibration matrix's gain, an exit direction off by a fraction
        of a degree) are systematic and proportional to the load, which a white floor does not
        represent (not modelled).  A white floor here is not averaged over a block's F/T
        samples (:meth:`MeasurementModel.noise`), so it widens the smoother's force intervals
    model_moment_std : float  model error of the contact moment [N*mm]
    model_offset_rel : float  relative uncertainty of the cable offsets [-]: the decoupled moment
        errs by ``T d`` times it (the cables' own moments are removed with the design's offsets);
        also the prior of their online calibration (:mod:`bayes_proprio.models.offsets`)
    model_contact_position_std : float  uncertainty of the contact point in space from the
        model's shape error [mm]: the moment errs by ``|F|`` times it
    model_stiffness_rel, model_cable_modulus_rel : float  relative uncertainty of the backbone's
        stiffness and of the cables' modulus [-], for the design's consider covariance
        (:mod:`bayes_proprio.models.consider`)
    model_correlation_s : float  correlation time of the model's error [s].  A design error is
        systematic, not white: over this time it repeats itself, so the model-error variances of
        the displacement and moment blocks are multiplied by the number of updates in it
        (``model_scale`` of :meth:`MeasurementModel.noise`) and are not averaged down by the
        update rate.  The decoupled force is measured directly (step 1): its model error
        ``model_force_std``, if any, is white
    """

    ft_std: np.ndarray = field(default_factory=lambda: np.hypot(NANO17.noise_std, NANO17.resolution / np.sqrt(12)))
    tension_std: float = float(
        np.hypot(np.ravel(MLP_10LB_TENSION.noise_std)[0], np.ravel(MLP_10LB_TENSION.resolution)[0] / np.sqrt(12))
    )
    encoder_std: float = float(np.ravel(ENCODER.resolution)[0] / np.sqrt(12))
    model_displacement_std: float = 0.005
    model_displacement_rel: float = 0.02
    model_force_std: float = 0.0
    model_moment_std: float = 0.02
    model_offset_rel: float = 0.01
    model_contact_position_std: float = 0.3
    model_correlation_s: float = 0.5
    model_stiffness_rel: float = 0.02
    model_cable_modulus_rel: float = 0.02


class MeasurementModel:
    """``h(x; T)`` for the filters and factors.

    Parameters
    ----------
    chain : ChainModel
        The estimator's mechanics model (its design).
    use_torques : bool
        Include the ``moment`` block (the torque channels).
    side : float
        Surface side of the contact point (+1 pulling contact, -1 pushing; see
        :class:`~bayes_proprio.mechanics.chain.Contact`).
    noise : NoiseModel
    offset_std : ndarray (n_cab,), optional
        Standard deviation of every cable offset [mm] for the moment's model error; default
        ``NoiseModel.model_offset_rel`` times the offsets (a calibration gives its own,
        :class:`~bayes_proprio.models.offsets.OffsetSelfCalibration`).
    """

    def __init__(
        self,
        chain: ChainModel,
        use_torques: bool = True,
        side: float = -1.0,
        noise: NoiseModel | None = None,
        offset_std: np.ndarray | None = None,
    ):
        self.chain = chain
        self.design = chain.design
        self.layout = StateLayout(chain.n_cables, chain.length)
        self.use_torques = bool(use_torques)
        self.side = float(side)
        self.noise_model = noise or NoiseModel()
        self._R = self.design.ft_sensor.rotation
        self._p = self.design.ft_sensor.offset
        self._J_T = cable_jacobian(self.design)  # d W^in / d T, (6, n_cab)
        self._steps = np.concatenate([[1e-3] * 3, [1e-2], [1e-3] * chain.n_cables])
        self._noise_cache: dict[_NoiseKey, _NoiseBlocks] = {}
        self._white_cache: tuple[_NoiseKey, FloatArray | None, FloatArray] | None = None  # (key, sensitivity, white)
        self._offsets = np.abs([c.offset for c in self.design.cables])
        self.offset_std = (
            self.noise_model.model_offset_rel * self._offsets
            if offset_std is None
            else np.asarray(offset_std, float).reshape(chain.n_cables)
        )
        self._default_sens = np.diag([c.unloaded_length / c.axial_stiffness for c in self.design.cables])
        self._offset_cov: np.ndarray | None = None
        self._block_rows: dict[tuple[str, ...], IntArray] = {}

    def offset_covariance(self) -> np.ndarray:
        """Covariance (n_cab, n_cab) [mm^2] of the offsets' error: one common relative error of
        all offsets (a cross-section a little larger or smaller), ``s s^T`` with ``s`` the
        offsets' standard deviations signed as the offsets, as the moment's model error
        ``(T . offset_std)^2`` in :meth:`noise` assumes."""
        if self._offset_cov is None:
            s = self.offset_std * np.sign([c.offset for c in self.design.cables])
            self._offset_cov = np.outer(s, s)
        return self._offset_cov

    # ------------------------------------------------------------------ layout
    def streams(self, streams: Sequence[str] | None = None) -> tuple[str, ...]:
        """The blocks in use: the given ones (checked), or all (without ``moment`` if torques are off)."""
        if streams is None:
            return ("displacement", "force", "moment") if self.use_torques else ("displacement", "force")
        out = tuple(streams)
        for s in out:
            if s not in STREAMS:
                raise InputError(f"unknown measurement block {s!r}; the blocks are {STREAMS}")
            if s == "moment" and not self.use_torques:
                raise InputError("the moment block is off (use_torques=False); build the model with use_torques=True")
        return out

    def block_rows(self, streams: Sequence[str]) -> np.ndarray:
        """Row indices of the blocks ``streams`` (in their order) in the layout of all blocks,
        ``[displacement (n_cab), force (3), moment (3)]``; cached per tuple of blocks."""
        key = tuple(streams)
        rows = self._block_rows.get(key)
        if rows is None:
            nc = self.chain.n_cables
            start = {"displacement": 0, "force": nc, "moment": nc + 3}
            rows = self._block_rows[key] = np.concatenate(
                [start[s] + np.arange(nc if s == "displacement" else 3) for s in self.streams(key)]
            )
        return rows

    def dim(self, streams: Sequence[str] | None = None) -> int:
        return sum(self.chain.n_cables if s == "displacement" else 3 for s in self.streams(streams))

    # ------------------------------------------------------------------ function
    def solve(
        self,
        X: np.ndarray,
        tensions: np.ndarray,
        in_contact: bool | np.ndarray = True,
        warm: _Warm = None,
        shift_warm: bool = False,
    ) -> ChainBatch:
        """Chain solves for the states ``X`` (B, dim) with the measured ``tensions`` (n_cab,) or
        (B, n_cab) [N]; ``shift_warm``: row 0 first, the others from their warm solutions moved
        as row 0's (:meth:`~bayes_proprio.mechanics.chain.ChainModel.solve_force_arrays`)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        lay = self.layout
        if X.shape[1] != lay.dim:
            raise ShapeError(f"states must have {lay.dim} columns ({', '.join(lay.labels)}), got shape {X.shape}")
        X = lay.clip(X)
        B = X.shape[0]
        on = np.full(B, bool(in_contact)) if np.ndim(in_contact) == 0 else np.asarray(in_contact, bool)
        T = np.asarray(tensions, float)
        if T.ndim == 1:
            T = np.repeat(T[None], B, axis=0)
        return self.chain.solve_force_arrays(
            T, X[:, :3], X[:, lay.s_c], X[:, lay.eta], on, self.side, warm, shift_warm=shift_warm
        )

    def from_batch(self, batch: ChainBatch, streams: Sequence[str] | None = None) -> np.ndarray:
        """Predicted measurements (B, m) from solved states."""
        parts = []
        wc = None
        for s in self.streams(streams):
            if s == "displacement":
                parts.append(batch.displacements)
            else:
                if wc is None:  # the decoupling of contact_wrench, once for both blocks
                    wc = batch.wrench - batch.tensions @ self._J_T.T
                parts.append(wc[:, :3] if s == "force" else wc[:, 3:])
        return np.concatenate(parts, axis=1)

    def predict(
        self,
        X: np.ndarray,
        tensions: np.ndarray,
        streams: Sequence[str] | None = None,
        in_contact: bool | np.ndarray = True,
        warm: _Warm = None,
        shift_warm: bool = False,
    ) -> tuple[np.ndarray, ChainBatch]:
        """``h(X)`` for a batch of states, shape (B, m); also returns the chain solutions.

        States are projected on their bounds first.  Entries whose solve did not converge are
        NaN rows, so the caller sees them (the filters reject such an update).  ``shift_warm``
        as :meth:`solve` (the filters' batches: the mean first, then the points around it).
        """
        batch = self.solve(X, tensions, in_contact, warm, shift_warm)
        Z = self.from_batch(batch, streams)
        Z[~batch.converged] = np.nan
        return Z, batch

    # ------------------------------------------------------------------ Jacobian
    def jacobian(
        self,
        x: np.ndarray,
        tensions: np.ndarray,
        streams: Sequence[str] | None = None,
        in_contact: bool = True,
        warm: _Warm = None,
        shift_warm: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, ChainBatch]:
        """``h(x)`` (m,) and its Jacobian ``dh/dx`` (m, dim) by forward differences in one batch.

        Steps: 1e-3 N on the force, 1e-2 mm on ``s_c``, 1e-3 on ``eta`` (large against the solve
        tolerance, small against the nonlinearity), taken inwards at a
        bound.  Without contact the columns of ``s_c`` and the force are those of the
        contact-free model (zero for ``s_c``).
        """
        lay = self.layout
        x = lay.clip(np.asarray(x, dtype=float))
        h = self._difference_steps(x)
        X = np.repeat(x[None], lay.dim + 1, axis=0)
        X[1:] += np.diag(h)
        batch = self.solve(X, tensions, in_contact, warm, shift_warm)
        Z = self.from_batch(batch, streams)
        if not batch.converged.all():
            Z[~batch.converged] = np.nan
        H = (Z[1:] - Z[0]).T / h
        return Z[0], H, batch

    def _difference_steps(self, X: np.ndarray) -> np.ndarray:
        """Forward-difference steps (..., dim) at states ``X`` on their bounds, taken inwards at a bound."""
        lay = self.layout
        h = np.broadcast_to(self._steps, X.shape)
        h = np.where(X + h > lay.upper(), -h, h)
        return np.where(X + h < lay.lower(), np.abs(h), h)

    def jacobian_batch(
        self,
        X: np.ndarray,
        tensions: np.ndarray,
        in_contact: np.ndarray,
        warm: _Warm = None,
    ) -> tuple[np.ndarray, np.ndarray, ChainBatch]:
        """:meth:`jacobian` of ``N`` states at once, every block, in one batched chain solve.

        Parameters
        ----------
        X : ndarray (N, dim)   states (projected on their bounds)
        tensions : ndarray (N, n_cab)   the model's input [N]
        in_contact : ndarray (N,) bool
        warm : ChainBatch or ndarray (N (dim + 1), n_el, 3), optional
            Warm starts of the ``N (dim + 1)`` rows: per state, the state and its ``dim`` steps.

        Returns
        -------
        h : ndarray (N, m)   ``h(x)`` of all blocks (:meth:`streams`), NaN rows where a solve failed
        H : ndarray (N, m, dim)   ``dh/dx``, NaN where a solve failed
        batch : ChainBatch   the ``N (dim + 1)`` solutions, state ``n`` at rows ``n (dim + 1) + [0, dim]``
        """
        lay = self.layout
        X = lay.clip(np.atleast_2d(np.asarray(X, dtype=float)))
        N, d = X.shape
        h = self._difference_steps(X)
        Xs = np.repeat(X[:, None, :], d + 1, axis=1)
        Xs[:, 1:, :] += h[:, :, None] * np.eye(d)[None]
        T = np.repeat(np.asarray(tensions, float).reshape(N, -1), d + 1, axis=0)
        on = np.repeat(np.asarray(in_contact, bool).reshape(N), d + 1)
        batch = self.solve(Xs.reshape(N * (d + 1), d), T, on, warm)
        Z = self.from_batch(batch)
        if not batch.converged.all():
            Z[~batch.converged] = np.nan
        Z = Z.reshape(N, d + 1, -1)
        H = (Z[:, 1:, :] - Z[:, :1, :]).transpose(0, 2, 1) / h[:, None, :]
        return Z[:, 0, :], H, batch

    # ------------------------------------------------------------------ noise
    def noise(
        self,
        streams: Sequence[str] | None = None,
        n_ft: int = 1,
        n_encoder: int = 1,
        displacement_per_tension: np.ndarray | None = None,
        displacement: np.ndarray | None = None,
        tensions: np.ndarray | None = None,
        force: np.ndarray | None = None,
        model_scale: float = 1.0,
    ) -> np.ndarray:
        """Measurement noise covariance ``R`` (m, m) of the given blocks.

        ``R = R_sensors + R_model + G Sigma_T G^T``: the sensors' own noise (F/T averaged over
        ``n_ft`` samples, encoder over ``n_encoder``), the model's error, and the noise of the
        measured tensions, which enter twice: as the model's input (the predicted
        displacements move by ``dDelta/dT``) and through the decoupling (``W^in(T)``), so
        ``G = [dDelta/dT ; dW^in/dT]`` (:meth:`tension_gain`) and the two blocks are correlated.

        Parameters
        ----------
        displacement_per_tension : ndarray (n_cab, n_cab), optional
            ``dDelta_pred / dT`` [mm/N] at the current state (see :meth:`tension_sensitivity`);
            default: the free cable length's compliance ``L_os / EA`` on the diagonal.
        displacement : ndarray (n_cab,), optional
            The predicted displacements [mm], for the proportional model error.
        tensions, force : ndarray, optional
            Tensions [N] and contact force [N], for the moment's model error.
        model_scale : float
            Factor on every model-error variance (the number of updates within
            ``model_correlation_s``; see :class:`NoiseModel`).
        """
        return self.noise_with_reference(
            streams, n_ft, n_encoder, displacement_per_tension, displacement, tensions, force, model_scale
        )[0]

    def noise_with_reference(
        self,
        streams: Sequence[str] | None = None,
        n_ft: int = 1,
        n_encoder: int = 1,
        displacement_per_tension: np.ndarray | None = None,
        displacement: np.ndarray | None = None,
        tensions: np.ndarray | None = None,
        force: np.ndarray | None = None,
        model_scale: float = 1.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`noise` ``R`` and, from the same terms, the reference ``R_ref`` (m, m): the
        covariance without the state-dependent model errors and with the constant ones counted
        once (what ``noise(streams, n_ft, n_encoder, displacement_per_tension)`` gives), which
        the online NIS monitor tests the innovation against.  One call per filter update."""
        nm = self.noise_model
        nc = self.chain.n_cables
        # the hot path (one call per filter update): everything that depends only on the blocks
        # and the sample counts is cached, the blocks are validated once per key
        key = (None if streams is None else tuple(streams), max(int(n_ft), 1), max(int(n_encoder), 1))
        cached = self._noise_cache.get(key)
        if cached is None:
            cached = self._noise_cache[key] = self._noise_blocks(self.streams(streams), key[1], key[2])
        sensor, model, sel, has_disp, j_moment = cached
        # the white part changes with the sensitivity only (refreshed every few updates): one entry
        last = self._white_cache
        if last is not None and last[0] == key and last[1] is displacement_per_tension:
            white = last[2]
        else:
            Gs = self._tension_gain_rows(sel, displacement_per_tension)
            white = sensor + nm.tension_std**2 * (Gs @ Gs.T)
            self._white_cache = (key, displacement_per_tension, white)
        # the state-dependent model errors: proportional displacement error and the moment's
        # error from the cable offsets and the contact point (diagonal)
        extra = np.zeros(len(sel))
        if displacement is not None and has_disp and nm.model_displacement_rel > 0:
            extra[:nc] = (nm.model_displacement_rel * np.asarray(displacement, float)) ** 2
        if j_moment >= 0 and (tensions is not None or force is not None):
            var = 0.0
            if tensions is not None:
                var += float(np.maximum(tensions, 0) @ self.offset_std) ** 2
            if force is not None:
                f = np.asarray(force, float)
                var += nm.model_contact_position_std**2 * float(f @ f)  # |F|^2, cheaper than np.linalg.norm
            extra[j_moment : j_moment + 3] = var
        M = model.copy()
        M.flat[:: len(sel) + 1] += extra
        return white + float(model_scale) * M, white + model

    def tension_gain(
        self, streams: Sequence[str] | None = None, displacement_per_tension: np.ndarray | None = None
    ) -> np.ndarray:
        """``G = [dDelta/dT ; dW^in/dT]`` (m, n_cab), the rows of the blocks ``streams``: how the
        tension noise enters the predicted displacements (the model's input) and the decoupled
        wrench.  ``displacement_per_tension`` as :meth:`noise`."""
        return self._tension_gain_rows(self.block_rows(self.streams(streams)), displacement_per_tension)

    def _tension_gain_rows(self, rows: np.ndarray, displacement_per_tension: np.ndarray | None) -> np.ndarray:
        nc = self.chain.n_cables
        G = np.empty((nc + 6, nc))
        G[:nc] = self._default_sens if displacement_per_tension is None else displacement_per_tension
        G[nc:] = self._J_T
        gain: FloatArray = G[rows]
        return gain

    def _noise_blocks(self, streams: tuple[str, ...], n_ft: int, n_encoder: int) -> _NoiseBlocks:
        """The parts of :meth:`noise` fixed by the blocks and the sample counts: sensor and
        constant model-error covariances, the selected rows, and where the blocks start."""
        nm = self.noise_model
        nc = self.chain.n_cables
        sensor = np.zeros((nc + 6, nc + 6))
        model = np.zeros((nc + 6, nc + 6))
        sensor[:nc, :nc] = np.eye(nc) * nm.encoder_std**2 / n_encoder
        model[:nc, :nc] = np.eye(nc) * nm.model_displacement_std**2
        sensor[nc:, nc:] = np.diag(np.asarray(nm.ft_std, float) ** 2) / n_ft
        # the decoupled force is measured directly: its model error, if any, is white
        sensor[nc : nc + 3, nc : nc + 3] += np.eye(3) * nm.model_force_std**2
        model[nc + 3 :, nc + 3 :] = np.eye(3) * nm.model_moment_std**2
        sel = self.block_rows(streams)
        # the displacement block comes first when present
        j_moment = (
            sum(nc if s_ == "displacement" else 3 for s_ in streams[: streams.index("moment")])
            if "moment" in streams
            else -1
        )
        return sensor[np.ix_(sel, sel)], model[np.ix_(sel, sel)], sel, "displacement" in streams, j_moment

    def tension_sensitivity(
        self,
        batch: ChainBatch,
        tensions: np.ndarray,
        x: np.ndarray,
        row: int = 0,
        in_contact: bool = True,
        step: float = 1e-3,
    ) -> np.ndarray:
        """``dDelta_pred / dT`` (n_cab, n_cab) [mm/N] at state ``x`` by forward differences."""
        nc = self.chain.n_cables
        T = np.repeat(np.asarray(tensions, float)[None], nc, axis=0) + np.eye(nc) * step
        lay = self.layout
        X = np.repeat(lay.clip(x)[None], nc, axis=0)
        b = self.chain.solve_force_batch(
            T, X[:, lay.force], X[:, lay.s_c], X[:, lay.eta], in_contact, self.side, batch[row]
        )
        sensitivity: FloatArray = (b.displacements - batch.displacements[row]).T / step
        return sensitivity

    def contact_force_sensor(self, x: np.ndarray) -> np.ndarray:
        """The state's contact force in the sensor frame [N]."""
        f_sensor: FloatArray = np.asarray(x)[..., self.layout.force] @ self._R.T
        return f_sensor
