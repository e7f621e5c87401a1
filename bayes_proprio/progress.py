"""Progress bars for the long commands (simulate, filter, smooth, calibrate, bench, ensembles).

:func:`bar` is :class:`tqdm.tqdm` written to stderr, shown only when stderr is a terminal
(``disable=None``), and never when progress is switched off: by :func:`set_enabled` (the
CLI's ``--no-progress`` and ``--quiet``) or the environment variable
``BAYES_PROPRIO_PROGRESS=0``.  Standard output, and with it the JSON last line of the
benchmarks, is never touched; the bars do not stay on the terminal after they finish.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any, Never, Protocol, TypeVar, overload

__all__ = ["ProgressBar", "bar", "enabled", "set_enabled"]

_T = TypeVar("_T")
_T_co = TypeVar("_T_co", covariant=True)


class ProgressBar(Protocol[_T_co]):
    """What the package uses of a :class:`tqdm.tqdm` bar: iterating over the wrapped items,
    counting by hand (:meth:`update`) and closing."""

    def __iter__(self) -> Iterator[_T_co]: ...

    def update(self, n: float = 1) -> bool | None: ...

    def close(self) -> None: ...


_enabled: bool | None = None  # None: as the environment says


def set_enabled(flag: bool | None) -> None:
    """Switch progress bars on (where stderr is a terminal) or off for this process (None: as
    ``BAYES_PROPRIO_PROGRESS`` says, on by default)."""
    global _enabled
    _enabled = None if flag is None else bool(flag)


def enabled() -> bool:
    """Whether bars may be shown (they still need a terminal on stderr)."""
    if _enabled is not None:
        return _enabled
    return os.environ.get("BAYES_PROPRIO_PROGRESS", "1").strip().lower() not in ("0", "false", "no", "off")


@overload
def bar(iterable: Iterable[_T], desc: str | None = None, total: float | None = None, **kw: Any) -> ProgressBar[_T]: ...


@overload
def bar(
    iterable: None = None, desc: str | None = None, total: float | None = None, **kw: Any
) -> ProgressBar[Never]: ...


def bar(
    iterable: Iterable[_T] | None = None, desc: str | None = None, total: float | None = None, **kw: Any
) -> ProgressBar[_T] | ProgressBar[Never]:
    """A :class:`tqdm.tqdm` progress bar on stderr (off when not a terminal or switched off);
    over ``iterable`` it yields its items, without one it counts :meth:`ProgressBar.update` calls.
    ``kw`` goes to :class:`tqdm.tqdm` (``unit``, ``unit_scale``, ``leave``, ``disable``)."""
    from tqdm import tqdm

    kw.setdefault("leave", False)
    kw.setdefault("dynamic_ncols", True)
    if not enabled():
        kw["disable"] = True
    else:
        kw.setdefault("disable", None)
    pb: ProgressBar[_T] = tqdm(iterable, desc=desc, total=total, file=sys.stderr, **kw)
    return pb
