"""The ``bayes-proprio`` command line.

Subcommands (``bayes-proprio SUBCOMMAND --help`` for each):

``robots``   list the preset robot designs, or show one
``demo``     the main job: simulate a shipped scenario, run the filters, score them, write a report
``simulate`` run the simulated twin on a scenario into a session file
``record``   record a session from drivers (the twin, or ATI Net F/T + serial load cells)
``inspect``  summarise a session file
``filter``   run the online UKF/EKF (or the paper's Algorithm 1) over a recorded session and write the estimates into it
``smooth``   smooth a recorded session with the GTSAM fixed-lag smoother
``report``   figures and an HTML summary of a session's estimates
``export``   a session's streams and estimates as a ROS 2 bag (MCAP or sqlite3) or CSV files
``import``   a devset folder, CSV files or a ROS 2 bag into session files
``calibrate`` fit a robot design (F/T bias, friction, stiffness, NiTi law, compliance) to sessions
``bench``    benchmarks (``mechanics``, ``filter``, ``baseline``, ``sessions``, ``accuracy``, ``smoother``,
             ``physics``, ``devset``, ``robustness``, ``recovery``, ``tdcr``, ``friction``, ``calibration``,
             ...), each with ``--quick``

Exit codes: 0 success, 1 a solve or benchmark failed its check, 2 bad input (usage, design or
file errors, with a message that names the problem).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable
from pathlib import Path

from .. import __version__
from ..errors import BayesProprioError
from .common import EXIT_FAILED, EXIT_INPUT, EXIT_OK
from .demo import _cmd_demo, _scores
from .estimate import SIDE_HELP, _add_rig_arguments, _cmd_filter, _cmd_smooth


# ------------------------------------------------------------------------------ robots
def _cmd_robots(args: argparse.Namespace) -> int:
    from ..design import load_preset, preset_names, resolve_design

    if args.name is None:
        print("Preset robot designs (bayes-proprio robots NAME shows one):")
        for name in preset_names():
            d = load_preset(name)
            print(f"  {name:20s} {d.n_joints:2d} joints, {d.n_cables} cables, {d.length:6.2f} mm  {d.description}")
        return EXIT_OK
    d = resolve_design(args.name)
    if args.toml:
        print(d.toml_text)
        return EXIT_OK
    print(f"{d.name}: {d.description}")
    print(f"  source           {d.source}")
    print(f"  length           {d.length:.3f} mm, outer diameter {d.outer_diameter} mm, tip channel {d.tip_length} mm")
    print(
        f"  material         E_A = {d.material.E_A:g} N/mm^2, E_M = {d.material.E_M:g} N/mm^2, "
        f"austenite law {type(d.material.austenite).__name__}"
    )
    print("  joints           channel [mm]  beam [mm]  elements  I [mm^4]    A [mm^2]")
    for i, j in enumerate(d.joints, 1):
        print(
            f"    {i:3d}            {j.channel_length:8.3f}  {j.beam_length:9.3f}  {j.elements:8d}  "
            f"{j.section.I:10.4e}  {j.section.A:8.4f}"
        )
    print("  cables           offset [mm]  diameter [mm]  E [N/mm^2]  L_os [mm]  mu    end joint")
    for c in d.cables:
        print(
            f"    {c.name:14s} {c.offset:9.3f}  {c.diameter:13.3f}  {c.modulus:10g}  {c.unloaded_length:9.1f}  "
            f"{c.friction:4.2f}  {c.end_joint:9d}"
        )
    print(f"  F/T sensor       base origin at {d.ft_sensor.offset.tolist()} mm in the sensor frame")
    if d.notes:
        print("  notes:")
        for line in d.notes.strip().splitlines():
            print(f"    {line}")
    return EXIT_OK


# ------------------------------------------------------------------------------ inspect
def _cmd_inspect(args: argparse.Namespace) -> int:
    from ..session import summarize

    print(summarize(args.file))
    return EXIT_OK


# ------------------------------------------------------------------------------ bench
#: ``bayes-proprio bench NAME`` runs ``benchmarks.bench_NAME`` (the ``benchmarks`` package ships with
#: the distribution); each prints JSON on its last line.
BENCHES = {
    name: f"benchmarks.bench_{name}"
    for name in (
        "mechanics",
        "filter",
        "baseline",
        "sessions",
        "accuracy",
        "smoother",
        "physics",
        "devset",
        "robustness",
        "recovery",
        "calibration",
        "tdcr",
        "friction",
    )
}


# ------------------------------------------------------------------------------ report
def _cmd_report(args: argparse.Namespace) -> int:
    from ..report import write_report
    from ..session import read_session

    names = args.estimates or read_session(args.session, truth=False).estimates
    if not names:
        raise BayesProprioError(f"{args.session} holds no estimates; run bayes-proprio filter or smooth on it first")
    metrics = {Path(args.session).stem: _scores(args.session, names)}
    path = write_report(args.session, args.out, names, metrics if metrics[Path(args.session).stem] else None)
    print(f"report: {path}")
    return EXIT_OK


# ------------------------------------------------------------------------------ export
def _cmd_export(args: argparse.Namespace) -> int:
    from ..design import resolve_design
    from ..export import ExportOptions, export_session

    opt = ExportOptions(
        estimates=args.estimates,
        streams=not args.no_streams,
        truth=not args.no_truth,
        shape_rate_hz=args.shape_rate,
        time_offset_s=args.time_offset,
    )
    res = export_session(
        args.session, args.to, args.out, opt, design=resolve_design(args.design) if args.design else None
    )
    what = "messages" if args.to != "csv" else "rows"
    print(
        f"exported {sum(res.counts.values())} {what} on {len(res.counts)} {'topics' if args.to != 'csv' else 'files'}"
        f" to {res.path} ({args.to}); time offset {res.time_offset_s:.9g} s; shapes {res.shapes}"
        f" ({res.shapes_failed} left out: chain solve failed)"
    )
    for k, n in sorted(res.counts.items()):
        print(f"  {k:48s} {n:8d}")
    return EXIT_OK if res.shapes_failed == 0 else EXIT_FAILED


# ------------------------------------------------------------------------------ simulate / record
def _cmd_simulate(args: argparse.Namespace) -> int:
    from ..twin import load_scenario, scenario_names

    if args.list:
        for n in scenario_names():
            print(f"  {n:22s} {load_scenario(n).description.splitlines()[0] if load_scenario(n).description else ''}")
        return EXIT_OK
    if not args.scenario or not args.out:
        raise BayesProprioError("simulate needs SCENARIO and --out FILE (or --list); see bayes-proprio simulate --help")
    if args.ensemble:
        from ..twin.ensemble import simulate_ensemble_cli

        return simulate_ensemble_cli(args)
    from ..twin.exact import simulate_twin

    res = simulate_twin(load_scenario(args.scenario), args.physics, duration_s=args.duration, seed=args.seed)
    path = res.write(args.out, overwrite=args.overwrite)
    counts = {s.value: len(r) for s, r in res.streams.items()}
    t_sim = sum(res.timing.get(k, 0) for k in ("mechanics", "sensors"))
    print(
        f"{res.scenario.name}: {res.duration_s:g} s simulated in {t_sim:.2f} s; "
        f"samples {counts}; dropped {res.dropped}; failed solves {res.n_failed}; written to {path}"
    )
    return EXIT_OK if res.n_failed == 0 else EXIT_FAILED


def _cmd_record(args: argparse.Namespace) -> int:
    from ..design import resolve_design
    from ..drivers.base import Driver
    from ..session import SessionWriter

    design = resolve_design(args.design)
    drivers: list[Driver]
    if args.twin and (args.netft or args.tension_port):
        raise BayesProprioError(
            "record takes either --twin SCENARIO or hardware (--netft HOST, --tension-port PORT), "
            "not both; drop one of them"
        )
    if args.twin:
        from ..twin.live import TwinDriver

        drivers = [TwinDriver(args.twin, realtime=args.realtime, duration_s=args.duration)]
    else:
        from ..drivers.netft import NetFTDriver
        from ..drivers.serial_tension import SerialTensionDriver

        if not (args.netft and args.tension_port):
            raise BayesProprioError(
                "record needs --twin SCENARIO, or --netft HOST and --tension-port PORT for hardware"
            )
        drivers = [NetFTDriver(args.netft), SerialTensionDriver(args.tension_port, design.n_cables)]
    if len(drivers) > 1:
        from ..drivers.merge import MergedDriver

        source: Driver = MergedDriver(drivers)
    else:
        source = drivers[0]
    n = 0
    with SessionWriter(args.out, design.n_cables, design.toml_text, design.name, overwrite=args.overwrite) as w:
        with source:
            for sample in source:
                w.append(sample)
                n += 1
                if args.duration and sample.t >= args.duration:
                    break
    print(f"recorded {n} samples into {args.out}; health {source.health.as_dict()}")
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    try:
        mod = importlib.import_module(BENCHES[args.which])
    except ModuleNotFoundError as exc:
        raise BayesProprioError(
            f"bench {args.which}: the benchmarks package is not installed ({exc}); install the "
            "project (pip install -e .) from a source checkout"
        ) from exc
    rest = list(args.args)
    if rest[:1] == ["--"]:  # `bench NAME -- ARGS`: the separator is argparse's, not the bench's
        rest = rest[1:]
    argv = (["--quick"] if args.quick else []) + (["--out", args.out] if args.out else []) + rest
    bench_main: Callable[[list[str]], int] = mod.main  # every benchmark's entry point
    return bench_main(argv)


# ------------------------------------------------------------------------------ main
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bayes-proprio",
        description="Proprioception for cable-driven continuum robots "
        "from base-only sensing.  Units: mm, N, N*mm, s, rad; force errors in grams-force.",
    )
    p.add_argument("--version", action="version", version=f"bayes_proprio {__version__}")
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bars (anywhere on the line; bars go to stderr and only to a terminal; "
        "a command's --quiet also turns them off)",
    )
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("robots", help="list the preset robot designs, or show one")
    r.add_argument("name", nargs="?", help="preset name or path to a TOML design")
    r.add_argument("--toml", action="store_true", help="print the design's TOML")
    r.set_defaults(func=_cmd_robots)

    d = sub.add_parser("demo", help="the main job: simulate a shipped scenario, filter, score and report")
    d.add_argument("--scenario", default="passive_contact", help="shipped scenario or TOML (default passive_contact)")
    d.add_argument("--duration", type=float, default=None, help="override the scenario's duration [s]")
    d.add_argument("--shape-only", action="store_true", help="only the shape solve of the mechanics core")
    d.add_argument("--robot", default="ncr_3p5mm", help="with --shape-only: preset name or TOML design")
    d.add_argument("--stroke", type=float, default=2.5, help="largest cable pull [mm] (default 2.5)")
    d.add_argument("--steps", type=int, default=6, help="number of pulls from 0 to the stroke (default 6)")
    d.add_argument("--weight-g", type=float, default=20.0, help="hanging weight [g] (default 20)")
    d.add_argument("--s-c", type=float, default=15.0, help="where the weight hangs [mm] (default 15)")
    d.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    d.set_defaults(func=_cmd_demo)

    i = sub.add_parser("inspect", help="summarise a session file")
    i.add_argument("file", help="session file (.h5)")
    i.set_defaults(func=_cmd_inspect)

    f = sub.add_parser(
        "filter",
        help="run the online estimator over a recorded session (estimates go into the "
        "file), or live on drivers with --live",
    )
    f.add_argument("session", nargs="?", help="session file (.h5); with --live, a new file for the estimates")
    f.add_argument(
        "--live", action="store_true", help="estimate live from a driver (--twin, or --netft + --tension-port)"
    )
    f.add_argument("--twin", default=None, help="with --live: the simulated twin running this scenario")
    f.add_argument("--realtime", action="store_true", help="with --twin: pace it in real time")
    f.add_argument("--duration", type=float, default=None, help="with --twin: override the scenario duration [s]")
    f.add_argument("--netft", default=None, help="with --live: ATI Net F/T address")
    f.add_argument("--tension-port", default=None, help="with --live: serial port of the tension load cells")
    f.add_argument(
        "--kind",
        choices=("ukf", "ekf", "baseline"),
        default="ukf",
        help="estimator (default ukf; baseline: the paper's Algorithm 1, no covariance)",
    )
    f.add_argument("--no-torques", action="store_true", help="ignore the F/T torque channels (as the paper)")
    f.add_argument(
        "--friction",
        choices=("dahl", "sign"),
        default="dahl",
        help="friction turnover: Dahl zones driven by the encoder (default) or the paper's sign rule",
    )
    f.add_argument(
        "--side",
        type=float,
        choices=(-1.0, 1.0),
        default=-1.0,
        help=SIDE_HELP,
    )
    f.add_argument("--name", default=None, help="estimates group name (default: the estimator kind)")
    f.add_argument("--design", default=None, help="override the session's design (preset or TOML, e.g. calibrated)")
    f.add_argument("--quiet", action="store_true", help="no console summary")
    _add_rig_arguments(f)
    f.add_argument(
        "--max-lag-ms",
        type=float,
        default=5.0,
        help="with --live: a tension sample this late [ms] is aggregated into the next update "
        "(counted and reported; default 5; off for a --twin that is not --realtime)",
    )
    f.add_argument(
        "--publish",
        nargs="?",
        const="tcp://127.0.0.1:5556",
        default=None,
        metavar="ADDRESS",
        help="with --live: publish the estimates on a ZeroMQ PUB socket (default tcp://127.0.0.1:5556, "
        "localhost only; tcp://*:PORT for every interface)",
    )
    f.set_defaults(func=_cmd_filter)

    sm = sub.add_parser("simulate", help="simulate a shipped scenario with the twin into a session file")
    sm.add_argument("scenario", nargs="?", help="scenario name or TOML file")
    sm.add_argument("--out", help="session file to write (.h5)")
    sm.add_argument("--duration", type=float, default=None, help="override the duration [s]")
    sm.add_argument("--seed", type=int, default=None, help="override the seed")
    sm.add_argument("--overwrite", action="store_true", help="replace an existing file")
    sm.add_argument("--list", action="store_true", help="list the shipped scenarios")
    sm.add_argument(
        "--physics",
        choices=("bcm", "exact"),
        default=None,
        help="the twin's fidelity (default: the scenario's `physics`, else bcm)",
    )
    sm.add_argument(
        "--ensemble",
        type=int,
        default=0,
        metavar="N",
        help="with --physics exact: N draws of the scenario's [exact.ensemble] ranges, one file each "
        "(FILE_e000.h5, ...), on --workers processes",
    )
    sm.add_argument("--workers", type=int, default=2, help="processes of --ensemble (default 2)")
    sm.set_defaults(func=_cmd_simulate)

    rc = sub.add_parser("record", help="record a session from drivers (the twin, or Net F/T + serial load cells)")
    rc.add_argument("out", help="session file to write (.h5)")
    rc.add_argument("--design", default="ncr_3p5mm", help="robot design stored in the session (preset or TOML)")
    rc.add_argument("--twin", default=None, help="record the simulated twin running this scenario")
    rc.add_argument("--realtime", action="store_true", help="pace the twin in real time")
    rc.add_argument("--netft", default=None, help="ATI Net F/T address (RDT over UDP port 49152)")
    rc.add_argument("--tension-port", default=None, help="serial port of the tension load cells")
    rc.add_argument("--duration", type=float, default=None, help="stop after this time [s]")
    rc.add_argument("--overwrite", action="store_true", help="replace an existing file")
    rc.set_defaults(func=_cmd_record)

    rp = sub.add_parser(
        "report",
        help="figures and an HTML summary of a session's estimates (scored against the truth when the session has one)",
    )
    rp.add_argument("session", help="session file (.h5) with estimates")
    rp.add_argument("--estimates", nargs="+", default=None, help="estimate sets to show (default: all)")
    rp.add_argument("--out", default="out/report", help="output folder (default out/report)")
    rp.set_defaults(func=_cmd_report)

    so = sub.add_parser(
        "smooth",
        help="smooth a recorded session (GTSAM fixed-lag smoother); estimates and 95%% bounds go into the file",
    )
    so.add_argument("session", help="session file (.h5)")
    so.add_argument("--rate", type=float, default=100.0, help="keyframe rate [Hz] (default 100)")
    so.add_argument("--lag", type=float, default=0.5, help="smoother lag [s] (default 0.5)")
    so.add_argument(
        "--method",
        choices=("isam2", "batch-fixed-lag", "full"),
        default="isam2",
        help="isam2 (IncrementalFixedLagSmoother, default), batch-fixed-lag, or full (batch LM)",
    )
    so.add_argument("--no-torques", action="store_true", help="ignore the F/T torque channels")
    so.add_argument("--side", type=float, choices=(-1.0, 1.0), default=-1.0, help=SIDE_HELP)
    so.add_argument(
        "--tip-test-z",
        type=float,
        default=1.96,
        help="place a contact at the tip when the tip lies inside its z-sigma interval (default 1.96)",
    )
    so.add_argument("--no-tip-test", action="store_true", help="never place a contact at the tip")
    so.add_argument("--name", default="smoother", help="estimates group name (default smoother)")
    so.add_argument("--design", default=None, help="override the session's design (preset or TOML)")
    _add_rig_arguments(so)
    so.set_defaults(func=_cmd_smooth)

    ex = sub.add_parser(
        "export",
        help="a session's streams and estimates as a ROS 2 bag (MCAP for Foxglove and "
        "PlotJuggler, or sqlite3) or CSV files (docs/export.md)",
    )
    ex.add_argument("session", help="session file (.h5)")
    ex.add_argument(
        "--to",
        choices=("mcap", "rosbag2", "csv"),
        required=True,
        help="mcap: rosbag2 folder with MCAP storage; rosbag2: with sqlite3 storage; csv: CSV files",
    )
    ex.add_argument("--out", required=True, help="new folder to write (the bag, or the CSV files)")
    ex.add_argument(
        "--estimates", nargs="*", default=None, help="estimate sets to export (default: all; none: only the streams)"
    )
    ex.add_argument("--no-streams", action="store_true", help="leave the sensor streams out")
    ex.add_argument("--no-truth", action="store_true", help="leave a simulated session's ground truth out")
    ex.add_argument(
        "--shape-rate",
        type=float,
        default=50.0,
        help="rate of the backbone and contact-point topics [Hz] (default 50; 0: none; inf: every estimate)",
    )
    ex.add_argument(
        "--time-offset",
        type=float,
        default=None,
        help="added to every time [s] (default: what starts a session with negative times at 0)",
    )
    ex.add_argument("--design", default=None, help="design for the shape (default: the session's)")
    ex.set_defaults(func=_cmd_export)

    from ..calibration import add_arguments as _calibration_arguments
    from ..calibration import run_cli as _calibrate

    ca = sub.add_parser("calibrate", help="calibrate a robot design from contact-free sessions (writes TOML + report)")
    _calibration_arguments(ca)
    ca.set_defaults(func=_calibrate)

    from .importing import add_arguments as _import_arguments
    from .importing import run_import as _import

    im = sub.add_parser("import", help="a devset folder, CSV files or a ROS 2 bag into session files")
    _import_arguments(im)
    im.set_defaults(func=_import)

    b = sub.add_parser("bench", help="benchmarks; the last line of output is JSON")
    b.add_argument("which", choices=sorted(BENCHES), help="which benchmark")
    b.add_argument("--quick", action="store_true", help="a short run, as the test suite does")
    b.add_argument("--out", default=None, help="folder for the JSON figures (default out/bench)")
    b.add_argument(
        "args",
        nargs=argparse.REMAINDER,
        help="passed to the benchmark (e.g. devset's folder; see bayes-proprio bench WHICH -- --help)",
    )
    b.set_defaults(func=_cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    from .. import progress

    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    no_progress = "--no-progress" in argv
    args = parser.parse_args([a for a in argv if a != "--no-progress"])
    progress.set_enabled(False if no_progress or getattr(args, "quiet", False) else None)
    if getattr(args, "steps", 2) is not None and getattr(args, "steps", 2) < 2:
        parser.error("--steps must be at least 2")
    try:
        command: Callable[[argparse.Namespace], int] = args.func  # set by each subparser
        return command(args)
    except BayesProprioError as exc:
        print(f"bayes-proprio {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except BrokenPipeError:  # output piped into e.g. `head`
        sys.stderr.close()
        return EXIT_OK
