"""Estimator health: out-of-range samples skipped, garbage bursts and divergence caught, recovery.

The online estimator trusts its sensors; this module is what keeps one bad stretch of data
from ending a run or poisoning the rest of it (``docs/filters.md``, *Faults and recovery*).

**Out of range** (:meth:`EstimatorHealth.screen`).  A sample beyond the physical limits of
:class:`HealthOptions` (|F| per axis, |M| per axis, |T| per cable) cannot come from the
robot; it is skipped and counted, never handed to the model (whose own validation would end
the run).

**Garbage** (:meth:`EstimatorHealth.judge_block`).  Unflagged garbage on the F/T lies within
range but is not consistent from one block to the next, while a real load change, however
abrupt, is a single jump followed by consistent blocks.  With the block means
:math:`\\bar F_k` of the decoupled force over :math:`n_k` F/T samples and their covariance
:math:`C(n) = R_f / n + J R_T J^T` (F/T noise averaged over the block, the tension noise the
decoupling passes on, not averaged), the jump statistic

.. math::  j_k^2 = (\\bar F_k - \\bar F_{k-1})^T \\left(C(n_k) + C(n_{k-1})\\right)^{-1}
           (\\bar F_k - \\bar F_{k-1})

is chi-square with 3 dof on clean data of a constant load (its mean,
:attr:`FaultCounters.mean_jump_chi2`, is 3; a moving load adds its own change).  A block with
:math:`j_k > j_{max}` is *suspect*:
its F/T part is left out of that update (one left-out block costs nothing).  When
``burst_suspects`` of the last ``burst_window`` blocks are suspect the estimator is in a
*burst*: every F/T block is left out until ``sane_blocks`` consecutive blocks pass, and then
the state is re-initialised from Algorithm 1 (the paper's baseline) on the first sane block.

**Divergence** (:meth:`EstimatorHealth.judge_update`).  Updates whose solve failed or whose
state is not finite, ``diverged_updates`` of the last ``burst_window``, also ask for a
re-initialisation (once the data are sane).

Every fault is counted in :class:`FaultCounters` (stored with the estimator's summary in the
session) and named in the estimate's status: ``";ft-suspect"`` (this block's F/T left out),
``";ft-faulty"`` (in a burst, waiting for sane data) and ``";ft-reinitialise"`` (the state
re-initialised on this block).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numba import njit

from .._typing import FloatArray
from ..samples import Sample, Stream

__all__ = ["EstimatorHealth", "FaultCounters", "HealthOptions"]


@dataclass(frozen=True)
class HealthOptions:
    """Limits and windows of :class:`EstimatorHealth`.

    Attributes
    ----------
    force_limit_n : float
        Largest plausible |F| per axis [N] (the model's own limit).
    moment_limit_nmm : float
        Largest plausible |M| per axis [N*mm].
    tension_limit_n : float
        Largest plausible |T| per cable [N].
    jump_sigma : float
        :math:`j_{max}`, the block-to-block jump (in sigma of its noise) that makes a block
        suspect.  12: on clean data a 3-dof chi of 12 has probability about 1e-30.
    burst_window, burst_suspects : int
        A burst is ``burst_suspects`` suspect blocks among the last ``burst_window``.
    diverged_updates : int
        Failed updates among the last ``burst_window`` that declare divergence.
    sane_blocks : int
        Consecutive consistent blocks before the estimator re-initialises.
    """

    force_limit_n: float = 100.0
    moment_limit_nmm: float = 1.0e4
    tension_limit_n: float = 500.0
    jump_sigma: float = 12.0
    burst_window: int = 16
    burst_suspects: int = 3
    diverged_updates: int = 8
    sane_blocks: int = 16


@dataclass
class FaultCounters:
    """Faults seen by the estimator (numbers of samples, blocks, updates or events)."""

    out_of_range: dict[str, int] = field(default_factory=lambda: {s.value: 0 for s in Stream})
    suspect_blocks: int = 0  #: F/T blocks left out of their update (jump test)
    bursts: int = 0  #: garbage bursts entered
    divergences: int = 0  #: divergences declared (failed or non-finite updates)
    reinitialisations: int = 0  #: re-initialisations from Algorithm 1
    skipped_in_burst: int = 0  #: F/T blocks left out while in a burst or diverged
    mean_jump_chi2: float = float("nan")  #: mean jump statistic j^2 of the accepted blocks (3 on clean data)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


@njit(cache=True)
def _beyond(values: FloatArray, limits: FloatArray) -> bool:
    """True if any ``|values[k]| > limits[k]`` (one limit for all when ``limits`` has one entry);
    NaN is not beyond a limit (a flagged sample is skipped by its flags)."""
    one = limits.shape[0] == 1
    for k in range(values.shape[0]):
        if abs(values[k]) > limits[0 if one else k]:
            return True
    return False


class EstimatorHealth:
    """Fault screening, garbage and divergence monitor of the online estimator.

    Parameters
    ----------
    options : HealthOptions, optional
    """

    def __init__(self, options: HealthOptions | None = None) -> None:
        self.options = options or HealthOptions()
        self.counters = FaultCounters()
        o = self.options
        self._limits = {
            Stream.WRENCH: np.array([o.force_limit_n] * 3 + [o.moment_limit_nmm] * 3),
            Stream.TENSION: None,
            Stream.DISPLACEMENT: None,
        }
        # per-sample screening is one compiled call (a sample costs about a microsecond)
        self._wrench_limits = np.ascontiguousarray(self._limits[Stream.WRENCH], dtype=float)
        self._tension_limit = np.array([o.tension_limit_n], dtype=float)
        self._prev: tuple[np.ndarray, int] | None = None
        self._suspects: deque[bool] = deque(maxlen=o.burst_window)
        self._failures: deque[bool] = deque(maxlen=o.burst_window)
        self.faulty = False  #: in a burst or diverged: F/T blocks are left out until sane
        self._sane = 0
        self._jump_info: dict[tuple[int, int], np.ndarray] = {}
        self._j2_sum, self._j2_n = 0.0, 0

    # ------------------------------------------------------------------ samples
    def screen(self, sample: Sample) -> bool:
        """True if ``sample`` is out of range and must be skipped (it is counted)."""
        st = sample.stream
        if st is Stream.WRENCH:
            bad = _beyond(sample.values, self._wrench_limits)
        elif st is Stream.TENSION:
            bad = _beyond(sample.values, self._tension_limit)
        else:
            return False
        if bad:
            self.counters.out_of_range[st.value] += 1
        return bad

    # ------------------------------------------------------------------ blocks and updates
    def judge_block(self, force: np.ndarray, n_ft: int, block_noise: Callable[[int], np.ndarray]) -> str:
        """Judge one F/T block before its update.

        Parameters
        ----------
        force : ndarray, shape (3,)
            The block's mean decoupled force [N].
        n_ft : int
            F/T samples in the block.
        block_noise : callable, n -> ndarray (3, 3)
            Covariance [N^2] of the decoupled force of a block of n F/T samples: the F/T
            noise divided by n plus the tension noise the decoupling passes on (e.g.
            ``MeasurementModel.noise(("force",), n_ft=n)``); cached per n.

        Returns
        -------
        str
            ``"ok"`` (use it), ``"suspect"`` (leave it out), ``"faulty"`` (leave it out: in a
            burst or diverged) or ``"reinitialise"`` (sane again: re-initialise from it).
        """
        o = self.options
        prev, self._prev = self._prev, (np.asarray(force, float).copy(), int(n_ft))
        if prev is None:
            return "faulty" if self.faulty else "ok"
        key = (int(n_ft), prev[1])
        info = self._jump_info.get(key)
        if info is None:
            info = self._jump_info[key] = np.linalg.inv(block_noise(int(n_ft)) + block_noise(prev[1]))
        d = force - prev[0]
        j2 = float(d @ info @ d)
        suspect = not np.isfinite(j2) or j2 > o.jump_sigma**2
        self._suspects.append(suspect)
        if not suspect:
            self._j2_sum += j2
            self._j2_n += 1
            self.counters.mean_jump_chi2 = self._j2_sum / self._j2_n
        if self.faulty:
            self._sane = 0 if suspect else self._sane + 1
            if self._sane >= o.sane_blocks:
                self.faulty = False
                self._sane = 0
                self._suspects.clear()
                self._failures.clear()
                self.counters.reinitialisations += 1
                return "reinitialise"
            self.counters.skipped_in_burst += 1
            return "faulty"
        if sum(self._suspects) >= o.burst_suspects:
            self.faulty = True
            self._sane = 0
            self.counters.bursts += 1
            self.counters.skipped_in_burst += 1
            return "faulty"
        if suspect:
            self.counters.suspect_blocks += 1
            return "suspect"
        return "ok"

    def judge_update(self, ok: bool, x: np.ndarray) -> None:
        """Record one update's outcome: failed or non-finite updates may declare divergence."""
        failed = (not ok) or not np.isfinite(x).all()
        self._failures.append(failed)
        if not self.faulty and sum(self._failures) >= self.options.diverged_updates:
            self.faulty = True
            self._sane = 0
            self.counters.divergences += 1
