"""The calibration's steps after the F/T fit, and the ledger of the quantities they identify.

:func:`~.run.calibrate` runs them in order (see its module docstring): :func:`stiffness_and_friction`
(steps 2 and 3: with a tracked tip ``k_E``, ``mu`` and ``xi(bend)``; without one ``mu`` and,
optionally, ``x_ps`` from the displacement hysteresis), the compliance (in :mod:`.run`),
:func:`d2_over_ei` (step 4b: without a tracker, ``k_E`` as the combination ``d^2/EI`` when the
encoder reads less than the model) and :func:`fit_mass` (step 5).  Each records what it
identified, or why not, in a :class:`Ledger`, which also puts a quantity too poorly determined to
use back to its base value.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..design import RobotDesign
from .compliance import ComplianceFit
from .data import CalibrationDataError, CalibrationRun
from .friction import FrictionFit, _mechanics_rows, fit_friction_displacement, reversal_check
from .ft import FTFit, fit_ft
from .params import Params
from .presliding import PreslidingFit, fit_turnover
from .result import Quantity
from .stiffness import BendingFit, fit_bending

__all__ = ["Ledger", "StepOptions", "d2_over_ei", "fit_mass", "stiffness_and_friction"]

#: A fitted quantity whose standard error exceeds this fraction of its value is not written.
MAX_RELATIVE_STD = 0.25
#: Mean tip error of the calibrated model above which the fit is suspect [mm] (or three times the
#: tracker noise if larger).
MODEL_MISS_MM = 0.2


@dataclass(frozen=True)
class StepOptions:
    """The settings of the steps (the keyword arguments of :func:`~.run.calibrate` of the same names)."""

    fit_xi: bool = True
    fit_offsets: bool = True
    loaded_n: float = 0.5
    n_xi_knots: int = 3
    n_compliance_knots: int = 6
    check_fraction: float = 0.3
    n_segments: int = 4
    keep_without_tracker: str = "stiffness"
    friction_rule: str = "dahl"
    fit_presliding: bool = False


@dataclass
class Ledger:
    """The quantities recorded so far, the values ``p`` they set, and the warnings.

    Attributes
    ----------
    base : RobotDesign
    p : Params
        The calibrated values (changed by the steps).
    quantities : list of Quantity
    warnings : list of str
    """

    base: RobotDesign
    p: Params
    quantities: list[Quantity] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def add(self, q: Quantity) -> None:
        """Record a quantity; a fit too poorly determined to use is put back to the base value."""
        if (
            q.identified
            and q.key not in ("bias", "mass")
            and np.isfinite(q.std)
            and np.isfinite(q.value)
            and q.value != 0
            and q.std > MAX_RELATIVE_STD * abs(q.value)
        ):
            q = Quantity(
                q.key,
                q.label,
                q.base,
                q.std,
                q.base,
                q.unit,
                False,
                reason=f"{q.label} is poorly determined: {q.value:.4g} +- {q.std:.2g} "
                f"(more than {MAX_RELATIVE_STD:.0%}); record more, and more varied, data",
            )
            _reset(self.p, self.base, q.key)
        self.quantities.append(q)


def stiffness_and_friction(
    led: Ledger,
    runs: list[CalibrationRun],
    full_runs: list[CalibrationRun],
    check_runs: list[CalibrationRun],
    opt: StepOptions,
) -> tuple[BendingFit | None, FrictionFit | None, list[CalibrationRun], list[CalibrationRun]]:
    """Steps 2 and 3 (module docstring).

    Returns
    -------
    (BendingFit or None, FrictionFit or None, fit parts, check parts)
        The parts come back with the fitted ``x_ps``'s friction states when it was fitted.
    """
    base, p, add, warnings = led.base, led.p, led.add, led.warnings
    nc, names = base.n_cables, [c.name for c in base.cables]
    fit_xi, loaded_n, n_xi_knots = opt.fit_xi, opt.loaded_n, opt.n_xi_knots
    n_compliance_knots, keep_without_tracker = opt.n_compliance_knots, opt.keep_without_tracker
    friction_rule, fit_presliding = opt.friction_rule, opt.fit_presliding
    check_fraction, n_segments = opt.check_fraction, opt.n_segments
    xps0 = np.array([c.presliding for c in base.cables], float)
    bending: BendingFit | None = None
    friction: FrictionFit | None = None
    xi0 = float(base.material.austenite(0.0))
    tip_reason = (
        "no tracked tip pose (stream 'tip_pose') in any session: without it EI is collinear with the cable "
        "compliance (and, without the F/T offsets, with the cable offset d: the tension-displacement curve "
        "sees d^2/EI); record a free-bending cycle with the tracker on"
    )
    if any(r.tip is not None and len(r.tip) for r in runs):
        try:
            bending = fit_bending(runs, base, p, fit_xi=fit_xi, n_xi_knots=n_xi_knots, loaded_n=loaded_n)
        except CalibrationDataError as exc:
            tip_reason = str(exc)
    if bending is not None:
        floor = max(MODEL_MISS_MM, 3.0 * (np.nanmax([r.tip_noise_mm for r in runs] + [0.0]) or 0.0))
        if bending.tip_err_after > floor:
            warnings.append(
                f"the calibrated model still misses the tracked tip by {bending.tip_err_after:.3g} mm on "
                f"average (more than {floor:.3g} mm): a contact or a load during calibration, a tracker "
                f"registration error, or a robot the design does not describe"
            )
        for a in range(nc):
            if bending.mu_fitted[a]:
                p.mu[a] = bending.mu[a]
                add(
                    Quantity(
                        f"mu:{a}",
                        f"friction mu [{names[a]}]",
                        float(bending.mu[a]),
                        float(bending.mu_std[a]),
                        base.cables[a].friction,
                        "-",
                        True,
                        f"tracked tip, pull/release hysteresis (capstan closed form {bending.capstan[a]:.3g})",
                    )
                )
            else:
                why = next((n for n in bending.notes if n.startswith(f"mu of cable {names[a]!r}")), "no reversal")
                add(
                    Quantity(
                        f"mu:{a}",
                        f"friction mu [{names[a]}]",
                        base.cables[a].friction,
                        np.nan,
                        base.cables[a].friction,
                        "-",
                        False,
                        reason=why,
                    )
                )
        caveat = "" if bending.mu_fitted.all() else " (a cable's mu was not identified: k_E absorbs its error)"
        p.stiffness = bending.stiffness
        add(
            Quantity(
                "stiffness",
                "stiffness factor k_E (on E_A, E_M)",
                bending.stiffness,
                bending.stiffness_std,
                1.0,
                "-",
                True,
                "tracked tip pose" + caveat,
            )
        )
        if fit_xi:
            if bending.xi is not None and bending.xi_std is not None:
                p.xi = bending.xi
                add(
                    Quantity(
                        "xi",
                        "austenite law xi(bend)",
                        float(bending.xi[-1, 1]),
                        float(bending.xi_std[-1]),
                        float(base.material.austenite(bending.xi[-1, 0])),
                        "- (at the largest bend)",
                        True,
                        f"tracked tip, flexure bends 0-{bending.max_bend:.3g} rad",
                    )
                )
            else:
                why = next((n for n in bending.notes if n.startswith("xi(bend)")), "xi(bend) not fitted")
                add(Quantity("xi", "austenite law xi(bend)", xi0, np.nan, xi0, "-", False, reason=why))
    else:
        add(
            Quantity(
                "stiffness",
                "stiffness factor k_E (on E_A, E_M)",
                1.0,
                np.nan,
                1.0,
                "-",
                False,
                reason="EI is unidentifiable: "
                + tip_reason
                + (
                    "; the base EI is kept (keep_without_tracker='stiffness'), so mu is relative to it"
                    if keep_without_tracker == "stiffness"
                    else ""
                ),
            )
        )
        if fit_xi:
            add(
                Quantity(
                    "xi",
                    "austenite law xi(bend)",
                    xi0,
                    np.nan,
                    xi0,
                    "-",
                    False,
                    reason="xi(bend) needs a tracked tip pose over a range of bends: " + tip_reason,
                )
            )
        T = np.vstack([r.tensions for r in runs])
        D = np.vstack([r.displacements for r in runs])
        E = np.vstack([r.eta for r in runs])
        use = _mechanics_rows(T, E, loaded_n, 0.15)
        checks = reversal_check(base, T[use], D[use], E[use], loaded_n=loaded_n)
        ok = [a for a in range(nc) if checks[a].ok]
        xfit = None
        if ok and friction_rule == "dahl" and fit_presliding:
            xfit, friction, runs, check_runs = fit_turnover(
                full_runs,
                base,
                xps0,
                ok,
                lambda rs: fit_friction_displacement(rs, base, p, ok, loaded_n=loaded_n, n_knots=n_compliance_knots),
                check_fraction,
                n_segments,
            )
            p.presliding = xfit.presliding_mm.copy()
        elif ok:
            friction = fit_friction_displacement(runs, base, p, ok, loaded_n=loaded_n, n_knots=n_compliance_knots)
        for a in range(nc):
            if friction_rule == "dahl":
                add(_presliding_quantity(base, a, xfit, checks[a].reason, fit_presliding))
            if friction is not None and a in ok:
                p.mu[a] = friction.mu[a]
                add(
                    Quantity(
                        f"mu:{a}",
                        f"friction mu [{names[a]}]",
                        float(friction.mu[a]),
                        float(friction.mu_std[a]),
                        base.cables[a].friction,
                        "-",
                        True,
                        "displacement hysteresis, a monotone compliance projected out "
                        "(no tip pose: relative to the base EI)",
                    )
                )
            else:
                add(
                    Quantity(
                        f"mu:{a}",
                        f"friction mu [{names[a]}]",
                        base.cables[a].friction,
                        np.nan,
                        base.cables[a].friction,
                        "-",
                        False,
                        reason=checks[a].reason,
                    )
                )
    return bending, friction, runs, check_runs


def d2_over_ei(
    led: Ledger,
    runs: list[CalibrationRun],
    comp: ComplianceFit,
    bending: BendingFit | None,
    friction: FrictionFit | None,
    opt: StepOptions,
) -> FrictionFit | None:
    """Step 4b (module docstring); returns the friction fit that holds (the joint one if it ran)."""
    base, p, quantities = led.base, led.p, led.quantities
    nc, names = base.n_cables, [c.name for c in base.cables]
    loaded_n, n_compliance_knots, keep_without_tracker = opt.loaded_n, opt.n_compliance_knots, opt.keep_without_tracker
    less = [
        a for a in range(nc) if any(n.startswith(f"cable {names[a]!r}: the encoder reads less") for n in comp.notes)
    ]
    if bending is None and friction is not None and less and keep_without_tracker == "compliance":
        ok = [a for a in range(nc) if friction.fitted[a]]
        for a in less:
            p.compliance[a] = None  # the base compliance, while the slope is fitted
        fk = fit_friction_displacement(
            runs, base, p, ok, loaded_n=loaded_n, n_knots=n_compliance_knots, fit_stiffness=True
        )
        friction = fk
        p.stiffness = fk.stiffness
        d_txt = ", ".join(
            f"d^2/EI [{names[a]}] = {(p.offsets[a] / base.cables[a].offset) ** 2 / fk.stiffness:.4g} "
            f"x the base design's"
            for a in ok
        )
        for i, q in enumerate(quantities):
            a = int(q.key.split(":")[1]) if ":" in q.key else -1
            if q.key == "stiffness":
                quantities[i] = Quantity(
                    "stiffness",
                    "stiffness factor k_E (on E_A, E_M)",
                    fk.stiffness,
                    fk.stiffness_std,
                    1.0,
                    "-",
                    True,
                    "tension-displacement slope with the F/T offsets held: the data fix the "
                    f"combination d^2/EI ({d_txt}), not EI apart from the compliance, which "
                    "keeps its base value",
                )
            elif q.key.startswith("mu:") and a in ok:
                p.mu[a] = fk.mu[a]
                quantities[i] = dataclasses.replace(
                    q,
                    value=float(fk.mu[a]),
                    std=float(fk.mu_std[a]),
                    source="displacement hysteresis, jointly with d^2/EI",
                )
            elif q.key.startswith("compliance:") and a in less:
                quantities[i] = Quantity(
                    q.key,
                    f"compliance [{names[a]}]",
                    0.0,
                    np.nan,
                    0.0,
                    "mm",
                    False,
                    reason=f"cable {names[a]!r}: the encoder reads less than the model, which "
                    "no compliance explains; without a tracked tip the cable compliance "
                    "cannot be separated from EI, so EI (as d^2/EI) was fitted and the "
                    "compliance keeps its base value; record a free-bending cycle with "
                    "the tracker on to identify both",
                )
    return friction


def fit_mass(
    led: Ledger, runs: list[CalibrationRun], ft: FTFit | None, gravity: Sequence[float] | None, fit_offsets: bool
) -> float:
    """Step 5 (module docstring): the robot's mass [g] (NaN if not identified); updates ``ft``'s bias."""
    base, p, add, quantities = led.base, led.p, led.add, led.quantities
    mass = float("nan")
    if gravity is not None:
        if ft is None:
            add(
                Quantity(
                    "mass",
                    "robot mass",
                    np.nan,
                    np.nan,
                    np.nan,
                    "g",
                    False,
                    reason="the robot's mass needs the F/T fit, which did not run (see 'bias')",
                )
            )
        else:
            try:
                ftm = fit_ft(runs, base, p, fit_offsets=fit_offsets, gravity=np.asarray(gravity, float))
                ok_m = (
                    np.isfinite(ftm.mass_g)
                    and np.isfinite(ftm.mass_std_g)
                    and ftm.mass_std_g <= max(MAX_RELATIVE_STD * abs(ftm.mass_g), 0.05)
                )
                if ok_m:
                    mass = ftm.mass_g
                    ft.bias.update(ftm.bias)
                    ft.bias_std.update(ftm.bias_std)
                    for a in np.flatnonzero(ftm.offsets_fitted).tolist():
                        p.offsets[a] = ftm.offsets[a]
                        i = next(i for i, q in enumerate(quantities) if q.key == f"offset:{a}")
                        quantities[i] = dataclasses.replace(
                            quantities[i],
                            value=float(ftm.offsets[a]),
                            std=float(ftm.offsets_std[a]),
                            source="F/T moment vs tension, with the weight",
                        )
                    add(
                        Quantity(
                            "mass",
                            "robot mass",
                            mass,
                            ftm.mass_std_g,
                            np.nan,
                            "g",
                            True,
                            "F/T weight moment across static poses",
                        )
                    )
                else:
                    why = next(
                        (n for n in ftm.notes if "mass" in n),
                        f"the robot's mass is unidentifiable: the fit gives {ftm.mass_g:.3g} +- "
                        f"{ftm.mass_std_g:.2g} g, its weight moment is collinear with the cable offsets' "
                        f"(the centre of mass moves with the pulled cable's tension); hold co-contracted "
                        f"poses too (several cables pulled, robot straight) or pass --no-offsets",
                    )
                    add(Quantity("mass", "robot mass", np.nan, np.nan, np.nan, "g", False, reason=why))
            except CalibrationDataError as exc:
                add(Quantity("mass", "robot mass", np.nan, np.nan, np.nan, "g", False, reason=str(exc)))
    return mass


def _reset(p: Params, base: RobotDesign, key: str) -> None:
    """Put one quantity of ``p`` back to the base design's value."""
    if key == "stiffness":
        p.stiffness = 1.0
    elif key == "xi":
        p.xi = None
    elif ":" in key:
        kind, index = key.split(":")
        a = int(index)
        if kind == "mu":
            p.mu[a] = base.cables[a].friction
        elif kind == "offset":
            p.offsets[a] = base.cables[a].offset
        elif kind == "compliance":
            p.compliance[a] = None
        elif kind == "presliding" and p.presliding is not None:
            p.presliding[a] = base.cables[a].presliding


def _presliding_quantity(
    base: RobotDesign, a: int, xfit: PreslidingFit | None, reversal_reason: str, fit_presliding: bool
) -> Quantity:
    """The quantity ``presliding:<a>``: fitted, or the base value with why not."""
    c = base.cables[a]
    key, label = f"presliding:{a}", f"pre-sliding length x_ps [{c.name}]"
    if xfit is not None and xfit.fitted[a]:
        n = len(xfit.scan.get(a, []))
        return Quantity(
            key,
            label,
            float(xfit.presliding_mm[a]),
            np.nan,
            c.presliding,
            "mm",
            True,
            f"Dahl turnover of the displacement hysteresis, jointly with mu ({n} trial lengths)",
        )
    why = (
        "not fitted (fit_presliding=False): without a tracked tip x_ps trades with the errors of EI and "
        "of the cable modulus; the base value is kept"
        if not fit_presliding
        else f"x_ps of cable {c.name!r} needs the same reversal as its mu: {reversal_reason}"
        if reversal_reason
        else f"x_ps of cable {c.name!r} is not fitted"
    )
    return Quantity(key, label, c.presliding, np.nan, c.presliding, "mm", False, reason=why)
