"""Step 2: the cable friction coefficient ``mu`` from the hysteresis of a free-bending cycle.

Capstan friction (paper M2, M3, M6): along a cable sliding through its channels the tension
falls (pulled in, ``eta = +1``) or rises (paid out, ``eta = -1``) by ``exp(-eta mu phi)`` over a
wrap angle ``phi``.  The tip sees the distal tension, so at the *same shape* the base tensions
of the pulling and the releasing stroke differ by

.. math::  \\frac{T^+}{T^-} = e^{2 \\mu \\bar\\phi},

where ``phi_bar`` is the wrap angle between the base and the place whose tension sets the shape.
At the cable's end that is the total wrap ``phi_tot`` (the sum of the bends at every ``A_i`` and
``B_i``, i.e. the robot's total bend, M4: ``phi_A + phi_B = theta_i``).  But every flexure is
bent by its *own* span's tension, so equal shape means equal tensions along the whole robot on
average, and the effective wrap is the mean over the flexures of the wrap up to each one,
``phi_bar = mean_i (phi_guide + sum_{j<i} theta_j + theta_i / 2)``, about ``phi_tot / 2`` for
a uniform bend (:func:`mean_wrap`).  Using ``phi_tot`` there halves ``mu``: on the twin (true
``mu`` 0.297) the ratio at equal tip angle gives 0.148 with ``phi_tot`` and 0.274 with
``phi_bar`` (the rest is the shape not being exactly equal).  :func:`capstan_estimate`
evaluates this closed form (the initial value and a cross-check); the calibrated ``mu`` is the
least-squares fit of the whole chain model (:func:`.stiffness.fit_bending` with a tracked tip,
:func:`fit_friction_displacement` without one).

Identifiability.  ``mu`` is seen only in the *difference* between the two strokes: a session in
which a cable is only ever pulled (or only released) while tensioned cannot separate ``mu`` from
the stiffness.  :func:`reversal_check` requires, per cable, loaded rows on both strokes over a
common range of displacement.

Without a tip pose the only data are ``D(T)`` on both strokes.  With ``D = f(shape) + g(T)``,
``g`` the unknown stretch and compliance (a function of ``T`` only), the stroke difference
``D^+(T) - D^-(T) = f(T e^{-mu phi}) - f(T e^{mu phi})`` does not depend on ``g``, so ``mu`` is
identified, but through ``f``, i.e. relative to the assumed ``EI`` (to first order
``f ~ T d^2 L / EI``): an ``EI`` that is 4 % off biases ``mu`` by about as much.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from .._typing import FloatArray
from ..design import RobotDesign
from .data import CalibrationDataError, CalibrationRun, run_gravity
from .evaluate import evaluate_rows
from .params import Params, apply_params

__all__ = [
    "FrictionFit",
    "ReversalCheck",
    "capstan_estimate",
    "fit_friction_displacement",
    "mean_wrap",
    "reversal_check",
]


@dataclass(frozen=True)
class ReversalCheck:
    """Whether a cable's data hold both strokes while tensioned.

    Attributes
    ----------
    cable : str
    n_pull, n_release : int
        Loaded rows with ``eta = +1`` and ``eta = -1``.
    overlap_mm : float
        Length of the displacement range common to both strokes [mm].
    ok : bool
    reason : str
        Empty when ``ok``; else what is missing and how to record it.
    """

    cable: str
    n_pull: int
    n_release: int
    overlap_mm: float
    ok: bool
    reason: str


def reversal_check(
    design: RobotDesign,
    tensions: np.ndarray,
    displacements: np.ndarray,
    eta: np.ndarray,
    loaded_n: float = 0.5,
    min_rows: int = 10,
    min_overlap_mm: float = 0.3,
    sliding: float = 0.9,
) -> list[ReversalCheck]:
    """Per cable: are there pulling and releasing rows over a common displacement range?

    Parameters
    ----------
    tensions, displacements, eta : ndarray, shape (B, n_cab)
        Rows [N], [mm], friction state (NaN unknown).
    loaded_n : float
        Tension above which a cable counts as loaded [N].
    min_rows : int
        Fewest loaded rows per stroke.
    min_overlap_mm : float
        Shortest common displacement range of the two strokes [mm].
    sliding : float
        ``|eta|`` from which a row counts as sliding (the stick-slip labels are exactly +-1; the
        Dahl states of :mod:`.presliding` approach +-1 as the cable slides on).
    """
    out = []
    for a, c in enumerate(design.cables):
        load = tensions[:, a] >= loaded_n
        up = load & (eta[:, a] >= sliding)
        dn = load & (eta[:, a] <= -sliding)
        nu, nd = int(up.sum()), int(dn.sum())
        ov = 0.0
        if nu and nd:
            ov = max(
                0.0,
                min(displacements[up, a].max(), displacements[dn, a].max())
                - max(displacements[up, a].min(), displacements[dn, a].min()),
            )
        ok = nu >= min_rows and nd >= min_rows and ov >= min_overlap_mm
        reason = ""
        if not ok:
            if nu < min_rows and nd < min_rows:
                what = f"the cable was never loaded above {loaded_n:.2g} N while sliding"
            elif nd < min_rows:
                what = (
                    f"no reversal: the cable was pulled ({nu} loaded rows) but never released while tensioned "
                    f"({nd} rows)"
                )
            elif nu < min_rows:
                what = (
                    f"no reversal: the cable was released ({nd} loaded rows) but never pulled while tensioned "
                    f"({nu} rows)"
                )
            else:
                what = (
                    f"the pulling and releasing strokes share only {ov:.3g} mm of displacement "
                    f"(need {min_overlap_mm:g} mm)"
                )
            reason = (
                f"mu of cable {c.name!r} is unidentifiable: {what}; record a cycle that pulls the cable and "
                f"releases it again over at least {min_overlap_mm:g} mm while it stays above {loaded_n:g} N"
            )
        out.append(ReversalCheck(c.name, nu, nd, ov, ok, reason))
    return out


def mean_wrap(design: RobotDesign, bends: np.ndarray, cable: int) -> np.ndarray:
    """Effective wrap angle ``phi_bar`` [rad] of a cable (see the module docstring), shape (B,).

    Parameters
    ----------
    bends : ndarray, shape (B, n_joints)
        Flexure rotations [rad] (e.g. :attr:`~.evaluate.ModelRows.bends`).
    cable : int
        Cable index; its flexures are ``1..end_joint``.
    """
    c = design.cables[cable]
    b = np.abs(np.asarray(bends, float))[:, : c.end_joint]
    cum = np.cumsum(b, axis=1) - 0.5 * b
    return np.asarray(c.guide_angle + cum.mean(axis=1), float)


def capstan_estimate(
    t_pull: np.ndarray,
    x_pull: np.ndarray,
    t_release: np.ndarray,
    x_release: np.ndarray,
    wrap_pull: np.ndarray,
    min_wrap: float = 0.3,
) -> float:
    """The closed-form ``mu = ln(T^+ / T^-) / (2 phi_bar)`` at equal shape.

    Parameters
    ----------
    t_pull, x_pull : ndarray, shape (n,)
        Tensions [N] of the pulling stroke and the shape coordinate at which they were seen
        (e.g. the measured tip angle [rad]).
    t_release, x_release : ndarray, shape (m,)
        The same for the releasing stroke.
    wrap_pull : ndarray, shape (n,)
        Effective wrap angle ``phi_bar`` [rad] of each pulling row (:func:`mean_wrap`).
    min_wrap : float
        Rows with less wrap are left out (the ratio is then noise) [rad].

    Returns
    -------
    float
        The median over the pulling rows inside the releasing stroke's range; NaN if none.
    """
    order = np.argsort(x_release)
    xr, tr = x_release[order], t_release[order]
    inside = (
        (x_pull > xr[0]) & (x_pull < xr[-1]) & (np.abs(wrap_pull) >= min_wrap) if len(xr) > 1 else np.zeros(0, bool)
    )
    if not np.any(inside):
        return float("nan")
    tm = np.interp(x_pull[inside], xr, tr)
    ok = (tm > 0) & (t_pull[inside] > 0)
    if not np.any(ok):
        return float("nan")
    return float(np.median(np.log(t_pull[inside][ok] / tm[ok]) / (2.0 * np.abs(wrap_pull[inside][ok]))))


@dataclass
class FrictionFit:
    """``mu`` fitted from the displacement hysteresis (no tip pose).

    Attributes
    ----------
    mu : ndarray, shape (n_cab,)  (base values where not fitted)
    mu_std : ndarray, shape (n_cab,)  (NaN where not fitted)
    fitted : ndarray of bool, shape (n_cab,)
    capstan : ndarray, shape (n_cab,)  closed-form estimate (NaN where not available)
    rms_before, rms_after : float  displacement residual RMS after the compliance projection [mm]
    stiffness, stiffness_std : float
        With ``fit_stiffness``: the factor ``k_E`` on ``EI`` that, with the offsets held, fixes
        the tension-displacement slope (the combination ``d^2 / EI``); else 1 and NaN.
    """

    mu: np.ndarray
    mu_std: np.ndarray
    fitted: np.ndarray
    capstan: np.ndarray
    rms_before: float
    rms_after: float
    stiffness: float = 1.0
    stiffness_std: float = float("nan")


def _hat_basis(x: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear hat functions on ``knots`` evaluated at ``x`` (linear extrapolation), (n, k)."""
    k = len(knots)
    B = np.zeros((len(x), k))
    j = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, k - 2)
    w = (x - knots[j]) / (knots[j + 1] - knots[j])
    rows = np.arange(len(x))
    B[rows, j] = 1.0 - w
    B[rows, j + 1] = w
    return B


