"""Held-out validation: every session split in time into a fit part and a check part.

A calibration that predicts its own fitting data better may still predict the robot worse (a
table that follows the noise, a friction coefficient that absorbs a stiffness error).  So the
fit sees only part of every session and the calibrated design is judged on the rest, against
the base design on the same rows.

Split.  Each session's time span ``[t_0, t_1]`` is cut into ``n_segments`` equal segments; the
last ``check_fraction`` of every segment is the check part, the rest the fit part.  Each part
thus covers the whole motion (pulls, releases, holds), and no check row lies next to a fit row
except at the ``n_segments`` boundaries.  The static poses (holds, which the F/T fit needs and
of which a calibration cycle has few) all stay with the fit part; the F/T check uses the check
part's moving rows only, so it stays out of sample.

Predictions checked (contact-free rows, the chain model in its two modes and the F/T model):

* **tension from displacement** - :meth:`ChainModel.solve_displacement_batch` at the measured
  encoder displacements; mean ``|T_model - T|`` over the loaded cables [N] (the paper's check
  of its displacement compensation);
* **displacement from tension** - :func:`~.evaluate.evaluate_rows` at the measured tensions;
  RMS of ``D - D_model`` over the loaded cables [mm];
* **F/T moment** - the cables' wrench ``W = b + sum_a T_a [e_a; p x e_a] + sum_a d_a T_a
  [0; (R e_x) x e_a]`` (:mod:`.ft`) with each design's offsets ``d_a``; the bias ``b`` is the
  mean residual over the *fit* part of the session; RMS of the three moment channels over the
  check part's rows outside the holds [N*mm].

A design is *worse* when one of these check errors exceeds the base design's by more than
``rel_tol`` (relative) and ``abs_tol`` (absolute, in the prediction's unit): then
:func:`~.run.calibrate` does not write it (unless forced).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..design import RobotDesign
from ..mechanics.chain import ChainModel
from .data import CalibrationRun, StaticPose, TipRows, run_gravity
from .evaluate import evaluate_rows, friction_eta
from .friction import _mechanics_rows

__all__ = ["PREDICTIONS", "CheckError", "check_errors", "split_run", "worse_predictions"]

#: Prediction key -> (label, unit, absolute tolerance below which a difference does not count).
PREDICTIONS: dict[str, tuple[str, str, float]] = {
    "tension_from_displacement": ("tension from displacement (mean |error|)", "N", 1e-3),
    "displacement_from_tension": ("displacement from tension (RMS)", "mm", 1e-4),
    "ft_moment": ("F/T moment (RMS, Tx Ty Tz)", "N*mm", 1e-4),
}


@dataclass(frozen=True)
class CheckError:
    """One prediction's error on the check part, base and calibrated design.

    Attributes
    ----------
    key : str  (a key of :data:`PREDICTIONS`)
    base, calibrated : float  (in ``unit``; NaN when the check part has no usable row)
    n : int  check rows used
    unit : str
    """

    key: str
    base: float
    calibrated: float
    n: int
    unit: str

    @property
    def label(self) -> str:
        return PREDICTIONS[self.key][0]

    def describe(self) -> str:
        return f"{self.label}: {self.base:.4g} -> {self.calibrated:.4g} {self.unit} on {self.n} check rows"


def _subset(run: CalibrationRun, rows: np.ndarray, poses: list[StaticPose]) -> CalibrationRun:
    tip = run.tip
    if tip is not None:
        keep = np.interp(tip.t, run.t, rows.astype(float)) > 0.5
        tip = (
            TipRows(tip.t[keep], tip.pose[keep], tip.tensions[keep], tip.displacements[keep], tip.eta[keep])
            if keep.any()
            else None
        )
    return dataclasses.replace(
        run,
        t=run.t[rows],
        tensions=run.tensions[rows],
        displacements=run.displacements[rows],
        wrench=run.wrench[rows],
        eta=run.eta[rows],
        static=run.static[rows],
        tip=tip,
        poses=poses,
    )


def split_run(
    run: CalibrationRun, check_fraction: float = 0.3, n_segments: int = 4
) -> tuple[CalibrationRun, CalibrationRun]:
    """Split one session in time into its fit and check parts (see the module docstring).

    Parameters
    ----------
    run : CalibrationRun
    check_fraction : float
        Share of every segment's time that goes to the check part, in (0, 1).
    n_segments : int
        Number of segments (>= 1).

    Returns
    -------
    (CalibrationRun, CalibrationRun)
        Fit part (with every static pose), check part (no static pose); both keep ``source``,
        so the per-session bias keeps its key.

    Raises
    ------
    ValueError
        ``check_fraction`` outside (0, 1) or ``n_segments`` < 1.
    """
    if not 0.0 < check_fraction < 1.0:
        raise ValueError(f"check_fraction must lie in (0, 1), got {check_fraction!r}; e.g. 0.3")
    if int(n_segments) < 1:
        raise ValueError(f"n_segments must be >= 1, got {n_segments!r}")
    t0, t1 = float(run.t[0]), float(run.t[-1])
    span = max(t1 - t0, 1e-12) / int(n_segments)

    def is_check(t: np.ndarray) -> np.ndarray:
        phase = ((np.asarray(t, float) - t0) / span) % 1.0
        phase = np.where(np.asarray(t, float) >= t1, 1.0, phase)
        return phase >= 1.0 - check_fraction

    check = is_check(run.t)
    return _subset(run, ~check, list(run.poses)), _subset(run, check, [])


def _cable_wrench(design: RobotDesign, T: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The cables' wrench in the sensor frame, (B, 6) [N, N*mm] (see :mod:`.ft`)."""
    R, p = design.ft_sensor.rotation, design.ft_sensor.offset
    e = np.array([R @ c.exit_direction for c in design.cables])
    J0 = np.hstack([e, np.cross(p, e)])
    U = np.hstack([np.zeros((len(e), 3)), np.cross(R @ np.array([1.0, 0.0, 0.0]), e)])
    Tc = np.clip(T, 0.0, None)
    return np.asarray(Tc @ J0 + (Tc * offsets) @ U, float)


