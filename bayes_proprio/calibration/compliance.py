"""Step 4: cable elongation and transmission compliance (the paper's Fig. 3c spline).

The encoder measures the motor's cable displacement; the chain predicts the displacement the
robot's geometry and the cable's elastic stretch need (:mod:`bayes_proprio.mechanics.cable`):
``D_model = L_ct,0 - L_ct(shape) + L_e(T)``.  What the model misses - a cable softer or stiffer
than its nominal modulus, the stretch of the transmission, slack taken up in the capstan drive -
is a function of the cable's tension:

.. math::  c_a(T) = D^{meas}_a - D^{model}_a(T, \\eta),

fitted per cable as a piecewise-linear function of ``T`` on ``n_knots`` tensions spanning the
data, under what physics demands of the cable and its transmission: they only lengthen under
more tension.  By default (``law="nonnegative"``, :func:`monotone_table`) the table itself is a
cumulative sum of non-negative steps, non-negative and non-decreasing; it cannot describe a
cable stiffer than its nominal modulus.  Physics bounds only the *total* stretch
``L_e(T) + c(T)``: ``law="stretch"`` (:func:`stretch_bounded_table`) makes that total the
cumulative sum, so ``c(T) >= -L_e(T) = -T L_os / (E_c A_c)`` and a stiffer cable gets a negative
table.  Both are non-negative least squares.  Without a tracker the residual holds the ``EI``
error as well (``D`` sees ``d^2/EI``, nearly linear in ``T`` like the stretch), and the freer law
takes more of it: on exact-twin draws it gave the larger stretch error (``docs/calibration.md``),
so it is not the default.  The table becomes the design's ``compliance``
``[[T, c], ...]``, which the chain adds to every predicted displacement (linear extrapolation
beyond the ends, so the total stays non-decreasing there too).

A residual that falls faster than the nominal stretch rises (the encoder reads *less* than a
cable of no stretch would need) is no compliance: it is the model's stiffness or offset that is
off (the tension-displacement curve sees ``d^2 / EI``).  The bounded fit then cannot follow it,
and a note says so.

An equivalent cable modulus is reported too: regressing ``c = c_0 + beta L_e(T)`` on the model's
elastic stretch ``L_e`` gives the modulus factor ``f = 1 / (1 + beta)`` (the twin's
``[truth_design] cable_modulus``), a diagnostic only: the table already contains it.

Identifiability.  ``c_a`` needs the cable loaded over a range of tensions (``min_range_n``);
beyond the data it is an extrapolation.  It is fitted after ``EI`` and ``mu`` (from the tracked
tip) so that it does not absorb them; without a tracker it also absorbs the error of ``EI``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..design import RobotDesign
from .data import CalibrationDataError, CalibrationRun, run_gravity
from .evaluate import evaluate_rows
from .friction import _hat_basis, _mechanics_rows
from .params import Params, apply_params

__all__ = ["COMPLIANCE_LAWS", "ComplianceFit", "fit_compliance", "monotone_table", "stretch_bounded_table"]

#: The compliance laws of :func:`fit_compliance`.
COMPLIANCE_LAWS = ("stretch", "nonnegative")


def monotone_table(tension: np.ndarray, residual: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """The monotone, non-negative least-squares compliance ``c(T)`` at ``knots``.

    ``c`` is piecewise linear on the knots (hat functions ``B``, :func:`~.friction._hat_basis`)
    with knot values ``c_j = sum_{i <= j} delta_i``, ``delta_i >= 0``: a cumulative sum of
    non-negative steps is non-negative and non-decreasing.  The steps solve the non-negative
    least-squares problem ``min ||B L delta - r||`` (``L`` the lower-triangular matrix of
    ones; :func:`scipy.optimize.nnls`), i.e. the best monotone non-negative piecewise-linear
    fit; unlike a step-wise isotonic regression it has no upward bias at the top knot.

    Parameters
    ----------
    tension, residual : ndarray, shape (m,)
        Cable tension [N] and encoder-minus-model displacement [mm] of each row.
    knots : ndarray, shape (k,)
        Increasing tensions of the table [N], k >= 2.

    Returns
    -------
    ndarray, shape (k,)
        Non-decreasing, non-negative values [mm].
    """
    from scipy.optimize import nnls

    B = _hat_basis(np.asarray(tension, float), np.asarray(knots, float))
    A = B @ np.tril(np.ones((len(knots), len(knots))))
    delta, _ = nnls(A, np.asarray(residual, float))
    return np.cumsum(delta)


def stretch_bounded_table(
    tension: np.ndarray, residual: np.ndarray, knots: np.ndarray, stretch_per_n: float
) -> np.ndarray:
    """The least-squares compliance ``c(T)`` at ``knots`` bounded by the nominal stretch.

    The cable's total stretch is its nominal elastic stretch ``L_e(T) = k_s T``
    (``k_s = L_os / (E_c A_c)`` [mm/N]) plus the table.  Physics asks that *total* to be
    non-negative and non-decreasing, not the table: a cable stiffer than its nominal modulus
    has ``c(T) < 0``.  So the knot values are

    .. math::  c_j = -k_s T_j + \\sum_{i \\le j} \\delta_i , \\qquad \\delta_i \\ge 0 ,

    i.e. ``L_e + c`` is a cumulative sum of non-negative steps (non-negative, non-decreasing,
    piecewise linear since ``L_e`` is linear), and ``c >= -L_e``.  The steps solve
    ``min ||B L delta - (r + B k_s T_knots)||`` by non-negative least squares (notation of
    :func:`monotone_table`).  With ``stretch_per_n = 0`` it is :func:`monotone_table`.

    Parameters
    ----------
    tension, residual : ndarray, shape (m,)
        Cable tension [N] and encoder-minus-model displacement [mm] of each row (the model
        holding the nominal stretch and no table).
    knots : ndarray, shape (k,)
        Increasing tensions of the table [N], k >= 2.
    stretch_per_n : float
        The nominal stretch per newton ``L_os / (E_c A_c)`` [mm/N], >= 0.

    Returns
    -------
    ndarray, shape (k,)
        Knot values [mm], ``>= -stretch_per_n * knots``, with ``stretch_per_n * knots + c``
        non-decreasing.
    """
    k = np.asarray(knots, float)
    total = monotone_table(
        np.asarray(tension, float),
        np.asarray(residual, float) + _hat_basis(np.asarray(tension, float), k) @ (stretch_per_n * k),
        k,
    )
    return np.asarray(total - stretch_per_n * k, float)


@dataclass
class ComplianceFit:
    """Result of :func:`fit_compliance`.

    Attributes
    ----------
    tables : list of (ndarray (k, 2) or None), length n_cab
        ``[tension N, extra displacement mm]`` per cable (None: not identified).
    modulus_factor, modulus_factor_std : ndarray, shape (n_cab,)  (NaN where not identified)
    tension_range : ndarray, shape (n_cab, 2) [N]
    rms_before, rms_after : ndarray, shape (n_cab,)
        Displacement residual RMS without / with the table [mm].
    branch_gap : ndarray, shape (n_cab,)
        Mean residual of the pulling minus the releasing rows after the fit [mm] (a friction or
        stiffness error shows as hysteresis here).
    samples : list of (T, r) arrays per cable, for the report
    notes : list of str
    """

    tables: list[np.ndarray | None]
    modulus_factor: np.ndarray
    modulus_factor_std: np.ndarray
    tension_range: np.ndarray
    rms_before: np.ndarray
    rms_after: np.ndarray
    branch_gap: np.ndarray
    samples: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = field(repr=False, default_factory=list)
    notes: list[str] = field(default_factory=list)


def fit_compliance(
    runs: list[CalibrationRun],
    design: RobotDesign,
    params: Params,
    n_knots: int = 6,
    loaded_n: float = 0.5,
    slack_n: float = 0.15,
    min_range_n: float = 1.0,
    max_rows: int = 2000,
    law: str = "nonnegative",
) -> ComplianceFit:
    """Fit each cable's compliance table against the model with ``params`` (see the module docstring).

    Parameters
    ----------
    runs : list of CalibrationRun
    design : RobotDesign
        Base design.
    params : Params
        Calibrated mechanics (its compliance entries are ignored: the table is refitted whole).
    n_knots : int
        Tension knots of each table (>= 2).
    loaded_n, slack_n : float
        Rows used: the cable above ``loaded_n`` [N], every cable above ``slack_n`` in a known
        friction state.
    min_range_n : float
        Smallest tension range that identifies a table [N].
    max_rows : int
        Rows kept (evenly thinned) for speed.
    law : {"nonnegative", "stretch"}
        ``"nonnegative"`` (default): the table itself is non-negative and non-decreasing
        (:func:`monotone_table`), which cannot describe a cable stiffer than nominal.
        ``"stretch"``: the table is bounded by the nominal stretch, so the cable's total stretch
        is non-negative and non-decreasing (:func:`stretch_bounded_table`; a cable stiffer than
        nominal has a negative table).  Without a tracker the freer law also takes more of the
        ``EI`` error (module docstring).

    Raises
    ------
    CalibrationDataError
        ``law`` is neither.
    """
    if law not in COMPLIANCE_LAWS:
        raise CalibrationDataError(f"compliance law = {law!r}; use one of {', '.join(COMPLIANCE_LAWS)}")
    T = np.vstack([r.tensions for r in runs])
    D = np.vstack([r.displacements for r in runs])
    E = np.vstack([r.eta for r in runs])
    use = np.flatnonzero(_mechanics_rows(T, E, loaded_n, slack_n))
    if len(use) > max_rows:
        use = use[np.linspace(0, len(use) - 1, max_rows).astype(int)]
    T, D, E = T[use], D[use], E[use]
    nc = design.n_cables
    tables: list[np.ndarray | None] = [None] * nc
    fac, fac_sd = np.full(nc, np.nan), np.full(nc, np.nan)
    trange = np.zeros((nc, 2))
    rb, ra, gap = np.full(nc, np.nan), np.full(nc, np.nan), np.full(nc, np.nan)
    samples: list[tuple[np.ndarray, np.ndarray, np.ndarray] | None] = [None] * nc
    notes: list[str] = []
    if len(T) == 0:
        for c in design.cables:
            notes.append(
                f"compliance of cable {c.name!r} is unidentifiable: no rows with the cable above {loaded_n:g} N "
                f"in a known friction state"
            )
        return ComplianceFit(tables, fac, fac_sd, trange, rb, ra, gap, samples, notes)
    m = evaluate_rows(apply_params(design, params, drop_compliance=True), T, E, gravity=run_gravity(runs))
    for a, c in enumerate(design.cables):
        rows = (T[:, a] >= loaded_n) & m.converged
        if not rows.any():
            notes.append(
                f"compliance of cable {c.name!r} is unidentifiable: the cable never carried more than "
                f"{loaded_n:g} N while sliding; pull it through a range of tensions"
            )
            continue
        Ta = T[rows, a]
        r = D[rows, a] - m.displacements[rows, a]
        trange[a] = Ta.min(), Ta.max()
        samples[a] = (Ta, r, E[rows, a])
        rb[a] = float(np.sqrt(np.mean(r**2)))
        if Ta.max() - Ta.min() < min_range_n:
            notes.append(
                f"compliance of cable {c.name!r} needs a range of tensions: it saw {Ta.min():.3g}-{Ta.max():.3g} N "
                f"(need at least {min_range_n:g} N of range while loaded)"
            )
            continue
        knots = np.linspace(0.0, Ta.max(), max(int(n_knots), 2))
        if law == "stretch":
            coef = stretch_bounded_table(Ta, r, knots, c.unloaded_length / c.axial_stiffness)
        else:
            coef = monotone_table(Ta, r, knots)
        tables[a] = np.column_stack([knots, coef])
        fit = r - np.interp(Ta, knots, coef)
        if np.mean(r) < 0.0 and float(np.mean(fit**2)) > 0.5 * float(np.mean(r**2)):
            notes.append(
                f"cable {c.name!r}: the encoder reads less than the model ({np.mean(r) * 1e3:.3g} um on "
                f"average, down to {r.min() * 1e3:.3g} um): no compliance explains that (it cannot be "
                f"negative); the model's bending stiffness or cable offset is off (the data fix d^2/EI)"
            )
        ra[a] = float(np.sqrt(np.mean(fit**2)))
        up, dn = E[rows, a] == 1, E[rows, a] == -1
        if up.any() and dn.any():
            gap[a] = float(fit[up].mean() - fit[dn].mean())
        # equivalent modulus: c = c0 + beta * stretch
        X = np.column_stack([np.ones(len(Ta)), m.stretch[rows, a]])
        beta, *_ = np.linalg.lstsq(X, r, rcond=None)
        dof = len(Ta) - 2
        s2 = float(np.sum((r - X @ beta) ** 2) / dof) if dof > 0 else float("nan")
        try:
            sb = float(np.sqrt(np.linalg.inv(X.T @ X)[1, 1] * s2))
        except np.linalg.LinAlgError:
            sb = float("nan")
        fac[a] = 1.0 / (1.0 + beta[1])
        fac_sd[a] = sb / (1.0 + beta[1]) ** 2
    return ComplianceFit(tables, fac, fac_sd, trange, rb, ra, gap, samples, notes)
