"""Damped chord-Newton solve of one chain state (compiled; private, used by :mod:`._kernel`).

:func:`solve_one` solves the residual of :mod:`._residual` from an initial guess with a
forward-difference Jacobian (:func:`fd_jacobian`) that is refreshed only when convergence
slows and can be carried across the entries of a batch; :func:`bcm_range_ok` says whether the
solution stays in the BCM's accurate range.  The status codes are mirrored by
:class:`~bayes_proprio.mechanics.solution.SolveStatus`.
"""

from __future__ import annotations

from numba import njit

from .._typing import FloatArray, IntArray
from ._linalg import factor_copy, lu_solve, norm_inf
from ._residual import residual
from .bcm import Y_VALID

__all__ = ["CONVERGED", "LINE_SEARCH", "MAX_ITER", "NOT_FINITE", "bcm_range_ok", "fd_jacobian", "solve_one"]

# status codes (mirrored by solution.SolveStatus)
CONVERGED = 0
MAX_ITER = 1
NOT_FINITE = 2
LINE_SEARCH = 3


@njit(cache=True)
def fd_jacobian(
    x: FloatArray,
    n: int,
    mode: int,
    Jf: FloatArray,
    r_base: FloatArray,
    r_tmp: FloatArray,
    ncall: int,
    cl: FloatArray,
    fidx: IntArray,
    n_flex: int,
    ch_len: FloatArray,
    cab: FloatArray,
    c_mu: FloatArray,
    c_comp: FloatArray,
    xi_table: FloatArray,
    E_A: float,
    E_M: float,
    T_meas: FloatArray,
    eta: FloatArray,
    Fc: FloatArray,
    body: IntArray,
    zl: FloatArray,
    crad: FloatArray,
    side: FloatArray,
    disp_set: FloatArray,
    opts: FloatArray,
    bod: FloatArray,
    tipw: FloatArray,
    extra: bool,
    kin: FloatArray,
    span: FloatArray,
    tch: FloatArray,
    tsp: FloatArray,
    pc: FloatArray,
    cab_out: FloatArray,
    eload: FloatArray,
    xl: FloatArray | None,
    ext_out: FloatArray,
) -> None:
    """Forward-difference Jacobian of the residual at ``x`` into ``Jf`` (``r_base`` = R(x))."""
    for c in range(n):
        h = 1e-7 * max(1.0, abs(x[c]))
        xc = x[c]
        x[c] = xc + h
        residual(
            x,
            mode,
            ncall,
            cl,
            fidx,
            n_flex,
            ch_len,
            cab,
            c_mu,
            c_comp,
            xi_table,
            E_A,
            E_M,
            T_meas,
            eta,
            Fc,
            body,
            zl,
            crad,
            side,
            disp_set,
            opts,
            bod,
            tipw,
            extra,
            r_tmp,
            kin,
            span,
            tch,
            tsp,
            pc,
            cab_out,
            eload,
            xl,
            ext_out,
        )
        x[c] = xc
        for i in range(n):
            Jf[i, c] = (r_tmp[i] - r_base[i]) / h


