"""Step 3: beam stiffness ``k_E`` and the NiTi austenite law ``xi(bend)`` from a tracked tip.

The chain in force-constraint mode maps the measured tensions and friction state to the tip
frame.  With a tracker (stream ``tip_pose``) the parameters ``theta`` = (``k_E``, ``mu`` of every
cable whose data hold a reversal, ``xi`` at the knots of the law) minimise

.. math::  \\sum_i \\frac{(x_i - \\hat x_i)^2 + (z_i - \\hat z_i)^2}{\\sigma_p^2}
           + \\frac{(\\phi_i - \\hat\\phi_i)^2}{\\sigma_\\phi^2},
           \\qquad (\\hat x, \\hat z, \\hat \\phi)_i = \\mathrm{chain}(T_i, \\eta_i; \\theta),

over the tracker rows (``sigma_p`` [mm], ``sigma_phi`` [rad]): the paper's "reverse calibration"
of ``xi`` against the bend angle, done by least squares on the whole robot.  ``xi`` is a
piecewise-linear table over the *flexure* bend ``|theta_i|`` (what BC3 interpolates); its value
at zero bend is held at the base design's (otherwise ``k_E`` and ``xi`` are one and the same
parameter), so ``k_E`` scales the small-bend stiffness and ``xi`` describes how the modulus
changes with bending: ``E(b) = k_E (E_A xi(b) + E_M (1 - xi(b)))``.

Identifiability.  The tracked tip separates ``EI`` from everything on the cable side (stretch,
compliance), and the F/T moment fixes the cable offsets (:mod:`.ft`), so ``k_E`` is identified;
without a tracker ``EI`` and the offset ``d`` enter the tension-displacement curve as
``d^2 / EI`` to first order (nearly collinear) and ``EI`` is also collinear with the cable
compliance, so ``k_E`` and ``xi`` are not identified (they stay at the base values).  ``xi`` at
a knot needs data bent that far: the knots span the flexure bends the data reach
(``min_bend_range`` at least), and none lies beyond.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from ..design import RobotDesign
from .data import CalibrationDataError, CalibrationRun, run_gravity
from .evaluate import evaluate_rows
from .friction import (
    _covariance,
    _mechanics_rows,
    capstan_estimate,
    mean_wrap,
    reversal_check,
)
from .params import Params, apply_params

__all__ = ["BendingFit", "fit_bending", "tip_rows"]


@dataclass
class BendingFit:
    """Result of :func:`fit_bending`.

    Attributes
    ----------
    stiffness, stiffness_std : float
    mu, mu_std : ndarray, shape (n_cab,)  (base value and NaN where not fitted)
    mu_fitted : ndarray of bool, shape (n_cab,)
    capstan : ndarray, shape (n_cab,)  closed-form capstan estimate at equal tip angle
    xi : ndarray (k, 2) or None;  xi_std : ndarray (k,) or None
    max_bend : float  largest flexure bend in the data [rad]
    rows : int
    tip_err_before, tip_err_after : float  mean tip position error [mm] (base / calibrated)
    angle_err_before, angle_err_after : float  mean tip angle error [rad]
    t, residual_before, residual_after : arrays for the report: row times, (n, 3) residuals
        ``(dx, dz [mm], dphi [rad])`` measured minus model
    notes : list of str
    """

    stiffness: float
    stiffness_std: float
    mu: np.ndarray
    mu_std: np.ndarray
    mu_fitted: np.ndarray
    capstan: np.ndarray
    xi: np.ndarray | None
    xi_std: np.ndarray | None
    max_bend: float
    rows: int
    tip_err_before: float
    tip_err_after: float
    angle_err_before: float
    angle_err_after: float
    t: np.ndarray | None = field(repr=False, default=None)
    residual_before: np.ndarray | None = field(repr=False, default=None)
    residual_after: np.ndarray | None = field(repr=False, default=None)
    notes: list[str] = field(default_factory=list)


def tip_rows(
    runs: list[CalibrationRun], loaded_n: float = 0.5, slack_n: float = 0.15
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Tracker rows of every run usable by the mechanics.

    Parameters
    ----------
    runs : list of CalibrationRun
    loaded_n : float
        A row needs some cable above this tension [N] (a straight robot says nothing of EI).
    slack_n : float
        Every cable above this tension must be in a known friction state [N].

    Returns
    -------
    tuple of ndarray or None
        ``(t (m,) [s], pose (m, 3) [mm, mm, rad], T (m, n_cab) [N], D (m, n_cab) [mm],
        eta (m, n_cab))`` stacked over the runs (the times of run ``k`` shifted by ``1e4 k`` s
        so that they stay ordered); None when no run has a tracker.
    """
    parts = [r.tip for r in runs if r.tip is not None and len(r.tip)]
    if not parts:
        return None
    t = np.concatenate([p.t + 1e4 * k for k, p in enumerate(parts)])
    pose = np.vstack([p.pose for p in parts])
    T = np.vstack([p.tensions for p in parts])
    D = np.vstack([p.displacements for p in parts])
    E = np.vstack([p.eta for p in parts])
    use = _mechanics_rows(T, E, loaded_n, slack_n)
    return t[use], pose[use], T[use], D[use], E[use]


