"""Replay a recorded session file as a live driver.

:class:`ReplayDriver` reads the streams of a session file once (arrays, not samples) and
yields :class:`~bayes_proprio.samples.Sample` objects merged in time order, generated
lazily, optionally paced in real time (scaled by ``speed``).  Flags recorded in the file are
replayed as they were.
"""

from __future__ import annotations

import dataclasses
import heapq
import os
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from ..errors import DriverError, InputError, SessionError
from ..samples import Sample, SampleFlag, Stream
from ..session.schema import stream_key
from .base import DriverBase

#: The driver sleeps only when it is at least this far ahead of the schedule [s].
_SLEEP_QUANTUM_S = 0.001

_SAMPLE_FIELDS = ("stream", "t", "values", "flags", "seq")


def _sample_factory() -> Callable[[Stream, float, np.ndarray, SampleFlag, int], Sample]:
    """A constructor for already-validated samples.

    ``Sample.__post_init__`` re-validates every sample, which dominates the cost of a replay.
    The replayed rows were validated when the file was read (finite times, float64 rows of the
    right width, the NAN flag set wherever a value is not finite), so where :class:`Sample` has
    exactly the fields this module knows, the instance is filled directly.  If the Sample class
    ever changes, the normal constructor is used.
    """
    if tuple(f.name for f in dataclasses.fields(Sample)) != _SAMPLE_FIELDS:  # pragma: no cover
        return Sample
    new = object.__new__
    put = object.__setattr__

    def make(stream: Stream, t: float, values: np.ndarray, flags: SampleFlag, seq: int) -> Sample:
        obj = new(Sample)
        put(obj, "stream", stream)
        put(obj, "t", t)
        put(obj, "values", values)
        put(obj, "flags", flags)
        put(obj, "seq", seq)
        return obj

    return make


_make_sample = _sample_factory()


class ReplayDriver(DriverBase):
    """Replays a session file's samples in time order.

    Parameters
    ----------
    path : str or Path
        A session file (see :mod:`bayes_proprio.session`).
    speed : float or None
        Playback speed: 1.0 is real time, 2.0 twice as fast; None replays as fast as the
        consumer takes the samples.
    streams : sequence of Stream or str, optional
        Streams to replay (default all).
    t_start, t_stop : float, optional
        Replay only samples with ``t_start <= t < t_stop`` [s, file clock].

    Notes
    -----
    Samples with equal times come in stream order (wrench, tension, displacement, tip pose).
    Within a stream the file order is kept, so samples recorded out of order (flag
    ``OUT_OF_ORDER``) are replayed out of order, as they arrived.  ``stop()`` (from any
    thread) ends the iteration promptly, also while the driver waits for the next sample's
    time.
    """

    name = "replay"

    def __init__(
        self,
        path: str | os.PathLike[str],
        speed: float | None = 1.0,
        *,
        streams: Sequence[Stream | str] | None = None,
        t_start: float | None = None,
        t_stop: float | None = None,
    ) -> None:
        super().__init__()
        if speed is not None:
            try:
                sp = float(speed)
            except (TypeError, ValueError):
                raise InputError(f"speed must be a positive number or None, got {speed!r}") from None
            if not (sp > 0 and np.isfinite(sp)):
                raise InputError(f"speed must be a positive number (1.0 = real time) or None, got {speed!r}")
            speed = sp
        self.path = Path(path)
        self.speed = speed
        self.name = f"replay:{self.path.name}"
        self._streams = None if streams is None else [stream_key(s) for s in streams]
        self.t_start = t_start
        self.t_stop = t_stop
        self._data: dict[Stream, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}

    def _open(self) -> None:
        from ..session.reader import SessionReader

        try:
            with SessionReader(self.path) as r:
                wanted = self._streams if self._streams is not None else list(Stream)
                data = {}
                for s in wanted:
                    sd = r.stream(s)
                    sel = np.ones(len(sd), dtype=bool)
                    if self.t_start is not None:
                        sel &= sd.t >= self.t_start
                    if self.t_stop is not None:
                        sel &= sd.t < self.t_stop
                    if not sel.all():
                        sd.t, sd.values, sd.flags, sd.seq = sd.t[sel], sd.values[sel], sd.flags[sel], sd.seq[sel]
                    if len(sd):
                        values = np.ascontiguousarray(sd.values, dtype=np.float64)
                        flags = sd.flags.astype(np.uint16, copy=True)
                        flags[~np.isfinite(values).all(axis=1)] |= np.uint16(SampleFlag.NAN)
                        values.setflags(write=False)
                        data[s] = (sd.t, values, flags, sd.seq.astype(np.int64, copy=False))
        except SessionError as exc:
            raise DriverError(f"replay cannot start: {exc}") from exc
        self._data = data

    def _close(self) -> None:
        self._data = {}

    def __len__(self) -> int:
        """Number of samples the replay will yield (after start())."""
        return sum(int(d[0].shape[0]) for d in self._data.values())

    @staticmethod
    def _rows(order: int, t: np.ndarray) -> Iterator[tuple[float, int, int]]:
        tl = t.tolist()
        for i, ti in enumerate(tl):
            yield ti, order, i

    def _samples(self) -> Iterator[Sample]:
        data = self._data
        keys = list(data)
        merged = heapq.merge(*(self._rows(k, data[s][0]) for k, s in enumerate(keys)))
        stop = self._stop_event
        speed = self.speed
        health = self._health
        wall0 = None
        t0 = 0.0
        flag_cache: dict[int, SampleFlag] = {0: SampleFlag.OK}
        for t, k, i in merged:
            if stop.is_set():
                return
            s = keys[k]
            _, values, flags, seq = data[s]
            health.received += 1
            if speed is not None:
                now = time.monotonic()
                if wall0 is None:
                    wall0, t0 = now, t
                else:
                    ahead = wall0 + (t - t0) / speed - now
                    if ahead >= _SLEEP_QUANTUM_S and stop.wait(ahead):
                        return
            fb = int(flags[i])
            fl = flag_cache.get(fb)
            if fl is None:
                fl = flag_cache[fb] = SampleFlag(fb)
            yield _make_sample(s, t, values[i], fl, int(seq[i]))
