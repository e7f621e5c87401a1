"""The static poses of a calibration session and the friction state's windows on its grid.

A *static pose* is a run of grid rows whose cables stayed still: its means of the tensions,
displacements and F/T wrench (with the wrench's standard error) feed the F/T and offset fits
(:mod:`.ft`).  The friction state is *known* in a window only where it is saturated at +-1 at
both ends and nowhere between (:func:`eta_at`); elsewhere it is NaN, and the steps that need it
leave those rows out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["StaticPose", "eta_at", "static_poses"]


@dataclass(frozen=True)
class StaticPose:
    """One static pose: the means over a still interval ``[t0, t1]`` [s].

    Attributes
    ----------
    t0, t1 : float [s]
    tensions : (n_cab,) [N]
    displacements : (n_cab,) [mm]
    wrench : (6,) [N, N*mm], sensor frame
    wrench_sem : (6,)  standard error of the mean wrench
    eta : (n_cab,)  friction state (NaN unknown)
    n : int  wrench samples averaged
    """

    t0: float
    t1: float
    tensions: np.ndarray
    displacements: np.ndarray
    wrench: np.ndarray
    wrench_sem: np.ndarray
    eta: np.ndarray
    n: int


def eta_at(tD: np.ndarray, eta_full: np.ndarray, tq: np.ndarray, h: float) -> np.ndarray:
    """Known friction state at the windows ``[tq - h, tq + h)``: the value where it is saturated at
    +-1 at both window ends and at the sample before the window, NaN elsewhere."""
    i0 = np.clip(np.searchsorted(tD, tq - h, side="right") - 1, 0, len(tD) - 1)
    i1 = np.clip(np.searchsorted(tD, tq + h, side="left"), 0, len(tD) - 1)
    e0, e1 = eta_full[i0], eta_full[i1]
    known = (np.abs(e0) == 1.0) & (e0 == e1)
    # a reversal inside the window shows as a sign change between the window's samples
    cs = np.vstack([np.zeros((1, eta_full.shape[1])), np.cumsum(np.abs(eta_full) < 1.0, axis=0)])
    unsat = cs[i1 + 1] - cs[i0] > 0
    known &= ~unsat
    return np.where(known, e0, np.nan)


def static_poses(
    t: np.ndarray,
    static: np.ndarray,
    T: np.ndarray,
    D: np.ndarray,
    eta: np.ndarray,
    tW: np.ndarray,
    vW: np.ndarray,
    hs: float,
) -> list[StaticPose]:
    """One :class:`StaticPose` per run of static grid rows (each row still over +-``hs``)."""
    poses: list[StaticPose] = []
    if not np.any(static) or len(tW) == 0:
        return poses
    edges = np.flatnonzero(np.diff(np.concatenate([[0], static.astype(int), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        ta, tb = t[a] - hs, t[b - 1] + hs
        lo, hi = np.searchsorted(tW, ta), np.searchsorted(tW, tb)
        if hi - lo < 2:
            continue
        w = vW[lo:hi]
        e = eta[a:b]
        e_pose = np.where(np.all(e == e[:1], axis=0), e[0], np.nan)
        poses.append(
            StaticPose(
                float(ta),
                float(tb),
                T[a:b].mean(axis=0),
                D[a:b].mean(axis=0),
                w.mean(axis=0),
                w.std(axis=0, ddof=1) / math.sqrt(hi - lo),
                e_pose,
                int(hi - lo),
            )
        )
    return poses
