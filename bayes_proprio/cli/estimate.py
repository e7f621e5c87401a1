"""The estimating commands: ``filter`` (a recorded session, or ``--live`` on drivers) and ``smooth``,
with the rig conventions' options (``--tare-reference``, ``--bias``; :mod:`bayes_proprio.models.rig`)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

import numpy as np

from ..errors import BayesProprioError, SensorHealthError
from .common import EXIT_FAILED, EXIT_OK

if TYPE_CHECKING:
    from ..design import RobotDesign
    from ..drivers.base import Driver
    from ..models.rig import RigConventions
    from ..pipeline import StreamEstimator


# ------------------------------------------------------------------------------ filter
def _live_source(args: argparse.Namespace, design: RobotDesign) -> Driver:
    """A driver for live work: the twin (optionally in real time), or Net F/T + serial load cells."""
    if args.twin and (args.netft or args.tension_port):
        raise BayesProprioError(
            "--live takes either --twin SCENARIO or hardware (--netft HOST, --tension-port PORT), "
            "not both; drop one of them"
        )
    if args.twin:
        from ..twin.live import TwinDriver

        return TwinDriver(args.twin, realtime=args.realtime, duration_s=args.duration)
    from ..drivers.merge import MergedDriver
    from ..drivers.netft import NetFTDriver
    from ..drivers.serial_tension import SerialTensionDriver

    if not (args.netft and args.tension_port):
        raise BayesProprioError("a live source needs --twin SCENARIO, or --netft HOST and --tension-port PORT")
    return MergedDriver([NetFTDriver(args.netft), SerialTensionDriver(args.tension_port, design.n_cables)])


def _numbers(text: str, what: str, unit: str, n: int | None = None) -> list[float]:
    """``"a,b,c"`` as floats, for the options that take a list of numbers."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} = {text!r}: give comma-separated numbers [{unit}]") from None
    if n is not None and len(v) != n:
        raise argparse.ArgumentTypeError(f"{what} = {text!r}: give {n} comma-separated numbers [{unit}], got {len(v)}")
    return v


def _tare_reference(text: str) -> str | list[float]:
    if text.strip().lower() in ("session", "none"):
        return text.strip().lower()
    return _numbers(text, "--tare-reference", "N")


def _add_rig_arguments(p: argparse.ArgumentParser) -> None:
    """``--tare-reference`` and ``--bias``: the rig conventions (:mod:`bayes_proprio.models.rig`)."""
    p.add_argument(
        "--tare-reference",
        type=_tare_reference,
        default="session",
        metavar="session|none|T1,T2,...",
        help="the state the F/T was tared and the encoders zeroed in: the session's (default, "
        "calibration_json.ft_tare), none (take the samples as recorded), or the cable tensions [N] "
        "of that straight, contact-free state",
    )
    p.add_argument(
        "--bias",
        type=lambda t: _numbers(t, "--bias", "N, N*mm", 6),
        default=None,
        metavar="FX,FY,FZ,MX,MY,MZ",
        help="a further F/T bias the recorded wrench lacks [N, N*mm], added back to every sample "
        "(overrides the session's ft_bias)",
    )


def _cmd_filter(args: argparse.Namespace) -> int:
    from ..design import resolve_design
    from ..filters.online import FilterOptions
    from ..pipeline import filter_session

    if args.live:
        return _filter_live(args)
    if args.publish:
        raise BayesProprioError("--publish needs --live (a recorded session is exported with bayes-proprio export)")
    if not args.session:
        raise BayesProprioError("filter needs a SESSION file, or --live with a source; see bayes-proprio filter --help")
    design = resolve_design(args.design) if args.design else None
    options = FilterOptions(
        kind=args.kind, use_torques=not args.no_torques, side=args.side, friction_rule=args.friction
    )
    try:
        n, est = filter_session(
            args.session,
            options,
            name=args.name,
            console=not args.quiet,
            design=design,
            bias=args.bias,
            tare_reference=args.tare_reference,
        )
    except SensorHealthError as exc:
        print(f"bayes-proprio filter: {exc}", file=sys.stderr)
        return EXIT_FAILED
    c = est.counters
    if n == 0:
        print(
            f"bayes-proprio filter: no estimates: the estimator never updated ({c.skipped} samples skipped); "
            f"nothing was written to {args.session}",
            file=sys.stderr,
        )
        return EXIT_FAILED
    print(
        f"{n} estimates ({c.updates} updates, {c.rejected} rejected, {c.onsets} contact onsets, {c.offsets} offsets); "
        f"skipped samples {c.skipped}; written to {args.session}:/estimates/{args.name or est.kind}"
    )
    sm = est.summary()
    if sm.get("offset_calibration_blocks"):
        print(
            "cable offsets calibrated from the contact-free torque channels [mm]: "
            + ", ".join(
                f"{d0:+.4f} -> {d:+.4f} (std {sd:.4f})"
                for d0, d, sd in zip(sm["nominal_offsets_mm"], sm["offsets_mm"], sm["offsets_std_mm"])
            )
        )
    return EXIT_OK if c.rejected == 0 else EXIT_FAILED


