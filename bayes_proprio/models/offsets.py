r"""Online self-calibration of the cable offsets from the torque channels without contact.

The decoupling (:mod:`bayes_proprio.models.decoupling`) removes the cables' moment
``M^in = sum_a (p_a x e_a) T_a`` with the exit points ``p_a = R (d_a, 0, 0) + p`` of the
design's cable offsets ``d_a``.  Without contact the decoupled moment is what that removal
missed; it is linear in the offsets' errors ``delta_a = d_a^true - d_a``:

.. math::  M^C = \sum_a \big((R e_x) \times e_a\big)\, T_a\, \delta_a + b + v = A(T)\,\delta + b + v,

with ``b`` a constant moment bias (what the tare left), so every contact-free F/T block is one
linear measurement of ``delta`` and ``b``.  A Gaussian prior
``delta ~ N(0, (prior_rel d)^2)`` and the blocks' noise ``v`` (F/T noise over the block and
the tension noise through the decoupling) give the posterior in information form,

.. math::  \Lambda = \Lambda_0 + \sum_k A_k^T V_k^{-1} A_k, \qquad
           \eta = \sum_k A_k^T V_k^{-1} M^C_k, \qquad \hat\delta = \Lambda^{-1}\eta,

(less the expected products of the tension noise, which is in both ``A`` and ``M^C``),
with the posterior standard deviation of every offset kept above ``floor_rel d`` (what the
F/T sensor's own calibration and unmodelled moments, e.g. the robot's weight, leave).  A cable
whose tension has not varied enough to identify its offset (``excitation_min``: a slack cable,
or a force-controlled antagonist held at its set point) is left out of the solution, and its
offset and uncertainty stay at the prior.

Why it matters: against a twin whose design is a few percent off, the cable offsets dominate
the error of ``s_c`` (``bayes-proprio bench accuracy``, ``docs/filters.md``).  The moment arm
enters the decoupled moment and the bending moment of every flexure, so its error moves the
line of action of the contact force.

**The force bias.**  Without contact the decoupled force is zero but for a constant bias: what
the tare left, the sensor's drift since, and a load cell's offset ``b_T`` (through the
decoupling, ``-J_F b_T``: constant, since ``W^in`` is linear in the tensions).  Every
contact-free block measures it directly, ``F^C = b_F + v_F``, so its posterior is the
information-weighted mean of the blocks' forces under a Gaussian prior ``N(0, force_bias_std^2)``
(each block's noise ``V_F = R_F / n_ft + sigma_T^2 / n_T J_F J_F^T``).  It is estimated
alongside the moment regression and applied with it (:attr:`force_bias`).  It is learnt during
motion as well as at holds: the decoupling pairs each F/T sample with the tension at its own time
(:mod:`~bayes_proprio.models.decoupling`), so a ramping cable does not read as a force.
The estimators apply the bias once it is settled (:attr:`settled_force_bias`: every axis's
posterior sd at most ``force_bias_settle`` [N]); a bias from a handful of blocks would shift the
contact test by a good part of a block's noise.

The paper calibrates the offsets offline (Sec. III, :mod:`bayes_proprio.calibration.ft`); this
does the same online from the free motion before a contact, and
:class:`~bayes_proprio.filters.online.OnlineEstimator` applies it at every contact onset.
"""

from __future__ import annotations

import dataclasses
from collections import deque

import numpy as np

from .._typing import FloatArray
from ..design import RobotDesign
from ..errors import InputError, ShapeError
from .decoupling import cable_jacobian
from .measurement import NoiseModel

__all__ = ["OffsetSelfCalibration"]


