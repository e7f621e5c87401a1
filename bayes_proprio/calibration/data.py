"""Calibration data: session files cleaned, checked and resampled for the calibration steps.

Every calibration step works on the same tables, built once per session by
:func:`prepare_session`:

* a uniform *grid* at ``grid_hz`` (default 100 Hz): bin means of the tensions ``T`` [N],
  displacements ``D`` [mm] and the wrench ``W`` [N, N*mm] over ``[t - h, t + h)``,
  ``h = 1 / (2 grid_hz)``;
* *tip rows* at the tracker's sample times (stream ``tip_pose``, when present): the planar tip
  pose ``(x, z, phi)`` [mm, mm, rad] with bin means of ``T`` and ``D`` around each time;
* *static poses*: stretches of at least ``static_s`` in which every cable's displacement moves
  less than ``static_tol_mm``; each is averaged into one pose (for the F/T bias fit), its
  tensions corrected for the load cells' quantisation (:mod:`.quantisation`);
* the session's gravity and the tare's reference tensions (``calibration_json``), for the
  chain's weight.

The friction state of each cable (paper M3: ``u = eta mu``) follows from its displacement
history by the stick-slip rule of :func:`bayes_proprio.twin.friction.eta_history`,

.. math::  d\\eta = \\frac{2}{s}\\, dD, \\qquad \\eta \\in [-1, 1],

with the settle travel ``s = settle_mm``.  A row's state is *known* (``+1`` pulling in, ``-1``
paying out) only where ``|eta| = 1`` over the whole bin; elsewhere it is NaN (the cable sticks,
static friction somewhere in the band).  ``settle_mm`` larger than the robot's true slip length
is conservative: a saturated label is then certainly saturated on the robot.

Bad samples are dropped, never used: a sample whose flags include ``NAN``, ``SATURATED``,
``MALFORMED`` or ``OUT_OF_ORDER`` (:class:`~bayes_proprio.samples.SampleFlag`), or whose values
are not finite.  Their counts are kept per stream (:class:`StreamQuality`) for the report; a
required stream (tension, displacement) with more than ``max_bad_fraction`` of bad samples, or
too few good ones, is an error (:class:`CalibrationDataError`) that names the session, the
stream and the flag counts.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..design import RobotDesign
from ..errors import InputError
from ..models.rig import session_gravity
from ..samples import SampleFlag, Stream
from ..twin.friction import eta_history
from .poses import StaticPose, eta_at, static_poses
from .quantisation import hold_shifts

if TYPE_CHECKING:  # pragma: no cover
    from ..session import Session, StreamData

__all__ = [
    "BAD_FLAGS",
    "CalibrationDataError",
    "CalibrationRun",
    "StaticPose",
    "StreamQuality",
    "TipRows",
    "prepare_session",
    "run_gravity",
    "window_mean",
]

#: Flags that make a sample unusable for calibration.
BAD_FLAGS = SampleFlag.NAN | SampleFlag.SATURATED | SampleFlag.MALFORMED | SampleFlag.OUT_OF_ORDER


class CalibrationDataError(InputError):
    """Calibration data are bad or do not contain what a step needs; the message says what is
    missing and how to record it."""


@dataclass(frozen=True)
class StreamQuality:
    """Sample counts of one stream of one session.

    Attributes
    ----------
    stream : str
    total : int
        Samples recorded.
    bad : int
        Samples dropped (bad flags or non-finite values).
    by_flag : dict of str -> int
        Dropped samples per flag name (``"NONFINITE"``: not finite but not flagged).
    """

    stream: str
    total: int
    bad: int
    by_flag: dict[str, int]

    @property
    def good(self) -> int:
        return self.total - self.bad

    def describe(self) -> str:
        flags = ", ".join(f"{k} {v}" for k, v in self.by_flag.items() if v) or "none"
        return f"{self.stream}: {self.total} samples, {self.bad} dropped ({flags})"


@dataclass(frozen=True)
class TipRows:
    """Tracker samples with the cable state around each.

    Attributes
    ----------
    t : (m,) [s]
    pose : (m, 3)  tip ``x`` [mm], ``z`` [mm], ``phi`` [rad] (rotation about y), base frame
    tensions : (m, n_cab) [N]
    displacements : (m, n_cab) [mm]
    eta : (m, n_cab)  friction state, NaN where unknown
    """

    t: np.ndarray
    pose: np.ndarray
    tensions: np.ndarray
    displacements: np.ndarray
    eta: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass
class CalibrationRun:
    """One session, ready for the calibration steps (see the module docstring).

    Attributes
    ----------
    source : str
        The session file.
    t : (n,)  grid times [s]
    tensions : (n, n_cab) [N]
    displacements : (n, n_cab) [mm]
    wrench : (n, 6) [N, N*mm] (NaN rows where the bin holds no good F/T sample)
    eta : (n, n_cab)  friction state, NaN where unknown
    static : (n,) bool  the row lies in a still interval
    tip : TipRows or None
        Without a ``tip_pose`` stream (or with no good tracker sample): None.
    poses : list of StaticPose
    quality : dict of str -> StreamQuality
    tip_noise_mm : float
        Tracker position noise from the stream metadata (NaN if not recorded).
    gravity : ndarray (3,) or None
        Gravity in the base frame [m/s^2] that the session states
        (:func:`~bayes_proprio.models.rig.session_gravity`); the calibration's chain carries the
        design's weight under it.  None: no gravity.
    tare_tensions : ndarray (n_cab,) or None
        The cable tensions [N] of the state in which the rig tared its F/T sensor
        (``calibration_json.ft_tare``); the weight's wrench is taken relative to that state.
        None: the session states no tare (relative to the slack robot).
    notes : list of str
        What the preparation could not do (e.g. a load cell whose counts do not fix a hold's
        tension, :func:`~.quantisation.dequantised_holds`).
    """

    source: str
    t: np.ndarray
    tensions: np.ndarray
    displacements: np.ndarray
    wrench: np.ndarray
    eta: np.ndarray
    static: np.ndarray
    tip: TipRows | None
    poses: list[StaticPose]
    quality: dict[str, StreamQuality]
    tip_noise_mm: float = float("nan")
    gravity: np.ndarray | None = None
    tare_tensions: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.t.shape[0])


# ----------------------------------------------------------------------------------------
def window_mean(t: np.ndarray, values: np.ndarray, tq: np.ndarray, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Means of ``values`` over the windows ``[tq - h, tq + h)``.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times [s], increasing.
    values : ndarray, shape (n, k)
    tq : ndarray, shape (m,)
        Window centres [s].
    half_width : float
        ``h`` [s].

    Returns
    -------
    mean : ndarray, shape (m, k)
        NaN where a window holds no sample.
    count : ndarray of int, shape (m,)
    """
    v = np.asarray(values, float)
    lo = np.searchsorted(t, tq - half_width, side="left")
    hi = np.searchsorted(t, tq + half_width, side="left")
    cs = np.vstack([np.zeros((1, v.shape[1])), np.cumsum(v, axis=0)])
    n = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (cs[hi] - cs[lo]) / n[:, None]
    mean[n == 0] = np.nan
    return mean, n


