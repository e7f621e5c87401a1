r"""Offline smoothing of a recorded session with GTSAM: fixed-lag and full batch.

Pipeline (:meth:`SessionSmoother.run`):

1. **Keyframes** (:mod:`.keyframes`): the streams cut into blocks of ``1 / rate_hz``
   (default 100 Hz), block means with their noise divided by the counts, contact segments by
   the online detector's rule, friction regimes by the online :class:`~bayes_proprio.models.regime.RegimeDetector`.
2. **Front end** (:mod:`.graph`): re-initialisation at every onset from Algorithm 1, an
   initial guess per keyframe, the measurement noise of every keyframe.
3. **Back end** (:mod:`.backends`): ``"isam2"`` (default, GTSAM's
   ``IncrementalFixedLagSmoother`` over a window of ``lag_s``), ``"batch-fixed-lag"``
   (``BatchFixedLagSmoother``, a cross-check) or ``"full"`` (Levenberg-Marquardt over the whole
   session, the reference for short ones).  A keyframe's estimate and marginal covariance are
   read with ``lag_s`` of future data.
4. **Consider** (:mod:`.consider`): the design's consider covariance added to the contact
   keyframes' marginals; the tip test and the ``s_c`` floor (:mod:`.result`).
5. **Shape bounds** (:mod:`.uncertainty`): the tip position and the backbone nodes with 95%
   bounds, to first order from each keyframe's marginal with the Jacobian of the shape at
   the last linearisation (or by the unscented transform).

The posterior of the whole session is

.. math::  p(X \mid Z) \propto \prod_k \phi_k(x_k) \prod_k \psi_k(x_{k-1}, x_k),

with unary factors ``phi`` (measurement, regime and contact priors, bounds) and the random
walks ``psi``; the smoothers find its MAP estimate and the Laplace approximation's marginals
(Dellaert & Kaess 2017, Secs. 2-3; Kaess et al. 2012).

References
----------
* F. Dellaert and M. Kaess, "Factor Graphs for Robot Perception", Foundations and Trends in
  Robotics 6(1-2), 2017.
* M. Kaess, H. Johannsson, R. Roberts, V. Ila, J. Leonard and F. Dellaert, "iSAM2:
  Incremental smoothing and mapping using the Bayes tree", IJRR 31(2), 2012.
* GTSAM ``python/gtsam/examples/FixedLagSmootherExample.py``.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from typing import Any

import gtsam
import numpy as np

from ..design import RobotDesign
from ..errors import InputError
from ..factors import BCMLinearization, linearization_counts
from ..mechanics.chain import ChainModel
from ..models.baseline import Algorithm1
from ..models.contact import ContactRule
from ..models.friction import FrictionTurnover
from ..models.measurement import MeasurementModel, NoiseModel
from ..models.offsets import OffsetSelfCalibration
from ..models.process import RegimeRandomWalk
from ..models.regime import RegimeDetector
from .backends import METHODS, BackEndSettings, SessionGraph, batch_fixed_lag, full_batch, isam2
from .consider import design_consider
from .graph import GraphPlan, PriorSettings, plan_graph
from .keyframes import Keyframes, SessionSource, build_keyframes, stream_arrays
from .offline_offsets import calibrate_offsets, calibrated_bias
from .result import SmootherError, SmootherResult, floor_s_c_std, place_tip_contacts, tip_contact_segments
from .run_report import run_diagnostics, run_status
from .uncertainty import propagate_shape

__all__ = [
    "METHODS",
    "SessionSmoother",
    "SmootherError",
    "SmootherResult",
    "floor_s_c_std",
    "tip_contact_segments",
]

_BACK_ENDS = {"isam2": isam2, "batch-fixed-lag": batch_fixed_lag, "full": full_batch}


class SessionSmoother:
    """Offline smoother of recorded sessions (see the module docstring).

    Parameters
    ----------
    design : RobotDesign
        The estimator's design (nominal or calibrated).
    rate_hz : float
        Keyframe rate [Hz].
    lag_s : float
        Window of the fixed-lag smoothers [s].
    method : {"isam2", "batch-fixed-lag", "full"}
        Back end (:data:`METHODS`).
    use_torques : bool
        Use the torque channels (the contact moment).
    side : float
        Contact surface side (+1 pulling, -1 pushing).
    noise : NoiseModel, optional
    process : dict, optional
        Keyword overrides of :class:`~bayes_proprio.models.process.RegimeRandomWalk`.
    bias : ndarray (6,), optional
        F/T bias (:func:`~bayes_proprio.models.decoupling.tare`).
    contact : ContactRule, optional
        The contact test, the online filter's (:class:`~bayes_proprio.models.contact.ContactDetector`).
    backdate_contacts : bool
        Move detected onsets and offsets back by the debounce delay (offline only).
    priors : PriorSettings, optional
    relinearize_threshold : ndarray (dim,), optional
        iSAM2 relinearisation threshold per component (default 1e-3 N, 0.1 mm, 1e-2).
    relinearize_skip : int
        iSAM2 checks for relinearisation every this many keyframes (GTSAM's default 10), at
        most once per update (:mod:`.backends`).
    read_every : int
        Keyframes per GTSAM update of the fixed-lag back ends; their Jacobians are solved in
        one batch before it (:mod:`.backends`).  Estimates and marginals are read after each
        update for all states that have at least ``lag_s`` of future data by then (reading
        several after one update shares iSAM2's cached shortcuts, cheaper than one read per
        update); the window is ``lag_s + read_every / rate_hz``.
    final_updates : int
        Extra iSAM2 updates without new factors at the end of the session.
    lm_max_iterations : int
        Iteration limit of Levenberg-Marquardt (batch back ends).
    shape_method : {"linearization", "unscented", "linear"}
        Propagation of the covariance to the tip and backbone (:func:`~.uncertainty.propagate_shape`):
        first order at the smoother's last linearisation (no extra chain solve, default), the
        unscented transform, or first order with fresh solves at the means.
    model_scale : float, optional
        Factor on the model-error variances of every keyframe; default: the keyframes within
        the noise model's ``model_correlation_s`` (``max(1, model_correlation_s * rate_hz)``), so a
        systematic model error is counted once per correlation time, as online.
    s_c_std_floor : float
        Lower bound of the reported ``s_c`` standard deviation in contact [mm] (0: none;
        default 0.4, the online filter's ``s_c_std_floor``): how well the design can place a
        contact at all.  A design a few percent off the robot biases ``s_c`` systematically
        (the same way at neighbouring keyframes), which the smoother's averaging over the
        window cannot reduce any more than the filter's can; the graph's marginal only holds
        the noise.  Applied to the output covariance, not in the
        graph (:func:`floor_s_c_std`).
    chain : ChainModel, optional
        A compiled chain model of ``design`` to share.
    self_calibrate_offsets : bool
        Calibrate the cable offsets from the session's contact-free keyframes before smoothing
        (:meth:`keyframes`; default True, as the online filter; it needs ``use_torques``).
    consider_design : bool
        Add the design's consider covariance to the contact keyframes' marginals (default True,
        as the online filter; :func:`~.consider.design_consider`): the offsets, stiffness and cable
        modulus are off by a constant, which the graph's model error, counted once per
        correlation time, does not hold.
    tip_test_z : float or None
        Place a contact segment at the tip (``s_c = L``) when the tip lies inside its
        ``tip_test_z``-interval (:func:`tip_contact_segments`; default 1.96, the 95 % one;
        None: off).  The covariance is left as the marginal's; the keyframes are flagged
        (:attr:`SmootherResult.at_tip`, ``"tip-contact"`` in the estimates' updates).
    friction_rule : {"dahl", "sign"}
        What a sliding cable's ``eta`` is pinned to (:mod:`bayes_proprio.models.friction`):
        its Dahl zones' state driven by its encoder (default), or the sign of its motion (the
        paper's rule); the filter's ``FilterOptions.friction_rule``.
    """

    def __init__(
        self,
        design: RobotDesign,
        rate_hz: float = 100.0,
        lag_s: float = 0.5,
        method: str = "isam2",
        use_torques: bool = True,
        side: float = -1.0,
        noise: NoiseModel | None = None,
        process: dict[str, Any] | None = None,
        bias: np.ndarray | None = None,
        contact: ContactRule | None = None,
        backdate_contacts: bool = True,
        priors: PriorSettings | None = None,
        relinearize_threshold: np.ndarray | None = None,
        relinearize_skip: int = 10,
        read_every: int = 10,
        final_updates: int = 3,
        lm_max_iterations: int = 100,
        shape_method: str = "linearization",
        model_scale: float | None = None,
        s_c_std_floor: float = 0.4,
        chain: ChainModel | None = None,
        self_calibrate_offsets: bool = True,
        consider_design: bool = True,
        tip_test_z: float | None = 1.96,
        friction_rule: str = "dahl",
    ):
        if method not in METHODS:
            raise InputError(f"method = {method!r}; use one of {METHODS}")
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise InputError(f"rate_hz = {rate_hz!r} must be a positive keyframe rate [Hz]")
        if not (np.isfinite(lag_s) and lag_s > 0):
            raise InputError(f"lag_s = {lag_s!r} must be a positive smoothing window [s]")
        if shape_method not in ("linearization", "unscented", "linear"):
            raise InputError(f"shape_method = {shape_method!r}; use 'linearization', 'unscented' or 'linear'")
        self.design = self.nominal_design = design
        self.chain = self._nominal_chain = chain or ChainModel(design)
        self.model = MeasurementModel(self.chain, use_torques=use_torques, side=side, noise=noise)
        self.self_calibrate_offsets = bool(self_calibrate_offsets)
        self.offset_calibration: OffsetSelfCalibration | None = None
        self.consider_design = bool(consider_design)
        if tip_test_z is not None and not (np.isfinite(tip_test_z) and tip_test_z > 0):
            raise InputError(
                f"tip_test_z = {tip_test_z!r} must be a positive number of standard deviations, "
                "or None to place no contact at the tip"
            )
        self.tip_test_z = None if tip_test_z is None else float(tip_test_z)
        self.layout = self.model.layout
        self.process = RegimeRandomWalk(self.layout, **(process or {}))
        #: The friction rule of the regimes (:mod:`bayes_proprio.models.friction`), the filter's.
        self.friction = FrictionTurnover.from_design(design, friction_rule)
        self.priors = priors or PriorSettings()
        self.rate_hz = float(rate_hz)
        self.lag_s = float(lag_s)
        self.method = method
        self.bias = None if bias is None else np.asarray(bias, float)
        self.contact = contact or ContactRule()
        self.backdate_contacts = bool(backdate_contacts)
        n = self.layout.n_cables
        thr = (
            np.concatenate([[1e-3] * 3, [0.1], [1e-2] * n])
            if relinearize_threshold is None
            else np.asarray(relinearize_threshold, float)
        )
        if thr.shape != (self.layout.dim,) or np.any(thr <= 0):
            raise InputError(
                f"relinearize_threshold must be {self.layout.dim} positive values "
                f"({', '.join(self.layout.labels)}), got {thr.tolist()}"
            )
        self.relinearize_threshold = thr
        self.relinearize_skip = int(relinearize_skip)
        self.read_every = int(read_every)
        if self.relinearize_skip < 1 or self.read_every < 1:
            raise InputError(f"relinearize_skip = {relinearize_skip!r} and read_every = {read_every!r} must be >= 1")
        self.final_updates = int(final_updates)
        self.lm_max_iterations = int(lm_max_iterations)
        self.shape_method = shape_method
        if not (np.isfinite(s_c_std_floor) and s_c_std_floor >= 0):
            raise InputError(f"s_c_std_floor = {s_c_std_floor!r} must be a standard deviation >= 0 [mm]")
        self.s_c_std_floor = float(s_c_std_floor)
        corr = float(getattr(self.model.noise_model, "model_correlation_s", 0.0))
        self.model_scale = float(max(1.0, corr * self.rate_hz) if model_scale is None else model_scale)
        if not (np.isfinite(self.model_scale) and self.model_scale > 0):
            raise InputError(f"model_scale = {model_scale!r} must be a positive factor")

    # ------------------------------------------------------------------ settings
    def settings(self) -> dict[str, Any]:
        """The settings as a JSON-serialisable dict (stored with the estimates)."""
        return {
            "rate_hz": self.rate_hz,
            "lag_s": self.lag_s,
            "method": self.method,
            "use_torques": self.model.use_torques,
            "side": self.model.side,
            "process": {
                k: getattr(self.process, k)
                for k in ("sigma_force", "sigma_s_c", "sigma_eta_stuck", "sigma_eta_pinned", "pin_time_s")
            },
            "priors": asdict(self.priors),
            "contact_sigma": self.contact.threshold_sigma,
            "onset_updates": self.contact.onset_updates,
            "offset_updates": self.contact.offset_updates,
            "backdate_contacts": self.backdate_contacts,
            "relinearize_threshold": self.relinearize_threshold.tolist(),
            "relinearize_skip": self.relinearize_skip,
            "read_every": self.read_every,
            "shape_method": self.shape_method,
            "model_scale": self.model_scale,
            "s_c_std_floor": self.s_c_std_floor,
            "self_calibrate_offsets": self.self_calibrate_offsets,
            "consider_design": self.consider_design,
            "tip_test_z": self.tip_test_z,
            "friction_rule": self.friction.rule,
            "design": self.design.name,
        }

    # ------------------------------------------------------------------ stages
    def keyframes(self, source: SessionSource) -> Keyframes:
        """Keyframes of ``source`` (a Session, a session file path or an iterable of Sample).

        With ``self_calibrate_offsets`` the cable offsets are first calibrated from every
        contact-free keyframe of the session (:class:`~bayes_proprio.models.offsets.OffsetSelfCalibration`,
        offline: the whole session, before and after each contact), and the session is then
        keyframed and smoothed with the calibrated design (:attr:`offset_calibration`).
        """
        streams = stream_arrays(source, self.design.n_cables)
        self._use_design(self.nominal_design)

        def build(bias: np.ndarray | None) -> Keyframes:
            detector = RegimeDetector(self.design.n_cables, friction=self.friction)
            return build_keyframes(
                streams,
                self.design,
                self.model,
                self.rate_hz,
                bias,
                self.contact,
                self.backdate_contacts,
                detector=detector,
            )

        kf = build(self.bias)
        self.offset_calibration = None
        if self.self_calibrate_offsets and self.model.use_torques:
            cal = calibrate_offsets(kf, self.design, self.model.noise_model)
            if cal is not None:
                self.offset_calibration = cal
                self._use_design(cal.calibrated_design(), cal.std)
                kf = build(calibrated_bias(self.bias, cal))
        return kf

    def _use_design(self, design: RobotDesign, offset_std: np.ndarray | None = None) -> None:
        """Chain and measurement model of ``design`` (the nominal one, or with calibrated offsets)."""
        if design is self.design and offset_std is None:
            return
        self.design = design
        self.chain = self._nominal_chain if design is self.nominal_design else self._nominal_chain.with_design(design)
        self.model = MeasurementModel(
            self.chain,
            use_torques=self.model.use_torques,
            side=self.model.side,
            noise=self.model.noise_model,
            offset_std=offset_std,
        )

    def plan(self, source: SessionSource | Keyframes) -> GraphPlan:
        """The front end's plan of ``source`` (or of given :class:`Keyframes`)."""
        kf = source if isinstance(source, Keyframes) else self.keyframes(source)
        if len(kf) == 0:
            raise InputError("the session has no keyframe (no data after the first tension sample)")
        # the contact detector has decided (on block means, from where the force rose): Algorithm 1
        # only locates the contact, without a threshold of its own (a single-sample test would
        # reject the first keyframes of a contact whose force is still rising)
        baseline = Algorithm1(self.model, use_torques=self.model.use_torques, threshold_sigma=0.0)
        plan = plan_graph(kf, self.model, self.process, baseline, self.priors, self.model_scale)
        plan.design = self.design
        plan.offset_std = None if self.offset_calibration is None else self.offset_calibration.std
        return plan

    def back_end_settings(self) -> BackEndSettings:
        """What the back ends are given (:class:`~.backends.BackEndSettings`)."""
        return BackEndSettings(
            self.rate_hz,
            self.lag_s,
            self.relinearize_threshold,
            self.relinearize_skip,
            self.read_every,
            self.final_updates,
            self.lm_max_iterations,
        )

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        return self.back_end_settings().lm_params()

    def session_graph(self, plan: GraphPlan, method: str = "full") -> SessionGraph:
        """The plan with this smoother's models: what the back end ``method`` optimises.

        The batch fixed-lag smoother relinearises every factor of its window at every
        iteration; its measurement factors reuse a linearisation while the state stays within
        ``relinearize_threshold`` of it, to first order, as iSAM2 does.  iSAM2 and the full
        batch solve every new point."""
        reuse = self.relinearize_threshold if method == "batch-fixed-lag" else None
        return SessionGraph(plan, self.model, self.process, self.priors, reuse)

    def build_graph(
        self, plan: GraphPlan
    ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, list[BCMLinearization | None]]:
        """The whole session's graph, the front end's initial values and the measurement caches."""
        sg = self.session_graph(plan)
        graph, values = sg.whole()
        return graph, values, sg.linearizations

    def run(self, source: SessionSource | Keyframes | GraphPlan, method: str | None = None) -> SmootherResult:
        """Smooth a session.

        Parameters
        ----------
        source : Session, str or Path, iterable of Sample, Keyframes or GraphPlan
        method : str, optional
            Override the back end for this run.

        Returns
        -------
        SmootherResult

        Raises
        ------
        InputError
            The session has no usable data.
        SmootherError
            GTSAM could not solve the graph (the message names the keyframe and time).
        """
        method = method or self.method
        if method not in METHODS:
            raise InputError(f"method = {method!r}; use one of {METHODS}")
        t0 = time.perf_counter()
        plan = source if isinstance(source, GraphPlan) else self.plan(source)
        if plan.design is not None and plan.design is not self.design:
            self._use_design(plan.design, plan.offset_std)  # a plan made elsewhere: its design rules
        t1 = time.perf_counter()
        mean, cov, lins, diag = _BACK_ENDS[method](self.session_graph(plan, method), self.back_end_settings())
        t2 = time.perf_counter()
        items = plan.items
        mean = self.layout.clip(mean)
        warm_q = np.array(
            [
                (
                    lin.warm.q
                    if lin is not None and lin.warm is not None
                    else (it.warm.q if it.warm is not None else np.zeros((self.chain.n_elements, 3)))
                )
                for it, lin in zip(items, lins)
            ]
        )
        T = plan.keyframes.model_tensions
        on = np.array([it.in_contact for it in items])
        consider_failures = 0
        if self.consider_design:
            extra, consider_failures = design_consider(self.model, plan, mean, lins)
            cov = cov + extra
        mean, cov, at_tip, tips = place_tip_contacts(mean, cov, on, self.layout, self.tip_test_z, self.s_c_std_floor)
        nT = np.maximum(plan.keyframes.n_tension, 1)
        # a slack cable's input is exactly 0: its sensor noise does not move the shape
        SigT = (
            (self.model.noise_model.tension_std**2 / nT)[:, None, None]
            * np.eye(self.layout.n_cables)
            * (T > 0.0)[:, None, :]
        )
        shape = propagate_shape(
            self.model,
            mean,
            cov,
            T,
            on,
            self.shape_method,
            warm_q,
            linearizations=lins,
            tension_cov=SigT,
            max_offset=2.0 * self.relinearize_threshold,
        )
        t3 = time.perf_counter()
        counts = linearization_counts(lins)
        status, converged = run_status(diag, counts, plan, shape, consider_failures)
        diag.update(
            run_diagnostics(
                plan, counts, consider_failures, tips, self.design, self.offset_calibration, (t0, t1, t2, t3)
            )
        )
        regimes = [it.regime for it in items]
        return SmootherResult(
            t=plan.keyframes.t.copy(),
            mean=mean,
            cov=cov,
            layout=self.layout,
            in_contact=on,
            onset=np.array([it.onset for it in items]),
            regime=np.array([r.code() for r in regimes], dtype=np.int8),
            regimes=regimes,
            streams=[it.streams for it in items],
            shape=shape,
            method=method,
            status=";".join(status) if status else "ok",
            converged=converged,
            diagnostics=diag,
            settings={**self.settings(), "method": method},
            at_tip=at_tip,
        )
