"""The online estimator: samples in, typed estimates out, at sensor rate.

Data flow per sample (:meth:`OnlineEstimator.process`):

* ``wrench`` (F/T, 7 kHz): accumulated (:class:`~bayes_proprio.models.blocks.BlockMean`); the
  block mean is decoupled once, with the latest tensions carried to the block's mean sample time
  by their recent rate (:mod:`bayes_proprio.models.decoupling`, its pairing rule; the update's
  tensions are these), and enters the next update with its noise divided by the number of samples (aggregated, never
  dropped);
* ``displacement`` (encoder, 1 kHz): feeds the regime detector and is accumulated likewise;
* ``tension`` (1.6 kHz): the model's input.  Each tension sample triggers one update with the
  measurements that arrived since the previous one - so updates are asynchronous and multi-rate:
  a block that delivered nothing is left out of that update.

Each update: contact detection on the decoupled force
(:class:`~bayes_proprio.models.contact.ContactDetector`, the smoother's too); at onset the state
is re-initialised from the paper's Algorithm 1 (:mod:`bayes_proprio.models.baseline`), at offset
the contact is dropped and ``s_c`` becomes unobservable again; the regime-dependent random walk
(:mod:`bayes_proprio.models.process`) predicts; the UKF (:mod:`.ukf`) or EKF (:mod:`.ekf`)
updates with the BCM measurement model (:mod:`bayes_proprio.models.measurement`); the bounds are
enforced; the NIS monitor (:class:`NISMonitor`) flags when a single contact cannot explain the
data.

The model's own error (a design a few percent off) is systematic, so the update counts it once
per correlation time (``NoiseModel.model_correlation_s``) instead of once per update, and the
reported covariance adds the design's consider term (:mod:`bayes_proprio.models.consider`).
The NIS reported in every estimate, and tested by the monitor, is the innovation against the
sensors' noise, plus the prior's spread of the directly measured force and the design's
constant error (:func:`reference_nis`).  The monitor tests contacts only (its window restarts
at every onset and offset): in free motion a design a few percent off raises it, which is the
calibration's business, not a second contact.  ``docs/filters.md`` gives the statistic measured
on single and double contacts.

Without contact the torque channels calibrate the cable offsets
(:mod:`bayes_proprio.models.offsets`); at every onset, and every ``calibration_interval_s``
without contact, the estimator switches to the calibrated design
(:attr:`FilterOptions.self_calibrate_offsets`).

Flagged samples (NaN, saturated, malformed) are counted in :attr:`OnlineEstimator.counters` and
skipped: they never crash the stream.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from .._typing import FloatArray
from ..design import RobotDesign
from ..errors import InputError
from ..estimates import Estimate
from ..mechanics.chain import ChainBatch, ChainModel
from ..models.baseline import Algorithm1, onset_prior
from ..models.blocks import BlockMean
from ..models.consider import DesignConsider
from ..models.contact import ContactDetector
from ..models.decoupling import TensionRate, cable_jacobian, decouple
from ..models.friction import FrictionTurnover
from ..models.measurement import MeasurementModel, NoiseModel
from ..models.multicontact import TwoContactDetector
from ..models.offsets import OffsetSelfCalibration
from ..models.process import RegimeRandomWalk
from ..models.regime import RegimeDetector, model_tensions
from ..samples import UNUSABLE_FLAGS, Sample, Stream
from .ekf import GuardedEKF
from .health import EstimatorHealth
from .measurement_update import MeasurementUpdate
from .nis import NISMonitor, reference_nis
from .options import Counters, FilterOptions
from .tip_covariance import PosteriorTipTransform
from .ukf import BatchedUKF

__all__ = ["Counters", "FilterOptions", "NISMonitor", "OnlineEstimator", "reference_nis"]


class OnlineEstimator(MeasurementUpdate):
    """UKF or EKF proprioception from time-ordered samples.

    Parameters
    ----------
    design : RobotDesign
        The estimator's design (nominal or calibrated).
    options : FilterOptions, optional
        The estimator's settings (default :class:`FilterOptions`'s).
    noise : NoiseModel, optional
        The sensors' and the model's noise (default :class:`~bayes_proprio.models.measurement.NoiseModel`'s).
    bias : ndarray (6,), optional
        F/T bias from :func:`~bayes_proprio.models.decoupling.tare` [N, N*mm].
    chain : ChainModel, optional
        A compiled chain model of ``design`` to share.
    """

    def __init__(
        self,
        design: RobotDesign,
        options: FilterOptions | None = None,
        *,
        noise: NoiseModel | None = None,
        bias: np.ndarray | None = None,
        chain: ChainModel | None = None,
    ):
        opt = self.options = options or FilterOptions()
        if opt.kind == "baseline":
            raise InputError(
                "OnlineEstimator runs kind 'ukf' or 'ekf'; Algorithm 1 ('baseline') is "
                "BaselineEstimator: build either with bayes_proprio.pipeline.make_estimator"
            )
        self.design = self.nominal_design = design
        self.kind = opt.kind
        # 1e-6 in the BCM residual: predicted displacements to ~1e-6 mm, two orders below the
        # encoder's resolution and the sigma points' spread, and fewer chord iterations
        self.chain = chain or ChainModel(design, tol=1e-6)
        self.model = MeasurementModel(self.chain, use_torques=opt.use_torques, side=opt.side, noise=noise)
        self.layout = lay = self.model.layout
        self.process_model = RegimeRandomWalk(lay, **dict(opt.process or {}))
        # the contact decision is the detector's (debounced block means); the baseline only locates it
        self.baseline = Algorithm1(self.model, use_torques=opt.use_torques, threshold_sigma=0.0)
        self.contact = ContactDetector(opt.contact)
        self.tare_bias = np.zeros(6) if bias is None else np.asarray(bias, float)
        self.bias = self.tare_bias.copy()  # the tare's, plus the moment bias the offset calibration finds
        self.regime = RegimeDetector(design.n_cables, friction=FrictionTurnover.from_design(design, opt.friction_rule))
        self.nis_monitor = NISMonitor(opt.nis_window)
        self.two_contact = self._two_contact_detector(design)
        dim = lay.dim
        self.core = (
            BatchedUKF(dim, symmetrize_cov=opt.symmetrize_cov, pd_floor=opt.pd_floor)
            if opt.kind == "ukf"
            else GuardedEKF(dim, symmetrize_cov=opt.symmetrize_cov, pd_floor=opt.pd_floor)
        )
        x0 = lay.pack(np.zeros(3), lay.length / 2, np.ones(design.n_cables))
        P0 = np.diag([1e-10] * 3 + [lay.length**2 / 12] + [0.5] * design.n_cables)
        self.core.x, self.core.P = x0, P0
        self._x0, self._P0 = x0.copy(), P0.copy()
        self.health = EstimatorHealth(opt.health)  # out-of-range samples, garbage, divergence (.health)
        self.counters = Counters()
        self._t: float | None = None
        self._tension: np.ndarray | None = None
        self._t_tension = 0.0  # its sample time [s]
        self._tension_rate = TensionRate(design.n_cables)  # carries it to the F/T block's time
        self._wrench = BlockMean(6)
        self._ft_t_sum = 0.0  # sum of the open F/T block's sample times [s]
        self._disp = BlockMean(design.n_cables)
        self._held = BlockMean(design.n_cables)  # tensions held under a block that spans several (lag)
        self.clock = time.perf_counter  #: arrival clock of the live lag test (``max_lag_s``) [s]
        self._delay = np.inf  # the smallest arrival delay of a tension sample so far [s]
        self._behind = False
        self._last_disp: np.ndarray | None = None
        self._warm: ChainBatch | None = None
        self._force_info: dict[int, np.ndarray] = {}  # the contact test's information per F/T count
        self._dT = 1e-3  # N, step of the tension sensitivity
        self._tip = np.full(3, np.nan)  # tip position of the last updated mean [mm]
        self._tip_cov = np.full((3, 3), np.nan)  # and its covariance [mm^2] (tip_covariance.py)
        # the EKF's: the unscented transform of the shape on its posterior, with the UKF's points
        self._tip_transform = (
            PosteriorTipTransform.merwe(dim, pd_floor=1e-12 if opt.pd_floor is None else opt.pd_floor)
            if opt.kind == "ekf" and opt.tip_covariance == "unscented"
            else None
        )
        self._tip_warm: ChainBatch | None = None  # its last batch of solved sigma points
        self._tip_sens: np.ndarray | None = None  # dp_tip/dT [mm/N] at the mean
        self._sens: np.ndarray | None = None  # dDelta/dT [mm/N] at the mean
        self._nis_white = float("nan")
        self._model_scale = 1.0
        self.offset_calibration = (
            OffsetSelfCalibration(design, self.model.noise_model)
            if opt.self_calibrate_offsets and opt.use_torques
            else None
        )
        self._learn_from = -np.inf  # no calibration blocks before this time (after a contact) [s]
        self._applied_at, self._applied_blocks = -np.inf, 0
        # the estimate's sensitivity to the design's error, for the reported covariance (consider.py)
        self.consider = DesignConsider(self.chain, dim) if opt.consider_design else None
        self._parameter_cov = DesignConsider.parameter_covariance(self.model)
        self._G: FloatArray | None = None  # dz/dp for all blocks in contact (DesignConsider.measurement_jacobian)
        # the friction states' box only: s_c's bound at the tip is a physical stop where a tip
        # contact sits, and clipping its sigma points there keeps the estimate on it
        self._lower, self._upper = np.full(dim, -np.inf), np.full(dim, np.inf)
        self._lower[lay.eta], self._upper[lay.eta] = lay.lower()[lay.eta], lay.upper()[lay.eta]

    @property
    def contact_statistic(self) -> float:
        """The last block's contact statistic: the Mahalanobis norm of its decoupled force (chi
        with 3 dof without contact; :class:`~bayes_proprio.models.contact.ContactDetector`)."""
        return self.contact.statistic

    def summary(self) -> dict[str, Any]:
        """What the estimator did, JSON-serialisable: the counters and the cable offsets in use
        (nominal, applied [mm], and the calibration's standard deviations and blocks)."""
        cal = self.offset_calibration
        c = self.counters
        return {
            "counters": c.as_dict(),
            "nominal_offsets_mm": [c_.offset for c_ in self.nominal_design.cables],
            "offsets_mm": [c_.offset for c_ in self.design.cables],
            "faults": self.health.counters.as_dict(),
            "offsets_std_mm": self.model.offset_std.tolist(),
            "offset_calibration_blocks": 0 if cal is None else int(cal.blocks),
            "moment_bias_nmm": None if cal is None or cal.moment_bias is None else cal.moment_bias.tolist(),
            "force_bias_n": None if cal is None or cal.settled_force_bias is None else cal.settled_force_bias.tolist(),
        }

    # ------------------------------------------------------------------ streaming
    def run(self, samples: Iterable[Sample]) -> Iterator[Estimate]:
        """Estimates for a time-ordered sample stream (one per update)."""
        for s in samples:
            e = self.process(s)
            if e is not None:
                yield e

    def process(self, sample: Sample) -> Estimate | None:
        """Ingest one sample; returns an :class:`Estimate` when it triggered an update.

        The tension sample that triggers an update closes the F/T block that arrived under the
        previous tension; the new tension applies to the samples that follow.
        """
        st = sample.stream
        self.counters.samples[st.value] += 1
        if sample.flags and sample.flags & UNUSABLE_FLAGS:  # most samples are OK (0): skip the enum arithmetic
            self.counters.skipped[st.value] += 1
            return None
        if self.health.screen(sample):  # beyond the physical limits: skipped and counted
            self.counters.skipped[st.value] += 1
            return None
        if st is Stream.WRENCH:
            # W^in is linear in T and T is constant between tension samples: accumulate the raw
            # wrench and decouple the block mean once, at the update
            if self._tension is not None:
                self._wrench.add(sample.values)
                self._ft_t_sum += sample.t
            else:
                self.counters.skipped[st.value] += 1
            return None
        if st is Stream.DISPLACEMENT:
            self.regime.update_displacement(sample.t, sample.values)
            self._disp.add(sample.values)
            self._last_disp = sample.values
            return None
        if st is Stream.TENSION:
            self.regime.update_tension(sample.t, sample.values)
            max_lag = self.options.max_lag_s
            if self._tension is not None and max_lag is not None and self._lagging(sample.t, max_lag):
                self._held.add(self._tension)  # this update merges into the next one
                self._hold_tension(sample)
                return None
            est = None
            if self._tension is not None:
                if self._held.n:  # a block that spans several tensions: decoupled with their mean
                    self._held.add(self._tension)
                    T = self._held.take()[0]
                elif self._wrench.n:  # the tensions at the block's mean F/T time (models/decoupling.py)
                    t_ft = self._ft_t_sum / self._wrench.n
                    T = self._tension_rate.paired(self._t_tension, self._tension, t_ft)
                else:
                    T = self._tension
                est = self._update(sample.t, T)
                if not self._wrench.n:  # the block was taken (before the first encoder sample it goes on)
                    self._ft_t_sum = 0.0
            self._hold_tension(sample)
            return est
        return None  # tip pose: not used online

    def _hold_tension(self, sample: Sample) -> None:
        """The tension sample that the F/T samples to come are paired with."""
        self._tension, self._t_tension = sample.values, sample.t
        self._tension_rate.add(sample.t, sample.values)

    def _lagging(self, t: float, max_lag_s: float) -> bool:
        """Whether the tension sample of sensor time ``t`` [s] arrived more than ``max_lag_s``
        [s] after it should have; counts the lag in :attr:`counters`."""
        delay = self.clock() - t
        if delay < self._delay:
            self._delay = delay
        lag = delay - self._delay
        c = self.counters
        if lag > c.max_lag_s:
            c.max_lag_s = lag
        behind = lag > max_lag_s
        if behind:
            c.aggregated += 1
            if not self._behind:
                c.fell_behind += 1
        self._behind = behind
        return behind

    # ------------------------------------------------------------------ one update
    def _update(self, t: float, tension: np.ndarray) -> Estimate | None:
        """One update at ``t`` [s] on the tensions (n_cab,) [N] held since the last tension sample."""
        if self._last_disp is None:
            return None
        T = model_tensions(tension, self.regime.slack)  # the model's input: a slack cable is 0
        w_raw, n_ft = self._wrench.take()
        # decoupled with the tensions as measured: clipping a slack cable's noise would bias F_z
        wc = self._decouple(w_raw, tension) if n_ft else w_raw
        d, n_enc = self._disp.take()
        dt = 0.0 if self._t is None else max(t - self._t, 0.0)
        self._t = t
        # model errors are correlated over model_correlation_s: count them once per that time
        self._model_scale = max(1.0, self.model.noise_model.model_correlation_s / dt) if dt > 0 else 1.0
        updates: list[str] = []
        fault = self.health.judge_block(wc[:3], n_ft, lambda n: self.model.noise(("force",), n_ft=n)) if n_ft else "ok"
        if fault in ("suspect", "faulty"):
            n_ft = 0  # garbage: this block takes no part in the contact test or the update
        elif fault == "reinitialise":
            self._reinitialise()
        # contact detection on the decoupled force (block mean)
        if n_ft:
            info = self._force_info.get(n_ft)
            if info is None:  # the F/T noise averages over the block, the tension's does not
                info = self._force_info[n_ft] = np.linalg.inv(self.model.noise(("force",), n_ft=n_ft))
            event = self.contact.update(ContactDetector.force_statistic(wc[:3], info))
            if event == "onset":
                # decoupled anew: the design may be calibrated now
                wc = self._onset(t, T, w_raw, tension, self._last_disp)
                updates.append("baseline-init")
            elif event == "offset":
                self.regime.contact_offset()
                self.nis_monitor.reset()
                if self.two_contact is not None:
                    self.two_contact.reset()
                if self.offset_calibration is not None:  # the force decays below the threshold first
                    self._learn_from = t + self.offset_calibration.holdoff_s
                self.counters.offsets += 1
                updates.append("offset")
        cal = self.offset_calibration
        if cal is not None and n_ft and not self.in_contact and self.contact.above == 0 and t >= self._learn_from:
            # contact-free and below the contact threshold: the decoupled wrench is what the
            # nominal offsets and the tare missed (decoupled with the nominal design and the tare's
            # bias, whatever is applied now); committed after the calibration's hold-off, dropped
            # if a contact is detected first
            w_nom = (
                wc
                if self.design is self.nominal_design
                else w_raw - cable_jacobian(self.nominal_design) @ tension - self.tare_bias
            )
            cal.add(w_nom[3:], tension, n_ft, t, force=w_nom[:3])
            cal.commit(t)
            if cal.blocks > self._applied_blocks and t >= self._applied_at + self.options.calibration_interval_s:
                # the shape without contact (the tip) uses the offsets too: refresh them now and then
                self._apply_calibration(cal, t)
        if self.two_contact is not None and self.in_contact and n_ft:
            self.two_contact.add(t, wc, n_ft, d if n_enc else None, n_enc, T)
        regime = self.regime.current()
        x, P = self.process_model.predict(self.core.x, self.core.P, dt, regime, self.in_contact)
        self.core.x, self.core.P = x, P
        if self.consider is not None and self.in_contact:
            self.consider.predict(self.process_model.error_gain(dt, regime, True))
        updates.append("predict")
        streams = []
        z_parts = []
        if n_enc:
            streams.append("displacement")
            z_parts.append(d)
        if n_ft and self.in_contact:
            streams += ["force", "moment"] if self.model.use_torques else ["force"]
            z_parts.append(wc[:3])
            if self.model.use_torques:
                z_parts.append(wc[3:])
        status = "ok"
        nis, dof = float("nan"), 0
        tip = self._tip
        if streams:
            z = np.concatenate(z_parts)
            # a slack cable's displacement is the commanded pay-out, not the shape: drop it (B9)
            keep = np.ones(len(z), bool)
            if "displacement" in streams:
                keep[: self.chain.n_cables] = T > self.regime.slack
            if not keep.any():  # every cable slack and no wrench block: nothing to update with
                streams = []
        if streams:
            ok, tip = self._measurement_update(z, T, streams, max(n_ft, 1), max(n_enc, 1), keep)
            self.health.judge_update(ok, self.core.x)
            z = z[keep]
            self._tip = tip
            if ok:
                updates += streams
                nis, dof = self._nis_white, len(z)
                if self.in_contact:
                    self.nis_monitor.add(nis, dof)
                self.counters.updates += 1
            else:
                status = "solve-failed"
                self.counters.rejected += 1
        self.core.x = self.layout.clip(self.core.x)
        floor = self.options.s_c_std_floor
        if self.in_contact and floor > 0:
            i = self.layout.s_c
            short = floor**2 - self.core.P[i, i]
            if short > 0:
                self.core.P[i, i] += short
        cov = self.core.P.copy()
        if self.consider is not None and self.in_contact:
            cov += self.consider.covariance(self._parameter_cov)
        if fault != "ok":
            status = f"{status};ft-{fault}"
        return Estimate(
            t=t,
            mean=self.core.x.copy(),
            cov=cov,
            layout=self.layout,
            in_contact=self.in_contact,
            regime=regime,
            updates=tuple(updates),
            nis=nis,
            nis_dof=dof,
            tip_position=tip,
            tip_cov=self._tip_cov.copy(),
            status=status + ";nis-mismatch" if self.in_contact and self.nis_monitor.mismatch else status,
            p_two_contacts=(
                float("nan") if self.two_contact is None else (self.two_contact.probability if self.in_contact else 0.0)
            ),
            two_contacts=self.two_contact.last if self.two_contact is not None and self.in_contact else None,
        )

    def _decouple(self, w_raw: FloatArray, tension: FloatArray) -> FloatArray:
        """:func:`~bayes_proprio.models.decoupling.decouple` of a block mean with the design in
        use, ``W^M - (dW^in/dT) T - b`` (its checks are the block's: the samples' values were
        screened; a non-finite mean goes to ``decouple``, which says so)."""
        if not np.isfinite(w_raw).all():
            return decouple(self.design, w_raw, tension, self.bias)
        wc: FloatArray = w_raw - cable_jacobian(self.design) @ tension - self.bias
        return wc

    def _two_contact_detector(self, design: RobotDesign) -> TwoContactDetector | None:
        """The two-contact detector on a chain of its own (its Jacobian cache apart from the filter's)."""
        opt = self.options.two_contact
        if opt is None:
            return None
        chain = ChainModel(design, tol=self.chain.tol, max_contacts=2)
        m = self.model
        model = MeasurementModel(chain, m.use_torques, m.side, m.noise_model, offset_std=m.offset_std)
        return TwoContactDetector(model, opt)

    def apply_design(self, design: RobotDesign, offset_std: np.ndarray | None = None) -> None:
        """Use ``design`` from now on (the chain, the measurement model, the decoupling and the
        baseline), e.g. with calibrated offsets whose standard deviations [mm] are ``offset_std``."""
        self.design = design
        self.chain = self.chain.with_design(design)
        self.model = MeasurementModel(
            self.chain,
            use_torques=self.model.use_torques,
            side=self.model.side,
            noise=self.model.noise_model,
            offset_std=offset_std,
        )
        self.baseline = Algorithm1(self.model, use_torques=self.model.use_torques, threshold_sigma=0.0)
        self._force_info = {}
        self._warm = None
        self._tip_warm = None
        self._sens = None
        self._G = None
        self._parameter_cov = DesignConsider.parameter_covariance(self.model)
        if self.consider is not None:
            self.consider.rebuild(self.chain)
        if self.two_contact is not None:
            self.two_contact = self._two_contact_detector(design)

    def _apply_calibration(self, cal: OffsetSelfCalibration, t: float) -> None:
        # the offsets and the moment bias together are what fits the contact-free moments; the
        # force bias is what the contact-free forces share
        self.apply_design(cal.calibrated_design(), cal.std)
        fb, mb = cal.settled_force_bias, cal.moment_bias
        self.bias = self.tare_bias + np.concatenate(
            [np.zeros(3) if fb is None else fb, np.zeros(3) if mb is None else mb]
        )
        self._applied_at, self._applied_blocks = t, cal.blocks

    def _reinitialise(self) -> None:
        """Back to the initial state after a garbage burst or a divergence (:mod:`.health`); the
        contact test then re-detects a contact and Algorithm 1 initialises it (``_onset``)."""
        if self.in_contact:
            self.regime.contact_offset()
        eta = self.core.x[self.layout.eta].copy()
        self.core.x, self.core.P = self._x0.copy(), self._P0.copy()
        self.core.x[self.layout.eta] = np.clip(eta, -1.0, 1.0) if np.isfinite(eta).all() else self._x0[self.layout.eta]
        self.contact.reset()
        self._warm = None
        self._tip_warm = None
        self.nis_monitor.reset()

    def _onset(self, t: float, T: FloatArray, w_raw: FloatArray, tension: FloatArray, disp: FloatArray) -> FloatArray:
        """Start a contact at ``t`` [s] (re-initialised from Algorithm 1); returns the block's
        wrench decoupled with the measured ``tension`` (n_cab,) [N] and the design in use from now on."""
        cal = self.offset_calibration
        if cal is not None:
            cal.discard()
            if cal.blocks > self._applied_blocks:  # the offsets learnt without contact, from this contact on
                self._apply_calibration(cal, t)
        wc = decouple(self.design, w_raw, tension, self.bias)
        self.nis_monitor.reset()
        self.regime.contact_onset()
        eta = self.core.x[self.layout.eta]
        b = self.baseline.estimate(T, wc, disp, eta=eta)
        self.counters.onsets += 1
        if not b.in_contact:
            self.contact.refuse_onset()  # retried at the next block above the threshold
            return wc
        lay = self.layout
        prior = onset_prior(self.model, b)
        x = self.core.x.copy()
        x[lay.force] = prior.force
        x[lay.s_c] = prior.s_c
        if self.consider is not None:  # tracked in contact only: each contact starts without a bias
            self.consider.reset(slice(None))
            self._G = None  # and its own sensitivity, not the last contact's
        P = self.core.P.copy()
        idx = [0, 1, 2, lay.s_c]
        P[idx, :] = 0.0
        P[:, idx] = 0.0
        P[:3, :3] = prior.force_cov
        P[lay.s_c, lay.s_c] = prior.s_c_var
        self.core.x, self.core.P = x, P
        return wc
