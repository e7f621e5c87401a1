"""Accuracy and consistency metrics of estimates against ground truth.

All errors are means over the evaluated samples: force in grams-force (the field's unit,
1 g = 0.00980665 N), ``s_c`` and tip position in mm.  ``coverage95`` is the fraction of
(sample, component) pairs whose truth lies inside the marginal 95% interval, over the contact
force components and ``s_c`` while in contact (``coverage95_force`` and ``coverage95_s_c``
apart); ``nees`` the mean normalised estimation error
squared of ``[F, s_c]`` divided by its dimension (1 for a consistent estimator), over the
samples where the estimator detected the contact (missed detections: ``contact_detected``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import GRAM_FORCE_N

__all__ = ["Truth", "accuracy"]


def _nanmean(x: np.ndarray) -> float:
    """Mean over the finite entries; NaN (without a warning) if there are none."""
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    return float(x[ok].mean()) if ok.any() else float("nan")


@dataclass(frozen=True)
class Truth:
    """Ground truth sampled at ``t`` (s): force (n, 3) [N] in the estimator's force frame,
    ``s_c`` (n,) [mm], ``in_contact`` (n,) bool, ``tip`` (n, 3) [mm]."""

    t: np.ndarray
    force: np.ndarray
    s_c: np.ndarray
    in_contact: np.ndarray
    tip: np.ndarray

    def at(self, tq: np.ndarray) -> Truth:
        """Truth at the query times: continuous quantities interpolated, the contact flag and
        ``s_c`` held from the last truth sample (no interpolation across an onset)."""
        idx = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, len(self.t) - 1)

        def interp(Y: np.ndarray) -> np.ndarray:
            return np.column_stack([np.interp(tq, self.t, Y[:, k]) for k in range(Y.shape[1])])

        return Truth(tq, interp(self.force), self.s_c[idx], self.in_contact[idx], interp(self.tip))


def accuracy(
    t: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray | None,
    in_contact_est: np.ndarray,
    tip: np.ndarray,
    truth: Truth,
    settle_s: float = 0.2,
) -> dict[str, float]:
    """Errors and consistency of estimates (t (n,), mean (n, dim), cov (n, dim, dim)).

    Samples within ``settle_s`` after a change of the true contact flag are left out (the
    estimator needs a few updates to detect an onset; the detection delay is reported apart as
    ``onset_delay_s``).
    """
    tr = truth.at(t)
    changes = truth.t[np.flatnonzero(np.diff(truth.in_contact.astype(int)) != 0) + 1]
    near = np.zeros(len(t), bool)
    for c in changes:
        near |= (t >= c) & (t < c + settle_s)
    contact = tr.in_contact & ~near
    free = ~tr.in_contact & ~near
    out: dict[str, float] = {}
    if contact.any():
        fe = np.linalg.norm(mean[contact, :3] - tr.force[contact], axis=1) / GRAM_FORCE_N
        out["force_err_g"] = float(fe.mean())
        out["s_c_err_mm"] = float(np.abs(mean[contact, 3] - tr.s_c[contact]).mean())
        out["contact_detected"] = float(np.mean(in_contact_est[contact]))
        if cov is not None and np.isfinite(cov[contact]).all():  # a point estimate (NaN) has none
            sd = np.sqrt(np.clip(np.diagonal(cov[contact], axis1=1, axis2=2)[:, :4], 0, None))
            err = np.column_stack([mean[contact, :3] - tr.force[contact], mean[contact, 3] - tr.s_c[contact]])
            inside = np.abs(err) <= 1.96 * sd
            out["coverage95"] = float(np.mean(inside))
            out["coverage95_force"] = float(np.mean(inside[:, :3]))
            out["coverage95_s_c"] = float(np.mean(inside[:, 3]))
            # NEES where the estimator believes the contact (a missed detection has a zero-force
            # covariance by design and is counted by contact_detected instead)
            det = in_contact_est[contact]
            if det.any():
                C = cov[contact][det][:, :4, :4]
                nees = np.einsum("ni,nij,nj->n", err[det], np.linalg.pinv(C), err[det])
                out["nees"] = float(np.mean(nees) / 4)
                out["nees_median"] = float(np.median(nees) / 4)
    else:
        out["force_err_g"] = (
            float(np.linalg.norm(mean[~near, :3], axis=1).mean() / GRAM_FORCE_N) if (~near).any() else float("nan")
        )
        out["s_c_err_mm"] = float("nan")
    if free.any():
        out["tip_err_mm"] = _nanmean(np.linalg.norm(tip[free] - tr.tip[free], axis=1))
        out["false_contact"] = float(np.mean(in_contact_est[free]))
    else:
        out["tip_err_mm"] = float("nan")
    out["tip_err_all_mm"] = _nanmean(np.linalg.norm(tip[~near] - tr.tip[~near], axis=1))
    if len(changes) and tr.in_contact.any():
        on = changes[0]
        after = (t >= on) & in_contact_est
        out["onset_delay_s"] = float(t[after][0] - on) if after.any() else float("nan")
    return out