def _ft_moment_error(design: RobotDesign, fit: list[CalibrationRun], check: list[CalibrationRun]) -> tuple[float, int]:
    offsets = np.array([c.offset for c in design.cables])
    sq, n = 0.0, 0
    for f, c in zip(fit, check):
        okf = np.all(np.isfinite(f.wrench), axis=1) & np.all(np.isfinite(f.tensions), axis=1)
        okc = np.all(np.isfinite(c.wrench), axis=1) & np.all(np.isfinite(c.tensions), axis=1) & ~c.static
        if not okf.any() or not okc.any():
            continue
        bias = np.mean(f.wrench[okf] - _cable_wrench(design, f.tensions[okf], offsets), axis=0)
        r = c.wrench[okc] - _cable_wrench(design, c.tensions[okc], offsets) - bias
        sq += float(np.sum(r[:, 3:] ** 2))
        n += int(okc.sum())
    return (float(np.sqrt(sq / (3 * n))) if n else float("nan")), n


def check_errors(
    fit: list[CalibrationRun],
    check: list[CalibrationRun],
    base: RobotDesign,
    calibrated: RobotDesign,
    loaded_n: float = 0.5,
    slack_n: float = 0.15,
    max_rows: int = 300,
    check_calibrated: list[CalibrationRun] | None = None,
) -> dict[str, CheckError]:
    """Every prediction's error on the check part, with the base and the calibrated design.

    Parameters
    ----------
    fit, check : list of CalibrationRun
        The parts of every session (:func:`split_run`), in the same order.
    base, calibrated : RobotDesign
    loaded_n, slack_n : float
        Rows used by the chain checks: some cable above ``loaded_n`` [N], every cable above
        ``slack_n`` in a known friction state; errors over the cables above ``loaded_n``.
    max_rows : int
        Check rows kept (evenly thinned) for the chain checks.
    check_calibrated : list of CalibrationRun, optional
        The same check parts with the friction states of the calibrated design's own turnover
        (a fitted ``x_ps``, :mod:`.presliding`); default ``check``.  Each design is judged with
        the friction states it would compute itself.

    Returns
    -------
    dict of str -> CheckError
        Keyed by :data:`PREDICTIONS`.
    """
    out: dict[str, CheckError] = {}
    T = np.vstack([r.tensions for r in check])
    D = np.vstack([r.displacements for r in check])
    E = np.vstack([r.eta for r in check])
    use = np.flatnonzero(_mechanics_rows(T, E, loaded_n, slack_n) & np.all(np.isfinite(D), axis=1))
    if len(use) > max_rows:
        use = use[np.linspace(0, len(use) - 1, max_rows).astype(int)]
    E_cal = E if check_calibrated is None else np.vstack([r.eta for r in check_calibrated])
    T, D, E, E_cal = T[use], D[use], E[use], E_cal[use]
    loaded = T >= loaded_n
    res_d, res_t = {}, {}
    gravity = run_gravity(check)
    for name, d, Ed in (("base", base, E), ("calibrated", calibrated, E_cal)):
        if not len(use):
            res_d[name] = res_t[name] = float("nan")
            continue
        m = evaluate_rows(d, T, Ed, gravity=gravity)
        r = np.where(loaded & m.converged[:, None], D - m.displacements, np.nan)
        res_d[name] = float(np.sqrt(np.nanmean(r**2))) if np.isfinite(r).any() else float("nan")
        b = ChainModel(d, tol=1e-10, gravity=gravity).solve_displacement_batch(D, eta=friction_eta(Ed), tension_guess=T)
        err = np.where(loaded & b.converged[:, None], np.abs(b.tensions - T), np.nan)
        res_t[name] = float(np.nanmean(err)) if np.isfinite(err).any() else float("nan")
    n = len(use)
    out["tension_from_displacement"] = CheckError(
        "tension_from_displacement", res_t["base"], res_t["calibrated"], n, "N"
    )
    out["displacement_from_tension"] = CheckError(
        "displacement_from_tension", res_d["base"], res_d["calibrated"], n, "mm"
    )
    eb, nb = _ft_moment_error(base, fit, check)
    ec, _ = _ft_moment_error(calibrated, fit, check)
    out["ft_moment"] = CheckError("ft_moment", eb, ec, nb, "N*mm")
    return out


def worse_predictions(errors: dict[str, CheckError], rel_tol: float = 0.01) -> list[CheckError]:
    """The check errors where the calibrated design is worse than the base design.

    Worse: ``calibrated > base * (1 + rel_tol) + abs_tol`` (``abs_tol`` from
    :data:`PREDICTIONS`), or a calibrated error that is not finite where the base's is (the
    calibrated model failed to converge on the check rows).
    """
    bad = []
    for e in errors.values():
        tol = PREDICTIONS[e.key][2]
        if np.isfinite(e.base) and (not np.isfinite(e.calibrated) or e.calibrated > e.base * (1.0 + rel_tol) + tol):
            bad.append(e)
    return bad