def fit_friction_displacement(
    runs: list[CalibrationRun],
    design: RobotDesign,
    params: Params,
    cables: list[int],
    loaded_n: float = 0.5,
    slack_n: float = 0.15,
    n_knots: int = 6,
    fit_stiffness: bool = False,
) -> FrictionFit:
    """Fit ``mu`` of ``cables`` from the encoder-tension hysteresis, with the compliance projected out.

    For each cable the model's displacement residual ``r = D_meas - D_model(T, eta; mu)`` is
    regressed on a piecewise-linear compliance ``c(T) = B(T) c`` (hat functions on ``n_knots``
    tensions), monotone and non-negative (:func:`~.compliance.monotone_table`; even where the
    design's table is bounded by the nominal stretch instead, ``law="stretch"`` of
    :func:`~.compliance.fit_compliance`: a projection that free takes part of the loop from
    ``mu``), so the projection cannot hand ``mu`` a loop that only a negative compliance would
    close; ``mu`` minimises what ``c`` cannot explain (variable projection),

    .. math::  \\min_{\\mu} \\sum_a \\| r_a(\\mu) - B_a c_a^*(r_a) \\|^2 , \\quad
               c_a^* = \\arg\\min_{0 \\le c_{a,1} \\le \\dots \\le c_{a,k}} \\| r_a - B_a c \\| .

    ``EI`` is held at ``params.stiffness`` (see the module docstring: ``mu`` is identified
    relative to it).  With ``fit_stiffness`` the factor ``k_E`` on ``EI`` is fitted with ``mu``
    instead of projecting out a compliance (the compliance stays at the base design's): with the
    offsets ``d`` held (from the F/T moment) it is the combination ``d^2 / EI`` that the loop's
    slope fixes.  Without a tracked tip ``EI`` and the compliance cannot both be fitted; this
    is the choice when the encoder reads less than the model, which no compliance can explain.

    Parameters
    ----------
    runs : list of CalibrationRun
    design : RobotDesign
        Base design.
    params : Params
        Current values (offsets, stiffness); ``mu`` of the other cables is kept.
    cables : list of int
        Cables whose ``mu`` is fitted (those passing :func:`reversal_check`).
    loaded_n, slack_n : float
        A row is used where some cable is above ``loaded_n`` and every cable above ``slack_n``
        is in a known friction state [N]; a cable's residual uses its rows above ``loaded_n``.
    n_knots : int
        Tension knots of the projected compliance.
    fit_stiffness : bool
        Fit ``k_E`` too, compliance held (see above).
    Returns
    -------
    FrictionFit

    Raises
    ------
    CalibrationDataError
        No usable rows.
    """
    T = np.vstack([r.tensions for r in runs])
    D = np.vstack([r.displacements for r in runs])
    E = np.vstack([r.eta for r in runs])
    use = _mechanics_rows(T, E, loaded_n, slack_n)
    if use.sum() < 20:
        raise CalibrationDataError(
            f"mu needs loaded rows with a known friction state: only {int(use.sum())} found "
            f"(a cable above {loaded_n:g} N and sliding)"
        )
    # thin the rows to at most ~1500 for speed
    idx = np.flatnonzero(use)
    if len(idx) > 1500:
        idx = idx[np.linspace(0, len(idx) - 1, 1500).astype(int)]
    T, D, E = T[idx], D[idx], E[idx]
    nc = design.n_cables
    fit_rows = [(a, T[:, a] >= loaded_n) for a in range(nc)]
    knots = [np.linspace(0.0, max(T[:, a].max(), 1e-3), n_knots) for a in range(nc)]
    bases = [_hat_basis(T[rows, a], knots[a]) for a, rows in fit_rows]
    warm: dict[str, FloatArray | None] = {"q": None}
    gravity = run_gravity(runs)

    def residual(theta: np.ndarray) -> np.ndarray:
        p = params.copy()
        for k, a in enumerate(cables):
            p.mu[a] = theta[k]
        if fit_stiffness:
            p.stiffness = theta[-1]
        m = evaluate_rows(apply_params(design, p, drop_compliance=not fit_stiffness), T, E, warm["q"], gravity=gravity)
        warm["q"] = m.q
        out = []
        for (a, rows), B in zip(fit_rows, bases):
            if not rows.any():
                continue
            r = D[rows, a] - m.displacements[rows, a]
            r = np.where(m.converged[rows], r, 0.0)
            out.append(r if fit_stiffness else r - B @ _monotone_coef(B, r))
        return np.concatenate(out)

    theta0 = np.array([params.mu[a] for a in cables] + ([params.stiffness] if fit_stiffness else []), float)
    lo = np.r_[np.zeros(len(cables)), [0.3] if fit_stiffness else []]
    hi = np.r_[np.full(len(cables), 1.5), [3.0] if fit_stiffness else []]
    r0 = residual(theta0)
    sol = least_squares(residual, theta0, bounds=(lo, hi), diff_step=1e-3, x_scale=0.1)
    mu = params.mu.copy()
    std = np.full(nc, np.nan)
    fitted = np.zeros(nc, bool)
    cov = _covariance(sol)
    for k, a in enumerate(cables):
        mu[a] = sol.x[k]
        std[a] = np.sqrt(cov[k, k]) if cov is not None else np.nan
        fitted[a] = True
    k_e, k_sd = 1.0, float("nan")
    if fit_stiffness:
        k_e = float(sol.x[-1])
        k_sd = float(np.sqrt(cov[-1, -1])) if cov is not None else float("nan")
    return FrictionFit(
        mu,
        std,
        fitted,
        np.full(nc, np.nan),
        float(np.sqrt(np.mean(r0**2))),
        float(np.sqrt(np.mean(sol.fun**2))),
        k_e,
        k_sd,
    )


def _monotone_coef(B: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Knot values of the best monotone, non-negative piecewise-linear fit ``B c ~ r`` (cumulative
    non-negative steps, non-negative least squares; the compliance law of :mod:`.compliance`)."""
    from scipy.optimize import nnls

    delta, _ = nnls(B @ np.tril(np.ones((B.shape[1], B.shape[1]))), r)
    return np.cumsum(delta)


def _mechanics_rows(T: np.ndarray, E: np.ndarray, loaded_n: float, slack_n: float) -> np.ndarray:
    """Rows where some cable is loaded and every tensioned cable has a known friction state."""
    known = np.all((T < slack_n) | np.isfinite(E), axis=1)
    return np.asarray(known & (T.max(axis=1) >= loaded_n), bool)


def _covariance(sol: Any) -> np.ndarray | None:
    """Parameter covariance ``s^2 (J^T J)^-1`` of a least-squares solution (None if singular)."""
    J = sol.jac
    m, n = J.shape
    if m <= n:
        return None
    s2 = 2.0 * sol.cost / (m - n)
    try:
        return np.asarray(np.linalg.inv(J.T @ J) * s2, float)
    except np.linalg.LinAlgError:
        return None
