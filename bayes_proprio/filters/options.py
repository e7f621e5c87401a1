"""Settings and counters of the online estimator (:class:`~.online.OnlineEstimator`).

:class:`FilterOptions` holds every knob of the estimator in one frozen, checked object (the
filter kind, the torque channels, the contact surface, the contact test, the process noise, the
friction rule, the health screen, the live lag, the two-contact detector); :class:`Counters`
counts what the estimator did with the samples it was given.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..models.contact import ContactRule
from ..models.friction import FRICTION_RULES
from ..models.multicontact import TwoContactOptions
from ..samples import Stream
from .health import HealthOptions

__all__ = ["TIP_COVARIANCE_METHODS", "Counters", "FilterOptions"]

#: how the EKF's tip covariance is had (:attr:`FilterOptions.tip_covariance`)
TIP_COVARIANCE_METHODS = ("unscented", "linearised")


@dataclass
class Counters:
    """What the estimator saw: samples per stream, skipped (flagged) ones, updates, rejections."""

    samples: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in Stream})
    skipped: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in Stream})
    updates: int = 0
    rejected: int = 0
    onsets: int = 0
    offsets: int = 0
    #: tension samples whose update was merged into a later one because the estimator lagged
    #: behind the live stream by more than ``FilterOptions.max_lag_s`` (their blocks aggregated)
    aggregated: int = 0
    #: times the estimator started to lag behind (a run of aggregated tension samples counts once)
    fell_behind: int = 0
    #: the largest lag seen [s]: arrival of a tension sample after its sensor time, less the
    #: smallest such delay of the session (the transport's)
    max_lag_s: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        """The counters, JSON-serialisable (the ``"counters"`` entry of an estimator's summary)."""
        return {
            "samples": dict(self.samples),
            "skipped": dict(self.skipped),
            "updates": self.updates,
            "rejected": self.rejected,
            "onsets": self.onsets,
            "offsets": self.offsets,
            "aggregated": self.aggregated,
            "fell_behind": self.fell_behind,
            "max_lag_s": self.max_lag_s,
        }


@dataclass(frozen=True)
class FilterOptions:
    """Settings of :class:`OnlineEstimator`.

    Attributes
    ----------
    kind : {"ukf", "ekf", "baseline"}
        The estimator :func:`~bayes_proprio.pipeline.make_estimator` builds: this class for
        ``"ukf"`` and ``"ekf"``, the paper's Algorithm 1 on block means for ``"baseline"``
        (:class:`~bayes_proprio.filters.baseline_stream.BaselineEstimator`, which reads
        ``use_torques`` and ``side`` only).
    use_torques : bool
        Use the torque channels (the contact moment) in the measurement model.
    side : float
        Contact surface side (+1 pulling, -1 pushing; :class:`~bayes_proprio.mechanics.chain.Contact`).
    process : mapping, optional
        Keyword overrides of :class:`~bayes_proprio.models.process.RegimeRandomWalk`.
    contact : ContactRule
        The contact test (:class:`~bayes_proprio.models.contact.ContactDetector`).
    nis_window : int
        Updates in contact in the NIS monitor's window (:class:`NISMonitor`).
    symmetrize_cov, pd_floor
        Safeguards (:mod:`.safeguards`).
    s_c_std_floor : float
        Lower bound of the ``s_c`` standard deviation while in contact [mm] (0: none): how well
        the design can place a contact at all, which no amount of averaging improves (the
        spread of ``s_c`` errors against a twin whose design is a few percent off,
        ``docs/filters.md``).
    self_calibrate_offsets : bool
        Calibrate the cable offsets online from the contact-free torque channels
        (:mod:`bayes_proprio.models.offsets`; needs ``use_torques``).
    calibration_interval_s : float
        Without contact, calibrated offsets are applied at most this often [s].
    consider_design : bool
        Add the design's consider covariance to the reported covariance in contact
        (:mod:`bayes_proprio.models.consider`: the offsets, stiffness and cable modulus are off
        by a constant, which ``R``'s model error, counted once per correlation time, does not
        hold).  The filter's own mean and covariance are unchanged.
    consider_every : int
        Updates between refreshes of the consider term's sensitivity ``G = dz/dp`` in contact.
    sensitivity_every : int
        Updates between refreshes of ``dDelta/dT`` for the tension noise in ``R``.
    extrapolate_beyond_bounds : bool
        UKF: predict a sigma point beyond a friction state's bounds (``eta`` = +-1) by linear
        extrapolation through the mean from its partner instead of at the bound
        (:func:`~.ukf.extrapolate_beyond_bounds`).  ``s_c``'s sigma points stay clipped to
        [0, L]: the tip is a stop where a tip contact sits.  False clips all.
    skip_inert_sigma_points : bool
        UKF: without contact, solve the chain only at the sigma points that move ``eta``
        (:meth:`OnlineEstimator._solved_sigma_points`); False solves every sigma point.
    tip_covariance : {"unscented", "linearised"}
        EKF: how the reported tip covariance is had.  ``"unscented"`` (default): the unscented
        transform of the shape on the posterior, its sigma points solved through the chain in
        one warm-started batch per update (:class:`~.tip_covariance.PosteriorTipTransform`;
        without contact only the points that move ``eta``); a point that does not converge
        leaves that update to the linearised form.  ``"linearised"``: ``J_p P^+ J_p^T`` with the
        tip's Jacobian from the update's own forward differences (no extra solve).  The UKF's is
        always the unscented transform of its own (prior) sigma points.
    health : HealthOptions
        Limits of the fault screening and the garbage/divergence monitor (:mod:`.health`):
        out-of-range samples are skipped, garbage F/T blocks left out, and the state is
        re-initialised once the data are sane; counted in ``summary()["faults"]``.
    friction_rule : {"dahl", "sign"}
        What a sliding cable's ``eta`` is pinned to (:mod:`bayes_proprio.models.friction`): its
        Dahl zones' state, driven by its own encoder through the pre-sliding law (default), or
        the sign of its motion at once (the paper's rule, to compare against).
    max_lag_s : float or None
        Live streams: when a tension sample arrives more than this late [s] (its arrival on
        :attr:`OnlineEstimator.clock` after its sensor time, less the session's smallest such
        delay), its update is merged into the next one: the F/T, encoder and tension blocks keep
        accumulating (aggregated, never dropped) and ``counters.aggregated`` counts it, so the
        estimator catches up instead of falling further behind.  None (default): every tension
        sample is updated (recorded sessions, replay).
    two_contact : TwoContactOptions or None
        The two-contact detector's settings (:mod:`bayes_proprio.models.multicontact`): in
        contact it tests one against two contacts every window and every estimate carries its
        ``p_two_contacts``; None (default): no detector (``p_two_contacts`` NaN).  Off by default:
        each window costs fits of both hypotheses (tens to hundreds of ms, at the window's end).
    """

    kind: str = "ukf"
    use_torques: bool = True
    side: float = -1.0
    process: Mapping[str, Any] | None = None
    contact: ContactRule = field(default_factory=ContactRule)
    nis_window: int = 400
    symmetrize_cov: bool = True
    pd_floor: float | None = 1e-12
    s_c_std_floor: float = 0.4
    self_calibrate_offsets: bool = True
    calibration_interval_s: float = 0.5
    consider_design: bool = True
    consider_every: int = 50
    sensitivity_every: int = 10
    extrapolate_beyond_bounds: bool = True
    skip_inert_sigma_points: bool = True
    tip_covariance: str = "unscented"
    health: HealthOptions = field(default_factory=HealthOptions)
    friction_rule: str = "dahl"
    max_lag_s: float | None = None
    two_contact: TwoContactOptions | None = None

    def __post_init__(self) -> None:
        if self.max_lag_s is not None and not (np.isfinite(self.max_lag_s) and self.max_lag_s > 0):
            raise InputError(f"max_lag_s = {self.max_lag_s!r} must be a time > 0 [s] (None: never aggregate)")
        if self.friction_rule not in FRICTION_RULES:
            raise InputError(f"friction_rule = {self.friction_rule!r}; use one of {FRICTION_RULES}")
        if self.tip_covariance not in TIP_COVARIANCE_METHODS:
            raise InputError(f"tip_covariance = {self.tip_covariance!r}; use one of {TIP_COVARIANCE_METHODS}")
        if self.kind not in ("ukf", "ekf", "baseline"):
            raise InputError(f"kind = {self.kind!r}; use 'ukf', 'ekf' or 'baseline'")
        if not (np.isfinite(self.s_c_std_floor) and self.s_c_std_floor >= 0):
            raise InputError(f"s_c_std_floor = {self.s_c_std_floor!r} must be a standard deviation >= 0 [mm]")
        for name in ("nis_window", "consider_every", "sensitivity_every"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise InputError(f"{name} = {v!r} must be a whole number of updates >= 1")
        if not (np.isfinite(self.calibration_interval_s) and self.calibration_interval_s >= 0):
            raise InputError(f"calibration_interval_s = {self.calibration_interval_s!r} must be a time >= 0 [s]")
