"""ROS 2 messages of a session: the sensor streams, the estimates and the estimated shape.

Everything here builds ``rosbags`` message objects (ROS 2 Humble definitions) from a session's
arrays; :mod:`.bag` serialises them into a rosbag2 (MCAP or sqlite3), :mod:`.live` onto a
ZeroMQ stream.  The topic and message layout is documented in ``docs/export.md``.

Units follow ROS (REP 103): positions in m, forces in N, torques in N*m, time stamps in
ns.  The session's mm and N*mm are divided by :data:`MM_PER_M` on the way out, so
:func:`bayes_proprio.session.import_rosbag` with its default scales reads the streams back.

Frames: ``ft_sensor`` (the F/T sensor's frame, in which the wrench stream is measured) and
``base`` (the robot base: estimates, shape, tip).  The static transform ``ft_sensor -> base``
comes from the design's F/T mount (``/tf_static``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray, IntArray
from ..errors import InputError

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

__all__ = [
    "FRAME_BASE",
    "FRAME_FT",
    "MM_PER_M",
    "Message",
    "RosMessages",
    "RosMsg",
    "quaternion_about_y",
    "rotation_to_quaternion",
]

MM_PER_M = 1000.0
FRAME_BASE = "base"
FRAME_FT = "ft_sensor"

WRENCH = "geometry_msgs/msg/WrenchStamped"
POINT = "geometry_msgs/msg/PointStamped"
POSE = "geometry_msgs/msg/PoseStamped"
POSE_COV = "geometry_msgs/msg/PoseWithCovarianceStamped"
PATH = "nav_msgs/msg/Path"
JOINTS = "sensor_msgs/msg/JointState"
ARRAY = "std_msgs/msg/Float64MultiArray"
TF = "tf2_msgs/msg/TFMessage"


class RosMsg(Protocol):
    """A ``rosbags`` message instance.  Its classes are made at run time from the typestore's
    message definitions; statically all that is known is the ROS type name each carries."""

    __msgtype__: ClassVar[str]


@dataclass(frozen=True)
class Message:
    """One message to write: ``topic``, ROS type name ``msgtype``, time ``t_ns`` [ns], ``msg``."""

    topic: str
    msgtype: str
    t_ns: int
    msg: RosMsg


def rotation_to_quaternion(R: ArrayLike) -> FloatArray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix (3, 3) (Shepperd's method)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = np.zeros(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q, float)
    unit: FloatArray = q / np.linalg.norm(q)
    return unit


def quaternion_about_y(phi: ArrayLike) -> FloatArray:
    """Quaternions ``(w, x, y, z)`` (n, 4) of rotations by ``phi`` (n,) [rad] about the base y axis.

    The chain is planar in the base x-z plane and its tangent at arc angle ``phi`` is
    ``(sin phi, 0, cos phi)``: rotating the base z axis by ``phi`` about y gives it.
    """
    phi = np.asarray(phi, float)
    z = np.zeros_like(phi)
    return np.column_stack([np.cos(phi / 2), z, np.sin(phi / 2), z])


class RosMessages:
    """Builds the messages of one session with a ``rosbags`` typestore.

    Parameters
    ----------
    typestore : rosbags Typestore, optional
        Message definitions (default ROS 2 Humble).
    """

    def __init__(self, typestore: Typestore | None = None) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.store = typestore if typestore is not None else get_typestore(Stores.ROS2_HUMBLE)
        T = self.store.types
        self._Time, self._Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
        self._V3, self._Pt, self._Q = (
            T["geometry_msgs/msg/Vector3"],
            T["geometry_msgs/msg/Point"],
            T["geometry_msgs/msg/Quaternion"],
        )
        self._Pose, self._T = T["geometry_msgs/msg/Pose"], T

    # ------------------------------------------------------------------ helpers
    def header(self, t_ns: int, frame: str) -> RosMsg:
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return self._Header(stamp=self._Time(sec=sec, nanosec=nsec), frame_id=frame)

    def pose(
        self, p_m: Sequence[float] | FloatArray, q_wxyz: Sequence[float] | FloatArray = (1.0, 0.0, 0.0, 0.0)
    ) -> RosMsg:
        return self._Pose(
            position=self._Pt(x=float(p_m[0]), y=float(p_m[1]), z=float(p_m[2])),
            orientation=self._Q(x=float(q_wxyz[1]), y=float(q_wxyz[2]), z=float(q_wxyz[3]), w=float(q_wxyz[0])),
        )

    def serialize(self, m: Message) -> bytes:
        """CDR bytes of a message."""
        return bytes(self.store.serialize_cdr(m.msg, m.msgtype))

    # ------------------------------------------------------------------ messages
    def wrench(self, t_ns: int, frame: str, force_n: ArrayLike, torque_nm: ArrayLike) -> RosMsg:
        W = self._T["geometry_msgs/msg/Wrench"]
        f, tq = np.asarray(force_n, float), np.asarray(torque_nm, float)
        return self._T[WRENCH](
            header=self.header(t_ns, frame),
            wrench=W(force=self._V3(x=f[0], y=f[1], z=f[2]), torque=self._V3(x=tq[0], y=tq[1], z=tq[2])),
        )

    def point(self, t_ns: int, frame: str, p_m: Sequence[float] | FloatArray) -> RosMsg:
        return self._T[POINT](
            header=self.header(t_ns, frame), point=self._Pt(x=float(p_m[0]), y=float(p_m[1]), z=float(p_m[2]))
        )

    def pose_stamped(
        self,
        t_ns: int,
        frame: str,
        p_m: Sequence[float] | FloatArray,
        q_wxyz: Sequence[float] | FloatArray = (1.0, 0.0, 0.0, 0.0),
    ) -> RosMsg:
        return self._T[POSE](header=self.header(t_ns, frame), pose=self.pose(p_m, q_wxyz))

    def point_with_covariance(
        self, t_ns: int, frame: str, p_m: Sequence[float] | FloatArray, cov_m2: ArrayLike
    ) -> RosMsg:
        """A point and its (3, 3) covariance [m^2] as ``PoseWithCovarianceStamped``.

        The orientation is not estimated: identity, and the rotational rows and columns of the
        6x6 covariance (x, y, z, rot x, rot y, rot z; row-major) are zero.
        """
        C = np.zeros((6, 6))
        C[:3, :3] = np.asarray(cov_m2, float)
        PWC = self._T["geometry_msgs/msg/PoseWithCovariance"]
        return self._T[POSE_COV](header=self.header(t_ns, frame), pose=PWC(pose=self.pose(p_m), covariance=C.ravel()))

    def path(self, t_ns: int, frame: str, points_m: ArrayLike) -> RosMsg:
        """A backbone (n, 3) [m] as ``nav_msgs/Path``; each pose's z axis along the tangent."""
        pts = np.asarray(points_m, float)
        d = np.gradient(pts, axis=0) if len(pts) > 1 else np.array([[0.0, 0.0, 1.0]])
        q = quaternion_about_y(np.arctan2(d[:, 0], d[:, 2]))
        poses = [self.pose_stamped(t_ns, frame, p, qq) for p, qq in zip(pts, q)]
        return self._T[PATH](header=self.header(t_ns, frame), poses=poses)

    def joints(
        self, t_ns: int, names: Sequence[str], position: ArrayLike | None = None, effort: ArrayLike | None = None
    ) -> RosMsg:
        empty = np.zeros(0, np.float64)
        return self._T[JOINTS](
            header=self.header(t_ns, ""),
            name=list(names),
            position=empty if position is None else np.asarray(position, np.float64),
            velocity=empty,
            effort=empty if effort is None else np.asarray(effort, np.float64),
        )

    def array(self, values: ArrayLike, labels: Sequence[str]) -> RosMsg:
        """A ``Float64MultiArray``: 1-D ``values`` with one dimension whose label lists ``labels``
        (comma-separated), or 2-D ``values`` (row-major) with dimensions ``labels[0]``, ``labels[1]``."""
        v = np.asarray(values, np.float64)
        D, L = self._T["std_msgs/msg/MultiArrayDimension"], self._T["std_msgs/msg/MultiArrayLayout"]
        if v.ndim == 1:
            dims = [D(label=",".join(labels), size=v.shape[0], stride=v.shape[0])]
        elif v.ndim == 2:
            dims = [
                D(label=labels[0], size=v.shape[0], stride=v.size),
                D(label=labels[1], size=v.shape[1], stride=v.shape[1]),
            ]
        else:
            raise InputError(f"array message: values must be 1-D or 2-D, got shape {v.shape}")
        return self._T[ARRAY](layout=L(dim=dims, data_offset=0), data=v.ravel())

    def static_transform(
        self, t_ns: int, parent: str, child: str, translation_m: ArrayLike, q_wxyz: ArrayLike
    ) -> RosMsg:
        TS, Tr = self._T["geometry_msgs/msg/TransformStamped"], self._T["geometry_msgs/msg/Transform"]
        tr = np.asarray(translation_m, float)
        q = np.asarray(q_wxyz, float)
        ts = TS(
            header=self.header(t_ns, parent),
            child_frame_id=child,
            transform=Tr(
                translation=self._V3(x=tr[0], y=tr[1], z=tr[2]), rotation=self._Q(x=q[1], y=q[2], z=q[3], w=q[0])
            ),
        )
        return self._T[TF](transforms=[ts])


def time_ns(t_s: ArrayLike, offset_s: float, what: str) -> IntArray:
    """Session times [s] to ROS time stamps [ns] (int64), refusing what a stamp cannot hold.

    Raises
    ------
    InputError
        A time is not finite, or negative after adding ``offset_s`` (ROS stamps are unsigned).
    """
    t = np.asarray(t_s, float) + float(offset_s)
    if t.size and not np.isfinite(t).all():
        raise InputError(
            f"{what}: {int((~np.isfinite(t)).sum())} time stamps are not finite; recover or re-import the session"
        )
    if t.size and t.min() < 0:
        raise InputError(
            f"{what}: time {t.min():.9g} s is negative; ROS stamps are unsigned: pass a time offset "
            f"of at least {-t.min() + float(offset_s):.9g} s (--time-offset)"
        )
    stamps: IntArray = np.round(t * 1e9).astype(np.int64)
    return stamps
