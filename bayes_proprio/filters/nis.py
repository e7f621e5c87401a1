r"""The NIS monitor: is one contact enough to explain the data?

The online estimator (:mod:`.online`) scores every update's innovation ``y`` against its
covariance ``C`` (:func:`reference_nis`, ``y^T C^{-1} y``, chi-square with ``m`` degrees of
freedom where the model holds) and :class:`NISMonitor` tests the windowed sum against the
chi-square quantile (Wilson-Hilferty for large counts).  A sum above it flags ``nis-mismatch``:
a second contact or a model error.  Bar-Shalom, Li & Kirubarajan (2001), Sec. 5.4.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from scipy import stats

from . import _core

__all__ = ["NISMonitor", "reference_nis"]


def reference_nis(y: np.ndarray, C: np.ndarray) -> float:
    r"""The monitor's statistic: the innovation ``y`` (m,) against the covariance ``C`` (m, m).

    The monitor passes ``C = R_w + H_F P^-_{FF} H_F^T + D C_p D^T``:

    * the reference noise ``R_w``, the sensors'
      (:meth:`~bayes_proprio.models.measurement.MeasurementModel.noise_with_reference`);
    * the prior's spread of the force, which the F/T measures directly and which a fast random
      walk lets follow its sample (so the innovation carries the last sample's noise);
    * in contact, the innovation's part from the design's constant error,
      ``y = ... + (G - H S) delta_p`` (:mod:`bayes_proprio.models.consider`: ``D = G - H S``,
      ``C_p`` the design parameters' covariance).

    The prior's spread of ``s_c`` and ``eta`` is left out: it carries the model error counted
    per correlation time and would hide any mismatch.  With ``C = R_w`` alone this equals the
    post-fit residual ``r = (I - H K) y`` against the covariance ``R_w`` gives it,
    ``(I - H K) R_w (I - H K)^T`` (``I - H K`` is invertible), and is chi-square with ``m`` dof
    when the prior is right; the shortcut ``r^T R_w^{-1} r`` instead read the F/T noise the
    force passes on to the predicted moment (times the lever arm) as a mismatch.
    """
    y = np.ascontiguousarray(y, dtype=float)
    C = np.ascontiguousarray(C, dtype=float)
    q, ok = _core.inverse_quadratic_form(C, y)
    return q if ok else float(y @ np.linalg.solve(C, y))  # not positive definite: LU


class NISMonitor:
    """Windowed normalised-innovation-squared test.

    Over the last ``window`` updates the sum of NIS is chi-square with the summed degrees of
    freedom if the model explains the data; above its ``1 - alpha`` quantile the monitor flags a
    mismatch (e.g. two contacts seen by a single-contact model).  Over hundreds of updates that
    test alone rejects any model a few percent imperfect, so the windowed mean must also exceed
    ``ratio`` times the degrees of freedom (default 1.5: between the windowed statistic of
    single and double contacts, ``docs/filters.md``).
    """

    def __init__(self, window: int = 200, alpha: float = 1e-3, ratio: float = 1.5):
        self.window = int(window)
        self.alpha = float(alpha)
        self.ratio = float(ratio)
        self._nis: deque[tuple[float, int]] = deque()
        self._sum = 0.0
        self._dof = 0
        self._ppf: dict[int, float] = {}
        self._z = float(stats.norm.ppf(1.0 - self.alpha))

    def reset(self) -> None:
        """Empty the window (a contact began or ended: the question the test asks changed)."""
        self._nis.clear()
        self._sum = 0.0
        self._dof = 0

    def add(self, nis: float, dof: int) -> None:
        if np.isfinite(nis) and dof > 0:
            self._nis.append((nis, dof))
            self._sum += nis
            self._dof += dof
            if len(self._nis) > self.window:
                n, k = self._nis.popleft()
                self._sum -= n
                self._dof -= k

    @property
    def statistic(self) -> tuple[float, int]:
        """Windowed NIS sum and its degrees of freedom."""
        return (self._sum, self._dof) if self._nis else (float("nan"), 0)

    @property
    def mismatch(self) -> bool:
        if len(self._nis) < self.window:
            return False
        # the ratio test first: it is cheap and usually decides
        return self._sum > self.ratio * self._dof and self._sum > self.quantile(self._dof)

    def quantile(self, dof: int) -> float:
        """``1 - alpha`` quantile of chi-square with ``dof`` degrees of freedom (exact up to 200
        dof, the Wilson-Hilferty approximation above, whose error there is below 0.1%)."""
        if dof <= 200:
            q = self._ppf.get(dof)
            if q is None:
                q = self._ppf[dof] = float(stats.chi2.ppf(1.0 - self.alpha, dof))
            return q
        c = 2.0 / (9.0 * dof)
        return float(dof * (1.0 - c + self._z * np.sqrt(c)) ** 3)

    def bounds(self, dof: int, p: float = 0.95) -> tuple[float, float]:
        """Two-sided ``p`` bounds of a single update's NIS with ``dof`` degrees of freedom."""
        return float(stats.chi2.ppf((1 - p) / 2, dof)), float(stats.chi2.ppf((1 + p) / 2, dof))
