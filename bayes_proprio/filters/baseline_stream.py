"""The paper's Algorithm 1 over a sample stream: typed estimates, as the online filters give.

Block means at ``rate_hz`` (the F/T wrench averaged over the block, the latest tension and
encoder displacement) go through :class:`~.baseline.Algorithm1`: decoupling (step 1), the
contact test on the decoupled force (``threshold_sigma``), and the 1-D search over ``s_c``
(steps 2-4).  Each block gives one :class:`~bayes_proprio.estimates.Estimate` with

* ``mean = [F (base frame) N, s_c mm, eta]``; without contact ``F = 0`` and ``s_c = 0`` (the
  ``in_contact`` flag says it is undefined), as ``bench accuracy`` scores the baseline;
* ``cov`` all NaN: Algorithm 1 is a point estimate and has no covariance (reports draw no
  bands and score no coverage for it);
* the friction state from the regime detector: +-1 while a cable slides, after it stops the
  value of its last slide (the stick-slip memory), 0 before a cable has slid;
* ``tip_position`` of the solved shape, ``nis`` NaN (no innovation);
* ``status`` ``"ok"``, ``"solve-failed"`` (the shape's chain solve did not converge) or
  ``"search-unconverged"`` (the search over ``s_c`` ran out of steps before its tolerance: the
  estimate is its best point so far).

Reference: Zhang et al., Cable-driven Continuum Robotics: Proprioception via
Proximal-integrated Force Sensing, Algorithm 1.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from ..design import RobotDesign
from ..errors import InputError
from ..estimates import Estimate
from ..mechanics.chain import ChainModel
from ..models.baseline import Algorithm1
from ..models.decoupling import decouple
from ..models.measurement import MeasurementModel, NoiseModel
from ..models.regime import RegimeDetector, model_tensions
from ..samples import UNUSABLE_FLAGS, Sample, Stream
from .online import Counters

__all__ = ["BaselineEstimator"]


class BaselineEstimator:
    """Algorithm 1 on block means of a time-ordered sample stream.

    Parameters
    ----------
    design : RobotDesign
    use_torques : bool
        Add the contact-moment mismatch to the search's cost.
    side : float
        Contact surface side (+1 pulling, -1 pushing).
    rate_hz : float
        Estimates per second of data [Hz] (default 100: a block of 70 F/T samples at 7 kHz).
    threshold_sigma : float
        Contact test on the block's decoupled force, in sigmas of its noise (Algorithm1's).
    noise : NoiseModel, optional
    bias : ndarray (6,), optional
        F/T bias [N, N*mm] (:func:`~bayes_proprio.models.decoupling.tare`), removed before the
        decoupling as the online filters do.
    chain : ChainModel, optional
        The chain to use (e.g. one with the session's gravity); default ``ChainModel(design)``.
    """

    kind = "baseline"

    def __init__(
        self,
        design: RobotDesign,
        use_torques: bool = True,
        side: float = -1.0,
        rate_hz: float = 100.0,
        threshold_sigma: float = 5.0,
        noise: NoiseModel | None = None,
        bias: np.ndarray | None = None,
        chain: ChainModel | None = None,
    ):
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise InputError(f"baseline rate_hz must be a positive number of estimates per second, got {rate_hz!r}")
        self.design = design
        self.bias = np.zeros(6) if bias is None else np.asarray(bias, float)
        self.model = MeasurementModel(chain or ChainModel(design), use_torques=True, side=side, noise=noise)
        self.layout = self.model.layout
        self.algorithm = Algorithm1(self.model, use_torques=use_torques, threshold_sigma=threshold_sigma)
        self.rate_hz = float(rate_hz)
        self.regime = RegimeDetector(design.n_cables)
        self.counters = Counters()
        self.in_contact = False
        self._wrench, self._n_ft = np.zeros(6), 0
        self._tension: np.ndarray | None = None
        self._disp: np.ndarray | None = None
        self._eta = np.zeros(design.n_cables)
        self._next = -np.inf
        self._nan_cov = np.full((self.layout.dim, self.layout.dim), np.nan)
        self._nan_cov.setflags(write=False)

    def summary(self) -> dict[str, Any]:
        """What the estimator did, JSON-serialisable."""
        c = self.counters
        return {
            "counters": c.as_dict(),
            "rate_hz": self.rate_hz,
            "threshold_sigma": self.algorithm.threshold_sigma,
            "offsets_mm": [c_.offset for c_ in self.design.cables],
        }

    def run(self, samples: Iterable[Sample]) -> Iterator[Estimate]:
        """Estimates for a time-ordered sample stream (one per block)."""
        for s in samples:
            e = self.process(s)
            if e is not None:
                yield e

    def process(self, sample: Sample) -> Estimate | None:
        """Ingest one sample; returns an :class:`Estimate` when it closes a block."""
        st = sample.stream
        self.counters.samples[st.value] += 1
        if sample.flags and sample.flags & UNUSABLE_FLAGS:
            self.counters.skipped[st.value] += 1
            return None
        if st is Stream.WRENCH:
            self._wrench += sample.values
            self._n_ft += 1
        elif st is Stream.TENSION:
            self._tension = np.asarray(sample.values, float)
            self.regime.update_tension(sample.t, self._tension)
        elif st is Stream.DISPLACEMENT:
            self._disp = np.asarray(sample.values, float)
            self.regime.update_displacement(sample.t, self._disp)
        else:
            return None  # tip pose: not used
        if sample.t < self._next or self._tension is None or self._disp is None or not self._n_ft:
            return None
        self._next = sample.t + 1.0 / self.rate_hz
        return self._estimate(sample.t, self._tension, self._disp)

    def _estimate(self, t: float, tension: np.ndarray, disp: np.ndarray) -> Estimate:
        """The estimate at ``t`` [s] from the latest tensions (n_cab,) [N] and displacements
        (n_cab,) [mm], and the wrench averaged since the last one."""
        regime = self.regime.current()
        pinned = regime.pinned_eta()
        self._eta = np.where(np.isnan(pinned), self._eta, pinned)
        eta = self._eta.copy()
        w = decouple(self.design, self._wrench / self._n_ft, tension, self.bias)
        self._wrench[:], self._n_ft = 0.0, 0
        b = self.algorithm.estimate(model_tensions(tension, self.regime.slack), w, disp, eta)
        if b.in_contact and not self.in_contact:
            self.regime.contact_onset()
            self.counters.onsets += 1
        elif self.in_contact and not b.in_contact:
            self.regime.contact_offset()
            self.counters.offsets += 1
        if b.in_contact != self.in_contact:
            regime = self.regime.current()  # with the new contact mode
        self.in_contact = b.in_contact
        ok = bool(b.solution.converged)
        self.counters.updates += ok
        self.counters.rejected += not ok
        mean = self.layout.pack(b.force, b.s_c if b.in_contact else 0.0, eta)
        return Estimate(
            t=float(t),
            mean=mean,
            cov=self._nan_cov,
            layout=self.layout,
            in_contact=b.in_contact,
            regime=regime,
            updates=("baseline",),
            tip_position=b.solution.tip_position(),
            status="solve-failed" if not ok else ("ok" if b.search_converged else "search-unconverged"),
        )
