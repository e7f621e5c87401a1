r"""Extended Kalman filter update on filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter`.

.. math::  S = H P H^T + R,\quad K = P H^T S^{-1},\quad x \leftarrow x + K (z - h(x)),

.. math::  P \leftarrow (I - K H) P (I - K H)^T + K R K^T \quad \text{(Joseph form, filterpy's)},

computed in one compiled call (:func:`._core.ekf_correct`, filterpy's arithmetic), with
``H = dh/dx`` from :meth:`~bayes_proprio.models.measurement.MeasurementModel.jacobian` (one
batched solve) and the safeguards of :mod:`.safeguards`.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from .._typing import FloatArray
from . import _core
from .safeguards import guard_positive_definite

__all__ = ["GuardedEKF"]


class GuardedEKF(ExtendedKalmanFilter):  # type: ignore[misc,unused-ignore]  # filterpy is untyped
    """filterpy's EKF (Joseph-form update) with symmetrisation and a positive-definiteness guard."""

    x: FloatArray  #: state mean (n,)
    P: FloatArray  #: state covariance (n, n)

    def __init__(self, dim_x: int, symmetrize_cov: bool = True, pd_floor: float | None = 1e-12):
        super().__init__(dim_x=dim_x, dim_z=1)
        self.symmetrize_cov = symmetrize_cov
        self.pd_floor = pd_floor
        self.nis = float("nan")
        self.pd_guard_hits = 0

    def update_linearised(self, z: np.ndarray, R: np.ndarray, hx: np.ndarray, H: np.ndarray) -> bool:
        """Update with ``z`` (m,), ``R`` (m, m), the prediction ``hx = h(x)`` (m,) and ``H`` (m, n)."""
        hx = np.asarray(hx, dtype=float)
        H = np.asarray(H, dtype=float)
        if not (np.isfinite(hx).all() and np.isfinite(H).all()):
            return False
        z = np.asarray(z, dtype=float)
        R = np.asarray(R, dtype=float)
        x, P, S, SI, K, y, nis = _core.ekf_correct(
            np.ascontiguousarray(self.x, dtype=float),
            np.ascontiguousarray(self.P, dtype=float),
            z,
            np.ascontiguousarray(R),
            np.ascontiguousarray(hx),
            np.ascontiguousarray(H),
            self.symmetrize_cov,
        )
        if self.pd_floor is not None and not _core.positive_definite(P, self.pd_floor):
            P, hit = guard_positive_definite(P, self.pd_floor)
            self.pd_guard_hits += int(hit)
        self.x, self.P = x, P
        self.y, self.S, self.SI, self.K = y, S, SI, K
        self._log_likelihood = self._likelihood = self._mahalanobis = None
        self.z = z.copy()
        self.x_post, self.P_post = x.copy(), P.copy()
        self.nis = nis
        return True
