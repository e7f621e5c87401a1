"""Element layout of one chain solve and the check of its inputs (compiled; private, used by :mod:`._kernel`).

The design's beam elements are split at every contact that falls inside one (:func:`layout`),
so that a contact always loads the tip of a call element; :func:`contact_radii` gives each
contact the contact radius of the joint it sits on, and :func:`check_inputs` validates a batch
in one pass before any solve (the caller turns its code into an :class:`~bayes_proprio.errors.InputError`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._typing import BoolArray, FloatArray, IntArray

__all__ = ["SPLIT_TOL", "check_inputs", "contact_radii", "layout"]

SPLIT_TOL = 1e-6  # mm: a contact closer than this to a node attaches to the node


@njit(cache=True)
def layout(
    el: FloatArray,
    n_el: int,
    n_flex: int,
    tip_length: float,
    con: BoolArray,
    s_c: FloatArray,
    cl: FloatArray,
    fidx: IntArray,
    body: IntArray,
    zl: FloatArray,
) -> int:
    """Element layout of one call: the design elements, split at every contact inside them.

    ``el`` rows: L, pre, I, A, flex, s0 (design).  ``con`` (K,) and ``s_c`` (K,) say which
    contacts act and where [mm].  Fills ``cl`` rows (L, pre, I, A, flex, src, part; part 0 for an
    unsplit element, 1, 2, ... for the pieces of a split one), ``fidx`` (first, last call element
    of each flexure), and per contact ``body`` (0 = base channel, k = tip of call element k-1;
    -1 = no contact) and ``zl``, its distance from that body's origin along the backbone [mm].
    Returns the number of call elements.
    """
    K = s_c.shape[0]
    cuts = np.empty(K + 1)
    ncall = 0
    for j in range(n_el):
        L, s0 = el[j, 0], el[j, 5]
        m = 0
        for k in range(K):
            if con[k] and (s_c[k] > s0 + SPLIT_TOL) and (s_c[k] < s0 + L - SPLIT_TOL):
                # insertion into the sorted cut list
                c = s_c[k] - s0
                i = m
                while i > 0 and cuts[i - 1] > c:
                    cuts[i] = cuts[i - 1]
                    i -= 1
                cuts[i] = c
                m += 1
        prev = 0.0
        piece = 0
        for i in range(m + 1):
            end = cuts[i] if i < m else L
            if i < m and end - prev <= SPLIT_TOL:
                continue  # two contacts at the same place
            cl[ncall, 0] = end - prev
            cl[ncall, 1] = el[j, 1] if piece == 0 else 0.0
            cl[ncall, 2] = el[j, 2]
            cl[ncall, 3] = el[j, 3]
            cl[ncall, 4] = el[j, 4]
            cl[ncall, 5] = j
            cl[ncall, 6] = 0 if m == 0 else piece + 1
            ncall += 1
            piece += 1
            prev = end
    for f in range(n_flex):
        fidx[f, 0] = -1
    for j in range(ncall):
        f = int(cl[j, 4])
        if fidx[f, 0] < 0:
            fidx[f, 0] = j
        fidx[f, 1] = j
    for k in range(K):
        body[k] = -1
        zl[k] = 0.0
        if not con[k]:
            continue
        s_body = 0.0
        for b in range(ncall + 1):
            ext = cl[b, 1] if b < ncall else tip_length
            if s_c[k] <= s_body + ext + SPLIT_TOL:
                body[k] = b
                zl[k] = min(max(s_c[k] - s_body, 0.0), ext)
                break
            if b < ncall:
                s_body = s_body + cl[b, 1] + cl[b, 0]
        if body[k] < 0:
            body[k] = ncall
            zl[k] = tip_length
    return ncall


@njit(cache=True)
def contact_radii(bod: FloatArray, s_c: FloatArray, con: BoolArray, crad: FloatArray) -> None:
    """Contact radius [mm] of each contact: that of the joint whose channel or flexure holds
    ``s_c`` (``bod[c, 0]`` the joint's start [mm], ``bod[c, 1]`` its radius; the last row is the
    tip channel)."""
    n = bod.shape[0]
    for k in range(s_c.shape[0]):
        c = 0
        if con[k]:
            while c + 1 < n and bod[c + 1, 0] <= s_c[k] - SPLIT_TOL:
                c += 1
        crad[k] = bod[c, 1]


@njit(cache=True)
def check_inputs(
    first: FloatArray,
    F: FloatArray,
    s_c: FloatArray,
    eta: FloatArray,
    side: FloatArray,
    warm: FloatArray,
    length: float,
    max_force: float,
) -> tuple[int, int, int, int]:
    """Validate a batch in one pass.  Returns ``(code, b, c, k)``: 0 if fine, else which check
    failed, in batch entry ``b``, contact ``c``, component ``k``.

    Codes: 1 first input not finite, 2 force not finite, 3 |force| > max_force, 4 s_c not finite
    or outside [0, length], 5 eta not finite or outside [-1, 1], 6 side not +-1, 7 warm start
    not finite.
    """
    B = first.shape[0]
    for b in range(B):
        for k in range(first.shape[1]):
            if not np.isfinite(first[b, k]):
                return 1, b, 0, k
        for c in range(F.shape[1]):
            for k in range(3):
                v = F[b, c, k]
                if not np.isfinite(v):
                    return 2, b, c, k
                if abs(v) > max_force:
                    return 3, b, c, k
            if not (s_c[b, c] >= 0.0 and s_c[b, c] <= length):
                return 4, b, c, 0
            if side[b, c] != 1.0 and side[b, c] != -1.0:
                return 6, b, c, 0
        for k in range(eta.shape[1]):
            if not (eta[b, k] >= -1.0 and eta[b, k] <= 1.0):
                return 5, b, 0, k
        for j in range(warm.shape[1]):
            for k in range(3):
                if not np.isfinite(warm[b, j, k]):
                    return 7, b, 0, j
    return 0, 0, 0, 0
