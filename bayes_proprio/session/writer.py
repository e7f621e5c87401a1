"""Writing session files: the recorder (:class:`SessionWriter`) and estimate write-back.

The writer creates every group and dataset up front, switches the file to HDF5 SWMR
(single-writer / multiple-reader) mode, then appends.  Samples are buffered in memory and
written at each flush; a flush happens at least every ``flush_interval_s`` seconds of wall
time (by a background thread, so a producer that stalls is flushed too), on :meth:`flush`
and on :meth:`close`.

Each flush is a two-phase commit: the new rows are written and flushed to the file first,
then each group's ``committed_rows`` counter is advanced and flushed.  A reader (also one
reading a file whose writer was killed) trusts only the first ``committed_rows`` rows, so it
always sees a consistent prefix: a crash loses at most the rows since the last flush.
"""
from __future__ import annotations

import atexit
import datetime as _dt
import json
import os
import threading
import time
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from .. import __version__
from ..errors import InputError, SessionError, ShapeError
from ..samples import STREAM_UNITS, Sample, SampleFlag, Stream, TruthSample, stream_width
from . import schema as S

_FLAG_MAX = 0xFFFF
_INITIAL_CAPACITY = 1024
_KEEP_CAPACITY = 1 << 16  # rows a buffer keeps allocated between flushes


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="milliseconds")


class _Columns:
    """Growable in-memory buffer of rows for a set of named columns."""

    __slots__ = ("shapes", "dtypes", "arrays", "n", "cap")

    def __init__(self, shapes: dict[str, tuple[int, ...]], dtypes: dict[str, np.dtype]) -> None:
        self.shapes = shapes
        self.dtypes = dtypes
        self.n = 0
        self.cap = 0
        self.arrays: dict[str, np.ndarray] = {}
        self._alloc(_INITIAL_CAPACITY)

    def _alloc(self, cap: int) -> None:
        new = {k: np.empty((cap,) + self.shapes[k], dtype=self.dtypes[k]) for k in self.shapes}
        for k, a in self.arrays.items():
            new[k][: self.n] = a[: self.n]
        self.arrays = new
        self.cap = cap

    def reserve(self, extra: int) -> None:
        need = self.n + extra
        if need > self.cap:
            self._alloc(max(need, 2 * self.cap))

    def clear(self) -> None:
        self.n = 0
        if self.cap > _KEEP_CAPACITY:
            self.arrays = {}
            self._alloc(_KEEP_CAPACITY)


class _Group:
    """One appendable group of the file: its datasets, its buffer and its commit counter.

    All datasets of a group share the same number of rows per chunk, and rows are written in
    chunk-aligned slabs, so the chunks of a group's datasets are allocated side by side in
    time order.  A file cut at its tail then loses only the rows after the cut (see
    :mod:`bayes_proprio.session.reader`), also when one flush writes a long block.
    """

    def __init__(self, h5group: h5py.Group, shapes: dict[str, tuple[int, ...]], dtypes: dict[str, np.dtype]) -> None:
        self.group = h5group
        self.buf = _Columns(shapes, dtypes)
        self.chunk_rows = min(S.chunk_rows(shape, dtypes[name].itemsize) for name, shape in shapes.items())
        self.datasets: dict[str, h5py.Dataset] = {}
        for name, shape in shapes.items():
            self.datasets[name] = h5group.create_dataset(
                name,
                shape=(0,) + shape,
                maxshape=(None,) + shape,
                dtype=dtypes[name],
                chunks=(self.chunk_rows,) + shape,
            )
        self.committed = h5group.create_dataset(S.COMMITTED, data=np.zeros(1, dtype=np.int64))
        self.rows = 0  # rows written to the datasets
        self.committed_rows = 0  # rows covered by the committed counter

    def slabs(self) -> list[tuple[float, int, int]]:
        """Chunk-aligned pieces ``(t of first row, start, stop)`` of the buffered rows."""
        m = self.buf.n
        out = []
        i, row, cr = 0, self.rows, self.chunk_rows
        t = self.buf.arrays["t"]
        while i < m:
            j = min(m, i + (cr - row % cr))
            out.append((float(t[i]), i, j))
            row += j - i
            i = j
        return out

    def grow(self) -> None:
        """Extend the datasets to hold the buffered rows (allocates no chunk yet)."""
        if self.buf.n:
            for ds in self.datasets.values():
                ds.resize(self.rows + self.buf.n, axis=0)

    def write_slab(self, i: int, j: int) -> None:
        n0 = self.rows
        for name, ds in self.datasets.items():
            ds[n0 + i : n0 + j] = self.buf.arrays[name][i:j]

    def finish(self) -> None:
        self.rows += self.buf.n
        self.buf.clear()

    def write_buffer(self) -> bool:
        """Write this group's buffered rows (without committing them); True if any."""
        if self.buf.n == 0:
            return False
        self.grow()
        for _, i, j in self.slabs():
            self.write_slab(i, j)
        self.finish()
        return True

    def commit(self) -> bool:
        if self.committed_rows == self.rows:
            return False
        self.committed[0] = self.rows
        self.committed_rows = self.rows
        return True


