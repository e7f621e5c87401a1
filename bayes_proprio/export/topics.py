"""The topics of an exported session (``docs/export.md`` lists them with their units).

Sensor streams (as recorded, every row, in the order of their time stamps):

=========================  ===================================  ==========================================
topic                      type                                 content
=========================  ===================================  ==========================================
``/ft_sensor/wrench``      ``geometry_msgs/msg/WrenchStamped``  F [N], torque [N*m], frame ``ft_sensor``
``/cables/tension``        ``sensor_msgs/msg/JointState``       ``effort`` = tension [N], ``cable_<i>``
``/cables/displacement``   ``sensor_msgs/msg/JointState``       ``position`` = displacement [m]
``/tip_pose``              ``geometry_msgs/msg/PoseStamped``    tip pose [m], frame ``base`` (if recorded)
``/tf_static``             ``tf2_msgs/msg/TFMessage``           ``ft_sensor -> base`` from the design
=========================  ===================================  ==========================================

A simulated session's ground truth under ``/truth/``: ``contact_force``, ``state``, ``tip``,
``backbone`` (:func:`truth_messages`).

Per estimate set ``<name>`` under ``/bayes_proprio/<name>/``: ``contact_force``
(``WrenchStamped``, base frame), ``state`` / ``state_std`` / ``state_covariance`` /
``health`` (``Float64MultiArray``), ``tip`` (``PointStamped``), ``tip_covariance``
(``PoseWithCovarianceStamped``, when the set stores ``tip_cov``), and at the shape rate
``backbone`` (``nav_msgs/msg/Path``), ``contact_point`` (``PointStamped``) and
``contact_point_covariance`` (``PoseWithCovarianceStamped``) while in contact.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .._typing import FloatArray, IntArray
from ..errors import InputError
from ..samples import Stream
from .messages import (
    ARRAY,
    FRAME_BASE,
    FRAME_FT,
    JOINTS,
    MM_PER_M,
    PATH,
    POINT,
    POSE,
    POSE_COV,
    TF,
    WRENCH,
    Message,
    RosMessages,
    rotation_to_quaternion,
    time_ns,
)
from .shape import ShapeSampler, shape_times

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from ..design import RobotDesign
    from ..session import Estimates, Session

__all__ = ["ExportOptions", "estimate_messages", "estimate_topics", "stream_messages", "STREAM_TOPICS"]

#: Topic and type of each sensor stream.
STREAM_TOPICS: dict[Stream, tuple[str, str]] = {
    Stream.WRENCH: ("/ft_sensor/wrench", WRENCH),
    Stream.TENSION: ("/cables/tension", JOINTS),
    Stream.DISPLACEMENT: ("/cables/displacement", JOINTS),
    Stream.TIP_POSE: ("/tip_pose", POSE),
}

#: Topic suffix and type of each estimate topic.
ESTIMATE_TOPICS: dict[str, str] = {
    "contact_force": WRENCH,
    "state": ARRAY,
    "state_std": ARRAY,
    "state_covariance": ARRAY,
    "health": ARRAY,
    "tip": POINT,
    "tip_covariance": POSE_COV,
    "backbone": PATH,
    "contact_point": POINT,
    "contact_point_covariance": POSE_COV,
}

#: Entries of the ``health`` array, in order.
HEALTH_FIELDS = ("in_contact", "nis", "nis_dof", "nis_mismatch", "contact_mode")


@dataclass(frozen=True)
class ExportOptions:
    """What goes into an export.

    Attributes
    ----------
    estimates : sequence of str or None
        Estimate sets to export (None: all in the session; ``()``: none).
    streams : bool
        Export the sensor streams.
    truth : bool
        Export the simulated twin's ground truth, when the session has it (``/truth/...``).
    shape_rate_hz : float
        Rate of the shape topics (backbone, contact point and its covariance) [Hz]; each is a
        batch of chain solves (``inf``: at every estimate).
    time_offset_s : float or None
        Added to every session time before it becomes a ROS stamp [s] (stamps are unsigned).
        None: 0, or, when the session has times before 0 (a twin's clock offsets put the first
        samples a few microseconds before it), the offset that moves its earliest time to 0;
        :attr:`~.bag.ExportResult.time_offset_s` says which.
    points_per_element : int
        Backbone points per BCM element in the ``Path``.
    typestore : rosbags Typestore or None
        Message definitions (default ROS 2 Humble).
    """

    estimates: Sequence[str] | None = None
    streams: bool = True
    truth: bool = True
    shape_rate_hz: float = 50.0
    time_offset_s: float | None = None
    points_per_element: int = 3
    typestore: Typestore | None = field(default=None, repr=False)


def estimate_topics(name: str) -> dict[str, str]:
    """Topic -> type of estimate set ``name``."""
    return {f"/bayes_proprio/{name}/{k}": v for k, v in ESTIMATE_TOPICS.items()}


def stream_messages(
    session: Session, rm: RosMessages, design: RobotDesign, offset_s: float = 0.0
) -> list[Iterator[Message]]:
    """Messages of the sensor streams and ``/tf_static``: one time-ordered iterator per stream.

    The time stamps are checked here (:func:`~.messages.time_ns`), the messages built lazily.
    """
    ft = design.ft_sensor
    out: list[Iterator[Message]] = []
    t0 = min((float(sd.t.min()) for sd in session.streams.values() if len(sd)), default=None)
    if t0 is not None:
        # the base origin in the sensor frame, and the rotation from the base to the sensor frame
        ts = int(time_ns(np.array([t0]), offset_s, "tf_static")[0])
        out.append(
            iter(
                [
                    Message(
                        "/tf_static",
                        TF,
                        ts,
                        rm.static_transform(
                            ts,
                            FRAME_FT,
                            FRAME_BASE,
                            np.asarray(ft.offset, float) / MM_PER_M,
                            rotation_to_quaternion(ft.rotation),
                        ),
                    )
                ]
            )
        )
    names = [f"cable_{i}" for i in range(session.n_cables)]

    def rows(s: Stream, tn: np.ndarray, v: np.ndarray) -> Iterator[Message]:
        topic, typ = STREAM_TOPICS[s]
        for k in range(len(tn)):
            if s is Stream.WRENCH:
                msg = rm.wrench(tn[k], FRAME_FT, v[k, :3], v[k, 3:] / MM_PER_M)
            elif s is Stream.TENSION:
                msg = rm.joints(tn[k], names, effort=v[k])
            elif s is Stream.DISPLACEMENT:
                msg = rm.joints(tn[k], names, position=v[k] / MM_PER_M)
            else:
                msg = rm.pose_stamped(tn[k], FRAME_BASE, v[k, :3] / MM_PER_M, v[k, 3:])
            yield Message(topic, typ, int(tn[k]), msg)

    for s, sd in session.streams.items():
        if len(sd):
            order = np.argsort(sd.t, kind="stable")
            out.append(rows(s, time_ns(sd.t[order], offset_s, f"stream {s.value}"), sd.values[order]))
    return out


def truth_messages(
    session: Session, rm: RosMessages, design: RobotDesign, offset_s: float = 0.0
) -> list[Iterator[Message]]:
    """The simulated twin's ground truth under ``/truth/`` (one time-ordered iterator; empty
    without truth): ``contact_force`` (base frame), ``tip`` (pose), ``backbone`` (Path) and
    ``state`` (``in_contact, s_c [mm], eta_<i>``; s_c NaN without contact)."""
    tr = session.truth
    if tr is None or not len(tr):
        return []
    order = np.argsort(tr.t, kind="stable")
    tn = time_ns(tr.t[order], offset_s, "truth")
    R = np.asarray(design.ft_sensor.rotation, float)
    labels = ["in_contact [1]", "s_c [mm]"] + [f"eta_{i} [-]" for i in range(tr.eta.shape[1])]

    def rows() -> Iterator[Message]:
        for k, i in enumerate(order):
            t = int(tn[k])
            F = tr.contact_force[i] @ R  # sensor frame -> base frame (R: base to sensor)
            yield Message("/truth/contact_force", WRENCH, t, rm.wrench(t, FRAME_BASE, F, np.zeros(3)))
            yield Message(
                "/truth/state",
                ARRAY,
                t,
                rm.array(np.concatenate([[float(tr.in_contact[i]), tr.s_c[i]], tr.eta[i]]), labels),
            )
            yield Message(
                "/truth/tip", POSE, t, rm.pose_stamped(t, FRAME_BASE, tr.tip_pose[i, :3] / MM_PER_M, tr.tip_pose[i, 3:])
            )
            yield Message("/truth/backbone", PATH, t, rm.path(t, FRAME_BASE, tr.backbone[i] / MM_PER_M))

    return [rows()]


def resolve_time_offset(session: Session, sets: Sequence[Estimates], offset_s: float | None) -> float:
    """The offset [s] added to every time: ``offset_s``, or (None) what starts the session at 0."""
    if offset_s is not None:
        return float(offset_s)
    lo = min(
        [float(sd.t.min()) for sd in session.streams.values() if len(sd)]
        + [float(e.t.min()) for e in sets if len(e.t)],
        default=0.0,
    )
    return max(0.0, -lo) if np.isfinite(lo) else 0.0


def _tensions_at(session: Session, t: FloatArray) -> FloatArray:
    """The last good tension sample at or before each time ``t`` (the first one before it)."""
    sd = session.streams[Stream.TENSION]
    good = np.isfinite(sd.values).all(axis=1) & (sd.flags == 0) if len(sd) else np.zeros(0, bool)
    if not good.any():
        raise InputError(
            f"{session.path}: no valid tension samples, and the shape topics need the measured "
            "tensions; export without them (shape_rate_hz=0, --shape-rate 0)"
        )
    tt, vv = sd.t[good], sd.values[good]
    order = np.argsort(tt, kind="stable")
    tt, vv = tt[order], vv[order]
    i = np.clip(np.searchsorted(tt, t, side="right") - 1, 0, len(tt) - 1)
    latest: FloatArray = vv[i]
    return latest


def estimate_messages(
    session: Session,
    est: Estimates,
    rm: RosMessages,
    options: ExportOptions,
    offset_s: float = 0.0,
    sampler: ShapeSampler | None = None,
    stats: dict[str, int] | None = None,
) -> list[Iterator[Message]]:
    """Messages of one estimate set (:class:`~bayes_proprio.session.Estimates`): two
    time-ordered iterators, the per-estimate topics and the shape topics.

    The time stamps and the tensions the shape needs are checked here, the messages built
    (and the shapes solved) lazily.  ``stats`` (a dict) counts ``shapes`` drawn and
    ``shapes_failed`` (a chain solve did not converge: that shape is left out rather than
    drawn wrong).
    """
    stats = {} if stats is None else stats
    stats.setdefault("shapes", 0)
    stats.setdefault("shapes_failed", 0)
    tn = time_ns(est.t, offset_s, f"estimates {est.name}")
    shaped = sampler is not None and options.shape_rate_hz > 0 and est.mean.shape[1] == sampler.layout.dim
    idx = shape_times(est.t, options.shape_rate_hz) if shaped else np.zeros(0, np.int64)
    T = _tensions_at(session, est.t[idx]) if len(idx) else None
    return [_estimate_rows(est, rm, tn), _shape_rows(est, rm, tn, sampler, idx, T, stats)]


def _estimate_rows(est: Estimates, rm: RosMessages, tn: IntArray) -> Iterator[Message]:
    pre = f"/bayes_proprio/{est.name}/"
    n = len(est.t)
    f_idx = [i for i, lab in enumerate(est.labels) if lab.split()[0] in ("Fx", "Fy", "Fz")]
    x = est.extra
    inc = x.get("in_contact", np.ones(n, bool)).astype(bool)
    nis = x.get("nis", np.full(n, np.nan))
    dof = x.get("nis_dof", np.zeros(n))
    mism = x.get("nis_mismatch", np.zeros(n, bool))
    mode = x.get("contact_mode", np.full(n, -1))
    tip = x.get("tip_pos")
    tip_cov = x.get("tip_cov")
    std = np.sqrt(np.clip(np.einsum("nii->ni", est.cov), 0.0, None))
    for i in range(n):
        t = int(tn[i])
        F = est.mean[i, f_idx] if len(f_idx) == 3 else np.full(3, np.nan)
        yield Message(pre + "contact_force", WRENCH, t, rm.wrench(t, FRAME_BASE, F, np.zeros(3)))
        yield Message(pre + "state", ARRAY, t, rm.array(est.mean[i], est.labels))
        yield Message(pre + "state_std", ARRAY, t, rm.array(std[i], est.labels))
        yield Message(pre + "state_covariance", ARRAY, t, rm.array(est.cov[i], ("row", "column")))
        yield Message(
            pre + "health",
            ARRAY,
            t,
            rm.array(np.array([inc[i], nis[i], dof[i], mism[i], mode[i]], float), HEALTH_FIELDS),
        )
        if tip is not None and np.isfinite(tip[i]).all():
            yield Message(pre + "tip", POINT, t, rm.point(t, FRAME_BASE, tip[i] / MM_PER_M))
            if tip_cov is not None and np.isfinite(tip_cov[i]).all():
                yield Message(
                    pre + "tip_covariance",
                    POSE_COV,
                    t,
                    rm.point_with_covariance(t, FRAME_BASE, tip[i] / MM_PER_M, tip_cov[i] / MM_PER_M**2),
                )


def _shape_rows(
    est: Estimates,
    rm: RosMessages,
    tn: IntArray,
    sampler: ShapeSampler | None,
    idx: IntArray,
    T: FloatArray | None,
    stats: dict[str, int],
) -> Iterator[Message]:
    if sampler is None or T is None:  # no shape topics (idx is empty then)
        return
    pre = f"/bayes_proprio/{est.name}/"
    inc = est.extra.get("in_contact", np.ones(len(est.t), bool)).astype(bool)
    for j, i in enumerate(idx):
        t = int(tn[i])
        if not np.isfinite(est.mean[i]).all():
            continue
        cov = est.cov[i] if np.isfinite(est.cov[i]).all() else None
        sh = sampler.shape(est.mean[i], cov, T[j], bool(inc[i]))
        if not sh.converged:
            stats["shapes_failed"] += 1
            continue
        stats["shapes"] += 1
        yield Message(pre + "backbone", PATH, t, rm.path(t, FRAME_BASE, sh.backbone / MM_PER_M))
        if inc[i] and np.isfinite(sh.contact_point).all():
            yield Message(pre + "contact_point", POINT, t, rm.point(t, FRAME_BASE, sh.contact_point / MM_PER_M))
            if np.isfinite(sh.contact_cov).all():
                yield Message(
                    pre + "contact_point_covariance",
                    POSE_COV,
                    t,
                    rm.point_with_covariance(t, FRAME_BASE, sh.contact_point / MM_PER_M, sh.contact_cov / MM_PER_M**2),
                )