def _good(sd: StreamData | None, name: str, width: int, source: str) -> tuple[np.ndarray, np.ndarray, StreamQuality]:
    """Good samples of a stream and its quality counts."""
    if sd is None or len(sd) == 0:
        return np.zeros(0), np.zeros((0, width)), StreamQuality(name, 0, 0, {})
    v = np.asarray(sd.values, float)
    if v.ndim != 2 or v.shape[1] != width:
        raise CalibrationDataError(
            f"{source}: stream '{name}' has {v.shape[1] if v.ndim == 2 else '?'} columns, "
            f"expected {width}; the session does not match the design"
        )
    flags = np.asarray(sd.flags, np.int64)
    finite = np.all(np.isfinite(v), axis=1)
    bad = ((flags & int(BAD_FLAGS)) != 0) | ~finite
    by_flag = {
        str(f.name): int(np.count_nonzero(flags & int(f)))
        for f in (SampleFlag.NAN, SampleFlag.SATURATED, SampleFlag.MALFORMED, SampleFlag.OUT_OF_ORDER)
    }
    by_flag["NONFINITE"] = int(np.count_nonzero(~finite & ((flags & int(SampleFlag.NAN)) == 0)))
    t = np.asarray(sd.t, float)
    keep = ~bad
    tk, vk = t[keep], v[keep]
    order = np.argsort(tk, kind="stable")
    if np.any(np.diff(order) < 0):
        tk, vk = tk[order], vk[order]
    return tk, vk, StreamQuality(name, int(v.shape[0]), int(np.count_nonzero(bad)), by_flag)


def _tip_phi(q: np.ndarray) -> np.ndarray:
    """Rotation about y [rad] of unit quaternions (w, x, y, z), shape (m, 4) -> (m,)."""
    return np.asarray(2.0 * np.arctan2(q[:, 2], q[:, 0]), float)


