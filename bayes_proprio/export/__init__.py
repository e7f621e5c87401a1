"""Exporting a session's streams and estimates where robotics tools read them.

:func:`export_session` writes a rosbag2 folder with MCAP storage (``to="mcap"``: Foxglove,
PlotJuggler, ``ros2 bag``, rosbags' ``AnyReader``), with sqlite3 storage (``"rosbag2"``), or
plain CSV files (``"csv"``).  :class:`~bayes_proprio.export.live.LivePublisher` sends the same
estimate topics over ZeroMQ while an estimator runs.  The topic and message layout is in
``docs/export.md``.
"""

from __future__ import annotations

import heapq
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from .bag import ExportResult, write_bag
from .topics import STREAM_TOPICS, ExportOptions, estimate_topics

if TYPE_CHECKING:
    from ..design import RobotDesign

__all__ = ["EXPORT_FORMATS", "ExportOptions", "ExportResult", "STREAM_TOPICS", "estimate_topics", "export_session"]

#: ``to=`` values of :func:`export_session`.
EXPORT_FORMATS = ("mcap", "rosbag2", "csv")


def export_session(
    session_path: str | Path,
    to: str,
    out: str | Path,
    options: ExportOptions | None = None,
    design: RobotDesign | None = None,
    progress: bool | None = None,
) -> ExportResult:
    """Export a session file.

    Parameters
    ----------
    session_path : path of the session (.h5)
    to : {"mcap", "rosbag2", "csv"}
    out : path of the new bag folder (or the new/empty CSV folder)
    options : ExportOptions, optional
    design : RobotDesign, optional
        The design for the shape topics and the F/T mount (default: the session's).
    progress : bool or None
        Progress bars on stderr (None: when stderr is a terminal).

    Returns
    -------
    ExportResult

    Raises
    ------
    InputError
        Unknown format, an estimate set the session lacks, ``out`` exists, negative times.
    SessionError
        The session cannot be read.
    """
    from ..design import loads_design
    from ..session import read_estimates, read_session
    from .messages import RosMessages
    from .shape import ShapeSampler
    from .topics import estimate_messages, resolve_time_offset, stream_messages, truth_messages

    if to not in EXPORT_FORMATS:
        raise InputError(f"export format must be one of {', '.join(EXPORT_FORMATS)}, got {to!r}")
    opt = options or ExportOptions()
    if not opt.shape_rate_hz >= 0:
        raise InputError(
            f"shape rate must be >= 0 [Hz] (0: no shape topics, inf: at every estimate), got {opt.shape_rate_hz!r}"
        )
    session = read_session(session_path, truth=opt.truth)
    names = list(session.estimates if opt.estimates is None else opt.estimates)
    missing = [n for n in names if n not in session.estimates]
    if missing:
        raise InputError(
            f"{session_path}: no estimate set {missing} (present: {session.estimates}); run "
            "bayes-proprio filter/smooth first or pick a present name with --estimates"
        )
    sets = [read_estimates(session_path, n) for n in names]
    offset = resolve_time_offset(session, sets, opt.time_offset_s)
    if to == "csv":
        from .csv import write_csv

        counts = write_csv(out, session, sets, streams=opt.streams, truth=opt.truth)
        return ExportResult(Path(out), to, counts)  # CSV keeps the session's own times
    design = design or loads_design(session.design_toml, f"{session_path}:design_toml")
    rm = RosMessages(opt.typestore)
    stats: dict[str, int] = {}
    groups = stream_messages(session, rm, design, offset) if opt.streams else []
    if opt.truth:
        groups += truth_messages(session, rm, design, offset)
    for e in sets:
        sampler = (
            ShapeSampler(design, side=float(e.meta.get("side", -1.0)), points_per_element=opt.points_per_element)
            if opt.shape_rate_hz > 0
            else None
        )
        groups += estimate_messages(session, e, rm, opt, offset, sampler, stats)
    messages = heapq.merge(*groups, key=lambda m: m.t_ns)  # lazily: one message per group in memory
    from .. import __version__

    custom = {
        "bayes_proprio.session": str(Path(session_path).name),
        "bayes_proprio.version": __version__,
        "bayes_proprio.time_offset_s": repr(offset),
        "bayes_proprio.design": design.name,
        "bayes_proprio.estimates": ",".join(names),
    }
    counts = write_bag(
        out, messages, rm, storage="mcap" if to == "mcap" else "sqlite3", progress=progress, custom_data=custom
    )
    return ExportResult(Path(out), to, counts, stats.get("shapes", 0), stats.get("shapes_failed", 0), offset)
