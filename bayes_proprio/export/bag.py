"""Writing a session as a ROS 2 bag (rosbag2 folder, MCAP or sqlite3 storage) with ``rosbags``.

``to="mcap"`` writes ``PATH/metadata.yaml`` and ``PATH/<name>.mcap``, which rosbags'
``AnyReader``, ``ros2 bag play`` and Foxglove open as they are; ``to="rosbag2"`` the same
folder with the sqlite3 storage (``.db3``).  Topics and messages: :mod:`.topics`,
``docs/export.md``.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import InputError
from .messages import Message, RosMessages

if TYPE_CHECKING:
    from rosbags.interfaces import Connection, Qos

__all__ = ["ExportResult", "write_bag"]


def _latched_qos() -> list[Qos]:
    """The QoS ROS 2 publishes ``/tf_static`` with (reliable, transient local, depth 1), so that
    ``ros2 bag play`` hands the transform to subscribers that start late."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    inf = QosTime(2147483647, 4294967295)  # rmw's "infinite" duration
    return [
        Qos(
            QosHistory.KEEP_LAST,
            1,
            QosReliability.RELIABLE,
            QosDurability.TRANSIENT_LOCAL,
            inf,
            inf,
            QosLiveliness.AUTOMATIC,
            inf,
            False,
        )
    ]


@dataclass
class ExportResult:
    """What an export wrote.

    Attributes
    ----------
    path : Path     the bag folder (or CSV folder)
    format : str    ``"mcap"``, ``"rosbag2"`` or ``"csv"``
    counts : dict   messages (rows) per topic (file)
    shapes, shapes_failed : int   shapes drawn, and left out because a chain solve failed
    time_offset_s : float   added to every session time to make the stamps [s]
    """

    path: Path
    format: str
    counts: dict[str, int] = field(default_factory=dict)
    shapes: int = 0
    shapes_failed: int = 0
    time_offset_s: float = 0.0


def write_bag(
    out: str | Path,
    messages: Iterable[Message],
    rm: RosMessages,
    storage: str = "mcap",
    progress: bool | None = None,
    custom_data: dict[str, str] | None = None,
) -> dict[str, int]:
    """Write time-ordered ``messages`` into a new rosbag2 folder ``out``.

    Parameters
    ----------
    out : path of the bag folder (must not exist)
    messages : iterable of Message, in time order
    rm : RosMessages  (its typestore gives the message definitions)
    storage : {"mcap", "sqlite3"}
    progress : bool or None   a progress bar on stderr (None: when stderr is a terminal)
    custom_data : dict of str -> str   stored in ``metadata.yaml`` (``custom_data``)

    Returns
    -------
    dict
        Messages per topic.

    Raises
    ------
    InputError
        ``out`` exists, or the storage is unknown.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from ..progress import bar

    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise InputError(f"bag storage must be one of {', '.join(plugins)}, got {storage!r}")
    out = Path(out)
    if out.exists():
        raise InputError(f"{out} exists; rosbag2 writes a new folder: remove it or pass another --out")
    counts: dict[str, int] = {}
    conns: dict[str, Connection] = {}
    w = Writer(out, version=Writer.VERSION_LATEST, storage_plugin=plugins[storage])
    for k, v in (custom_data or {}).items():
        w.set_custom_data(k, v)
    try:
        with w:
            for m in bar(
                messages,
                desc=f"export {storage}",
                unit="msg",
                unit_scale=True,
                **({} if progress is None else {"disable": not progress}),
            ):
                c = conns.get(m.topic)
                if c is None:
                    qos = _latched_qos() if m.topic == "/tf_static" else ()
                    c = conns[m.topic] = w.add_connection(
                        m.topic, m.msgtype, typestore=rm.store, offered_qos_profiles=qos
                    )
                w.write(c, m.t_ns, rm.serialize(m))
                counts[m.topic] = counts.get(m.topic, 0) + 1
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # no half-written bag left behind
        raise
    return counts
