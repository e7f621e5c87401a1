"""Merge several drivers (different streams, different rates) into one time-ordered iterator.

Each source is iterated in its own reader thread into a bounded per-source buffer.  The
merger hands out the oldest buffered sample (smallest ``t``, ties broken by source order)
as soon as every live source has at least one sample buffered -- each source is time
ordered, so nothing older can still come -- or when that oldest sample has waited
``max_latency_s`` (host clock) for a silent source.  A sample that arrives later with a time
older than one already handed out is emitted at once, flagged OUT_OF_ORDER (and counted),
never dropped.

All sources must stamp their samples on one clock (the drivers here use the host's
:func:`time.monotonic` unless told to use a device clock).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

from ..errors import DriverError, InputError
from ..samples import Sample, SampleFlag
from .base import Driver, DriverBase, DriverHealth

OVERFLOW_POLICIES = ("drop_oldest", "block")


@dataclass
class _Source:
    driver: Driver
    key: str
    buf: deque[tuple[Sample, float]] = field(default_factory=deque)  # (sample, host arrival time)
    done: bool = False
    gap_pending: bool = False
    received: int = 0
    overflow_dropped: int = 0
    error: BaseException | None = None
    thread: threading.Thread | None = None


class MergedDriver(DriverBase):
    """Time-ordered merge of several drivers with bounded buffering.

    Parameters
    ----------
    drivers : sequence of Driver
        The sources; each yields time-ordered samples (of any streams).
    max_buffer : int
        Capacity of each source's buffer [samples].
    max_latency_s : float or None
        Longest time [s, host clock] a buffered sample waits for a silent source before it
        is emitted anyway.  None waits until every live source has a sample or has ended
        (exactly time ordered, but one stalled source stalls the merge).
    overflow : {"drop_oldest", "block"}
        What a reader does when its source's buffer is full.  ``"drop_oldest"`` (live
        sources): the oldest buffered sample of that source is discarded, counted in
        ``health.dropped`` and the next sample of that source is flagged GAP_BEFORE; the
        reader never stalls.  ``"block"`` (recorded sources that yield faster than real
        time): the reader waits for room, so nothing is dropped here.
    clock : callable returning float
        Host clock used for the latency bound [s]; default :func:`time.monotonic`.
    join_timeout_s : float
        Longest wait [s] for each reader thread to end on :meth:`stop`.
    name : str
        Name of the merged driver.

    Notes
    -----
    ``health`` aggregates: ``received`` = samples taken from the sources, ``emitted``,
    ``out_of_order``, ``nan``, ``saturated`` = counts over the merged output (the sources'
    own flags included), ``malformed`` = sum over the sources, ``dropped`` = sum over the
    sources plus this merger's overflow drops.  :attr:`source_health` gives each source's
    own counters.  A source that raises ends; the others go on, and once the merge has
    drained a :class:`DriverError` naming the failed sources is raised.
    """

    def __init__(
        self,
        drivers: Sequence[Driver],
        max_buffer: int = 8192,
        max_latency_s: float | None = 0.05,
        *,
        overflow: str = "drop_oldest",
        clock: Callable[[], float] = time.monotonic,
        join_timeout_s: float = 2.0,
        name: str = "merged",
    ) -> None:
        super().__init__()
        drivers = list(drivers)
        if not drivers:
            raise InputError("MergedDriver needs at least one driver, got none")
        for i, d in enumerate(drivers):
            if not isinstance(d, Driver):
                raise InputError(
                    f"MergedDriver drivers[{i}] = {d!r} is not a Driver (needs start, stop, __iter__, health, name)"
                )
        if len({id(d) for d in drivers}) != len(drivers):
            raise InputError("MergedDriver got the same driver object twice; pass each source once")
        if not isinstance(max_buffer, int) or isinstance(max_buffer, bool) or max_buffer < 1:
            raise InputError(f"MergedDriver max_buffer must be a positive int (samples), got {max_buffer!r}")
        if max_latency_s is not None and not (
            isinstance(max_latency_s, (int, float)) and math.isfinite(max_latency_s) and max_latency_s >= 0
        ):
            raise InputError(
                f"MergedDriver max_latency_s must be a finite number of seconds >= 0 or None, got {max_latency_s!r}"
            )
        if overflow not in OVERFLOW_POLICIES:
            raise InputError(f"MergedDriver overflow must be one of {OVERFLOW_POLICIES}, got {overflow!r}")
        if not callable(clock):
            raise InputError(f"MergedDriver clock must be a callable returning seconds, got {clock!r}")
        self.max_buffer = max_buffer
        self.max_latency_s = None if max_latency_s is None else float(max_latency_s)
        self.overflow = overflow
        self.clock = clock
        self.join_timeout_s = float(join_timeout_s)
        self.name = name
        keys: list[str] = []
        for i, d in enumerate(drivers):
            k = str(getattr(d, "name", f"source{i}"))
            keys.append(k if k not in keys else f"{k}#{i}")
        self._sources = [_Source(d, k) for d, k in zip(drivers, keys)]
        self._cond = threading.Condition()
        self._last_emitted_t = -math.inf
        self._received = 0
        self._overflow_dropped = 0

    # -- health -------------------------------------------------------------------------
    @property
    def health(self) -> DriverHealth:
        """Aggregated counters (see the class notes); a fresh copy each call."""
        own = self._health
        with self._cond:
            received, overflow = self._received, self._overflow_dropped
        src = [s.driver.health for s in self._sources]
        return DriverHealth(
            received=received,
            emitted=own.emitted,
            malformed=sum(h.malformed for h in src),
            dropped=overflow + sum(h.dropped for h in src),
            out_of_order=own.out_of_order,
            nan=own.nan,
            saturated=own.saturated,
        )

    @property
    def source_health(self) -> dict[str, DriverHealth]:
        """Each source's own health, keyed by its name (``name#i`` for repeated names)."""
        return {s.key: s.driver.health for s in self._sources}

    @property
    def overflow_dropped(self) -> dict[str, int]:
        """Samples discarded by this merger on buffer overflow, per source."""
        with self._cond:
            return {s.key: s.overflow_dropped for s in self._sources}

    @property
    def source_errors(self) -> dict[str, BaseException]:
        """Exceptions that ended a source's iteration, per source."""
        return {s.key: s.error for s in self._sources if s.error is not None}

    # -- DriverBase hooks ---------------------------------------------------------------
    def _open(self) -> None:
        started: list[_Source] = []
        try:
            for s in self._sources:
                s.driver.start()
                started.append(s)
        except BaseException:
            for s in started:
                try:
                    s.driver.stop()
                except Exception:  # pragma: no cover - best effort
                    pass
            raise
        with self._cond:
            self._last_emitted_t = -math.inf
            for s in self._sources:
                s.buf.clear()
                s.done = False
                s.error = None
                s.gap_pending = False
        for s in self._sources:
            s.thread = threading.Thread(target=self._reader, args=(s,), name=f"merge-{s.key}", daemon=True)
            s.thread.start()

    def _close(self) -> None:
        with self._cond:
            self._cond.notify_all()  # wake blocked readers and the merger
        for s in self._sources:
            try:
                s.driver.stop()
            except Exception as e:  # keep stopping the others
                if s.error is None:
                    s.error = e
        for s in self._sources:
            if s.thread is not None and s.thread is not threading.current_thread():
                s.thread.join(timeout=self.join_timeout_s)

    # -- reader threads -----------------------------------------------------------------
    def _reader(self, s: _Source) -> None:
        try:
            for sample in s.driver:
                with self._cond:
                    if self._stop_event.is_set():
                        break
                    if len(s.buf) >= self.max_buffer:
                        if self.overflow == "block":
                            while len(s.buf) >= self.max_buffer and not self._stop_event.is_set():
                                self._cond.wait(timeout=0.1)
                            if self._stop_event.is_set():
                                break
                        else:
                            s.buf.popleft()
                            s.overflow_dropped += 1
                            self._overflow_dropped += 1
                            s.gap_pending = True
                    s.buf.append((sample, self.clock()))
                    s.received += 1
                    self._received += 1
                    self._cond.notify_all()
                if self._stop_event.is_set():
                    break
        except BaseException as e:  # a failing source ends; the others go on
            s.error = e
        finally:
            with self._cond:
                s.done = True
                self._cond.notify_all()

    # -- merge --------------------------------------------------------------------------
    def _next(self) -> Sample | None:
        """The next sample to emit, waiting as needed; None when all sources are done."""
        with self._cond:
            while not self._stop_event.is_set():
                heads = [(src.buf[0][0].t, i) for i, src in enumerate(self._sources) if src.buf]
                if not heads:
                    if all(src.done for src in self._sources):
                        return None
                    self._cond.wait(timeout=0.1)
                    continue
                t, i = min(heads)
                src = self._sources[i]
                waiting_for = [o for o in self._sources if not o.buf and not o.done]
                ready = not waiting_for or t < self._last_emitted_t
                if not ready and self.max_latency_s is not None:
                    waited = self.clock() - src.buf[0][1]
                    if waited >= self.max_latency_s:
                        ready = True
                    else:
                        self._cond.wait(timeout=min(0.1, self.max_latency_s - waited))
                        continue
                if not ready:
                    self._cond.wait(timeout=0.1)
                    continue
                sample, _ = src.buf.popleft()
                self._cond.notify_all()  # room for a blocked reader
                flags = sample.flags
                if src.gap_pending:
                    flags |= SampleFlag.GAP_BEFORE
                    src.gap_pending = False
                if sample.t < self._last_emitted_t:
                    flags |= SampleFlag.OUT_OF_ORDER
                else:
                    self._last_emitted_t = sample.t
                if flags != sample.flags:
                    sample = dataclasses.replace(sample, flags=flags)
                return sample
            return None

    def _samples(self) -> Iterator[Sample]:
        while True:
            sample = self._next()
            if sample is None:
                break
            yield sample
        errors = self.source_errors
        if errors and not self._stop_event.is_set():
            first = next(iter(errors.values()))
            names = ", ".join(f"{k}: {type(e).__name__}: {e}" for k, e in errors.items())
            raise DriverError(
                f"MergedDriver: source(s) failed and ended early ({names}); the other sources were merged to their end"
            ) from first