def prepare_session(
    session: Session | str | Path,
    design: RobotDesign,
    grid_hz: float = 100.0,
    settle_mm: float = 0.05,
    static_s: float = 0.25,
    static_tol_mm: float = 2e-3,
    max_bad_fraction: float = 0.25,
    source: str | None = None,
    use_gravity: bool = True,
    dequantise: bool = True,
) -> CalibrationRun:
    """Clean, check and resample one session for calibration.

    Parameters
    ----------
    session : Session or str or Path
        A :class:`~bayes_proprio.session.Session` or a session file.
    design : RobotDesign
        The base design (its cable count must match the session's).
    grid_hz : float
        Rate of the resampling grid [Hz].
    settle_mm : float
        Cable travel after a reversal before the friction state counts as known [mm].
    static_s : float
        Shortest still interval that counts as a static pose [s].
    static_tol_mm : float
        Largest displacement travel of any cable within a static pose [mm].
    max_bad_fraction : float
        Largest fraction of bad samples tolerated in the tension and displacement streams.
    use_gravity : bool
        Take the session's gravity (``calibration_json``: ``gravity_m_s2``, or ``gravity_dir``
        and ``g``; :func:`~bayes_proprio.models.rig.session_gravity`) and the tare's reference
        tensions into :attr:`CalibrationRun.gravity` and :attr:`CalibrationRun.tare_tensions`.
        False: no gravity (the chain without weight).
    dequantise : bool
        Correct each static pose's tensions for the load cells' quantisation
        (:func:`~.quantisation.dequantised_holds`) when the tension stream states its
        ``resolution``; where the counts cannot fix a hold's tension the plain mean is kept and
        :attr:`CalibrationRun.notes` says so.

    Returns
    -------
    CalibrationRun

    Raises
    ------
    CalibrationDataError
        Wrong number of cables, a required stream missing, too many bad samples, or too short.
    """
    from ..session import read_session

    if not isinstance(session, (str, Path)) and not hasattr(session, "streams"):
        raise CalibrationDataError(f"expected a session file path or a Session, got {type(session).__name__}")
    if isinstance(session, (str, Path)):
        session = read_session(session, truth=False)
    src = source or str(getattr(session, "path", "<session>"))
    nc = design.n_cables
    if session.n_cables != nc:
        raise CalibrationDataError(
            f"{src}: the session has {session.n_cables} cables but the base design {design.name!r} has {nc}; "
            f"calibrate with the design of the robot the session was recorded on (--base)"
        )
    if not (grid_hz > 0 and math.isfinite(grid_hz)):
        raise InputError(f"grid_hz = {grid_hz!r} must be a positive rate [Hz]")
    streams = session.streams
    tT, vT, qT = _good(streams.get(Stream.TENSION), "tension", nc, src)
    tD, vD, qD = _good(streams.get(Stream.DISPLACEMENT), "displacement", nc, src)
    tW, vW, qW = _good(streams.get(Stream.WRENCH), "wrench", 6, src)
    tP, vP, qP = _good(streams.get(Stream.TIP_POSE), "tip_pose", 7, src)
    quality = {q.stream: q for q in (qT, qD, qW, qP)}
    for q in (qT, qD):
        if q.total == 0:
            raise CalibrationDataError(
                f"{src}: the '{q.stream}' stream is empty; calibration needs the cable "
                f"tensions and the encoder displacements of every cable"
            )
        if q.bad > max_bad_fraction * q.total or q.good < 20:
            raise CalibrationDataError(
                f"{src}: {q.describe()}: more than {max_bad_fraction:.0%} of the samples are bad (or fewer than 20 "
                f"are good); repair the recording or drop this session"
            )
    t0, t1 = max(tT[0], tD[0]), min(tT[-1], tD[-1])
    if t1 - t0 < 10.0 / grid_hz:
        raise CalibrationDataError(
            f"{src}: the tension and displacement streams overlap for only {max(t1 - t0, 0):.3g} s; "
            f"need at least {10.0 / grid_hz:.3g} s"
        )
    h = 0.5 / grid_hz
    t = np.arange(t0 + h, t1 - h + 1e-12, 1.0 / grid_hz)
    T, nT = window_mean(tT, vT, t, h)
    D, nD = window_mean(tD, vD, t, h)
    W = window_mean(tW, vW, t, h)[0] if len(tW) else np.full((len(t), 6), np.nan)
    ok = (nT > 0) & (nD > 0)
    t, T, D, W = t[ok], T[ok], D[ok], W[ok]

    # friction state from the full-rate displacement history
    eta_full = eta_history(vD, settle_mm, 0.0)
    eta = eta_at(tD, eta_full, t, h)

    # still intervals: the total travel of every cable within +-static_s/2 stays below the tolerance
    travel = np.vstack([np.zeros((1, nc)), np.cumsum(np.abs(np.diff(vD, axis=0)), axis=0)])
    hs = 0.5 * static_s
    tr = np.column_stack([np.interp(t + hs, tD, travel[:, a]) - np.interp(t - hs, tD, travel[:, a]) for a in range(nc)])
    inside = (t - hs >= tD[0]) & (t + hs <= tD[-1])
    static = inside & np.all(tr < static_tol_mm, axis=1)
    poses = static_poses(t, static, T, D, eta, tW, vW, hs)
    notes: list[str] = []
    if dequantise and poses:
        res = (streams[Stream.TENSION].meta or {}).get("resolution") if Stream.TENSION in streams else None
        if res is not None:
            shift, why = hold_shifts([(p.t0, p.t1) for p in poses], tT, vT, _per_cable(res, nc, src), src)
            poses = [dataclasses.replace(p, tensions=p.tensions + shift[i]) for i, p in enumerate(poses)]
            notes.extend(why)
    gravity, tare = None, None
    if use_gravity:
        gravity = session_gravity(getattr(session, "calibration", None), f"{src}:/calibration_json")
        tare_state = (getattr(session, "calibration", None) or {}).get("ft_tare") or {}
        t_ref = (tare_state.get("reference_state") or {}).get("tensions_N") if isinstance(tare_state, dict) else None
        if t_ref is not None:
            try:
                tare = np.asarray(t_ref, float).reshape(-1)
            except (TypeError, ValueError):
                tare = np.full(0, np.nan)
            if tare.shape != (nc,) or not np.all(np.isfinite(tare)):
                raise CalibrationDataError(
                    f"{src}: calibration_json.ft_tare.reference_state.tensions_N = {t_ref!r} needs {nc} finite "
                    f"tensions [N], one per cable"
                )

    tip = None
    noise = float("nan")
    if len(tP):
        ph = _tip_phi(vP[:, 3:])
        inside = (tP - h >= t0) & (tP + h <= t1)
        tq = tP[inside]
        TT, nTT = window_mean(tT, vT, tq, h)
        DD, nDD = window_mean(tD, vD, tq, h)
        good = (nTT > 0) & (nDD > 0)
        tq = tq[good]
        pose = np.column_stack([vP[inside][good, 0], vP[inside][good, 2], ph[inside][good]])
        tip = TipRows(tq, pose, TT[good], DD[good], eta_at(tD, eta_full, tq, h)) if len(tq) else None
        meta = streams[Stream.TIP_POSE].meta if Stream.TIP_POSE in streams else {}
        noise = _meta_noise(meta)
    return CalibrationRun(
        source=src,
        t=t,
        tensions=T,
        displacements=D,
        wrench=W,
        eta=eta,
        static=static,
        tip=tip,
        poses=poses,
        quality=quality,
        tip_noise_mm=noise,
        gravity=gravity,
        tare_tensions=tare,
        notes=notes,
    )


