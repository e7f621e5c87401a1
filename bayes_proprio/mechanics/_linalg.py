"""Small dense linear algebra of the Newton solve (compiled; private, used by :mod:`._newton`).

LU with partial pivoting in place on the leading ``n x n`` block of a preallocated work matrix
(the chain's unknowns change in number with the contacts of a call, the buffers do not), its
solve, and the infinity norm that reads NaN or inf as infinite.  Loops, not LAPACK: at a few
dozen unknowns the call overhead dominates.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .._typing import FloatArray, IntArray

__all__ = ["factor_copy", "lu_factor", "lu_solve", "norm_inf"]


@njit(cache=True)
def norm_inf(v: FloatArray, n: int) -> float:
    m = 0.0
    for i in range(n):
        a = abs(v[i])
        if not a < 1e300:  # NaN or inf
            return np.inf
        if a > m:
            m = a
    return m


@njit(cache=True)
def lu_factor(J: FloatArray, n: int, piv: IntArray) -> bool:
    """In-place LU with partial pivoting of ``J[:n, :n]``.  Returns False if singular."""
    for k in range(n):
        p = k
        amax = abs(J[k, k])
        for i in range(k + 1, n):
            if abs(J[i, k]) > amax:
                amax = abs(J[i, k])
                p = i
        if amax < 1e-300:
            return False
        piv[k] = p
        if p != k:
            for c in range(n):
                tmp = J[k, c]
                J[k, c] = J[p, c]
                J[p, c] = tmp
        inv = 1.0 / J[k, k]
        for i in range(k + 1, n):
            J[i, k] *= inv
            lik = J[i, k]
            if lik != 0.0:
                for c in range(k + 1, n):
                    J[i, c] -= lik * J[k, c]
    return True


@njit(cache=True)
def lu_solve(J: FloatArray, n: int, piv: IntArray, b: FloatArray) -> None:
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for c in range(i):
            s -= J[i, c] * b[c]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for c in range(i + 1, n):
            s -= J[i, c] * b[c]
        b[i] = s / J[i, i]


@njit(cache=True)
def factor_copy(Jf: FloatArray, LU: FloatArray, piv: IntArray, n: int) -> bool:
    for i in range(n):
        for c in range(n):
            LU[i, c] = Jf[i, c]
    return lu_factor(LU, n, piv)
