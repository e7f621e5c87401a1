r"""Keyframes of a recorded session: block means of the high-rate streams, contacts and regimes.

A session is cut into blocks of ``1 / rate_hz`` seconds (default 10 ms) starting at the first
valid tension sample; keyframe ``k`` sits at the middle of its block,
``t_k = t_0 + (k + 1/2) / rate``, so that a block mean is an unbiased measurement of a state
that varies linearly over the block.  Per block:

* **tension** (1.6 kHz, the model's input): the mean of the ``n_T`` samples; the noise of the
  mean is ``sigma_T^2 / n_T`` (:func:`keyframe_noise`).  A block without a tension sample
  holds the last one (``n_T = 0``, noise of one sample).
* **wrench** (7 kHz): every F/T sample is decoupled with the tension at its time (the last
  tension sample before it carried by its causal rate, as online: the pairing rule of
  :mod:`~bayes_proprio.models.decoupling`), ``W^C = W^M - W^in(T) - b``
  (:func:`~bayes_proprio.models.decoupling.decouple`, with the tensions as measured: a slack
  cable's zero-mean noise stays zero-mean), and the block mean of the contact wrench enters
  with its noise divided by ``n_F``.
* **displacement** (1 kHz): the block mean, noise divided by ``n_E``.

No sample is dropped except flagged ones (NaN, saturated, malformed: counted in
:attr:`Keyframes.counters`) and F/T samples before the first tension sample (nothing to
decouple them with; counted too).

**Contacts** are detected with the online estimator's rule, replayed at its rate: per tension
interval, :meth:`~bayes_proprio.models.contact.ContactDetector.segments`.  Offline the debounce
delay need not be paid: with ``backdate=True`` (default) an onset is placed at the start of the
run of intervals that triggered it, an offset likewise.  A keyframe is in contact when its time
lies in a contact segment.

**Regimes** come from the online :class:`~bayes_proprio.models.regime.RegimeDetector` fed with every
valid encoder and tension sample in time order and read at each keyframe time (its contact
mode set at onsets and cleared at offsets, so a contact is classified active or passive as
online).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from .._typing import BoolArray, FloatArray, IntArray
from ..design import RobotDesign
from ..errors import InputError, ShapeError
from ..models.blocks import block_means
from ..models.contact import ContactDetector, ContactRule
from ..models.decoupling import decouple, paired_tensions
from ..models.measurement import MeasurementModel
from ..models.regime import Regime, RegimeDetector, model_tensions
from ..models.regime_replay import replay_regimes
from ..samples import UNUSABLE_FLAGS, Sample, SampleFlag, Stream

if TYPE_CHECKING:
    from ..session import Session

#: What the smoother reads: a session, a session file, or samples in any order.
SessionSource: TypeAlias = "Session | str | os.PathLike[str] | Iterable[Sample]"

__all__ = ["Keyframes", "StreamArrays", "build_keyframes", "keyframe_noise", "stream_arrays"]


@dataclass(frozen=True)
class StreamArrays:
    """The valid samples of one stream, sorted by time.

    Attributes
    ----------
    t : ndarray, shape (n,)   times [s]
    values : ndarray, shape (n, width)   readings (units of :data:`bayes_proprio.samples.STREAM_UNITS`)
    skipped : int   flagged samples left out
    """

    t: np.ndarray
    values: np.ndarray
    skipped: int = 0

    def __len__(self) -> int:
        return int(self.t.shape[0])


def _clean(stream: Stream, t: ArrayLike, values: ArrayLike, flags: ArrayLike | None, width: int) -> StreamArrays:
    t = np.asarray(t, dtype=float).ravel()
    v = np.asarray(values, dtype=float).reshape(len(t), -1) if len(t) else np.zeros((0, width))
    if v.shape[1] != width:
        raise ShapeError(f"stream {stream.value!r} has {v.shape[1]} columns, expected {width}")
    f = np.zeros(len(t), dtype=np.int64) if flags is None else np.asarray(flags, dtype=np.int64).ravel()
    bad = ((f & int(UNUSABLE_FLAGS)) != 0) | ~np.all(np.isfinite(v), axis=1) | ~np.isfinite(t)
    t, v = t[~bad], v[~bad]
    order = np.argsort(t, kind="stable")
    return StreamArrays(t[order], v[order], int(bad.sum()))


def stream_arrays(source: SessionSource, n_cables: int) -> dict[Stream, StreamArrays]:
    """The wrench, tension and displacement streams of ``source`` as sorted arrays.

    Parameters
    ----------
    source : Session, str or Path, or iterable of Sample
        A session read with :func:`~bayes_proprio.session.read_session`, a session file, or
        samples in any order.
    n_cables : int

    Raises
    ------
    InputError
        ``source`` is of an unknown type or has no valid tension sample.
    """
    from ..session import Session, read_session

    widths = {Stream.WRENCH: 6, Stream.TENSION: n_cables, Stream.DISPLACEMENT: n_cables}
    if isinstance(source, (str, os.PathLike)):
        source = read_session(source, truth=False)
    if isinstance(source, Session):
        if source.n_cables != n_cables:
            raise InputError(
                f"the session has {source.n_cables} cables but the design {n_cables}; "
                "pass the design the session was recorded with"
            )
        out = {
            s: _clean(s, source.streams[s].t, source.streams[s].values, source.streams[s].flags, w)
            for s, w in widths.items()
        }
    elif isinstance(source, Iterable):
        cols: dict[Stream, tuple[list[float], list[np.ndarray], list[int]]] = {s: ([], [], []) for s in widths}
        for smp in source:
            if not isinstance(smp, Sample):
                raise InputError(f"expected Sample objects, got {type(smp).__name__}")
            c = cols.get(smp.stream)
            if c is None:
                continue  # tip pose: not a measurement of the smoother
            if smp.values.shape != (widths[smp.stream],):
                c[0].append(smp.t)
                c[1].append(np.full(widths[smp.stream], np.nan))
                c[2].append(int(SampleFlag.MALFORMED))
                continue
            c[0].append(smp.t)
            c[1].append(smp.values)
            c[2].append(int(smp.flags))
        out = {
            s: _clean(s, c[0], np.array(c[1]) if c[1] else np.zeros((0, widths[s])), c[2], widths[s])
            for s, c in cols.items()
        }
    else:
        raise InputError(
            f"source must be a Session, a session file path or an iterable of Sample, got {type(source).__name__}"
        )
    if len(out[Stream.TENSION]) == 0:
        raise InputError("the session has no valid tension sample: the measurement model needs the tensions as input")
    return out


@dataclass
class Keyframes:
    """Block-mean measurements and the contact and friction regime at each keyframe.

    Attributes
    ----------
    t : ndarray (K,)   keyframe times (block middles) [s]
    t_lo, t_hi : ndarray (K,)   block edges [s]
    tensions : ndarray (K, n_cab)   block-mean tensions [N]
    n_tension : ndarray (K,) int   tension samples in the block (0: the last one held)
    wrench : ndarray (K, 6)   block-mean decoupled contact wrench, sensor frame [N, N*mm] (NaN if none)
    n_ft : ndarray (K,) int
    displacement : ndarray (K, n_cab)   block-mean encoder displacements [mm] (NaN if none)
    n_encoder : ndarray (K,) int
    in_contact : ndarray (K,) bool   inside a detected contact segment
    regimes : list of Regime (K)
    segments : list of (t_on, t_off)   detected contact segments [s] (``t_off = inf`` if open)
    counters : dict   samples used and skipped per stream, and the detector's events
    rate_hz : float
    slack_tension_n : float   the regime detector's slack threshold [N]
    """

    t: np.ndarray
    t_lo: np.ndarray
    t_hi: np.ndarray
    tensions: np.ndarray
    n_tension: np.ndarray
    wrench: np.ndarray
    n_ft: np.ndarray
    displacement: np.ndarray
    n_encoder: np.ndarray
    in_contact: np.ndarray
    regimes: list[Regime]
    segments: list[tuple[float, float]]
    counters: dict[str, Any] = field(default_factory=dict)
    rate_hz: float = 100.0
    slack_tension_n: float = 0.05

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def onset(self) -> np.ndarray:
        """(K,) bool: first keyframe of each contact segment."""
        on = self.in_contact
        first: BoolArray = on & ~np.concatenate([[False], on[:-1]])
        return first

    @property
    def model_tensions(self) -> np.ndarray:
        """(K, n_cab) the model's input tensions [N]: the block means, 0 where a cable is slack
        (:func:`~bayes_proprio.models.regime.model_tensions`; ``tensions`` stay as measured for the
        decoupling and the calibration)."""
        return model_tensions(self.tensions, self.slack_tension_n)


def build_keyframes(
    streams: dict[Stream, StreamArrays],
    design: RobotDesign,
    model: MeasurementModel,
    rate_hz: float = 100.0,
    bias: np.ndarray | None = None,
    contact: ContactRule | None = None,
    backdate: bool = True,
    detector: RegimeDetector | None = None,
) -> Keyframes:
    """Aggregate the streams into keyframes (see the module docstring).

    Parameters
    ----------
    streams : dict Stream -> StreamArrays   (:func:`stream_arrays`)
    design : RobotDesign
    model : MeasurementModel   (its force noise sets the contact test)
    rate_hz : float   keyframe rate [Hz]
    bias : ndarray (6,), optional   F/T bias (:func:`~bayes_proprio.models.decoupling.tare`)
    contact : ContactRule, optional   the contact test (:class:`~bayes_proprio.models.contact.ContactDetector`)
    backdate : bool   contact segments moved back by the debounce delay
    detector : RegimeDetector, optional   (default: a new one with its default settings)
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"rate_hz = {rate_hz!r} must be a positive keyframe rate [Hz]")
    nc = design.n_cables
    T, W, E = streams[Stream.TENSION], streams[Stream.WRENCH], streams[Stream.DISPLACEMENT]
    if len(T) == 0:
        raise InputError("no valid tension sample: the measurement model needs the tensions as input")
    dt = 1.0 / rate_hz
    t0 = float(T.t[0])
    t_end = max(float(T.t[-1]), float(W.t[-1]) if len(W) else t0, float(E.t[-1]) if len(E) else t0)
    K = max(int(np.ceil((t_end - t0) / dt + 1e-9)), 1)
    edges = t0 + dt * np.arange(K + 1)

    def block(t: FloatArray) -> IntArray:
        return np.clip(np.floor((t - t0) / dt + 1e-12).astype(np.int64), 0, K - 1)

    # tensions: block means, the last one held in empty blocks
    Tm, nT = block_means(block(T.t), T.values, K)
    last = np.searchsorted(T.t, edges[:-1], side="left") - 1  # last tension before each block
    empty = nT == 0
    Tm[empty] = T.values[np.maximum(last[empty], 0)]
    # F/T: decouple each sample with the tension at its time (models/decoupling.py), then block means
    TW = paired_tensions(W.t, T.t, T.values)
    okW = np.isfinite(TW).all(axis=1) if len(W.t) else np.zeros(0, bool)
    Wc = decouple(design, W.values[okW], TW[okW], bias)
    tW = W.t[okW]
    Wm, nF = block_means(block(tW), Wc, K) if len(tW) else (np.full((K, 6), np.nan), np.zeros(K, np.int64))
    Em, nE = block_means(block(E.t), E.values, K) if len(E) else (np.full((K, nc), np.nan), np.zeros(K, np.int64))
    # contact segments by the online rule
    segs = ContactDetector(contact).segments(T.t, tW, Wc[:, :3], lambda n: model.noise(("force",), n_ft=n), backdate)
    tk = t0 + dt * (np.arange(K) + 0.5)
    inc = np.zeros(K, bool)
    for a, b in segs:
        inc |= (tk >= a) & (tk < b)
    det = detector or RegimeDetector(nc)
    regimes = _regimes(det, T, E, tk, inc)
    counters = {
        "samples": {"wrench": len(W) + W.skipped, "tension": len(T) + T.skipped, "displacement": len(E) + E.skipped},
        "skipped": {"wrench": W.skipped, "tension": T.skipped, "displacement": E.skipped},
        "wrench_before_first_tension": int((~okW).sum()),
        "contact_segments": len(segs),
    }
    return Keyframes(
        t=tk,
        t_lo=edges[:-1],
        t_hi=edges[1:],
        tensions=Tm,
        n_tension=nT,
        wrench=Wm,
        n_ft=nF,
        displacement=Em,
        n_encoder=nE,
        in_contact=inc,
        regimes=regimes,
        segments=segs,
        counters=counters,
        rate_hz=float(rate_hz),
        slack_tension_n=float(det.slack),
    )


