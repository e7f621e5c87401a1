"""The driver interface: one Protocol for every live or recorded source.

A driver is started and stopped (or used as a context manager) and iterated for
time-ordered :class:`~bayes_proprio.samples.Sample` objects.  It never raises on one bad
sample: it flags it (:class:`~bayes_proprio.samples.SampleFlag`), counts it in
:class:`DriverHealth` and goes on.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from typing import Protocol, Self, runtime_checkable

from ..samples import Sample, SampleFlag


@dataclass
class DriverHealth:
    """Counters of what a driver has seen.  All counts are numbers of samples or packets."""

    received: int = 0  #: raw records read from the source
    emitted: int = 0  #: samples handed to the consumer (flagged ones included)
    malformed: int = 0  #: records that could not be parsed (counted, skipped)
    dropped: int = 0  #: samples known lost at the source (sequence gaps) or by overflow
    out_of_order: int = 0  #: samples whose time went backwards
    nan: int = 0  #: samples with a NaN or infinite value
    saturated: int = 0  #: samples with a channel at the sensor's range

    def count(self, sample: Sample) -> None:
        """Count one emitted sample and its flags."""
        self.emitted += 1
        if sample.flags & SampleFlag.NAN:
            self.nan += 1
        if sample.flags & SampleFlag.OUT_OF_ORDER:
            self.out_of_order += 1
        if sample.flags & SampleFlag.SATURATED:
            self.saturated += 1

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@runtime_checkable
class Driver(Protocol):
    """A source of time-ordered samples.

    ``start()`` opens the source, ``stop()`` closes it (idempotent), and iterating yields
    samples until the source ends or ``stop()`` is called.  ``health`` counts what happened.
    """

    name: str

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def __iter__(self) -> Iterator[Sample]: ...

    @property
    def health(self) -> DriverHealth: ...

    def __enter__(self) -> Driver: ...

    def __exit__(self, *exc: object) -> None: ...


class DriverBase:
    """Shared plumbing: context manager, idempotent start/stop, health counters.

    Subclasses implement :meth:`_open`, :meth:`_close` and :meth:`_samples`.
    """

    name: str = "driver"

    def __init__(self) -> None:
        self._health = DriverHealth()
        self._running = False
        self._stop_event = threading.Event()

    @property
    def health(self) -> DriverHealth:
        return self._health

    @property
    def running(self) -> bool:
        return self._running

    def start(self) -> None:
        if self._running:
            return
        self._stop_event.clear()
        self._open()
        self._running = True

    def stop(self) -> None:
        self._stop_event.set()
        if not self._running:
            return
        self._running = False
        self._close()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __iter__(self) -> Iterator[Sample]:
        if not self._running:
            self.start()
        for s in self._samples():
            self._health.count(s)
            yield s
            if self._stop_event.is_set():
                break

    # -- to implement -------------------------------------------------------------------
    def _open(self) -> None:  # pragma: no cover - trivial default
        pass

    def _close(self) -> None:  # pragma: no cover - trivial default
        pass

    def _samples(self) -> Iterator[Sample]:
        raise NotImplementedError
