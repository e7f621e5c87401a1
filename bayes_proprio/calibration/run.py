"""The whole calibration: sessions in, a calibrated design (TOML) and a report out.

:func:`calibrate` runs the steps in the order in which each one's result is needed by the next:

1. :func:`~.ft.fit_ft` - F/T bias per session and the cable offsets from the F/T moment
   (static poses);
2. and 3. with a tracked tip, :func:`~.stiffness.fit_bending` - ``k_E``, ``mu`` per cable and
   ``xi(bend)`` from the tip pose; without one, :func:`~.friction.fit_friction_displacement` -
   ``mu`` from the displacement hysteresis (``k_E`` and ``xi`` stay at the base values);
4. :func:`~.compliance.fit_compliance` - each cable's compliance table (monotone,
   non-negative; or bounded by the nominal stretch) against the calibrated mechanics; without
   a tracker, where the encoder reads less than the model (no compliance explains it),
   :func:`~.friction.fit_friction_displacement` again with ``fit_stiffness``: ``k_E`` as the
   combination ``d^2/EI`` the data fix, jointly with ``mu``, the compliance kept at its base
   value (the two cannot be separated without a tracker);
5. with a gravity direction, :func:`~.ft.fit_ft` again for the robot's mass (it needs the shapes).

Every session is split in time (:mod:`.validation`): the fits see its fit part; the base and the
calibrated design are then compared on the held-out check part (tension from displacement,
displacement from tension, the F/T moment), and a design worse on any of them is not written
unless ``force`` (:attr:`~.result.CalibrationResult.refused`).

Every quantity is either *identified* (fitted, written into the design, reported with its
standard error) or *not identified* (kept at the base value, with the reason: what the data
lack and how to record it).  ``strict=True`` turns any unidentified quantity into a
:class:`~.data.CalibrationDataError`.  Bad data (wrong number of cables, a stream mostly
flagged, too short) are always an error.

Standard errors are ``s^2 (J^T J)^-1`` of each least-squares fit; rows close in time share the
model's error, so they are optimistic (use them to compare, the residual plots to judge).
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..design import RobotDesign, loads_design, resolve_design
from ..models.friction import FRICTION_RULES
from .compliance import COMPLIANCE_LAWS, fit_compliance
from .data import CalibrationDataError, CalibrationRun, prepare_session, run_gravity
from .evaluate import evaluate_rows
from .friction import (
    _mechanics_rows,
)
from .ft import FTFit, fit_ft
from .params import base_params
from .presliding import turnover_of, with_turnover
from .report import write_calibration_report
from .result import CalibrationResult, Quantity
from .steps import Ledger, StepOptions, d2_over_ei, fit_mass, stiffness_and_friction
from .stiffness import BendingFit
from .toml_edit import calibrated_toml
from .validation import check_errors, split_run, worse_predictions

__all__ = ["calibrate"]

#: F/T force residual of a static pose above which a contact is suspected [N] (about 2 g; the
#: Nano17 noise averaged over a pose is below 1e-3 N).
CONTACT_RESIDUAL_N = 0.02


def _resolve_base(base_design: RobotDesign | str | Path | None, runs_first_toml: str | None) -> RobotDesign:
    if isinstance(base_design, RobotDesign):
        return base_design
    if base_design is None:
        if not runs_first_toml:
            raise CalibrationDataError("no base design given and the first session stores none; pass --base")
        return loads_design(runs_first_toml, "<session design_toml>")
    return resolve_design(base_design)


def calibrate(
    paths: Sequence[str | Path],
    base_design: RobotDesign | str | Path | None = None,
    out_toml: str | Path | None = None,
    report_dir: str | Path | None = None,
    *,
    strict: bool = False,
    fit_xi: bool = True,
    fit_offsets: bool = True,
    gravity: Sequence[float] | None = None,
    grid_hz: float = 100.0,
    settle_mm: float = 0.05,
    loaded_n: float = 0.5,
    max_bad_fraction: float = 0.25,
    n_xi_knots: int = 3,
    n_compliance_knots: int = 6,
    overwrite: bool = True,
    check_fraction: float = 0.3,
    n_segments: int = 4,
    force: bool = False,
    keep_without_tracker: str = "stiffness",
    friction_rule: str = "dahl",
    fit_presliding: bool = False,
    use_gravity: bool = True,
    compliance_law: str = "nonnegative",
) -> CalibrationResult:
    """Calibrate a robot design from contact-free calibration sessions.

    Parameters
    ----------
    paths : sequence of str or Path
        Session files (free-bending cycles, no contact).  One bias is fitted per session.
    base_design : RobotDesign, preset name or TOML path, optional
        The design to calibrate (default: the one stored in the first session).
    out_toml : str or Path, optional
        Where to write the calibrated design.
    report_dir : str or Path, optional
        Folder for the report (HTML, text, JSON, PNG plots).
    strict : bool
        Raise :class:`~.data.CalibrationDataError` if any quantity cannot be identified.
    fit_xi : bool
        Fit the austenite law (needs a tracked tip and a range of bends).
    fit_offsets : bool
        Fit the cable offsets from the F/T moment.
    gravity : sequence of 3 floats, optional
        Gravity direction in the F/T sensor frame: also fit the robot's mass.
    grid_hz, settle_mm, max_bad_fraction
        See :func:`~.data.prepare_session`.
    loaded_n : float
        Tension above which a cable counts as loaded [N].
    n_xi_knots, n_compliance_knots : int
        Knots of the fitted tables.
    overwrite : bool
        Replace an existing ``out_toml``.
    check_fraction, n_segments : float, int
        Held-out validation (:mod:`.validation`): the last ``check_fraction`` of each of
        ``n_segments`` equal time segments of every session is kept out of the fit and used to
        compare the calibrated design with the base design.
    keep_without_tracker : {"compliance", "stiffness"}
        Without a tracked tip EI and the cable compliance cannot be separated; which keeps its
        base value when the encoder reads less than the model.  ``"stiffness"`` (default): EI
        stays at the base (a datasheet modulus), the monotone compliance is fitted and ``mu`` is
        relative to the base EI; the held-out check sees only cable-side predictions, so it
        cannot validate a changed EI, and this choice leaves the shape predicted from the
        tensions as the base's.  ``"compliance"``: ``k_E`` is fitted as the combination
        ``d^2/EI`` (jointly with ``mu``), which keeps a wrong EI out of ``mu`` but moves the
        shape (``docs/calibration.md`` has both, measured).
    friction_rule : {"dahl", "sign"}
        How each row's friction state follows from the encoder history: the estimators' Dahl
        turnover with the cable's pre-sliding length (:mod:`.presliding`, default), or the
        stick-slip labels (saturated +-1 after a settle travel, unknown in between; a twin whose
        friction flips at once).
    fit_presliding : bool
        With ``"dahl"`` and no tracked tip, fit each cable's ``x_ps`` with its ``mu``
        (:func:`~.presliding.fit_turnover`).  Off by default: without a tracker ``x_ps`` trades
        with the errors of ``EI`` and of the cable modulus and takes ``mu`` with it
        (``docs/calibration.md``); the base ``x_ps`` is then kept.
    use_gravity : bool
        Load the sessions' gravity (``calibration_json``: ``gravity_m_s2``, or ``gravity_dir``
        and ``g``; :func:`~bayes_proprio.models.rig.session_gravity`) into the chain every step
        fits with, as ``filter`` and ``smooth`` do: the chain then carries the design's weight
        (its disk masses and backbone density), and the F/T fit subtracts the weight's wrench
        change from the tare's state (:func:`~.ft.known_weight`).  Default True; False fits
        without gravity.  Sessions that state different gravities are an error.
    compliance_law : {"nonnegative", "stretch"}
        The bound on each cable's compliance table (:func:`~.compliance.fit_compliance`):
        ``"nonnegative"`` (default) keeps the table itself non-negative and non-decreasing;
        ``"stretch"`` keeps the cable's total stretch so, and a cable stiffer than nominal gets
        a negative table.  Without a tracker either table also takes the error of ``EI``
        (``docs/calibration.md`` has both, measured).
    force : bool
        Write ``out_toml`` even when the calibrated design predicts the check part worse than
        the base design (a warning goes into the design's notes).  Without it such a design is
        not written and :attr:`CalibrationResult.refused` says why, with the figures.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationDataError
        Bad or insufficient data (the message says what is missing), or with ``strict`` an
        unidentified quantity.
    """
    if keep_without_tracker not in ("compliance", "stiffness"):
        raise CalibrationDataError(
            f"keep_without_tracker must be 'compliance' or 'stiffness', got {keep_without_tracker!r}"
        )
    if compliance_law not in COMPLIANCE_LAWS:
        raise CalibrationDataError(
            f"compliance_law must be one of {', '.join(COMPLIANCE_LAWS)}, got {compliance_law!r}: 'stretch' bounds "
            "the cable's total stretch, 'nonnegative' the table itself"
        )
    if friction_rule not in FRICTION_RULES:
        raise CalibrationDataError(
            f"friction_rule must be one of {', '.join(FRICTION_RULES)}, got {friction_rule!r}: 'dahl' turns "
            "the friction over with the cable's pre-sliding length (the estimators' rule), 'sign' flips it at once"
        )
    paths = [Path(p) for p in paths]
    if not paths:
        raise CalibrationDataError("no session files given; pass one or more calibration sessions")
    if out_toml is not None and Path(out_toml).exists() and not overwrite:
        raise CalibrationDataError(f"{out_toml} exists; pass overwrite=True (drop --no-overwrite) to replace it")
    from ..progress import bar
    from ..session import read_session

    sessions = [read_session(p, truth=False) for p in paths]
    base = _resolve_base(base_design, sessions[0].design_toml)
    full_runs = [
        prepare_session(
            s,
            base,
            grid_hz=grid_hz,
            settle_mm=settle_mm,
            max_bad_fraction=max_bad_fraction,
            source=str(p),
            use_gravity=use_gravity,
        )
        for s, p in bar(list(zip(sessions, paths)), desc="calibrate: sessions", unit="session")
    ]
    xps0 = np.array([c.presliding for c in base.cables], float)
    if friction_rule == "dahl":
        full_runs = [with_turnover(r, turnover_of(base, xps0)) for r in full_runs]
    parts = [split_run(r, check_fraction, n_segments) for r in full_runs]
    runs = [f for f, _ in parts]  # every fit below sees the fit part only
    check_runs = [c for _, c in parts]
    base_check_runs = check_runs  # with the base design's friction states
    nc = base.n_cables
    names = [c.name for c in base.cables]
    p = base_params(base)
    led = Ledger(base, p)
    add, quantities, warnings = led.add, led.quantities, led.warnings

    for r in full_runs:
        for sq in r.quality.values():
            if sq.bad:
                warnings.append(f"{r.source}: {sq.describe()}")
        warnings.extend(r.notes)
    gravity_chain = run_gravity(full_runs)
    if gravity_chain is not None and not (np.any(base.disk_masses() > 0.0) or base.material.density > 0.0):
        warnings.append(
            f"the sessions state gravity {gravity_chain.round(4).tolist()} m/s^2, but the base design "
            f"{base.name!r} has no mass (no [disks] mass, material.density 0): the robot's weight is not "
            f"modelled; give the design its disk masses and backbone density"
        )

    # ---- 1. F/T bias and cable offsets
    ft: FTFit | None = None
    has_ft = any(r.quality["wrench"].good > 0 for r in runs)
    if not has_ft:
        reason = (
            "no session has F/T samples (stream 'wrench'); the bias and the offsets need static poses with F/T data"
        )
        add(Quantity("bias", "F/T bias", np.nan, np.nan, np.nan, "N, N*mm", False, reason=reason))
    else:
        try:
            ft = fit_ft(runs, base, p, fit_offsets=fit_offsets)
            add(Quantity("bias", "F/T bias", np.nan, np.nan, np.nan, "N, N*mm", True, f"{ft.n_poses} static poses"))
            worst = float(np.abs(ft.pose_residuals[:, :3]).max()) if ft.n_poses else 0.0
            if worst > CONTACT_RESIDUAL_N:
                warnings.append(
                    f"a static pose's F/T force residual is {worst:.3g} N (more than {CONTACT_RESIDUAL_N:g} N): "
                    f"was there a contact or a hanging weight, or is a tension sensor off? Calibration "
                    f"sessions must be contact-free"
                )
        except CalibrationDataError as exc:
            add(Quantity("bias", "F/T bias", np.nan, np.nan, np.nan, "N, N*mm", False, reason=str(exc)))
    for a in range(nc):
        key, label = f"offset:{a}", f"offset [{names[a]}]"
        if not fit_offsets:
            continue
        if ft is not None and ft.offsets_fitted[a]:
            p.offsets[a] = ft.offsets[a]
            add(
                Quantity(
                    key,
                    label,
                    float(ft.offsets[a]),
                    float(ft.offsets_std[a]),
                    base.cables[a].offset,
                    "mm",
                    True,
                    "F/T moment vs tension",
                )
            )
        else:
            why = next(
                (n for n in (ft.notes if ft else []) if repr(names[a]) in n), "the F/T fit did not run (see 'bias')"
            )
            add(Quantity(key, label, base.cables[a].offset, np.nan, base.cables[a].offset, "mm", False, reason=why))

    opt = StepOptions(
        fit_xi=fit_xi,
        fit_offsets=fit_offsets,
        loaded_n=loaded_n,
        n_xi_knots=n_xi_knots,
        n_compliance_knots=n_compliance_knots,
        check_fraction=check_fraction,
        n_segments=n_segments,
        keep_without_tracker=keep_without_tracker,
        friction_rule=friction_rule,
        fit_presliding=fit_presliding,
    )
    # ---- 2, 3. stiffness, xi and friction
    bending, friction, runs, check_runs = stiffness_and_friction(led, runs, full_runs, check_runs, opt)

    # ---- 4. compliance
    comp = fit_compliance(runs, base, p, n_knots=n_compliance_knots, loaded_n=loaded_n, law=compliance_law)
    for a in range(nc):
        key, label = f"compliance:{a}", f"compliance at {comp.tension_range[a, 1]:.3g} N [{names[a]}]"
        table = comp.tables[a]
        if table is not None:
            p.compliance[a] = table
            c_end = float(np.interp(comp.tension_range[a, 1], table[:, 0], table[:, 1]))
            add(
                Quantity(
                    key,
                    label,
                    c_end,
                    np.nan,
                    0.0,
                    "mm",
                    True,
                    f"encoder minus model, {comp.tension_range[a, 0]:.3g}-"
                    f"{comp.tension_range[a, 1]:.3g} N (equivalent cable modulus factor "
                    f"{comp.modulus_factor[a]:.4g})",
                )
            )
        else:
            why = next((n for n in comp.notes if f"cable {names[a]!r}" in n), "not fitted")
            add(Quantity(key, f"compliance [{names[a]}]", 0.0, np.nan, 0.0, "mm", False, reason=why))

    # ---- 4b. no tracker and an encoder that reads less than the model: d^2/EI with mu
    friction = d2_over_ei(led, runs, comp, bending, friction, opt)

    # ---- 5. the robot's mass (it needs the calibrated shapes)
    mass = fit_mass(led, runs, ft, gravity, fit_offsets) if gravity is not None else float("nan")

    missing = {q.key: q.reason for q in quantities if not q.identified}
    if strict and missing:
        raise CalibrationDataError(
            "the data could not identify: " + "; ".join(f"[{k}] {v}" for k, v in missing.items())
        )

    identified = {q.key: q.identified for q in quantities}
    summary = _notes_summary(quantities, paths)
    header = (
        f"Calibrated by bayes-proprio calibrate on {_dt.datetime.now(_dt.UTC).isoformat(timespec='seconds')}\n"
        f"from {', '.join(str(x) for x in paths)}; base design {base.name} ({base.source})."
    )
    text = calibrated_toml(base, p, identified, summary, header)
    design = loads_design(text, str(out_toml) if out_toml else "<calibrated design>")
    metrics = _metrics(runs, base, design, bending, ft)
    check = check_errors(runs, base_check_runs, base, design, loaded_n=loaded_n, check_calibrated=check_runs)
    worse = worse_predictions(check)
    refused = ""
    if worse:
        figures = "; ".join(e.describe() for e in worse)
        msg = f"the calibrated design predicts its held-out check data worse than the base design ({figures})"
        if force:
            warnings.append(msg + "; written anyway (--force)")
            summary += f"\nWARNING: written with --force although {msg}."
            text = calibrated_toml(base, p, identified, summary, header)
            design = loads_design(text, str(out_toml) if out_toml else "<calibrated design>")
        else:
            refused = msg + ("; the design was NOT written (pass --force to write it anyway)" if out_toml else "")
    result = CalibrationResult(
        design=design,
        toml=text,
        base=base,
        params=p,
        quantities=quantities,
        bias=dict(ft.bias) if ft else {},
        mass_g=mass,
        ft=ft,
        bending=bending,
        friction=friction,
        compliance=comp,
        metrics=metrics,
        runs=full_runs,
        warnings=warnings,
        check=check,
        refused=refused,
    )
    if out_toml is not None and not refused:
        out = Path(out_toml)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        result.out_toml = out
    if report_dir is not None:
        result.report = write_calibration_report(result, report_dir)
    return result


def _notes_summary(quantities: list[Quantity], paths: list[Path]) -> str:
    lines = [f"Calibration ({len(paths)} session(s)):"]
    for q in quantities:
        if q.key in ("bias",):
            continue
        if q.identified:
            sd = f" +- {q.std:.2g}" if np.isfinite(q.std) else ""
            lines.append(f"- {q.label}: {q.value:.6g}{sd} {q.unit} (base {q.base:.6g}; from {q.source})")
        else:
            lines.append(f"- {q.label}: NOT IDENTIFIED, base value kept ({q.reason})")
    return "\n".join(lines)


def _metrics(
    runs: list[CalibrationRun], base: RobotDesign, design: RobotDesign, bending: BendingFit | None, ft: FTFit | None
) -> dict[str, Any]:
    """Before/after figures on the calibration data."""
    out: dict[str, Any] = {}
    if bending is not None:
        out["tip_err_mm"] = {"base": bending.tip_err_before, "calibrated": bending.tip_err_after}
        out["tip_angle_err_deg"] = {
            "base": float(np.degrees(bending.angle_err_before)),
            "calibrated": float(np.degrees(bending.angle_err_after)),
        }
    T = np.vstack([r.tensions for r in runs])
    D = np.vstack([r.displacements for r in runs])
    E = np.vstack([r.eta for r in runs])
    use = np.flatnonzero(_mechanics_rows(T, E, 0.5, 0.15))
    if len(use):
        use = use[np.linspace(0, len(use) - 1, min(len(use), 400)).astype(int)]
        T, D, E = T[use], D[use], E[use]
        loaded = T >= 0.5
        gravity = run_gravity(runs)
        res = {}
        for name, d in (("base", base), ("calibrated", design)):
            m = evaluate_rows(d, T, E, gravity=gravity)
            r = np.where(loaded & m.converged[:, None], D - m.displacements, np.nan)
            res[name] = float(np.sqrt(np.nanmean(r**2)))
        out["displacement_rms_mm"] = res
        # the paper's check of the displacement compensation: tensions predicted from displacements
        from ..mechanics.chain import ChainModel

        res = {}
        for name, d in (("base", base), ("calibrated", design)):
            b = ChainModel(d, tol=1e-10, gravity=gravity).solve_displacement_batch(
                D, eta=np.where(np.isfinite(E), E, 0.0), tension_guess=T
            )
            err = np.where(loaded & b.converged[:, None], np.abs(b.tensions - T), np.nan)
            res[name] = float(np.nanmean(err))
        out["tension_err_N"] = res
    if ft is not None:
        out["ft_rms"] = {"base": ft.rms_before.tolist(), "calibrated": ft.rms_after.tolist()}
    return out
