"""The online pipeline: driver -> time-ordered samples -> estimator -> estimates -> sinks.

A *sink* is anything with ``write(estimate)`` and ``close()`` (:class:`EstimateSink`).  The
shipped sinks are :class:`SessionSink` (writes the estimates and their 95% bounds into a session
file's ``/estimates/<name>`` group when closed; the recorded streams are never touched),
:class:`ConsoleSink` (a summary line every ``every_s`` seconds of data) and :class:`ListSink`.
:func:`run_online` drives any :class:`~bayes_proprio.drivers.base.Driver` (the simulated twin,
a replayed session, or live hardware merged by :class:`~bayes_proprio.drivers.merge.MergedDriver`)
through an estimator into sinks; :func:`filter_session` does it for a recorded session file.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TextIO, runtime_checkable

import numpy as np

from . import GRAM_FORCE_N
from .design import loads_design
from .drivers.base import Driver
from .estimates import Estimate
from .filters.online import FilterOptions, OnlineEstimator
from .mechanics.chain import ChainModel
from .models.rig import RigConventions, session_gravity
from .samples import Sample, Stream

if TYPE_CHECKING:
    from .design import RobotDesign
    from .filters.online import Counters
    from .models.measurement import MeasurementModel

__all__ = [
    "ConsoleSink",
    "ESTIMATOR_KINDS",
    "EstimateSink",
    "ListSink",
    "SessionSink",
    "StreamEstimator",
    "filter_session",
    "make_estimator",
    "run_online",
]

#: Estimators :func:`make_estimator` builds: the online UKF and EKF, and the paper's Algorithm 1.
ESTIMATOR_KINDS = ("ukf", "ekf", "baseline")


class StreamEstimator(Protocol):
    """What the pipeline needs of an estimator (:func:`make_estimator` builds one): estimates
    from a stream of samples, its counters, its measurement model and a JSON summary."""

    @property
    def kind(self) -> str: ...

    @property
    def model(self) -> MeasurementModel: ...

    @property
    def counters(self) -> Counters: ...

    def run(self, samples: Iterable[Sample]) -> Iterator[Estimate]: ...

    def summary(self) -> dict[str, Any]: ...


def make_estimator(design: RobotDesign, options: FilterOptions | None = None, **kw: Any) -> StreamEstimator:
    """An estimator with ``run(samples)``, ``counters`` and ``summary()``: :class:`OnlineEstimator`
    (``options.kind`` ``"ukf"`` or ``"ekf"``) or
    :class:`~bayes_proprio.filters.baseline_stream.BaselineEstimator` (``"baseline"``, the paper's
    Algorithm 1 on 100 Hz block means, which reads ``use_torques`` and ``side``); ``kw`` go to its
    constructor (e.g. ``bias``)."""
    opt = options or FilterOptions()
    if opt.kind == "baseline":
        from .filters.baseline_stream import BaselineEstimator

        return BaselineEstimator(design, use_torques=opt.use_torques, side=opt.side, **kw)
    return OnlineEstimator(design, opt, **kw)


@runtime_checkable
class EstimateSink(Protocol):
    """Where estimates go."""

    def write(self, estimate: Estimate) -> None: ...

    def close(self) -> None: ...


class ListSink:
    """Keeps every estimate in :attr:`estimates`."""

    def __init__(self) -> None:
        self.estimates: list[Estimate] = []

    def write(self, estimate: Estimate) -> None:
        self.estimates.append(estimate)

    def close(self) -> None:
        pass


class ConsoleSink:
    """Prints one line per ``every_s`` seconds of data: force [g], s_c [mm] with 1-sigma, regime."""

    def __init__(self, every_s: float = 0.5, stream: TextIO | None = None) -> None:
        self.every_s = float(every_s)
        self.stream = stream or sys.stdout
        self._next: float | None = None

    def write(self, e: Estimate) -> None:
        if self._next is None:
            self._next = e.t
            print(
                f"{'t [s]':>8s} {'contact':>8s} {'|F| [g]':>8s} {'s_c [mm]':>14s} {'tip x,z [mm]':>16s} "
                f"{'regime':>14s} {'NIS/dof':>8s} status",
                file=self.stream,
            )
        if e.t < self._next:
            return
        self._next += self.every_s
        f = np.linalg.norm(e.force) / GRAM_FORCE_N
        s = f"{e.s_c:6.2f} +-{e.std[e.layout.s_c]:5.2f}" if e.in_contact else "-"
        reg = ",".join(c.name[:5].lower() for c in e.regime.cables) + (
            f"/{e.regime.contact.name[:3].lower()}" if e.in_contact else ""
        )
        nis = e.nis / e.nis_dof if e.nis_dof else float("nan")
        print(
            f"{e.t:8.3f} {str(e.in_contact):>8s} {f:8.2f} {s:>14s} {e.tip_position[0]:7.2f},{e.tip_position[2]:7.2f} "
            f"{reg:>14s} {nis:8.2f} {e.status}",
            file=self.stream,
        )

    def close(self) -> None:
        pass


class SessionSink:
    """Writes estimates into ``path`` under ``/estimates/<name>`` when closed.

    Stored: ``t``, ``mean``, ``cov`` and, as extras, ``in_contact``, per-cable ``regime`` codes,
    ``contact_mode``, ``nis``, ``nis_dof``, the NIS monitor's flag ``nis_mismatch`` (bool), the
    two-contact detector's probability ``p_two_contacts`` (NaN without a detector) and, where it
    ran, its pair ``two_contact_s`` (n, 2) [mm], ``two_contact_forces`` (n, 2, 3) [N] (NaN unless
    identifiable) and ``two_contact_s_interval`` (n, 2, 2) [mm],
    ``solve_failed`` (bool), ``tip_pos`` (n, 3) [mm] with its covariance ``tip_cov`` (n, 3, 3)
    [mm^2] and the 95% bounds ``lo95``/``hi95``;
    ``meta`` and, evaluated at the close, ``meta_at_close()`` (e.g.
    :meth:`~bayes_proprio.filters.online.OnlineEstimator.summary`) in the metadata.
    """

    def __init__(
        self,
        path: str | Path,
        name: str,
        meta: dict[str, Any] | None = None,
        overwrite: bool = True,
        meta_at_close: Callable[[], dict[str, Any]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = name
        self.meta = dict(meta or {})
        self.overwrite = overwrite
        self.meta_at_close = meta_at_close  # e.g. the estimator's summary, known only at the end
        self._rows: list[Estimate] = []

    def write(self, estimate: Estimate) -> None:
        self._rows.append(estimate)

    def close(self) -> None:
        from .session import write_estimates

        if not self._rows:
            return
        r = self._rows
        lo, hi = zip(*(e.bounds95() for e in r))
        extra = {
            "in_contact": np.array([e.in_contact for e in r]),
            "regime": np.array([e.regime.code() for e in r]),
            "contact_mode": np.array([int(e.regime.contact) for e in r], dtype=np.int8),
            "nis": np.array([e.nis for e in r]),
            "nis_dof": np.array([e.nis_dof for e in r], dtype=np.int32),
            "nis_mismatch": np.array([e.nis_mismatch for e in r], dtype=bool),
            "p_two_contacts": np.array([e.p_two_contacts for e in r], dtype=float),
            "solve_failed": np.array([e.status.startswith("solve-failed") for e in r], dtype=bool),
            "tip_pos": np.array([e.tip_position for e in r]),
            "tip_cov": np.array([e.tip_cov for e in r]),
            "lo95": np.array(lo),
            "hi95": np.array(hi),
        }
        if any(e.two_contacts is not None for e in r):  # the two-contact detector ran
            pairs = [e.two_contacts for e in r]
            extra["two_contact_s"] = np.array([np.full(2, np.nan) if q is None else q.s for q in pairs])
            extra["two_contact_forces"] = np.array([np.full((2, 3), np.nan) if q is None else q.forces for q in pairs])
            extra["two_contact_s_interval"] = np.array(
                [np.full((2, 2), np.nan) if q is None else q.s_interval for q in pairs]
            )
        write_estimates(
            self.path,
            self.name,
            np.array([e.t for e in r]),
            np.array([e.mean for e in r]),
            np.array([e.cov for e in r]),
            r[0].layout.labels,
            extra=extra,
            meta={**self.meta, **(self.meta_at_close() if self.meta_at_close else {})},
            overwrite=self.overwrite,
        )


def run_online(
    samples: Iterable[Sample] | Driver,
    estimator: StreamEstimator,
    sinks: Iterable[EstimateSink],
    progress_total: int | None = None,
) -> int:
    """Feed ``samples`` (a driver or any iterable of samples) through ``estimator`` into ``sinks``.

    Returns the number of estimates.  The sinks are closed even if the source fails.  With
    ``progress_total`` (the number of samples expected) a progress bar counts the samples on
    stderr when it is a terminal.
    """
    from .progress import bar as progress_bar

    sinks = list(sinks)
    n = 0
    bar = progress_bar(
        total=progress_total,
        desc=getattr(estimator, "kind", None),
        unit="sample",
        unit_scale=True,
        disable=None if progress_total else True,
    )

    def counted(src: Iterable[Sample]) -> Iterator[Sample]:
        for s in src:
            bar.update()
            yield s

    try:
        if isinstance(samples, Driver):
            with samples:
                for e in estimator.run(counted(samples)):
                    n += 1
                    for s in sinks:
                        s.write(e)
        else:
            for e in estimator.run(counted(samples)):
                n += 1
                for s in sinks:
                    s.write(e)
    finally:
        bar.close()
        for s in sinks:
            s.close()
    return n


def _gravity_chain(design: RobotDesign, options: FilterOptions, gravity: np.ndarray) -> ChainModel:
    """The estimator's chain with gravity [m/s^2, base frame], at the estimator's own tolerance."""
    if options.kind == "baseline":
        return ChainModel(design, gravity=gravity)
    return ChainModel(design, tol=1e-6, gravity=gravity)


#: Streams the online estimator needs: tension triggers updates, displacement gives the
#: regime and the shape, the wrench is the measurement.
FILTER_STREAMS = (Stream.TENSION, Stream.DISPLACEMENT, Stream.WRENCH)


def filter_session(
    path: str | Path,
    options: FilterOptions | None = None,
    name: str | None = None,
    console: bool = True,
    design: RobotDesign | None = None,
    bias: np.ndarray | None = None,
    tare_reference: Sequence[float] | str | None = None,
) -> tuple[int, StreamEstimator]:
    """Run the online estimator over a recorded session and write its estimates back into the file.

    Parameters
    ----------
    path : session file
    options : FilterOptions, optional
        The estimator's settings (its kind, the torque channels, the contact side, ...).
    name : estimates group name (default ``"<kind>"`` or ``"<kind>_notorque"``)
    design : RobotDesign, optional
        Override the design stored in the session (e.g. a calibrated one).
    bias : ndarray (6,), optional
        A further F/T bias [N, N*mm] added back to every wrench sample; overrides the session's
        ``ft_bias`` (:class:`~bayes_proprio.models.rig.RigConventions`).
    tare_reference : sequence of float, ``"session"``, ``"none"`` or None
        The tensions [N] at which the F/T was tared and the encoders zeroed; by default the
        session's (``calibration_json.ft_tare``), ``"none"`` takes the samples as recorded.  The
        conventions applied are stored with the estimates (``rig_conventions``).  The
        session's gravity (:func:`~bayes_proprio.models.rig.session_gravity`) loads the
        estimator's chain with the design's weight.

    Raises
    ------
    SensorHealthError
        A stream of :data:`FILTER_STREAMS` is missing, unusable, dead or stuck
        (:func:`~bayes_proprio.session.health.stream_health`), named in the message.
    """
    from .drivers.replay import ReplayDriver
    from .errors import SensorHealthError
    from .session import read_session
    from .session.health import stream_health

    session = read_session(path, truth=False)
    problems = stream_health(session.streams, FILTER_STREAMS)
    if problems:
        raise SensorHealthError(f"{path}: cannot estimate: " + "; ".join(p.message() for p in problems))
    design = design or loads_design(session.design_toml, f"{path}:design_toml")
    opt = options or FilterOptions()
    gravity = session_gravity(session.calibration, f"{path}:/calibration_json")
    est = make_estimator(design, opt, **({} if gravity is None else {"chain": _gravity_chain(design, opt, gravity)}))
    rig = RigConventions.from_calibration(
        est.model.chain,
        session.calibration,
        tare_reference=tare_reference,
        extra_bias=bias,
        where=f"{path}:/calibration_json",
    )
    name = name or (opt.kind if opt.use_torques else f"{opt.kind}_notorque")
    meta = {"estimator": opt.kind, "use_torques": opt.use_torques, "side": opt.side, "design": design.name}
    sinks: list[EstimateSink] = [
        SessionSink(path, name, meta=meta | {"rig_conventions": rig.describe()}, meta_at_close=est.summary)
    ]
    if console:
        sinks.append(ConsoleSink())
    total = sum(len(v.t) for v in session.streams.values())
    with ReplayDriver(path, speed=None) as replay:
        n = run_online(rig.samples(replay), est, sinks, progress_total=total)
    return n, est
