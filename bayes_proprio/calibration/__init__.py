"""Calibration of a robot design from recorded, contact-free sessions (paper Sec. III).

The paper calibrates its robot before the experiments: the friction coefficient, the NiTi
austenite fraction ``xi`` against the bending angle ("reverse calibration"), and a spline that
compensates the cable elongation and the transmission compliance (its Fig. 3c).  This package
does the same from session files, by least squares with the chain model, one module per step:

* :mod:`.data` - sessions cleaned (flagged samples dropped and counted), resampled, with the
  friction state of every cable and the static poses;
* :mod:`.ft` - step 1: F/T bias per session, cable offsets from the F/T moment, robot mass;
* :mod:`.friction` - step 2: ``mu`` from the pull/release hysteresis (capstan), its
  identifiability (a reversal);
* :mod:`.stiffness` - step 3: ``k_E`` (a factor on ``E_A``, ``E_M``) and ``xi(bend)`` from a
  tracked tip;
* :mod:`.compliance` - step 4: the per-cable compliance table (encoder minus model against
  tension), monotone and non-negative (or bounded by the nominal stretch);
* :mod:`.quantisation` - the load cells' hold means corrected for their quantisation;
* :mod:`.validation` - every session split in time into fit and check parts; each prediction's
  error on the check part with the base and the calibrated design;
* :mod:`.presliding` - the friction states from the estimators' Dahl turnover, and each
  cable's pre-sliding length ``x_ps``;
* :mod:`.steps` - steps 2, 3, 4b and 5 and the ledger of what each identified;
* :mod:`.run` - :func:`calibrate` (all of it, the calibrated TOML and the report);
  :mod:`.cli` - :func:`cli_calibrate` (the ``bayes-proprio calibrate`` command);
* :mod:`.report`, :mod:`.toml_edit`, :mod:`.params`, :mod:`.evaluate` - helpers.

See ``docs/calibration.md`` for what each kind of data can identify.
"""

from __future__ import annotations

from .cli import add_arguments, build_parser, cli_calibrate, run_cli
from .compliance import ComplianceFit, fit_compliance
from .data import CalibrationDataError, CalibrationRun, prepare_session
from .friction import (
    FrictionFit,
    capstan_estimate,
    fit_friction_displacement,
    mean_wrap,
    reversal_check,
)
from .ft import FTFit, fit_ft
from .params import Params, apply_params, base_params
from .report import write_calibration_report
from .result import CalibrationResult, Quantity, summary_text
from .run import calibrate
from .stiffness import BendingFit, fit_bending
from .toml_edit import calibrated_toml

__all__ = [
    "BendingFit",
    "CalibrationDataError",
    "CalibrationResult",
    "CalibrationRun",
    "ComplianceFit",
    "FTFit",
    "FrictionFit",
    "Params",
    "Quantity",
    "add_arguments",
    "apply_params",
    "base_params",
    "build_parser",
    "calibrate",
    "calibrated_toml",
    "capstan_estimate",
    "cli_calibrate",
    "fit_bending",
    "fit_compliance",
    "fit_friction_displacement",
    "fit_ft",
    "mean_wrap",
    "prepare_session",
    "reversal_check",
    "run_cli",
    "summary_text",
    "write_calibration_report",
]