@njit(cache=True)
def solve_one(
    x: FloatArray,
    n: int,
    mode: int,
    tol: float,
    maxit: int,
    Jf: FloatArray,
    LU: FloatArray,
    piv: IntArray,
    have_jac: bool,
    ncall: int,
    cl: FloatArray,
    fidx: IntArray,
    n_flex: int,
    ch_len: FloatArray,
    cab: FloatArray,
    c_mu: FloatArray,
    c_comp: FloatArray,
    xi_table: FloatArray,
    E_A: float,
    E_M: float,
    T_meas: FloatArray,
    eta: FloatArray,
    Fc: FloatArray,
    body: IntArray,
    zl: FloatArray,
    crad: FloatArray,
    side: FloatArray,
    disp_set: FloatArray,
    opts: FloatArray,
    bod: FloatArray,
    tipw: FloatArray,
    extra: bool,
    res: FloatArray,
    kin: FloatArray,
    span: FloatArray,
    tch: FloatArray,
    tsp: FloatArray,
    pc: FloatArray,
    cab_out: FloatArray,
    eload: FloatArray,
    xl: FloatArray | None,
    ext_out: FloatArray,
    work: FloatArray,
) -> tuple[int, int, float, int, bool]:
    """Damped quasi-Newton solve of the chain residual from the initial guess ``x``.

    ``Jf`` holds a Jacobian and ``LU``/``piv`` its factorisation; with ``have_jac`` they are
    reused (from the previous solve or batch entry).  Steps use the current factorisation
    (chord); when the residual falls by less than a factor 5 the Jacobian gets a Broyden
    rank-one update, and a failed line search brings a fresh forward-difference Jacobian.
    Returns ``(status, iterations, residual_inf_norm, jacobian_evaluations, jacobian_valid)``;
    ``x`` and the work arrays hold the final iterate, ``Jf``/``LU`` the last Jacobian (valid if
    ``jacobian_valid``).
    """
    r_new = work[0]
    x_new = work[1]
    dx = work[2]
    r_tmp = work[3]
    residual(
        x,
        mode,
        ncall,
        cl,
        fidx,
        n_flex,
        ch_len,
        cab,
        c_mu,
        c_comp,
        xi_table,
        E_A,
        E_M,
        T_meas,
        eta,
        Fc,
        body,
        zl,
        crad,
        side,
        disp_set,
        opts,
        bod,
        tipw,
        extra,
        res,
        kin,
        span,
        tch,
        tsp,
        pc,
        cab_out,
        eload,
        xl,
        ext_out,
    )
    nr = norm_inf(res, n)
    njac = 0
    it = 0
    status = MAX_ITER
    fresh = False
    while it < maxit:
        if not nr < 1e300:
            status = NOT_FINITE
            break
        if nr <= tol:
            status = CONVERGED
            break
        it += 1
        if not have_jac:
            fd_jacobian(
                x,
                n,
                mode,
                Jf,
                res,
                r_tmp,
                ncall,
                cl,
                fidx,
                n_flex,
                ch_len,
                cab,
                c_mu,
                c_comp,
                xi_table,
                E_A,
                E_M,
                T_meas,
                eta,
                Fc,
                body,
                zl,
                crad,
                side,
                disp_set,
                opts,
                bod,
                tipw,
                extra,
                kin,
                span,
                tch,
                tsp,
                pc,
                cab_out,
                eload,
                xl,
                ext_out,
            )
            njac += 1
            if not factor_copy(Jf, LU, piv, n):
                status = NOT_FINITE
                break
            have_jac = True
            fresh = True
        for i in range(n):
            dx[i] = -res[i]
        lu_solve(LU, n, piv, dx)
        # limit rotation steps to 0.5 rad
        smax = 0.0
        for i in range(3 * ncall):
            if i % 3 == 1 and abs(dx[i]) > smax:
                smax = abs(dx[i])
        alpha = 1.0 if smax <= 0.5 else 0.5 / smax
        accepted = False
        nr_new = nr
        for _ in range(10):
            for i in range(n):
                x_new[i] = x[i] + alpha * dx[i]
            if mode == 1:
                for a in range(cab.shape[0]):
                    if x_new[3 * ncall + a] < 0.0:
                        x_new[3 * ncall + a] = 0.0
            residual(
                x_new,
                mode,
                ncall,
                cl,
                fidx,
                n_flex,
                ch_len,
                cab,
                c_mu,
                c_comp,
                xi_table,
                E_A,
                E_M,
                T_meas,
                eta,
                Fc,
                body,
                zl,
                crad,
                side,
                disp_set,
                opts,
                bod,
                tipw,
                extra,
                r_new,
                kin,
                span,
                tch,
                tsp,
                pc,
                cab_out,
                eload,
                xl,
                ext_out,
            )
            nr_new = norm_inf(r_new, n)
            if nr_new < (1.0 - 1e-4 * alpha) * nr or nr_new <= tol:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            # outputs must describe x again
            residual(
                x,
                mode,
                ncall,
                cl,
                fidx,
                n_flex,
                ch_len,
                cab,
                c_mu,
                c_comp,
                xi_table,
                E_A,
                E_M,
                T_meas,
                eta,
                Fc,
                body,
                zl,
                crad,
                side,
                disp_set,
                opts,
                bod,
                tipw,
                extra,
                res,
                kin,
                span,
                tch,
                tsp,
                pc,
                cab_out,
                eload,
                xl,
                ext_out,
            )
            if fresh:
                status = LINE_SEARCH
                break
            have_jac = False
            continue
        slow = nr_new > 0.2 * nr
        if slow and nr_new > tol:
            # Broyden update: Jf += (dr - Jf s) s^T / (s^T s), s = x_new - x
            ss = 0.0
            for i in range(n):
                dx[i] = x_new[i] - x[i]
                ss += dx[i] * dx[i]
            if ss > 0.0:
                for i in range(n):
                    acc = r_new[i] - res[i]
                    for c in range(n):
                        acc -= Jf[i, c] * dx[c]
                    acc /= ss
                    for c in range(n):
                        Jf[i, c] += acc * dx[c]
                if not factor_copy(Jf, LU, piv, n):
                    have_jac = False
        for i in range(n):
            x[i] = x_new[i]
            res[i] = r_new[i]
        nr = nr_new
        fresh = False
    if status == MAX_ITER and nr <= tol:
        status = CONVERGED
    return status, it, nr, njac, have_jac


@njit(cache=True)
def bcm_range_ok(x: FloatArray, ncall: int) -> bool:
    """True if every element stays within the BCM's accurate range |y| <= Y_VALID."""
    for j in range(ncall):
        if abs(x[3 * j]) > Y_VALID:
            return False
    return True