class OffsetSelfCalibration:
    r"""Bayesian linear regression of the cable offsets' errors on contact-free moments.

    Parameters
    ----------
    design : RobotDesign
        The nominal design (the offsets the decoupling uses).
    noise : NoiseModel
        F/T and tension noise.
    prior_rel : float, optional
        Prior standard deviation of every offset, relative to its magnitude [-] (default: the
        noise model's ``model_offset_rel``, what the filter assumes without calibration).
    floor_rel : float
        Lower bound of the posterior standard deviation, relative [-] (default 0.002: what a
        real F/T sensor's calibration and unmodelled moments leave).
    holdoff_s : float
        Blocks given a time are committed to the regression only once they are this old [s]
        (default 0.25), and :meth:`discard` drops the pending ones: a contact is detected only
        when its force has risen above the noise, and the moment of a force still below the
        threshold (0.01 N on a 13 mm lever) would bias the offsets by percents.
    bias_std : float or None
        Prior standard deviation of a constant moment bias estimated alongside [N*mm] (default
        0.1; None: no bias term).  What the tare left or the sensor drifted would otherwise be
        read as an offset error (0.05 N*mm at 1 N of tension is 4% of a 1.3 mm offset); with
        the bias term the offsets are learnt from how the moment *varies* with the tensions.
        The estimators apply it with the offsets (:attr:`moment_bias`): the two together are
        what fits the contact-free moments.
    excitation_min : float
        A cable enters the regression only once its tension has varied enough to identify its
        offset (default 4).  With the bias term, a cable's offset is learnt from the *variation*
        of its tension: its information is ``sum_k (T_ak - mean T_a)^2 |dm_a|^2 / V``, of which
        the errors-in-variables correction removes the expected noise part
        ``N sigma_Ta^2 |dm_a|^2 / V``.  The excitation ratio

        .. math::  \rho_a = \frac{\sum_k (T_{ak} - \bar T_a)^2}{\sum_k \sigma_{ak}^2},
                   \qquad \sigma_{ak}^2 = \sigma_T^2 / n_{T,k} + q_T^2 / 12,

        is the tension's variance against its noise (and quantisation) variance; below
        ``excitation_min`` the corrected information is mostly the removal of noise whose model
        (white, Gaussian, unquantised) a held, quantised tension breaks, and the offset would be
        driven by the quantisation pattern with a tiny reported sd.  Such a cable keeps its
        prior (mean and sd): the regression is solved without its unknown, and the constant
        moment of its held tension goes into the bias.  The level of the tension plays no part:
        a force-controlled antagonist held at 0.2 N and a slack cable alike stay at the prior,
        a displacement-controlled cable that is moved is identified.
    force_bias_std : float or None
        Prior standard deviation of the constant force bias [N] (default 0.05: a tare's residual
        plus the offsets of two load cells of a few tens of mN; None: no force bias term).
    force_bias_settle : float
        Posterior sd [N] below which the force bias is applied (default 0.002, 0.2 g: a tenth of
        one block's force noise, so the contact test moves by less than that).
    tension_quant_n : float
        Quantisation step of the tension readings [N] (default 0: included in
        ``noise.tension_std``).  Its variance ``q^2 / 12`` is not averaged down in a block mean
        of a held tension (the rounding error of a constant is constant), so it is added after
        the division by ``n_T``.
    """

    def __init__(
        self,
        design: RobotDesign,
        noise: NoiseModel | None = None,
        prior_rel: float | None = None,
        floor_rel: float = 0.002,
        holdoff_s: float = 0.25,
        bias_std: float | None = 0.1,
        excitation_min: float = 4.0,
        tension_quant_n: float = 0.0,
        force_bias_std: float | None = 0.05,
        force_bias_settle: float = 0.002,
    ):
        self.design = design
        self.noise = noise or NoiseModel()
        if prior_rel is None:
            prior_rel = self.noise.model_offset_rel
        if not (np.isfinite(prior_rel) and prior_rel > 0):
            raise InputError(f"prior_rel = {prior_rel!r} must be a positive relative standard deviation")
        if not (np.isfinite(floor_rel) and 0 <= floor_rel < prior_rel):
            raise InputError(
                f"floor_rel = {floor_rel!r} must lie in [0, prior_rel = {prior_rel}): a floor "
                "above the prior would make the calibration less certain than no calibration"
            )
        self.prior_rel = float(prior_rel)
        self.floor_rel = float(floor_rel)
        if not (np.isfinite(excitation_min) and excitation_min > 1):
            raise InputError(
                f"excitation_min = {excitation_min!r} must be a variance ratio > 1 (the tension's "
                "variance against its noise variance; 4 by default)"
            )
        if not (np.isfinite(tension_quant_n) and tension_quant_n >= 0):
            raise InputError(f"tension_quant_n = {tension_quant_n!r} must be a quantisation step >= 0 [N]")
        self.excitation_min = float(excitation_min)
        self.tension_quant_n = float(tension_quant_n)
        if not (np.isfinite(holdoff_s) and holdoff_s >= 0):
            raise InputError(f"holdoff_s = {holdoff_s!r} must be a time >= 0 [s]")
        self.holdoff_s = float(holdoff_s)
        # blocks waiting out the hold-off: (t [s], moment, tensions, n_ft, n_tension, force or None)
        self._pending: deque[tuple[float, FloatArray, FloatArray, int, int, FloatArray | None]] = deque()
        if bias_std is not None and not (np.isfinite(bias_std) and bias_std > 0):
            raise InputError(f"bias_std = {bias_std!r} must be a positive moment [N*mm], or None for no bias term")
        self.bias_std = None if bias_std is None else float(bias_std)
        self._nb = 0 if bias_std is None else 3  # bias unknowns after the n_cab offset errors
        if force_bias_std is not None and not (np.isfinite(force_bias_std) and force_bias_std > 0):
            raise InputError(
                f"force_bias_std = {force_bias_std!r} must be a positive force [N], or None for no force bias term"
            )
        self.force_bias_std = None if force_bias_std is None else float(force_bias_std)
        if not (np.isfinite(force_bias_settle) and force_bias_settle > 0):
            raise InputError(f"force_bias_settle = {force_bias_settle!r} must be a positive force [N]")
        self.force_bias_settle = float(force_bias_settle)
        self._J_f = cable_jacobian(design)[:3]  # (3, n_cab): dF^in/dT
        R = design.ft_sensor.rotation
        dirs = np.array([c.exit_direction for c in design.cables]) @ R.T
        # d M^in / d (d_a T_a): the moment of a unit pull per mm of offset, (3, n_cab)
        self._dm = np.cross(R[:, 0], dirs).T
        self._d = np.array([c.offset for c in design.cables], float)
        self._J_m = cable_jacobian(design)[3:]  # (3, n_cab): dM^in/dT, the decoupling's own
        scale = np.maximum(np.abs(self._d), 1e-9)
        prior_var = np.concatenate([(self.prior_rel * scale) ** 2, np.full(self._nb, self.bias_std or 1.0) ** 2])
        self._info0 = np.diag(1.0 / prior_var)
        self._floor_var = (self.floor_rel * scale) ** 2
        # per F/T sample count: the block noise's information and the errors-in-variables terms
        self._Vi: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]] = {}
        self.reset()

    def reset(self) -> None:
        """Forget every block (back to the prior)."""
        self._info = self._info0.copy()
        self._vec = np.zeros(len(self._info0))
        self.blocks = 0
        n = self.design.n_cables
        # per cable: sum of T, of T^2 and of the noise variances of the committed blocks
        self._t_sum, self._t2_sum, self._noise_sum = np.zeros(n), np.zeros(n), np.zeros(n)
        self._f_info = np.eye(3) / (self.force_bias_std or 1.0) ** 2
        self._f_vec = np.zeros(3)
        self._pending.clear()

    def add(
        self,
        moment: np.ndarray,
        tensions: np.ndarray,
        n_ft: int,
        t: float | None = None,
        n_tension: int = 1,
        force: np.ndarray | None = None,
    ) -> None:
        """One contact-free block: the decoupled moment (3,) [N*mm] (block mean over ``n_ft``
        F/T samples, decoupled with the *nominal* design's offsets) and the tensions (n_cab,) [N];
        optionally its decoupled force (3,) [N], for the force bias.
        With its time ``t`` [s] the block waits ``holdoff_s`` in :meth:`commit` (or is dropped
        by :meth:`discard`); without, it is committed at once.

        ``n_tension`` is the number of tension samples the block's tensions average (1 online,
        where one tension sample decouples the block; a smoother's keyframe averages
        ``n_T``): the tension noise in the regressor and in the moment is then ``sigma_T^2 /
        n_T``, and so are the errors-in-variables products removed.  Counting one sample's
        noise for a block mean over-corrects them and biases the offsets."""
        m = np.asarray(moment, float)
        T = np.asarray(tensions, float)
        if m.shape != (3,) or T.shape != (self.design.n_cables,):
            raise ShapeError(
                f"moment must have shape (3,) and tensions ({self.design.n_cables},), got {m.shape} and {T.shape}"
            )
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(T))) or n_ft < 1:
            return  # a flagged block teaches nothing
        n_T = max(int(n_tension), 1)
        f = None
        if force is not None and self.force_bias_std is not None:
            f = np.asarray(force, float).copy()
            if f.shape != (3,):
                raise ShapeError(f"force must have shape (3,) [N], got {f.shape}")
            if not np.all(np.isfinite(f)):
                f = None
        if t is None:
            self._commit(m, T, int(n_ft), n_T, f)
        else:
            self._pending.append((float(t), m.copy(), T.copy(), int(n_ft), n_T, f))

    def commit(self, t_now: float) -> None:
        """Commit the pending blocks at least ``holdoff_s`` older than ``t_now`` [s]."""
        while self._pending and self._pending[0][0] <= t_now - self.holdoff_s:
            _, m, T, n, n_T, f = self._pending.popleft()
            self._commit(m, T, n, n_T, f)

    def discard(self) -> None:
        """Drop the pending blocks (a contact was detected: they may hold its rising force)."""
        self._pending.clear()

    def _commit(
        self, m: np.ndarray, T: np.ndarray, n_ft: int, n_tension: int = 1, force: np.ndarray | None = None
    ) -> None:
        A = self._dm * T[None, :]
        c = self._Vi.get((n_ft, n_tension))
        if c is None:
            nm = self.noise
            s2 = nm.tension_std**2 / n_tension  # the noise of the block's tensions
            V = np.diag(np.asarray(nm.ft_std, float)[3:] ** 2) / n_ft + s2 * (self._J_m @ self._J_m.T)
            Vi = np.linalg.inv(V)
            V_f = np.diag(np.asarray(nm.ft_std, float)[:3] ** 2) / n_ft + s2 * (self._J_f @ self._J_f.T)
            # errors in variables: the tension noise nu is in the regressor A and, through the
            # decoupling (-J_m nu), in the moment; their expected products are removed
            c = self._Vi[(n_ft, n_tension)] = (
                Vi,
                s2 * np.diag(self._dm.T @ Vi @ self._dm),
                s2 * np.diag(self._dm.T @ Vi @ self._J_m),
                s2,
                np.linalg.inv(V_f),
            )
        Vi, eiv_info, eiv_vec, s2, Vi_f = c
        if force is not None:
            self._f_info += Vi_f
            self._f_vec += Vi_f @ force
        H = np.hstack([A, np.eye(3)]) if self._nb else A  # [offset errors, moment bias]
        n = len(T)
        self._info += H.T @ Vi @ H
        self._info[:n, :n] -= np.diag(eiv_info)
        self._vec += H.T @ Vi @ m
        self._vec[:n] += eiv_vec
        self._t_sum += T
        self._t2_sum += T * T
        self._noise_sum += s2 + self.tension_quant_n**2 / 12.0
        self.blocks += 1

    @property
    def excitation(self) -> np.ndarray:
        """Excitation ratio ``rho_a`` of every cable (n_cab,) [-]: the variance of its committed
        tensions against their noise variance (see ``excitation_min``); 0 before any block."""
        if self.blocks < 2:
            return np.zeros(self.design.n_cables)
        var_sum = self._t2_sum - self._t_sum**2 / self.blocks
        return np.where(self._noise_sum > 0, var_sum / np.maximum(self._noise_sum, 1e-300), np.inf)

    @property
    def identified(self) -> np.ndarray:
        """Which cables' offsets the regression identifies (n_cab,) bool: excitation ratio at least
        ``excitation_min``; the others keep their prior."""
        return self.excitation >= self.excitation_min

    def _solve(self) -> tuple[FloatArray, FloatArray]:
        """Posterior mean and covariance of the unknowns (offset errors, bias), the cables that are
        not identified held at their prior (mean 0, prior variance, uncorrelated)."""
        keep = np.concatenate([self.identified, np.ones(self._nb, bool)])
        idx = np.flatnonzero(keep)
        mean = np.zeros(len(keep))
        cov = np.diag(1.0 / np.diag(self._info0))
        if idx.size:
            sub = self._info[np.ix_(idx, idx)]
            mean[idx] = np.linalg.solve(sub, self._vec[idx])
            cov[np.ix_(idx, idx)] = np.linalg.inv(sub)
        return mean, cov

    @property
    def delta(self) -> FloatArray:
        """Posterior mean of the offsets' errors (n_cab,) [mm]."""
        return self._solve()[0][: self.design.n_cables]

    @property
    def moment_bias(self) -> np.ndarray | None:
        """Posterior mean of the constant moment bias (3,) [N*mm] (None without the bias term)."""
        return self._solve()[0][self.design.n_cables :] if self._nb else None

    @property
    def force_bias(self) -> np.ndarray | None:
        """Posterior mean of the constant force bias (3,) [N] (None without the force bias term)."""
        if self.force_bias_std is None:
            return None
        return np.linalg.solve(self._f_info, self._f_vec)

    @property
    def settled_force_bias(self) -> np.ndarray | None:
        """:attr:`force_bias` once every axis's posterior sd is at most ``force_bias_settle``,
        zero before (None without the force bias term): what the estimators apply."""
        if self.force_bias_std is None:
            return None
        if np.sqrt(np.max(np.diag(np.linalg.inv(self._f_info)))) > self.force_bias_settle:
            return np.zeros(3)
        return self.force_bias

    @property
    def force_bias_cov(self) -> np.ndarray | None:
        """Posterior covariance of the force bias (3, 3) [N^2] (None without the term)."""
        if self.force_bias_std is None:
            return None
        cov: np.ndarray = np.linalg.inv(self._f_info)
        return cov

    @property
    def std(self) -> FloatArray:
        """Posterior standard deviation of every offset (n_cab,) [mm], at least ``floor_rel`` of it
        (the prior's for a cable not :attr:`identified`)."""
        n = self.design.n_cables
        sd: FloatArray = np.sqrt(np.maximum(np.diag(self._solve()[1])[:n], self._floor_var))
        return sd

    @property
    def offsets(self) -> FloatArray:
        """The calibrated offsets (n_cab,) [mm]."""
        d: FloatArray = self._d + self.delta
        return d

    def calibrated_design(self) -> RobotDesign:
        """The nominal design with the calibrated offsets."""
        cables = tuple(dataclasses.replace(c, offset=float(d)) for c, d in zip(self.design.cables, self.offsets))
        return dataclasses.replace(self.design, cables=cables)