def fit_bending(
    runs: list[CalibrationRun],
    design: RobotDesign,
    params: Params,
    fit_xi: bool = True,
    n_xi_knots: int = 3,
    sigma_p: float = 0.1,
    sigma_phi: float = 0.01,
    loaded_n: float = 0.5,
    slack_n: float = 0.15,
    min_bend_range: float = 0.05,
    max_rows: int = 600,
) -> BendingFit:
    """Fit ``k_E``, ``mu`` and ``xi(bend)`` to the tracked tip (see the module docstring).

    Parameters
    ----------
    runs : list of CalibrationRun
    design : RobotDesign
        The base design.
    params : Params
        Current values (offsets from the F/T step); ``mu`` of cables without a reversal and
        everything not fitted are kept.
    fit_xi : bool
        Fit the austenite law (else only ``k_E`` and ``mu``).
    n_xi_knots : int
        Knots of the law beyond zero bend.
    sigma_p, sigma_phi : float
        Weights of the tip position [mm] and angle [rad] residuals.
    loaded_n, slack_n : float
        See :func:`tip_rows` [N].
    min_bend_range : float
        Smallest largest-flexure-bend for which ``xi`` is fitted [rad].
    max_rows : int
        Rows kept (evenly thinned) for speed.

    Raises
    ------
    CalibrationDataError
        No tracker stream, or no loaded tracker rows.
    """
    rows = tip_rows(runs, loaded_n, slack_n)
    if rows is None:
        raise CalibrationDataError(
            "EI and xi(bend) need a tracked tip pose (stream 'tip_pose'); no session has one. "
            "Without it EI is collinear with the cable offset and compliance; record a "
            "free-bending cycle with the tracker on"
        )
    t, pose, T, D, E = rows
    if len(t) < 10:
        raise CalibrationDataError(
            f"EI needs tracker rows with a loaded cable (> {loaded_n:g} N) in a known friction "
            f"state: only {len(t)} found; bend the robot with the tracker on"
        )
    if len(t) > max_rows:
        pick = np.linspace(0, len(t) - 1, max_rows).astype(int)
        t, pose, T, D, E = t[pick], pose[pick], T[pick], D[pick], E[pick]
    nc = design.n_cables
    checks = reversal_check(design, T, D, E, loaded_n=loaded_n)
    mu_cables = [a for a in range(nc) if checks[a].ok]
    notes = [c.reason for c in checks if not c.ok]

    base_design = apply_params(design, params)
    gravity = run_gravity(runs)
    m0 = evaluate_rows(base_design, T, E, gravity=gravity)
    max_bend = float(np.max(np.abs(m0.bends))) if len(t) else 0.0
    xi0 = float(design.material.austenite(0.0))
    knots = None
    if fit_xi:
        if max_bend < min_bend_range:
            notes.append(
                f"xi(bend) is unidentifiable: the flexures bend at most {max_bend:.3g} rad in the tracked data "
                f"(need {min_bend_range:g} rad); record a cycle that bends the robot further"
            )
        else:
            knots = np.linspace(0.0, max_bend, n_xi_knots + 1)
    # capstan closed form at equal measured tip angle
    capstan = np.full(nc, np.nan)
    for a in mu_cables:
        up = (E[:, a] == 1) & (T[:, a] >= loaded_n)
        dn = (E[:, a] == -1) & (T[:, a] >= loaded_n)
        capstan[a] = capstan_estimate(
            T[up, a], np.abs(pose[up, 2]), T[dn, a], np.abs(pose[dn, 2]), mean_wrap(design, m0.bends[up], a)
        )

    n_mu = len(mu_cables)
    n_xi = 0 if knots is None else len(knots) - 1
    xi_base = np.array([float(design.material.austenite(b)) for b in knots[1:]]) if knots is not None else np.zeros(0)

    def unpack(theta: np.ndarray) -> Params:
        p = params.copy()
        p.stiffness = float(theta[0])
        for k, a in enumerate(mu_cables):
            p.mu[a] = theta[1 + k]
        if knots is not None:
            p.xi = np.column_stack([knots, np.concatenate([[xi0], theta[1 + n_mu :]])])
        return p

    warm = {"q": m0.q}
    scale = np.array([1.0 / sigma_p, 1.0 / sigma_p, 1.0 / sigma_phi])

    def residual(theta: np.ndarray) -> np.ndarray:
        m = evaluate_rows(apply_params(design, unpack(theta)), T, E, warm["q"], gravity=gravity)
        warm["q"] = m.q
        r = (pose - m.tip) * scale
        r[~m.converged] = 0.0
        return np.asarray(r.ravel(), float)

    mu_init = [capstan[a] if np.isfinite(capstan[a]) and 0 < capstan[a] < 1.5 else params.mu[a] for a in mu_cables]
    theta0 = np.concatenate([[params.stiffness], mu_init, np.clip(xi_base, 0.0, 1.0)])
    lo = np.concatenate([[0.3], np.zeros(n_mu), np.zeros(n_xi)])
    hi = np.concatenate([[3.0], np.full(n_mu, 1.5), np.ones(n_xi)])
    theta0 = np.clip(theta0, lo + 1e-9, hi - 1e-9)
    sol = least_squares(
        residual,
        theta0,
        bounds=(lo, hi),
        diff_step=1e-4,
        x_scale=np.concatenate([[0.05], np.full(n_mu, 0.03), np.full(n_xi, 0.05)]),
    )
    cov = _covariance(sol)
    sd = np.sqrt(np.clip(np.diag(cov), 0, None)) if cov is not None else np.full(len(sol.x), np.nan)
    p = unpack(sol.x)
    m1 = evaluate_rows(apply_params(design, p), T, E, warm["q"], gravity=gravity)
    if not m1.converged.all():
        notes.append(
            f"{int((~m1.converged).sum())} of {len(t)} tracker rows did not converge with the fitted design "
            f"and were left out"
        )
    mu_std = np.full(nc, np.nan)
    fitted = np.zeros(nc, bool)
    for k, a in enumerate(mu_cables):
        mu_std[a] = sd[1 + k]
        fitted[a] = True
    rb, ra = pose - m0.tip, pose - m1.tip
    return BendingFit(
        stiffness=p.stiffness,
        stiffness_std=float(sd[0]),
        mu=p.mu,
        mu_std=mu_std,
        mu_fitted=fitted,
        capstan=capstan,
        xi=p.xi,
        xi_std=None if knots is None else np.concatenate([[0.0], sd[1 + n_mu :]]),
        max_bend=max_bend,
        rows=len(t),
        tip_err_before=float(np.mean(np.hypot(rb[:, 0], rb[:, 1]))),
        tip_err_after=float(np.mean(np.hypot(ra[:, 0], ra[:, 1]))),
        angle_err_before=float(np.mean(np.abs(rb[:, 2]))),
        angle_err_after=float(np.mean(np.abs(ra[:, 2]))),
        t=t,
        residual_before=rb,
        residual_after=ra,
        notes=notes,
    )
