"""Live estimates on a ZeroMQ PUB socket, in the topics and ROS 2 messages of an exported bag.

Every message is one ZeroMQ multipart message of three frames:

1. the topic, UTF-8 (``/bayes_proprio/<name>/contact_force``, ...; a SUB socket filters on
   its prefix),
2. the ROS 2 type name, UTF-8 (``geometry_msgs/msg/WrenchStamped``, ...),
3. the message, CDR-serialised as ROS 2 does (``rosbags``' ``typestore.deserialize_cdr(frame,
   type)`` reads it; so does any ROS 2 CDR decoder).

The topics are those of :mod:`.topics` for one estimate set (``docs/export.md``); the sensor
streams are not republished.  The shape topics (backbone, contact point and its covariance)
are solved at ``shape_rate_hz`` from the latest tensions, which :meth:`LivePublisher.tap`
picks from the sample stream on its way to the estimator.

The socket binds to ``tcp://127.0.0.1:5556`` unless an address is given (``tcp://*:5556``
for every interface; port ``*`` picks a free one); :attr:`LivePublisher.endpoint` is where it
listens.  ZeroMQ's PUB drops messages for subscribers that are not connected yet or too slow
(its high-water mark), so the estimator is never held up by a subscriber.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING

import numpy as np

from ..errors import InputError
from ..samples import Sample, Stream
from .messages import ARRAY, FRAME_BASE, MM_PER_M, PATH, POINT, POSE_COV, WRENCH, Message, RosMessages
from .shape import ShapeSampler
from .topics import HEALTH_FIELDS

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

    from ..design import RobotDesign
    from ..estimates import Estimate

__all__ = ["DEFAULT_ADDRESS", "LivePublisher"]

DEFAULT_ADDRESS = "tcp://127.0.0.1:5556"


class LivePublisher:
    """An estimate sink that publishes every estimate on a ZeroMQ PUB socket.

    Parameters
    ----------
    design : RobotDesign
        For the shape topics.
    name : str
        Estimate set name in the topics (``/bayes_proprio/<name>/...``).
    address : str
        ZeroMQ endpoint to bind (default :data:`DEFAULT_ADDRESS`, localhost only).
    shape_rate_hz : float
        Rate of the shape topics [Hz] (0: none).
    side : float
        Contact surface side, as the estimator's.
    typestore : rosbags Typestore, optional
    """

    def __init__(
        self,
        design: RobotDesign,
        name: str = "ukf",
        address: str = DEFAULT_ADDRESS,
        shape_rate_hz: float = 20.0,
        side: float = -1.0,
        typestore: Typestore | None = None,
    ) -> None:
        try:
            import zmq
        except ImportError as exc:  # pragma: no cover - pyzmq is a dependency
            raise InputError(f"the live stream needs pyzmq ({exc}); pip install pyzmq") from exc
        if not shape_rate_hz >= 0:
            raise InputError(f"live shape rate must be >= 0 [Hz], got {shape_rate_hz!r}")
        self.name = name
        self.rm = RosMessages(typestore)
        self.sampler = ShapeSampler(design, side=side) if shape_rate_hz > 0 else None
        self.shape_rate_hz = float(shape_rate_hz)
        self._ctx: zmq.Context[zmq.Socket[bytes]] = zmq.Context.instance()
        self._sock = self._ctx.socket(zmq.PUB)
        self._sock.setsockopt(zmq.LINGER, 1000)  # at close, up to 1 s to send what is queued
        try:
            self._sock.bind(address)
        except zmq.ZMQError as exc:
            self._sock.close(0)
            raise InputError(
                f"cannot publish on {address!r} ({exc}); give a free tcp://HOST:PORT (port * picks one)"
            ) from exc
        self.endpoint: str = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self.tension: np.ndarray | None = None
        self.sent = 0
        self._next_shape = -np.inf

    def tap(self, samples: Iterable[Sample]) -> Iterator[Sample]:
        """Pass ``samples`` through, keeping the latest good tension for the shape topics."""
        for s in samples:
            if s.stream is Stream.TENSION and not s.flags and np.isfinite(s.values).all():
                self.tension = np.asarray(s.values, float)
            yield s

    def _send(self, m: Message) -> None:
        self._sock.send_multipart([m.topic.encode(), m.msgtype.encode(), self.rm.serialize(m)])
        self.sent += 1

    def write(self, e: Estimate) -> None:
        """Publish one :class:`~bayes_proprio.estimates.Estimate`."""
        pre = f"/bayes_proprio/{self.name}/"
        t = int(round(max(e.t, 0.0) * 1e9))
        rm = self.rm
        labels = e.layout.labels
        self._send(Message(pre + "contact_force", WRENCH, t, rm.wrench(t, FRAME_BASE, e.force, np.zeros(3))))
        self._send(Message(pre + "state", ARRAY, t, rm.array(e.mean, labels)))
        self._send(Message(pre + "state_std", ARRAY, t, rm.array(e.std, labels)))
        self._send(Message(pre + "state_covariance", ARRAY, t, rm.array(e.cov, ("row", "column"))))
        self._send(
            Message(
                pre + "health",
                ARRAY,
                t,
                rm.array(
                    np.array([e.in_contact, e.nis, e.nis_dof, e.nis_mismatch, int(e.regime.contact)], float),
                    HEALTH_FIELDS,
                ),
            )
        )
        if np.isfinite(e.tip_position).all():
            self._send(Message(pre + "tip", POINT, t, rm.point(t, FRAME_BASE, e.tip_position / MM_PER_M)))
            if np.isfinite(e.tip_cov).all():
                self._send(
                    Message(
                        pre + "tip_covariance",
                        POSE_COV,
                        t,
                        rm.point_with_covariance(t, FRAME_BASE, e.tip_position / MM_PER_M, e.tip_cov / MM_PER_M**2),
                    )
                )
        if self.sampler is None or self.tension is None or e.t < self._next_shape or not np.isfinite(e.mean).all():
            return
        self._next_shape = e.t + 1.0 / self.shape_rate_hz
        cov = e.cov if np.isfinite(e.cov).all() else None
        sh = self.sampler.shape(e.mean, cov, self.tension, e.in_contact)
        if not sh.converged:
            return
        self._send(Message(pre + "backbone", PATH, t, rm.path(t, FRAME_BASE, sh.backbone / MM_PER_M)))
        if e.in_contact and np.isfinite(sh.contact_point).all():
            self._send(Message(pre + "contact_point", POINT, t, rm.point(t, FRAME_BASE, sh.contact_point / MM_PER_M)))
            if np.isfinite(sh.contact_cov).all():
                self._send(
                    Message(
                        pre + "contact_point_covariance",
                        POSE_COV,
                        t,
                        rm.point_with_covariance(
                            t, FRAME_BASE, sh.contact_point / MM_PER_M, sh.contact_cov / MM_PER_M**2
                        ),
                    )
                )

    def close(self) -> None:
        """Close the socket (queued messages get up to 1 s to go out)."""
        if not self._sock.closed:
            self._sock.close()
