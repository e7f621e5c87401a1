r"""The regime detector replayed over a whole recorded session in one compiled pass.

Offline, :class:`~bayes_proprio.models.regime.RegimeDetector` would be fed every encoder
sample (1 kHz) and the latest tension before it, one Python call each: the friction zones'
Dahl law (:class:`~bayes_proprio.models.friction.DahlFriction`), the play operator on the
encoder and the travel window.  :func:`replay_regimes` runs the same rules on the arrays in
one numba loop and reads the regime at each keyframe time, so that the smoother and the
online filter keep one rule: the replay equals the streaming detector fed in time order the
latest tension sample before each encoder sample and before each read, tension first at equal
times (tested sample for sample).  The detector's state after an encoder sample depends on the
last tension alone, so the tension samples left out change nothing except a dip below the
slack threshold shorter than one encoder period seen by a read in between.

Per encoder sample ``d`` (the streaming :meth:`RegimeDetector.update_displacement`):

* the play operator of width ``w`` moves, ``p <- clip(p, d - w/2, d + w/2)``, and every
  zone ``j`` of a moving cable slides by ``dx = Δp`` under Dahl's law
  ``z_j <- s - (s - z_j) exp(-|dx| / l_j)``, ``s = sign(dx)``, with the zone lengths
  ``l_j = x_ps + c T_r (2j + 1) / n_z`` at the tension ``T_r`` of the last reversal;
* the travel over the last ``window_s`` decides sliding (``> slide_mm``), a tension below the
  slack threshold makes the cable slack.

The friction target is the zones' mean rounded to the detector's ``target_resolution``; the
contact mode is set at each contact onset (active when a cable slides) and cleared at its end.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from .._typing import FloatArray, IntArray
from ..errors import InputError, ShapeError
from .regime import CableRegime, ContactMode, Regime, RegimeDetector

__all__ = ["replay_regimes"]

_STUCK, _IN, _OUT, _SLACK = (
    int(c) for c in (CableRegime.STUCK, CableRegime.PULLING_IN, CableRegime.PAYING_OUT, CableRegime.SLACK)
)


@njit(cache=True)
def _replay(  # pragma: no cover
    tT: FloatArray,
    TV: FloatArray,
    tE: FloatArray,
    EV: FloatArray,
    jE: IntArray,
    jK: IntArray,
    eK: IntArray,
    window: float,
    slide: float,
    slack: float,
    dahl: bool,
    xps: FloatArray,
    comp: FloatArray,
    nz: int,
    half_band: float,
) -> tuple[NDArray[np.int8], FloatArray]:
    """Cable states (K, n) int8 and the zones' states (K, n, nz) at each keyframe (compiled)."""
    K = jK.shape[0]
    n = TV.shape[1]
    states = np.zeros((K, n), np.int8)
    Zk = np.zeros((K, n, nz))
    tension = np.full(n, np.inf)  # the detector's last complete tension sample
    Tf = np.zeros(n)  # the friction's latest finite tension per cable
    T_rev = np.zeros(n)
    direction = np.zeros(n)
    play = np.zeros(n)
    has_play = False
    z = np.zeros((n, nz))
    state = np.zeros(n, np.int8)
    hist = np.empty(tE.shape[0], np.int64)  # indices of the finite encoder samples fed
    head = 0
    tail = 0
    fed = -1
    iE = 0
    for k in range(K):
        while iE < eK[k]:
            j = jE[iE]
            if j > fed:
                _tension(TV[j], tension, Tf, state, slack)
                fed = j
            d = EV[iE]
            finite = True
            for a in range(n):
                if not np.isfinite(d[a]):
                    finite = False
            if finite:
                if dahl:
                    if not has_play:
                        for a in range(n):
                            play[a] = d[a]
                        has_play = True
                    else:
                        for a in range(n):
                            new = min(max(play[a], d[a] - half_band), d[a] + half_band)
                            dx = new - play[a]
                            play[a] = new
                            if dx != 0.0:
                                s = 1.0 if dx > 0.0 else -1.0
                                if s != direction[a]:
                                    T_rev[a] = Tf[a]
                                direction[a] = s
                                Tr = max(T_rev[a], 0.0)
                                for q in range(nz):
                                    length = xps[a] + comp[a] * Tr * ((2.0 * q + 1.0) / nz)
                                    z[a, q] = s - (s - z[a, q]) * np.exp(-abs(dx) / length)
                hist[tail] = iE
                tail += 1
                while head < tail and tE[hist[head]] < tE[iE] - window:
                    head += 1
                first = EV[hist[head]]
                for a in range(n):
                    travel = d[a] - first[a]
                    if tension[a] < slack:
                        state[a] = _SLACK
                    elif travel > slide:
                        state[a] = _IN
                    elif travel < -slide:
                        state[a] = _OUT
                    else:
                        state[a] = _STUCK
            iE += 1
        if jK[k] > fed:
            _tension(TV[jK[k]], tension, Tf, state, slack)
            fed = jK[k]
        states[k] = state
        Zk[k] = z
    return states, Zk