def _regimes(det: RegimeDetector, T: StreamArrays, E: StreamArrays, tk: np.ndarray, inc: np.ndarray) -> list[Regime]:
    """The detector's rules replayed in time order (tension before encoder at equal times) and
    read at each keyframe (:func:`~bayes_proprio.models.regime_replay.replay_regimes`, the
    streaming detector's rules in one compiled pass)."""
    return replay_regimes(det, T.t, T.values, E.t, E.values, tk, inc)


def keyframe_noise(
    model: MeasurementModel,
    streams: Sequence[str] | None,
    n_ft: int,
    n_encoder: int,
    n_tension: int,
    displacement_per_tension: np.ndarray | None,
    displacement: np.ndarray | None = None,
    tensions: np.ndarray | None = None,
    force: np.ndarray | None = None,
    model_scale: float = 1.0,
) -> np.ndarray:
    r"""Noise covariance of a keyframe's block-mean measurement.

    :meth:`MeasurementModel.noise` with the F/T and encoder counts (and the state-dependent
    model error at ``displacement``, ``tensions``, ``force``, counted ``model_scale`` times),
    with the tension term ``sigma_T^2 G G^T`` (``G = [dDelta/dT ; dW^in/dT]``,
    :meth:`MeasurementModel.tension_gain`) divided by the tension count ``n_T`` too, because the
    model's input and the decoupling use the block-mean tension:

    .. math::  R = R_{noise}(n_F, n_E) - (1 - 1/n_T)\, \sigma_T^2\, G G^T .
    """
    streams = model.streams(streams)
    R = model.noise(
        streams,
        n_ft,
        n_encoder,
        displacement_per_tension,
        displacement=displacement,
        tensions=tensions,
        force=force,
        model_scale=model_scale,
    )
    nT = max(int(n_tension), 1)
    if nT == 1:
        return R
    Gs = model.tension_gain(streams, displacement_per_tension)
    Rb: np.ndarray = R - (1.0 - 1.0 / nT) * model.noise_model.tension_std**2 * (Gs @ Gs.T)
    return Rb
