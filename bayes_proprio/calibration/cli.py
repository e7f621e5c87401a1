"""The ``bayes-proprio calibrate`` command: arguments, exit codes, and the run of :func:`~.run.calibrate`."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ..errors import BayesProprioError
from .run import calibrate

__all__ = ["add_arguments", "build_parser", "cli_calibrate", "run_cli"]


# ------------------------------------------------------------------------------ command line
def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``calibrate`` arguments to ``parser`` (e.g. a subparser of ``bayes-proprio``)."""
    parser.add_argument("sessions", nargs="+", metavar="SESSION", help="calibration session files (.h5)")
    parser.add_argument(
        "--base", default=None, help="design to calibrate: preset name or TOML (default: the first session's)"
    )
    parser.add_argument("--out", required=True, help="calibrated design to write (.toml)")
    parser.add_argument("--report", default=None, metavar="DIR", help="folder for the report (HTML, text, JSON, plots)")
    parser.add_argument("--strict", action="store_true", help="fail (exit 2) if any quantity cannot be identified")
    parser.add_argument("--no-xi", action="store_true", help="do not fit the austenite law xi(bend)")
    parser.add_argument("--no-offsets", action="store_true", help="do not fit the cable offsets from the F/T moment")
    parser.add_argument(
        "--gravity",
        type=float,
        nargs=3,
        default=None,
        metavar=("GX", "GY", "GZ"),
        help="gravity direction in the F/T sensor frame: also fit the robot's mass",
    )
    parser.add_argument(
        "--compliance-law",
        choices=("nonnegative", "stretch"),
        default="nonnegative",
        help="bound of the compliance table: nonnegative (the table itself non-negative and "
        "non-decreasing, default) or stretch (the cable's total stretch)",
    )
    parser.add_argument(
        "--no-session-gravity",
        action="store_true",
        help="fit without the sessions' gravity (calibration_json gravity_m_s2 or gravity_dir): by default "
        "the chain carries the design's weight under it, as filter and smooth do",
    )
    parser.add_argument("--no-overwrite", action="store_true", help="refuse to replace an existing --out file")
    parser.add_argument(
        "--check-fraction",
        type=float,
        default=0.3,
        help="share of every session (the end of each of "
        "its time segments) held out of the fit to check the design (default 0.3)",
    )
    parser.add_argument(
        "--keep",
        choices=("stiffness", "compliance"),
        default="stiffness",
        help="without a tracker, which of EI and the cable compliance keeps its base value when the "
        "encoder reads less than the model (default stiffness; compliance: fit d^2/EI)",
    )
    parser.add_argument(
        "--friction-rule",
        choices=("dahl", "sign"),
        default="dahl",
        help="how the friction turns over after a reversal: dahl (the estimators' pre-sliding rule, "
        "default) or sign (at once, stick-slip labels)",
    )
    parser.add_argument(
        "--fit-presliding",
        action="store_true",
        help="fit each cable's pre-sliding length x_ps with its mu (dahl, no tracker; it trades with EI "
        "and the cable modulus, see docs/calibration.md)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="write the calibrated design even when it predicts the "
        "held-out check data worse than the base (warning in its notes)",
    )
    return parser


DESCRIPTION = (
    "Calibrate a robot design from contact-free calibration sessions (free-bending cycles with reversals, "
    "holds, ideally a tip tracker): F/T bias and cable offsets, friction mu, stiffness EI and the austenite "
    "law xi(bend), cable compliance.  Writes the calibrated design (TOML) and a report that says what the "
    "data could not identify.  Exit codes: 0 all identified, 1 some quantities not identified (base values "
    "kept, listed) or the design predicts its held-out check data worse than the base (not written unless "
    "--force), 2 bad input."
)


def build_parser(prog: str = "bayes-proprio calibrate") -> argparse.ArgumentParser:
    """A stand-alone parser of the ``calibrate`` arguments."""
    return add_arguments(argparse.ArgumentParser(prog=prog, description=DESCRIPTION))


def run_cli(args: argparse.Namespace) -> int:
    """Run ``calibrate`` for parsed arguments; errors propagate as
    :class:`~bayes_proprio.errors.BayesProprioError` (``bayes-proprio``'s main turns them into exit 2)."""
    res = calibrate(
        args.sessions,
        args.base,
        args.out,
        args.report,
        strict=args.strict,
        fit_xi=not args.no_xi,
        fit_offsets=not args.no_offsets,
        gravity=args.gravity,
        overwrite=not args.no_overwrite,
        check_fraction=args.check_fraction,
        force=args.force,
        keep_without_tracker=args.keep,
        friction_rule=args.friction_rule,
        fit_presliding=args.fit_presliding,
        use_gravity=not args.no_session_gravity,
        compliance_law=args.compliance_law,
    )
    print(res.summary())
    if res.refused:
        print(
            f"bayes-proprio calibrate: {res.refused}" + (f"; report in {args.report}" if args.report else ""),
            file=sys.stderr,
        )
        return 1
    print(f"calibrated design written to {res.out_toml}" + (f"; report in {args.report}" if args.report else ""))
    if res.unidentified:
        print("not identified (base values kept): " + ", ".join(sorted(res.unidentified)), file=sys.stderr)
        return 1
    return 0


def cli_calibrate(argv: Sequence[str] | None = None) -> int:
    """``bayes-proprio calibrate SESSION... [--base NAME] --out FILE.toml [--report DIR]``.

    Returns
    -------
    int
        0 every quantity identified; 1 calibrated, but some quantities could not be identified
        (base values kept, listed on stderr), or the calibrated design is worse than the base on
        the held-out check data (not written without ``--force``); 2 bad input (the message on stderr names it).
    """
    args = build_parser().parse_args(list(argv) if argv is not None else None)
    try:
        return run_cli(args)
    except BayesProprioError as exc:
        print(f"bayes-proprio calibrate: error: {exc}", file=sys.stderr)
        return 2