@njit(cache=True)
def _tension(  # pragma: no cover
    T: FloatArray, tension: FloatArray, Tf: FloatArray, state: NDArray[np.int8], slack: float
) -> None:
    """One tension sample (the streaming :meth:`RegimeDetector.update_tension`)."""
    n = T.shape[0]
    finite = True
    for a in range(n):
        if np.isfinite(T[a]):
            Tf[a] = T[a]
        else:
            finite = False
    if finite:
        for a in range(n):
            tension[a] = T[a]
            if T[a] < slack:
                state[a] = _SLACK
            elif state[a] == _SLACK:
                state[a] = _STUCK


def replay_regimes(
    detector: RegimeDetector,
    tension_t: np.ndarray,
    tensions: np.ndarray,
    encoder_t: np.ndarray,
    displacements: np.ndarray,
    times: np.ndarray,
    in_contact: np.ndarray,
) -> list[Regime]:
    """The regime at each of ``times``, from a fresh detector's settings (module docstring).

    Parameters
    ----------
    detector : RegimeDetector
        Its settings (window, slide and slack thresholds, friction rule); it is not fed, and must
        not have been (the replay starts from the initial state).
    tension_t, tensions : ndarray (nT,), (nT, n_cab)
        Tension samples [s], [N], sorted by time.
    encoder_t, displacements : ndarray (nE,), (nE, n_cab)
        Encoder samples [s], [mm], sorted by time.
    times : ndarray (K,)
        Read-out times [s], increasing (the keyframes).
    in_contact : ndarray (K,) bool
        Contact at each read-out (onsets set the contact mode, offsets clear it).

    Returns
    -------
    list of Regime
        One per time; an unchanged regime is the same object, as the streaming detector's.

    Raises
    ------
    InputError
        The detector has been fed already.
    """
    n = detector.n
    if detector._hist or (detector.friction is not None and detector.friction._play is not None):
        raise InputError(
            "replay_regimes needs a fresh RegimeDetector (it replays from the initial state); "
            "pass RegimeDetector(n_cables, ...) with the settings only"
        )
    tT = np.ascontiguousarray(tension_t, float)
    TV = np.ascontiguousarray(tensions, float)
    tE = np.ascontiguousarray(encoder_t, float)
    EV = np.ascontiguousarray(displacements, float)
    tk = np.ascontiguousarray(times, float)
    on = np.asarray(in_contact, bool)
    for name, t, v in (("tension", tT, TV), ("encoder", tE, EV)):
        if t.ndim != 1 or v.shape != (len(t), n):
            raise ShapeError(f"{name} samples: times (N,) and values (N, {n}) expected, got {t.shape} and {v.shape}")
        if np.any(np.diff(t) < 0):
            raise InputError(f"{name} sample times must be sorted; sort the stream by time first")
    if tk.ndim != 1 or on.shape != tk.shape or np.any(np.diff(tk) < 0):
        raise ShapeError(f"times (K,) increasing and in_contact (K,) expected, got {tk.shape} and {on.shape}")
    jE = np.searchsorted(tT, tE, side="right") - 1  # latest tension at or before each encoder sample
    jK = np.searchsorted(tT, tk, side="right") - 1
    eK = np.searchsorted(tE, tk, side="right")  # encoder samples up to each read-out
    fr = detector.friction
    if fr is None:
        xps, comp, nz, half = np.ones(n), np.zeros(n), 1, 0.0
    else:
        to = fr.turnover
        xps, comp, nz = np.asarray(to.presliding_mm, float), np.asarray(to.compliance_mm_per_n, float), to.n_zones
        half = 0.5 * to.deadband_mm
    states, Z = _replay(
        tT, TV, tE, EV, jE, jK, eK, float(detector.window_s), float(detector.slide_mm), float(detector.slack),
        fr is not None, xps, comp, int(nz), float(half),
    )  # fmt: skip
    res = detector._resolution
    target = None if fr is None else np.round(Z.mean(axis=2) / res) * res
    out: list[Regime] = []
    last: Regime | None = None
    last_key: tuple[object, ...] | None = None
    mode = ContactMode.NONE
    was = False
    for k in range(len(tk)):
        cables = tuple(CableRegime(int(c)) for c in states[k])
        if on[k] and not was:
            sliding = any(c in (CableRegime.PULLING_IN, CableRegime.PAYING_OUT) for c in cables)
            mode = ContactMode.ACTIVE if sliding else ContactMode.PASSIVE
        elif was and not on[k]:
            mode = ContactMode.NONE
        was = bool(on[k])
        key = (cables, mode, None if target is None else tuple(float(v) for v in target[k]))
        if last is None or key != last_key:
            last, last_key = Regime(*key), key
        out.append(last)
    return out