class SessionWriter:
    """Records one session into an HDF5 session file, appendable while being read.

    Parameters
    ----------
    path : str or Path
        File to create (conventionally ``*.h5``).  An existing file is never replaced unless
        ``overwrite=True``.
    n_cables : int
        Number of cables; the width of the ``tension`` and ``displacement`` streams.
    design_toml : str
        The robot design as TOML text (stored verbatim in root attribute ``design_toml``).
    design_name : str
        Name of the design, e.g. ``"two-tendon-planar"``.
    calibration : dict or None
        Calibration used while recording (JSON-serialisable), stored as ``calibration_json``.
    stream_meta : dict or None
        Free-form sensor metadata per stream, ``{Stream or name: {str: str | float}}``, e.g.
        ``{"wrench": {"sensor": "ATI Nano17", "rate_hz": 7000.0}}``.  Stored as each stream
        group's ``meta_json`` attribute.
    flush_interval_s : float
        Longest wall time [s] between flushes, in (0, 1].  A crash loses at most this much.
    truth_points : int or None
        Number of backbone points of the ground truth.  Give it to record ground truth with
        :meth:`append_truth` (the ``/truth`` group must exist before recording starts).
    overwrite : bool
        Replace an existing file at ``path``.
    background_flush : bool
        Flush from a background thread when the interval has passed, even if no sample
        arrives.  If False, flushes happen only inside :meth:`append` calls and :meth:`flush`.
    fsync : bool
        Also ``fsync`` the file at each flush phase, so that flushed rows survive a power cut
        or OS crash, not only a crash of the recording process.

    Examples
    --------
    >>> with SessionWriter("run.h5", 2, toml_text, "planar") as w:  # doctest: +SKIP
    ...     w.append(Sample(Stream.TENSION, 0.0, [1.0, 2.0]))
    ...     w.append_block(Stream.WRENCH, t, wrench)  # t (n,), wrench (n, 6)
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        n_cables: int,
        design_toml: str,
        design_name: str,
        calibration: Mapping[str, Any] | None = None,
        stream_meta: Mapping[Stream | str, Mapping[str, Any]] | None = None,
        flush_interval_s: float = 0.5,
        *,
        truth_points: int | None = None,
        overwrite: bool = False,
        background_flush: bool = True,
        fsync: bool = True,
    ) -> None:
        self.path = Path(path)
        self.fsync = bool(fsync)
        if isinstance(n_cables, bool) or not isinstance(n_cables, (int, np.integer)) or n_cables < 1:
            raise InputError(f"n_cables must be a positive int, got {n_cables!r}")
        if not isinstance(design_toml, str):
            raise InputError(f"design_toml must be the design as TOML text (str), got {type(design_toml).__name__}")
        if not isinstance(design_name, str) or not design_name:
            raise InputError(f"design_name must be a non-empty str, got {design_name!r}")
        try:
            interval = float(flush_interval_s)
        except (TypeError, ValueError):
            raise InputError(f"flush_interval_s must be a number of seconds in (0, 1], got {flush_interval_s!r}") from None
        if not (0.0 < interval <= 1.0):
            raise InputError(
                f"flush_interval_s must be in (0, 1] s so that a crash loses at most one second, got {flush_interval_s!r}"
            )
        if truth_points is not None and (
            isinstance(truth_points, bool) or not isinstance(truth_points, (int, np.integer)) or truth_points < 1
        ):
            raise InputError(f"truth_points must be a positive int (backbone points) or None, got {truth_points!r}")
        cal_json = S.dumps_meta(calibration, "calibration")
        metas: dict[Stream, str] = {s: "{}" for s in Stream}
        for key, meta in (stream_meta or {}).items():
            s = S.stream_key(key)
            metas[s] = S.dumps_meta(meta, f"stream_meta[{s.value!r}]")

        if self.path.exists() and not overwrite:
            raise SessionError(
                f"{self.path}: the file already exists; a session writer never replaces a recording. "
                "Choose a new file name or pass overwrite=True."
            )
        self.n_cables = int(n_cables)
        self.flush_interval_s = interval
        self.truth_points = None if truth_points is None else int(truth_points)
        self._widths = {s: stream_width(s, self.n_cables) for s in Stream}
        self._lock = threading.RLock()
        self._closed = False
        self._error: BaseException | None = None
        try:
            self._file = h5py.File(
                self.path, "w" if overwrite else "x", libver="latest", meta_block_size=S.META_BLOCK_SIZE,
                rdcc_nbytes=0,  # no chunk cache: chunks are allocated in the order they are written
            )
        except FileExistsError as exc:
            raise SessionError(
                f"{self.path}: the file already exists; a session writer never replaces a recording. "
                "Choose a new file name or pass overwrite=True."
            ) from exc
        except OSError as exc:
            raise SessionError(f"{self.path}: cannot create the session file ({exc}). Check the folder exists and is writable.") from exc
        try:
            f = self._file
            f.attrs["schema_version"] = np.int64(S.SCHEMA_VERSION)
            f.attrs["created_utc"] = _utc_now()
            f.attrs["software_version"] = __version__
            f.attrs["n_cables"] = np.int64(self.n_cables)
            f.attrs["design_toml"] = design_toml
            f.attrs["design_name"] = design_name
            f.attrs["calibration_json"] = cal_json
            f.attrs["units_json"] = json.dumps(S.units_document(self.n_cables), sort_keys=True)
            sg = f.create_group(S.STREAMS_GROUP)
            self._streams: dict[Stream, _Group] = {}
            for s in Stream:
                g = sg.create_group(s.value)
                g.attrs["units"] = STREAM_UNITS[s]
                g.attrs["width"] = np.int64(self._widths[s])
                g.attrs["meta_json"] = metas[s]
                w = self._widths[s]
                self._streams[s] = _Group(
                    g, {"t": (), "values": (w,), "flags": (), "seq": ()}, dict(S.STREAM_DATASETS)
                )
            self._truth: _Group | None = None
            if self.truth_points is not None:
                tg = f.create_group(S.TRUTH_GROUP)
                tg.attrs["n_points"] = np.int64(self.truth_points)
                tg.attrs["units_json"] = json.dumps(S.TRUTH_UNITS, sort_keys=True)
                shapes = {
                    "t": (),
                    "contact_force": (3,),
                    "s_c": (),
                    "in_contact": (),
                    "tip_pose": (7,),
                    "backbone": (self.truth_points, 3),
                    "eta": (self.n_cables,),
                }
                self._truth = _Group(tg, shapes, dict(S.TRUTH_DATASETS))
            f.create_group(S.ESTIMATES_GROUP)
            f.flush()
            f.swmr_mode = True
        except Exception:
            self._file.close()
            raise
        self._last_flush = time.monotonic()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        if background_flush:
            self._thread = threading.Thread(target=self._flush_loop, name=f"session-flush:{self.path.name}", daemon=True)
            self._thread.start()
        atexit.register(self.close)  # an interpreter that exits without close() still flushes

    # -- context manager ----------------------------------------------------------------
    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- appending ----------------------------------------------------------------------
    def append(self, sample: Sample) -> None:
        """Buffer one sample (flagged samples included); flush if the interval has passed.

        Parameters
        ----------
        sample : Sample
            Its values must have the stream's width (6 wrench, 7 tip pose, ``n_cables``
            tension and displacement).
        """
        if not isinstance(sample, Sample):
            raise InputError(f"append() takes a Sample, got {type(sample).__name__}; use append_truth() for TruthSample")
        stream = sample.stream
        w = self._widths.get(stream)
        if w is None:
            raise InputError(f"sample.stream must be a Stream, got {stream!r}")
        v = sample.values
        if v.shape[0] != w:
            raise ShapeError(
                f"{stream.value} sample at t={sample.t} s has {v.shape[0]} values; this session "
                f"({self.n_cables} cables) needs {w}"
            )
        with self._lock:
            self._check_open()
            buf = self._streams[stream].buf
            i = buf.n
            if i == buf.cap:
                buf.reserve(1)
            a = buf.arrays
            a["t"][i] = sample.t
            a["values"][i] = v
            a["flags"][i] = int(sample.flags) & _FLAG_MAX
            a["seq"][i] = sample.seq
            buf.n = i + 1
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._flush_locked()

    def append_block(
        self,
        stream: Stream | str,
        t: np.ndarray,
        values: np.ndarray,
        flags: np.ndarray | None = None,
        seq: np.ndarray | None = None,
    ) -> None:
        """Buffer many samples of one stream at once (vectorised :meth:`append`).

        Parameters
        ----------
        stream : Stream or str
            Which stream.
        t : array_like, shape (n,)
            Time stamps [s]; must be finite.
        values : array_like, shape (n, width)
            Readings in the units of :data:`~bayes_proprio.samples.STREAM_UNITS`.  Rows with
            a NaN or infinite value get :attr:`SampleFlag.NAN` added and are kept.
        flags : array_like of int, shape (n,), optional
            :class:`SampleFlag` bits (default all OK).
        seq : array_like of int, shape (n,), optional
            Source sequence numbers (default -1).
        """
        s = S.stream_key(stream)
        w = self._widths[s]
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ShapeError(f"append_block({s.value}): t must have shape (n,), got {t.shape}")
        n = t.shape[0]
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (n, w):
            raise ShapeError(f"append_block({s.value}): values must have shape ({n}, {w}), got {values.shape}")
        bad_t = ~np.isfinite(t)
        if bad_t.any():
            i = int(np.argmax(bad_t))
            raise InputError(
                f"append_block({s.value}): t[{i}] = {float(t[i])!r} is not a finite time in s; every stored "
                "sample needs a time stamp (flag the values, not the time)"
            )
        if flags is None:
            fl = np.zeros(n, dtype=np.uint16)
        else:
            f_in = np.asarray(flags)
            if f_in.shape != (n,):
                raise ShapeError(f"append_block({s.value}): flags must have shape ({n},), got {f_in.shape}")
            if f_in.size and (not np.issubdtype(f_in.dtype, np.integer) or f_in.min() < 0 or f_in.max() > _FLAG_MAX):
                raise InputError(f"append_block({s.value}): flags must be SampleFlag bits (ints in 0..65535)")
            fl = f_in.astype(np.uint16)
        nonfinite = ~np.isfinite(values).all(axis=1)
        if nonfinite.any():
            fl = fl | np.where(nonfinite, np.uint16(SampleFlag.NAN), np.uint16(0)).astype(np.uint16)
        if seq is None:
            sq = np.full(n, -1, dtype=np.int64)
        else:
            sq = np.asarray(seq)
            if sq.shape != (n,):
                raise ShapeError(f"append_block({s.value}): seq must have shape ({n},), got {sq.shape}")
            if sq.size and not np.issubdtype(sq.dtype, np.integer):
                raise InputError(f"append_block({s.value}): seq must be integers, got dtype {sq.dtype}")
            sq = sq.astype(np.int64)
        if n == 0:
            return
        with self._lock:
            self._check_open()
            buf = self._streams[s].buf
            buf.reserve(n)
            i = buf.n
            a = buf.arrays
            a["t"][i : i + n] = t
            a["values"][i : i + n] = values
            a["flags"][i : i + n] = fl
            a["seq"][i : i + n] = sq
            buf.n = i + n
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._flush_locked()

    def append_truth(self, truth: TruthSample) -> None:
        """Buffer one ground-truth record of the simulated twin.

        Parameters
        ----------
        truth : TruthSample
            ``contact_force`` (3,) [N], ``s_c`` [mm], ``tip_pose`` (7,), ``backbone``
            (truth_points, 3) [mm], ``eta`` (n_cables,) or empty (stored as NaN, unknown).
        """
        if not isinstance(truth, TruthSample):
            raise InputError(f"append_truth() takes a TruthSample, got {type(truth).__name__}")
        eta = np.asarray(truth.eta, dtype=np.float64)
        if eta.size == 0:
            eta = np.full(self.n_cables, np.nan)
        self.append_truth_block(
            [truth.t],
            np.asarray(truth.contact_force, dtype=np.float64)[None],
            [truth.s_c],
            [bool(truth.in_contact)],
            np.asarray(truth.tip_pose, dtype=np.float64)[None],
            np.asarray(truth.backbone, dtype=np.float64)[None],
            eta[None],
        )

    def append_truth_block(
        self,
        t: np.ndarray,
        contact_force: np.ndarray,
        s_c: np.ndarray,
        in_contact: np.ndarray,
        tip_pose: np.ndarray,
        backbone: np.ndarray,
        eta: np.ndarray | None = None,
    ) -> None:
        """Buffer many ground-truth records at once (vectorised :meth:`append_truth`).

        Parameters
        ----------
        t : array_like, shape (n,)
            Times [s], finite.
        contact_force : array_like, shape (n, 3)
            Resultant contact force [N], F/T sensor frame.
        s_c : array_like, shape (n,)
            Contact location along the backbone [mm] (NaN without contact).
        in_contact : array_like of bool, shape (n,)
        tip_pose : array_like, shape (n, 7)
            Tip position [mm] and quaternion (w, x, y, z).
        backbone : array_like, shape (n, truth_points, 3)
            Backbone points [mm].
        eta : array_like, shape (n, n_cables), optional
            Cable friction states; NaN (unknown) if omitted.
        """
        if self._truth is None:
            raise InputError(
                f"{self.path}: this writer records no ground truth; pass truth_points=<number of backbone "
                "points> to SessionWriter to create the /truth group before recording starts"
            )
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 1:
            raise ShapeError(f"truth t must have shape (n,), got {t.shape}")
        n = t.shape[0]
        if not np.isfinite(t).all():
            i = int(np.argmax(~np.isfinite(t)))
            raise InputError(f"truth t[{i}] = {float(t[i])!r} is not a finite time in s")
        npts = self.truth_points
        arrays = {
            "contact_force": (np.asarray(contact_force, dtype=np.float64), (n, 3), "[N]"),
            "s_c": (np.asarray(s_c, dtype=np.float64), (n,), "[mm]"),
            "in_contact": (np.asarray(in_contact, dtype=bool), (n,), ""),
            "tip_pose": (np.asarray(tip_pose, dtype=np.float64), (n, 7), "[mm, quaternion]"),
            "backbone": (np.asarray(backbone, dtype=np.float64), (n, npts, 3), f"[mm] (truth_points={npts})"),
            "eta": (
                np.full((n, self.n_cables), np.nan) if eta is None else np.asarray(eta, dtype=np.float64),
                (n, self.n_cables),
                "",
            ),
        }
        for key, (a, shape, unit) in arrays.items():
            if a.shape != shape:
                at = f" at t={t[0]} s" if n else ""
                raise ShapeError(f"truth {key} must have shape {shape} {unit}, got {a.shape}{at}".replace("  ", " "))
        if n == 0:
            return
        with self._lock:
            self._check_open()
            buf = self._truth.buf
            buf.reserve(n)
            i = buf.n
            buf.arrays["t"][i : i + n] = t
            for key, (a, _, _) in arrays.items():
                buf.arrays[key][i : i + n] = a
            buf.n = i + n
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._flush_locked()

    # -- flushing -------------------------------------------------------------------------
    def flush(self) -> None:
        """Write every buffered row to the file and commit it (two-phase, see module doc)."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def _groups(self) -> list[_Group]:
        gs = list(self._streams.values())
        if self._truth is not None:
            gs.append(self._truth)
        return gs

    def _flush_locked(self) -> None:
        try:
            groups = [g for g in self._groups() if g.buf.n]
            wrote = bool(groups)
            # all groups' rows in time order, one chunk-aligned slab at a time
            plan = sorted((t0, k, i, j) for k, g in enumerate(groups) for t0, i, j in g.slabs())
            for g in groups:
                g.grow()
            for _, k, i, j in plan:
                groups[k].write_slab(i, j)
            for g in groups:
                g.finish()
            if wrote:
                self._file.flush()  # phase 1: the rows are in the file
                self._sync()
            committed = False
            for g in self._groups():
                committed |= g.commit()
            if committed:
                self._file.flush()  # phase 2: the counters that make them visible
                self._sync()
        except Exception as exc:
            self._error = exc
            raise SessionError(f"{self.path}: writing to the session file failed ({exc}). Check free disk space.") from exc
        finally:
            self._last_flush = time.monotonic()

    def _sync(self) -> None:
        """fsync the file so a flush also survives a power cut (HDF5 only writes to the OS)."""
        if not self.fsync:
            return
        try:
            fd = self._file.id.get_vfd_handle()
        except Exception:  # pragma: no cover - a driver without a POSIX descriptor
            return
        if isinstance(fd, int) and fd >= 0:
            os.fsync(fd)

    def _flush_loop(self) -> None:
        while not self._wake.wait(self.flush_interval_s / 2):
            with self._lock:
                if self._closed or self._error is not None:
                    return
                if time.monotonic() - self._last_flush >= self.flush_interval_s:
                    try:
                        self._flush_locked()
                    except SessionError:
                        return

    def _check_open(self) -> None:
        if self._closed:
            raise SessionError(f"{self.path}: the session writer is closed; open a new SessionWriter to record more")
        if self._error is not None:
            raise SessionError(
                f"{self.path}: an earlier write failed ({self._error}); the rows flushed before it are safe. "
                "Check free disk space and record into a new file."
            ) from self._error

    # -- status ----------------------------------------------------------------------------
    def committed_rows(self, stream: Stream | str) -> int:
        """Rows of ``stream`` flushed and committed so far (read under the writer's lock, so
        never in the middle of the background flush)."""
        with self._lock:
            return self._streams[S.stream_key(stream)].committed_rows

    def buffered_rows(self, stream: Stream | str) -> int:
        """Rows of ``stream`` waiting in memory for the next flush (under the writer's lock)."""
        with self._lock:
            return self._streams[S.stream_key(stream)].buf.n

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Flush everything and close the file.  Idempotent."""
        with self._lock:
            if self._closed:
                return
            try:
                if self._error is None:
                    self._flush_locked()
            finally:
                self._closed = True
                self._wake.set()
                self._file.close()
                atexit.unregister(self.close)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)


def write_estimates(
    path: str | os.PathLike[str],
    name: str,
    t: np.ndarray,
    mean: np.ndarray,
    cov: np.ndarray,
    labels: list[str] | tuple[str, ...],
    extra: Mapping[str, np.ndarray] | None = None,
    meta: Mapping[str, Any] | None = None,
    overwrite: bool = False,
) -> None:
    """Write an estimator's output into ``/estimates/<name>`` of a finished session file.

    Parameters
    ----------
    path : str or Path
        A session file that is not being recorded any more.
    name : str
        Estimate set name, e.g. ``"ekf"``; no ``/``.
    t : array_like, shape (n,)
        Times [s] of the estimates.
    mean : array_like, shape (n, k)
        Posterior means, in the units named by ``labels``.
    cov : array_like, shape (n, k, k)
        Posterior covariances.
    labels : sequence of str, length k
        State labels with units, e.g. ``["Fx [N]", "Fy [N]", "s_c [mm]"]``.
    extra : dict of str -> array_like with first axis n, optional
        More per-time arrays, e.g. ``regime`` (n,) int, ``tip_pos`` (n, 3), ``bounds95_lo``.
    meta : dict, optional
        JSON-serialisable metadata (estimator name, settings, ...).
    overwrite : bool
        Replace an existing set of the same name.  (HDF5 does not reclaim the space of the
        old set; ``h5repack`` does.)

    Raises
    ------
    SessionError
        The file cannot be opened for writing or the set exists and ``overwrite`` is False.
    ShapeError
        The arrays' shapes disagree.
    """
    from .reader import check_session_file  # local import: reader imports this module's siblings

    p = Path(path)
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise InputError(f"estimate name must be a non-empty str without '/', got {name!r}")
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise ShapeError(f"estimates {name!r}: t must have shape (n,), got {t.shape}")
    n = t.shape[0]
    mean = np.asarray(mean, dtype=np.float64)
    if mean.ndim != 2 or mean.shape[0] != n:
        raise ShapeError(f"estimates {name!r}: mean must have shape ({n}, k), got {mean.shape}")
    k = mean.shape[1]
    cov = np.asarray(cov, dtype=np.float64)
    if cov.shape != (n, k, k):
        raise ShapeError(f"estimates {name!r}: cov must have shape ({n}, {k}, {k}), got {cov.shape}")
    labels = [str(x) for x in labels]
    if len(labels) != k:
        raise ShapeError(f"estimates {name!r}: {len(labels)} labels for k={k} states; give one label (with unit) per state")
    extras: dict[str, np.ndarray] = {}
    for key, arr in (extra or {}).items():
        if not isinstance(key, str) or not key or "/" in key or key in ("t", "mean", "cov"):
            raise InputError(f"estimates {name!r}: extra array name {key!r} must be a str without '/', not t/mean/cov")
        a = np.asarray(arr)
        if a.ndim < 1 or a.shape[0] != n:
            raise ShapeError(f"estimates {name!r}: extra[{key!r}] must have first axis {n}, got shape {a.shape}")
        if a.dtype.kind not in "biuf":
            raise InputError(f"estimates {name!r}: extra[{key!r}] must be numeric or bool, got dtype {a.dtype}")
        extras[key] = a
    meta_json = S.dumps_meta(meta, "meta")

    check_session_file(p)
    try:
        f = h5py.File(p, "a", libver="latest")
    except OSError as exc:
        raise SessionError(
            f"{p}: cannot open the session file to write estimates {name!r} ({exc}). If it is still being "
            "recorded, wait until the writer closes it; if its writer crashed, copy its recovered content "
            "with bayes_proprio.session.recover_session(path, new_path) and write into the copy."
        ) from exc
    with f:
        eg = f.require_group(S.ESTIMATES_GROUP)
        if name in eg:
            if not overwrite:
                raise SessionError(f"{p}: /estimates/{name} already exists; pass overwrite=True to replace it")
            del eg[name]
        g = eg.create_group(name)
        g.attrs["state_labels_json"] = json.dumps(labels)
        g.attrs["meta_json"] = meta_json
        g.attrs["created_utc"] = _utc_now()
        g.create_dataset("t", data=t)
        g.create_dataset("mean", data=mean)
        g.create_dataset("cov", data=cov)
        for key, a in extras.items():
            g.create_dataset(key, data=a)
