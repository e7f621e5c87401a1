"""Step 2, the friction turnover: each cable's friction state from Dahl's pre-sliding law, and ``x_ps``.

After a reversal a cable's friction does not flip at once: it turns over along the cable as the
motor travels, the proximal edges first.  The estimators model that with the 3-zone Dahl rule
of :mod:`bayes_proprio.models.friction` (:class:`~bayes_proprio.models.friction.FrictionTurnover`):
zone ``j`` of ``n_z`` obeys ``dz_j/dx = (1 - z_j sign(dx)) / l_j`` in the encoder's travel
``x``, with

.. math::  l_j = x_{ps} + c\\, T_r\\, \\frac{2 j + 1}{n_z}, \\qquad \\eta = \\frac{1}{n_z}\\sum_j z_j ,

``x_ps`` the cable's pre-sliding length [mm] (the design's ``presliding``), ``c = L_os / (E_c
A_c)`` [mm/N] the free cable's compliance and ``T_r`` the tension at the last reversal [N].
The calibration gives every grid row the state this law computes from the encoder and tension
history (:func:`turnover_eta`), rather than a stick-slip label that leaves the turnover out:
after a release the friction of a real cable turns over along a motor travel much longer than
a settle travel, and the labels call those rows "sliding" (``docs/calibration.md`` has what
that costs the chain model on the exact twin).

``x_ps`` is fitted from the same loop as ``mu``: it sets how the tension-displacement curve
bends just after each reversal, where ``mu`` sets the gap between the strokes far from it.
:func:`fit_presliding` minimises the displacement residual that the ``mu`` fit leaves
(:func:`~.friction.fit_friction_displacement`, a monotone compliance projected out) over
``log x_ps`` per cable: a coarse log-spaced scan, then a bounded scalar search around its best
point.  Identifiability: ``x_ps`` needs a reversal of the cable while tensioned (the same as
``mu``); it is collinear with ``c T_r`` (both lengthen the zones), so an error of the free
cable's modulus shifts it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from ..design import RobotDesign
from ..models.friction import DahlFriction, FrictionTurnover
from .data import CalibrationRun, TipRows
from .friction import FrictionFit
from .validation import split_run

__all__ = ["PreslidingFit", "fit_presliding", "fit_turnover", "turnover_eta", "turnover_of", "with_turnover"]

#: The scan's range of pre-sliding lengths [mm] (Dahl 1968, Al-Bender et al. 2004: 1-100 um;
#: a cable on a polymer channel up to a few tenths of a mm).
XPS_RANGE_MM = (0.005, 0.5)


def turnover_eta(tensions: np.ndarray, displacements: np.ndarray, turnover: FrictionTurnover) -> np.ndarray:
    """Each row's friction state under the Dahl rule, driven by the rows in time order.

    Parameters
    ----------
    tensions, displacements : ndarray, shape (n, n_cab)
        Grid rows of one session, in time order [N], [mm].
    turnover : FrictionTurnover
        The rule's parameters (``x_ps``, ``c``, zones, dead band).

    Returns
    -------
    ndarray, shape (n, n_cab)
        ``eta`` in [-1, 1]; the first row is the relaxed state 0 (the reference state).
    """
    T = np.asarray(tensions, float)
    D = np.asarray(displacements, float)
    dz = DahlFriction(turnover)
    out = np.zeros(D.shape)
    for k in range(D.shape[0]):
        dz.update_tension(T[k])
        dz.update_displacement(D[k])
        out[k] = dz.eta
    return out


def with_turnover(run: CalibrationRun, turnover: FrictionTurnover) -> CalibrationRun:
    """``run`` with every row's (and tracked tip row's) friction state from :func:`turnover_eta`."""
    eta = turnover_eta(run.tensions, run.displacements, turnover)
    tip = run.tip
    if tip is not None:
        te = np.column_stack([np.interp(tip.t, run.t, eta[:, a]) for a in range(eta.shape[1])])
        tip = TipRows(tip.t, tip.pose, tip.tensions, tip.displacements, te)
    poses = []
    for p in run.poses:
        inside = (run.t >= p.t0) & (run.t <= p.t1)
        e = eta[inside].mean(axis=0) if inside.any() else p.eta
        poses.append(dataclasses.replace(p, eta=e))
    return dataclasses.replace(run, eta=eta, tip=tip, poses=poses)


@dataclass(frozen=True)
class PreslidingFit:
    """Result of :func:`fit_presliding`.

    Attributes
    ----------
    presliding_mm : ndarray, shape (n_cab,)
        ``x_ps`` per cable [mm] (the base value where not fitted).
    fitted : ndarray of bool, shape (n_cab,)
    scan : dict of int -> list of (float, float)
        Per fitted cable, every ``(x_ps [mm], residual RMS [mm])`` evaluated.
    """

    presliding_mm: np.ndarray
    fitted: np.ndarray
    scan: dict[int, list[tuple[float, float]]]


def fit_presliding(
    design: RobotDesign,
    presliding_mm: np.ndarray,
    cables: list[int],
    residual_rms: Callable[[np.ndarray], float],
    n_scan: int = 6,
    xatol_log: float = 0.05,
) -> PreslidingFit:
    """Fit ``x_ps`` of ``cables`` one after the other by a scan and a bounded search in ``log x_ps``.

    Parameters
    ----------
    design : RobotDesign
        Base design (its cables' names, for the shapes).
    presliding_mm : ndarray, shape (n_cab,)
        Starting values [mm]; the cables not in ``cables`` keep theirs.
    cables : list of int
        Cables with a reversal while tensioned.
    residual_rms : callable
        ``residual_rms(x_ps (n_cab,)) -> float``: what the ``mu`` fit leaves of the displacement
        residual with these pre-sliding lengths [mm] (the caller recomputes the friction states).
    n_scan : int
        Points of the coarse log-spaced scan over :data:`XPS_RANGE_MM`.
    xatol_log : float
        Tolerance of the bounded search on ``ln x_ps``.
    """
    x = np.array(presliding_mm, float).copy()
    fitted = np.zeros(design.n_cables, bool)
    scan: dict[int, list[tuple[float, float]]] = {}
    grid = np.exp(np.linspace(np.log(XPS_RANGE_MM[0]), np.log(XPS_RANGE_MM[1]), int(n_scan)))
    for a in cables:
        seen: list[tuple[float, float]] = []

        def cost(log_x: float, a: int = a, seen: list[tuple[float, float]] = seen) -> float:
            trial = x.copy()
            trial[a] = float(np.exp(log_x))
            v = float(residual_rms(trial))
            seen.append((float(trial[a]), v))
            return v if np.isfinite(v) else 1e9

        vals = [cost(float(np.log(g))) for g in grid]
        i = int(np.argmin(vals))
        lo = float(np.log(grid[max(i - 1, 0)]))
        hi = float(np.log(grid[min(i + 1, len(grid) - 1)]))
        res = minimize_scalar(cost, bounds=(lo, hi), method="bounded", options={"xatol": xatol_log})
        best = min(seen, key=lambda s: s[1])
        x[a] = best[0] if not res.success or best[1] < float(res.fun) else float(np.exp(res.x))
        fitted[a] = True
        scan[a] = sorted(seen)
    return PreslidingFit(x, fitted, scan)


def turnover_of(design: RobotDesign, presliding_mm: np.ndarray) -> FrictionTurnover:
    """The design's Dahl rule (:meth:`FrictionTurnover.from_design`) with these ``x_ps`` [mm]."""
    return FrictionTurnover.from_design(design, presliding_mm=tuple(float(v) for v in presliding_mm))


def fit_turnover(
    full_runs: list[CalibrationRun],
    design: RobotDesign,
    presliding_mm: np.ndarray,
    cables: list[int],
    fit_mu: Callable[[list[CalibrationRun]], FrictionFit],
    check_fraction: float,
    n_segments: int,
) -> tuple[PreslidingFit, FrictionFit, list[CalibrationRun], list[CalibrationRun]]:
    """``x_ps`` of ``cables`` (:func:`fit_presliding`) with ``mu`` fitted at every trial value.

    Parameters
    ----------
    full_runs : list of CalibrationRun
        Whole sessions (the friction history runs over all of each one).
    design : RobotDesign
        Base design (its free cables' compliance enters the zone lengths).
    presliding_mm : ndarray, shape (n_cab,)
        Starting ``x_ps`` [mm].
    cables : list of int
        Cables with a reversal while tensioned.
    fit_mu : callable
        ``fit_mu(fit_parts) -> FrictionFit`` (:func:`~.friction.fit_friction_displacement`).
    check_fraction, n_segments
        The held-out split (:func:`~.validation.split_run`).

    Returns
    -------
    (PreslidingFit, FrictionFit, list of CalibrationRun, list of CalibrationRun)
        The lengths, the ``mu`` fit at them, and the fit and check parts with their states.
    """
    fits: dict[tuple[float, ...], tuple[FrictionFit, list[CalibrationRun], list[CalibrationRun]]] = {}

    def parts(xps: np.ndarray) -> tuple[list[CalibrationRun], list[CalibrationRun]]:
        split = [split_run(with_turnover(r, turnover_of(design, xps)), check_fraction, n_segments) for r in full_runs]
        return [f for f, _ in split], [c for _, c in split]

    def rms(xps: np.ndarray) -> float:
        fit_parts, check_parts = parts(xps)
        f = fit_mu(fit_parts)
        fits[tuple(np.round(xps, 12))] = (f, fit_parts, check_parts)
        return f.rms_after

    xf = fit_presliding(design, presliding_mm, cables, rms)
    key = tuple(np.round(xf.presliding_mm, 12))
    if key not in fits:
        rms(xf.presliding_mm)
    f, fit_parts, check_parts = fits[key]
    return xf, f, fit_parts, check_parts