def _live_rig(args: argparse.Namespace, est: StreamEstimator, design: RobotDesign) -> RigConventions:
    """The rig conventions of a live source: only what the options state (a live source has no
    session calibration)."""
    from ..mechanics.chain import ChainModel
    from ..models.rig import RigConventions

    ref = None if args.tare_reference == "session" else args.tare_reference
    chain = getattr(est, "chain", None) or ChainModel(design)
    return RigConventions.from_calibration(chain, {}, tare_reference=ref, extra_bias=args.bias, where="filter --live")


def _filter_live(args: argparse.Namespace) -> int:
    from ..design import resolve_design
    from ..filters.online import FilterOptions
    from ..pipeline import ConsoleSink, EstimateSink, SessionSink, make_estimator, run_online

    design = resolve_design(args.design or "ncr_3p5mm")
    if args.twin:
        from ..twin import load_scenario

        design = load_scenario(args.twin).design if not args.design else design
    est = make_estimator(
        design,
        FilterOptions(
            kind=args.kind,
            use_torques=not args.no_torques,
            side=args.side,
            friction_rule=args.friction,
            # an unpaced twin runs as fast as it can: its sample times are not the wall clock's,
            # so a sample's lateness means nothing there
            max_lag_s=None if args.twin and not args.realtime else args.max_lag_ms * 1e-3,
        ),
    )
    sinks: list[EstimateSink] = [] if args.quiet else [ConsoleSink()]
    if args.session:
        from ..session import SessionWriter

        SessionWriter(args.session, design.n_cables, design.toml_text, design.name, overwrite=True).close()
        sinks.append(
            SessionSink(
                args.session,
                args.name or est.kind,
                meta={"estimator": est.kind, "live": True},
                meta_at_close=est.summary,
            )
        )
    source = _live_source(args, design)
    rig = _live_rig(args, est, design)
    if args.publish:
        from ..export.live import LivePublisher

        pub = LivePublisher(design, args.name or est.kind, args.publish, side=args.side)
        sinks.append(pub)
        print(
            f"publishing estimates on {pub.endpoint} (ZeroMQ PUB, frames topic|type|CDR; topics "
            f"/bayes_proprio/{pub.name}/..., docs/export.md)",
            flush=True,
        )
        with source:  # the tap passes the tensions on to the shape topics
            n = run_online(rig.samples(pub.tap(source)), est, sinks)
    else:
        with source:
            n = run_online(rig.samples(source), est, sinks)
    c = est.counters
    print(f"live: {n} estimates ({c.updates} updates, {c.rejected} rejected); source health {source.health.as_dict()}")
    lag = getattr(c, "max_lag_s", None)
    if lag is not None:  # the online filters' lag test (FilterOptions.max_lag_s)
        print(
            f"live: fell behind the stream {c.fell_behind} times (largest lag {lag * 1e3:.2f} ms); "
            f"{c.aggregated} tension samples were aggregated into later updates"
            if c.fell_behind
            else f"live: kept up with the stream (largest lag {lag * 1e3:.2f} ms)"
        )
    return EXIT_OK if c.rejected == 0 else EXIT_FAILED


#: The ``--side`` help: which tube surface a contact acts on.
SIDE_HELP = (
    "contact surface: -1 (default) the surface the force presses on: a probe, an obstacle, a weight's "
    "wire loop lying over the tube; +1 the opposite surface: a load fixed to the robot that pulls it "
    "(a glued band or tether)"
)


# ------------------------------------------------------------------------------ smooth
def _cmd_smooth(args: argparse.Namespace) -> int:
    from ..design import resolve_design
    from ..smoothing import smooth_session

    settings = dict(
        rate_hz=args.rate,
        lag_s=args.lag,
        method=args.method,
        use_torques=not args.no_torques,
        side=args.side,
        tip_test_z=None if args.no_tip_test else args.tip_test_z,
    )
    res = smooth_session(
        args.session,
        name=args.name,
        design=resolve_design(args.design) if args.design else None,
        overwrite=True,
        tare_reference=args.tare_reference,
        bias=args.bias,
        **settings,
    )
    ok = bool(np.all(res.converged))
    tips = res.diagnostics.get("tip_contacts", [])
    print(
        f"smoothed {len(res.t)} keyframes at {args.rate:g} Hz ({args.method}, lag {args.lag:g} s); "
        f"{len(res.diagnostics.get('segments', []))} contact segment(s), {len(tips)} placed at the tip"
        + "".join(f" [{c['t_on']:.2f}-{c['t_off']:.2f} s, d = {c['d']:.2f}]" for c in tips)
        + f"; status {res.status}; written to {args.session}:/estimates/{args.name}"
    )
    return EXIT_OK if ok else EXIT_FAILED
