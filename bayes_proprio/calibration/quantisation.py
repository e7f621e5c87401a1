r"""The hold mean of a quantised load cell, corrected for the quantisation's bias.

A load cell with a count ``q`` [N] records ``r = q * round((T + n) / q)``, ``n ~ N(0, sigma^2)``
white (:func:`bayes_proprio.drivers.sensor_model.apply_sensor`).  Over a hold of constant
tension ``T`` the mean reading tends to

.. math::  E[r] = \sum_k k q \, P_k(T, \sigma), \qquad
           P_k = \Phi\Big(\frac{(k + \tfrac12) q - T}{\sigma}\Big)
               - \Phi\Big(\frac{(k - \tfrac12) q - T}{\sigma}\Big) ,

which is not ``T``: to first harmonic (Widrow and Kollar, *Quantization Noise*, 2008, ch. 5)

.. math::  E[r] - T \approx -\frac{q}{\pi}\, e^{-2\pi^2\sigma^2/q^2} \sin\frac{2\pi T}{q} ,

up to 1.9 mN per cable at ``q`` = 0.01 lb = 44.5 mN and ``sigma`` = 14 mN.  The plain hold mean
of the readings carries that bias into the F/T bias fit (``b = W - J T``).

The correction.  The counts of a hold are interval-censored Gaussian samples, so ``T`` and
``sigma`` follow by maximum likelihood (:func:`dequantised_holds`):

.. math::  \max_{T_1..T_H,\ \sigma} \sum_h \sum_k n_{hk} \log P_k(T_h, \sigma) ,

one tension per hold and one ``sigma`` per cable (a property of the sensor, shared by its
holds).  This is sound only where the counts fix ``T`` within a count: the mean reading is a
strictly increasing function of ``T`` when ``2 e^{-2\pi^2\sigma^2/q^2} < 1``, i.e.
``sigma > 0.19 q``; below that (a cell whose noise is well under half a count, readings stuck
on one or two counts) ``T`` is known only to within the count and the hold mean is kept, with a
note (:attr:`DequantisedHolds.note`).  :data:`MIN_SIGMA_COUNTS` adds a margin to that limit.
``sigma`` comes from the hold's own spread, so it includes any variation of the true tension
within the hold (it must be roughly Gaussian for the correction to hold).  Units: N.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["MIN_SIGMA_COUNTS", "DequantisedHolds", "dequantised_holds", "hold_shifts", "quantised_mean"]

FloatArray = NDArray[np.float64]

#: Smallest noise [counts] at which the counts fix a hold's tension within a count: the mean
#: reading is monotone in the tension above 0.19 counts; 0.22 keeps the inverse's slope
#: ``1 - 2 exp(-2 pi^2 sigma^2 / q^2)`` above 0.22.
MIN_SIGMA_COUNTS = 0.22


def quantised_mean(tension: float | FloatArray, sigma: float, q: float) -> FloatArray:
    """The expected reading ``E[r]`` [N] of a cell with count ``q`` [N] and noise ``sigma`` [N]
    at the true tension ``tension`` [N] (module docstring; exact sum over the counts)."""
    from scipy.special import ndtr

    T = np.atleast_1d(np.asarray(tension, float))
    k0 = np.floor(T / q)
    span = int(math.ceil(8.0 * sigma / q)) + 2
    k = k0[:, None] + np.arange(-span, span + 1)[None, :]
    P = ndtr(((k + 0.5) * q - T[:, None]) / sigma) - ndtr(((k - 0.5) * q - T[:, None]) / sigma)
    return np.asarray(np.sum(k * q * P, axis=1), float)


@dataclass(frozen=True)
class DequantisedHolds:
    """Result of :func:`dequantised_holds` for one cable.

    Attributes
    ----------
    tensions : ndarray (H,)
        Each hold's tension [N]: the maximum-likelihood value if ``corrected``, else the plain
        mean of the readings.
    means : ndarray (H,)
        The plain means of the readings [N].
    sigma : float
        The noise the counts give [N] (NaN when not estimated).
    corrected : bool
        Whether the counts fixed the tensions within a count (module docstring).
    note : str
        Why no correction was made (empty if ``corrected``).
    """

    tensions: FloatArray
    means: FloatArray
    sigma: float
    corrected: bool
    note: str = ""


def dequantised_holds(readings: Sequence[FloatArray], q: float, name: str = "cable") -> DequantisedHolds:
    """The tension of every hold of one cable from its quantised readings (module docstring).

    Parameters
    ----------
    readings : sequence of ndarray (n_h,)
        The raw readings [N] of each hold (constant true tension within a hold).
    q : float
        The cell's count [N] (its resolution, e.g. 0.01 lb = 0.0444822 N), > 0.
    name : str
        Named in the note.

    Returns
    -------
    DequantisedHolds
    """
    from scipy.optimize import minimize
    from scipy.special import ndtr

    r = [np.asarray(x, float).ravel() for x in readings]
    means = np.array([float(x.mean()) if len(x) else float("nan") for x in r])
    if not (q > 0 and math.isfinite(q)) or not r or any(len(x) < 20 for x in r):
        return DequantisedHolds(means, means, float("nan"), False, f"{name}: no count size, or a hold under 20 samples")
    counts = [np.round(x / q).astype(np.int64) for x in r]
    # Sheppard's correction as the start: var(r) = sigma^2 + q^2 / 12
    var = float(np.mean([np.var(x, ddof=1) for x in r]))
    s0 = math.sqrt(max(var - q * q / 12.0, (0.1 * q) ** 2))
    hist = []
    for c in counts:
        ks, n = np.unique(c, return_counts=True)
        hist.append((ks.astype(float), n.astype(float)))

    def nll(theta: FloatArray) -> float:
        sig = math.exp(float(theta[-1]))
        out = 0.0
        for (ks, n), T in zip(hist, theta[:-1]):
            P = ndtr(((ks + 0.5) * q - T) / sig) - ndtr(((ks - 0.5) * q - T) / sig)
            out -= float(np.sum(n * np.log(np.clip(P, 1e-300, None))))
        return out

    x0 = np.concatenate([means, [math.log(s0)]])
    if len(x0) <= 3:
        sol = minimize(nll, x0, method="Nelder-Mead", options={"xatol": 1e-8, "fatol": 1e-9, "maxiter": 20000})
    else:
        sol = minimize(nll, x0, method="Powell", options={"xtol": 1e-7, "ftol": 1e-12, "maxiter": 20000})
    sigma = math.exp(float(sol.x[-1]))
    if not sol.success or not np.all(np.isfinite(sol.x)):
        return DequantisedHolds(
            means, means, sigma, False, f"{name}: the counts' likelihood did not converge ({sol.message})"
        )
    if sigma < MIN_SIGMA_COUNTS * q:
        return DequantisedHolds(
            means,
            means,
            sigma,
            False,
            f"{name}: the load cell's noise ({sigma * 1e3:.3g} mN) is below {MIN_SIGMA_COUNTS:g} of a count "
            f"({q * 1e3:.3g} mN): its readings fix a hold's tension only to within a count, so the hold means "
            f"are kept (biased by up to {q / math.pi * 1e3:.3g} mN)",
        )
    T = np.asarray(sol.x[:-1], float)
    # never move a hold by more than half a count: beyond that the likelihood has found another count
    if np.any(np.abs(T - means) > 0.5 * q):
        return DequantisedHolds(
            means, means, sigma, False, f"{name}: the likelihood moved a hold by more than half a count"
        )
    return DequantisedHolds(T, means, sigma, True)


def hold_shifts(
    holds: Sequence[tuple[float, float]],
    t: FloatArray,
    readings: FloatArray,
    resolution: FloatArray,
    source: str = "session",
) -> tuple[FloatArray, list[str]]:
    """How much each hold's plain mean tension moves under :func:`dequantised_holds`, per cable.

    Parameters
    ----------
    holds : sequence of (t0, t1)
        The holds' time intervals [s].
    t : ndarray (n,)
        Sample times of the tension stream [s].
    readings : ndarray (n, n_cab)
        Its raw readings [N].
    resolution : ndarray (n_cab,)
        Each cell's count [N] (0: not quantised, no shift).
    source : str
        Named in the notes.

    Returns
    -------
    shift : ndarray (n_holds, n_cab)
        Corrected minus plain mean [N] (0 where a cable is not corrected).
    notes : list of str
        Why a cable was not corrected.
    """
    nc = readings.shape[1]
    shift = np.zeros((len(holds), nc))
    notes: list[str] = []
    for a in range(nc):
        if not resolution[a] > 0:
            continue
        r = [readings[(t >= t0) & (t <= t1), a] for t0, t1 in holds]
        d = dequantised_holds(r, float(resolution[a]), name=f"{source}: tension {a}")
        if d.corrected:
            shift[:, a] = d.tensions - d.means
        else:
            notes.append(d.note)
    return shift, notes
