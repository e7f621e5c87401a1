"""What a calibration found: the calibrated quantities and the result of :func:`~.run.calibrate`.

:class:`Quantity` is one calibrated value with its standard error and where it came from;
:class:`CalibrationResult` holds the calibrated design, the step results and the before/after
metrics; :func:`summary_text` is its plain-text summary (the report, :mod:`.report`, writes it
with the figures).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..design import RobotDesign
from .compliance import ComplianceFit
from .data import CalibrationRun
from .friction import FrictionFit
from .ft import FTFit
from .params import Params
from .stiffness import BendingFit

if TYPE_CHECKING:  # pragma: no cover
    from .validation import CheckError

__all__ = ["CalibrationResult", "Quantity", "format_value", "summary_text"]


@dataclass(frozen=True)
class Quantity:
    """One calibrated quantity.

    Attributes
    ----------
    key : str
        ``"stiffness"``, ``"xi"``, ``"mu:<a>"``, ``"offset:<a>"``, ``"compliance:<a>"``, ``"presliding:<a>"``,
        ``"bias"``, ``"mass"``.
    label : str
        Human-readable name, with the cable's name.
    value, std, base : float
        Calibrated value, its standard error, and the base design's value (NaN where none).
    unit : str
    identified : bool
    source : str
        Which data identified it.
    reason : str
        Why not, when not identified (what to record).
    """

    key: str
    label: str
    value: float
    std: float
    base: float
    unit: str
    identified: bool
    source: str = ""
    reason: str = ""


@dataclass
class CalibrationResult:
    """What :func:`calibrate` found.

    Attributes
    ----------
    design : RobotDesign
        The calibrated design (parsed from :attr:`toml`).
    toml : str
        Its TOML text.
    base : RobotDesign
    params : Params
    quantities : list of Quantity
    bias : dict of str -> ndarray (6,)
        F/T bias per session [N, N*mm] (pass it to the estimator with that session's data).
    mass_g : float
        Robot mass [g] (NaN when not fitted).
    ft, bending, friction, compliance
        The step results (None where a step did not run).
    metrics : dict
        Before/after figures on the calibration data (tip error [mm], displacement residual
        [mm], tension error in displacement mode [N], F/T residual).
    runs : list of CalibrationRun
        The whole sessions (the fits saw only their fit parts, :mod:`.validation`).
    out_toml : Path or None
        Where the design was written (None: not asked for, or refused).
    report : dict of str -> Path
        Files written by the report.
    check : dict of str -> CheckError
        Each prediction's error on the held-out check part, base and calibrated design.
    refused : str
        Non-empty when the calibrated design predicts the check part worse than the base and
        was therefore not written: the reason, with the figures.
    """

    design: RobotDesign
    toml: str
    base: RobotDesign
    params: Params
    quantities: list[Quantity]
    bias: dict[str, np.ndarray]
    mass_g: float
    ft: FTFit | None
    bending: BendingFit | None
    friction: FrictionFit | None
    compliance: ComplianceFit | None
    metrics: dict[str, Any]
    runs: list[CalibrationRun] = field(repr=False)
    warnings: list[str] = field(default_factory=list)
    out_toml: Path | None = None
    report: dict[str, Path] = field(default_factory=dict)
    check: dict[str, CheckError] = field(default_factory=dict)
    refused: str = ""

    @property
    def unidentified(self) -> dict[str, str]:
        """Key -> reason of every quantity the data could not identify."""
        return {q.key: q.reason for q in self.quantities if not q.identified}

    def quantity(self, key: str) -> Quantity:
        for q in self.quantities:
            if q.key == key:
                return q
        raise KeyError(f"no calibrated quantity {key!r}; known: {[q.key for q in self.quantities]}")

    def summary(self) -> str:
        """A plain-text summary: identified values, what was not identified and why, metrics."""
        return summary_text(self)


def format_value(x: float, sd: float = float("nan")) -> str:
    """``x`` with 5 significant digits and ``+- sd`` when ``sd`` is finite; ``-`` for a non-finite ``x``."""
    if not np.isfinite(x):
        return "-"
    return f"{x:.5g}" + (f" +- {sd:.2g}" if np.isfinite(sd) else "")


def summary_text(res: CalibrationResult) -> str:
    """Plain-text summary of a :class:`CalibrationResult`."""
    L = [f"Calibration of {res.base.name} from {len(res.runs)} session(s)", ""]
    L.append("Identified (written into the calibrated design):")
    for q in res.quantities:
        if q.identified and q.key != "bias":
            L.append(
                f"  {q.label:42s} {format_value(q.value, q.std):>22s} {q.unit:8s} "
                f"base {format_value(q.base):>10s}   [{q.source}]"
            )
    if res.params.xi is not None and any(q.key == "xi" and q.identified for q in res.quantities):
        L.append("  xi(bend) table: " + ", ".join(f"{b:.3g} rad -> {x:.3f}" for b, x in res.params.xi))
    for a, tab in enumerate(res.params.compliance):
        if tab is not None:
            L.append(
                f"  compliance [{res.base.cables[a].name}]: "
                + ", ".join(f"{t:.2f} N -> {c * 1e3:.1f} um" for t, c in tab)
            )
    if res.bias:
        L.append("  F/T bias per session [Fx Fy Fz N, Tx Ty Tz N*mm]:")
        noise = res.ft.bias_noise if res.ft is not None else {}
        for src, b in res.bias.items():
            L.append(f"    {src}: " + " ".join(f"{v:+.4f}" for v in b))
            if src in noise:
                L.append(
                    "      its noise (F/T and load cells over the holds): " + " ".join(f"{v:.1e}" for v in noise[src])
                )
    L.append("")
    missing = [q for q in res.quantities if not q.identified]
    if missing:
        L.append("NOT identified (base values kept):")
        for q in missing:
            L.append(f"  {q.label}: {q.reason}")
    else:
        L.append("Every requested quantity was identified.")
    L.append("")
    if res.metrics:
        L.append("Fit part of the data, base design -> calibrated design:")
        for k, v in res.metrics.items():
            if isinstance(v.get("base"), list):
                L.append(f"  {k:22s} " + " ".join(f"{b:.3g}->{c:.3g}" for b, c in zip(v["base"], v["calibrated"])))
            else:
                L.append(f"  {k:22s} {v['base']:.4g} -> {v['calibrated']:.4g}")
    if res.check:
        L.append("")
        L.append("Held-out check data, base design -> calibrated design:")
        for e in res.check.values():
            L.append(f"  {e.label:44s} {e.base:.4g} -> {e.calibrated:.4g} {e.unit} ({e.n} rows)")
    if res.refused:
        L.append("")
        L.append("REFUSED: " + res.refused)
    if res.warnings:
        L.append("")
        L.append("Warnings (data quality, dropped samples):")
        L.extend(f"  {w}" for w in res.warnings)
    return "\n".join(L)