def _per_cable(res: Any, nc: int, src: str) -> np.ndarray:
    """The tension stream's ``resolution`` metadata as one count per cable [N]."""
    try:
        r = np.broadcast_to(np.asarray(res, float).reshape(-1), (nc,)).copy()
    except (TypeError, ValueError):
        raise CalibrationDataError(
            f"{src}: the tension stream's metadata resolution = {res!r} is not a count [N] per cable ({nc}); "
            f"fix the recording's metadata, or pass dequantise=False"
        ) from None
    return r


def run_gravity(runs: Sequence[CalibrationRun]) -> np.ndarray | None:
    """The gravity [m/s^2, base frame] every run states (None: none does).

    Raises
    ------
    CalibrationDataError
        The runs state different gravities (one chain is fitted to all of them).
    """
    gs = [r.gravity for r in runs]
    if all(g is None for g in gs):
        return None
    first = next(g for g in gs if g is not None)
    for r, g in zip(runs, gs):
        if g is None or not np.allclose(g, first, atol=1e-9):
            raise CalibrationDataError(
                f"the sessions state different gravities ({runs[0].source}: {first.tolist()}, {r.source}: "
                f"{None if g is None else g.tolist()} m/s^2); calibrate sessions recorded in one orientation "
                f"together, or pass use_gravity=False (--no-session-gravity) to fit without the robot's weight"
            )
    return np.asarray(first, float)


def _meta_noise(meta: dict[str, Any]) -> float:
    try:
        v = meta.get("noise_std")
        v = np.atleast_1d(np.asarray(v, float))
        return float(v[0]) if v.size and np.isfinite(v[0]) else float("nan")
    except (TypeError, ValueError, AttributeError):
        return float("nan")
