"""Compiled kernel of the chain solve (private; the API is :mod:`bayes_proprio.mechanics.chain`).

:func:`solve_batch` solves a batch of chain states (force or displacement mode, up to K
contacts each): per entry it lays out the call's elements (:mod:`._layout`: the design's
elements split at the contacts), picks the initial guess (a warm start of the same layout, or
the design-layout guess), solves the residual (:mod:`._residual`) by damped chord-Newton
(:mod:`._newton`, its Jacobian carried from entry to entry) and writes the outputs: the
design-layout shape, the cables, the contact points, the tip frame and the wrench on the F/T
sensor.  The pieces' public names are importable from here too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .._typing import BoolArray, FloatArray, IntArray
from ._batch_arrays import BatchLoads, BatchOutputs, JacobianCache, SolveSettings, WarmStarts
from ._design_arrays import DesignArrays
from ._layout import SPLIT_TOL, check_inputs, contact_radii, layout
from ._newton import CONVERGED, LINE_SEARCH, MAX_ITER, NOT_FINITE, bcm_range_ok, solve_one
from ._residual import FB_EPS, residual
from .external import has_extra_loads
from .kinematics import compose

__all__ = [
    "CONVERGED",
    "FB_EPS",
    "LINE_SEARCH",
    "MAX_ITER",
    "NOT_FINITE",
    "SPLIT_TOL",
    "bcm_range_ok",
    "check_inputs",
    "contact_radii",
    "layout",
    "residual",
    "solve_batch",
    "solve_one",
]


def solve_batch(
    design: DesignArrays,
    loads: BatchLoads,
    warm: WarmStarts,
    jac: JacobianCache,
    out: BatchOutputs,
    xl: FloatArray | None,
    settings: SolveSettings,
) -> None:
    """Solve a batch of chain states with up to K simultaneous contacts.

    ``design`` the model's arrays (:class:`~._design_arrays.DesignArrays`), ``loads``
    (:class:`~._batch_arrays.BatchLoads`), ``warm`` (:class:`~._batch_arrays.WarmStarts`),
    ``jac`` the Jacobians kept across calls (:class:`~._batch_arrays.JacobianCache`), ``out``
    the buffers written (:class:`~._batch_arrays.BatchOutputs`), ``settings``
    (:class:`~._batch_arrays.SolveSettings`); in the kernel's own names:

    Inputs per entry ``b``: ``T_meas[b]`` (n_cab) [N] (force mode) or initial tension guess
    (displacement mode), ``eta[b]`` (n_cab), ``Fc[b]`` (K, 3) [N, base frame], ``s_c[b]`` (K)
    [mm], ``contact_on[b]`` (K), ``side[b]`` (K), ``disp_set[b]`` (n_cab) [mm], ``q_warm[b]``
    (n_el, 3) design-layout guess ``(y, theta, zeta)``; ``x_warm[b]`` call-layout unknowns of a
    previous solve with layout signature ``sig_warm[b]``, used instead of ``q_warm`` when this
    entry's layout has the same signature (same contacts on the same bodies, same mode);
    ``tip_wrench[b]`` (6) the external tip force [N] and moment [N*mm], base frame (one row:
    the same for every entry); ``xl`` (n_el + K, 3) work array of the extra loads, or None when
    no entry has any (then they are compiled out).  Design
    arrays: ``bod`` (n_flex + 1, 3) per joint (last row: tip channel) its start [mm], contact
    radius [mm] and disk mass [kg]; ``opts`` (:data:`~.external.N_OPTS`) gravity and the disk-normal
    convention (:func:`~.external.extra_loads`).

    Outputs: ``out_q[b]`` (n_el, 3) design-layout ``(y, theta, zeta)`` (a split element reported
    as its composite tip); ``out_cab[b]`` (n_cab, 4): tension, path length, displacement,
    stretch; ``out_tsp[b]`` span tensions; ``out_pc[b]`` (K, 4) contact points and theta_c;
    ``out_status[b]`` = (status, iterations, residual, jacobian evaluations, bcm_in_range);
    ``out_x[b]`` call-layout unknowns; ``out_ncall[b]`` call element count; ``out_body[b]``,
    ``out_zl[b]`` (K) where each contact sits; ``out_sig[b]`` the layout signature; ``out_tip[b]``
    (3) the tip frame (x, z [mm], phi [rad]) at the end of the tip channel; with ``shift_warm``
    an entry ``b > 0`` that restarts from ``x_warm[b]`` starts from ``x_warm[b] + (x_0 - x_warm[0])``
    instead, ``x_0`` entry 0's converged unknowns (the entries move together, e.g. sigma points
    around their mean, which is entry 0); ``out_w[b]`` (6) the
    wrench the robot exerts on the F/T sensor, sensor frame (F [N], M about the sensor origin
    [N*mm]): the contact forces plus every cable's pull where it leaves the base (F1 read as ``F^M = F^C + F^in``), plus
    the tip wrench, the weights and (with the in-plane disk-normal convention) the removed
    disk-normal forces, all of which the base carries.
    """
    # numba types a NamedTuple argument by its fingerprint, array by array, on every call, and a
    # bare array by its fast path: the compiled kernel takes the containers' fields flat, in their
    # order (tests/test_chain.py checks the order)
    fields = (*design, *loads, *warm, *jac, *out, xl, *settings)
    _solve_batch_fields(*fields)


@njit(cache=True)
def _solve_batch_fields(
    el: FloatArray,
    ch_len: FloatArray,
    cab: FloatArray,
    c_mu: FloatArray,
    c_comp: FloatArray,
    exit_dir: FloatArray,
    xi_table: FloatArray,
    bod: FloatArray,
    opts: FloatArray,
    R_sb: FloatArray,
    p_sb: FloatArray,
    rest_path: FloatArray,
    n_el: int,
    n_flex: int,
    tip_length: float,
    E_A: float,
    E_M: float,
    T_meas: FloatArray,
    eta: FloatArray,
    Fc: FloatArray,
    s_c: FloatArray,
    contact_on: BoolArray,
    side: FloatArray,
    disp_set: FloatArray,
    tip_wrench: FloatArray,
    q_warm: FloatArray,
    x_warm: FloatArray,
    sig_warm: IntArray,
    Jf: FloatArray,
    LU: FloatArray,
    piv: IntArray,
    jmeta: IntArray,
    out_q: FloatArray,
    out_cab: FloatArray,
    out_tsp: FloatArray,
    out_pc: FloatArray,
    out_status: FloatArray,
    out_x: FloatArray,
    out_ncall: IntArray,
    out_body: IntArray,
    out_zl: FloatArray,
    out_w: FloatArray,
    out_sig: IntArray,
    out_tip: FloatArray,
    xl: FloatArray | None,
    mode: int,
    tol: float,
    maxit: int,
    reuse_jacobian: bool,
    shift_warm: bool,
) -> None:
    """:func:`solve_batch` on the fields of its containers (``DesignArrays``, ``BatchLoads``,
    ``WarmStarts``, ``JacobianCache``, ``BatchOutputs``, ``xl``, ``SolveSettings``), in their order."""
    n_cab = cab.shape[0]
    K = s_c.shape[1]
    nmax = 3 * (n_el + K) + n_cab
    cl = np.zeros((n_el + K, 7))
    fidx = np.zeros((n_flex, 2), np.int64)
    body = np.zeros(K, np.int64)
    zl = np.zeros(K)
    fcb = np.zeros((K, 3))
    x = np.zeros(nmax)
    res = np.zeros(nmax)
    work = np.zeros((4, nmax))
    kin = np.zeros((n_el + K, 10))
    span = np.zeros((n_cab, n_flex, 7))
    tch = np.zeros((n_cab, n_flex + 1))
    tsp = np.zeros((n_cab, n_flex))
    pc = np.zeros((K, 4))
    cab_out = np.zeros((n_cab, 4))
    eload = np.zeros((n_el + K, 3))
    ext_out = np.zeros(6)
    crad = np.zeros(K)
    shift = np.zeros(nmax)
    have_shift = False
    # Jf/LU/piv hold one cached Jacobian per slot (number of split elements, mode); jmeta[slot]
    # says whether it is valid.  They are kept across calls.
    for b in range(T_meas.shape[0]):
        ncall = layout(el, n_el, n_flex, tip_length, contact_on[b], s_c[b], cl, fidx, body, zl)
        n = 3 * ncall + (n_cab if mode == 1 else 0)
        contact_radii(bod, s_c[b], contact_on[b], crad)
        tw = tip_wrench[b if tip_wrench.shape[0] > 1 else 0]
        extra = has_extra_loads(opts, tw)
        if not extra:
            for i in range(6):
                ext_out[i] = 0.0
        for k in range(K):
            for c in range(3):
                fcb[k, c] = Fc[b, k, c] if contact_on[b, k] else 0.0
        sig = ncall
        for k in range(K):
            sig = sig * 131 + body[k] + 1
        sig = sig * 2 + mode
        if sig_warm[b] == sig:
            if have_shift and sig_warm[0] == sig:  # entry 0's move, on this entry's last solution
                for i in range(n):
                    x[i] = x_warm[b, i] + shift[i]
            else:
                for i in range(n):
                    x[i] = x_warm[b, i]
        else:
            # initial guess from the design-layout warm start
            for j in range(ncall):
                src = int(cl[j, 5])
                frac = 1.0 if int(cl[j, 6]) == 0 else cl[j, 0] / el[src, 0]
                x[3 * j] = q_warm[b, src, 0] * frac
                x[3 * j + 1] = q_warm[b, src, 1] * frac
                x[3 * j + 2] = q_warm[b, src, 2]
            if mode == 1:
                for a in range(n_cab):
                    x[3 * ncall + a] = max(T_meas[b, a], 0.0)
        # the cached Jacobian of a slot serves any layout with as many unknowns (a contact that
        # moved to another body changes it a little; the chord/Broyden steps and the refresh cope)
        slot = 2 * (ncall - n_el) + mode
        hj = reuse_jacobian and jmeta[slot] == 1
        status, it, nr, nj, jac_ok = solve_one(
            x,
            n,
            mode,
            tol,
            maxit,
            Jf[slot],
            LU[slot],
            piv[slot],
            hj,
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
            T_meas[b],
            eta[b],
            fcb,
            body,
            zl,
            crad,
            side[b],
            disp_set[b],
            opts,
            bod,
            tw,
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
            work,
        )
        jmeta[slot] = 1 if (jac_ok and status == CONVERGED) else 0
        if shift_warm and b == 0 and status == CONVERGED and sig_warm[0] == sig:
            for i in range(n):
                shift[i] = x[i] - x_warm[0, i]
            have_shift = True
        # design-layout output: compose the pieces of split elements
        j = 0
        while j < ncall:
            src = int(cl[j, 5])
            L = cl[j, 0]
            rx, rz, rt = x[3 * j] * L, L * (1.0 + x[3 * j + 2]), x[3 * j + 1]
            j += 1
            while j < ncall and int(cl[j, 5]) == src:
                L = cl[j, 0]
                rx, rz, rt = compose(rx, rz, rt, x[3 * j] * L, L * (1.0 + x[3 * j + 2]), x[3 * j + 1])
                j += 1
            Lt = el[src, 0]
            out_q[b, src, 0] = rx / Lt
            out_q[b, src, 1] = rt
            out_q[b, src, 2] = rz / Lt - 1.0
        for a in range(n_cab):
            for c in range(4):
                out_cab[b, a, c] = cab_out[a, c]
            for f in range(n_flex):
                out_tsp[b, a, f] = tsp[a, f]
        for k in range(K):
            for c in range(4):
                out_pc[b, k, c] = pc[k, c] if body[k] >= 0 else 0.0
            out_body[b, k] = body[k]
            out_zl[b, k] = zl[k]
        if status == CONVERGED:
            # a non-finite table entry or input can meet the tolerance and leave NaN outputs: such a
            # state is not a solution
            finite = True
            for a in range(n_cab):
                for c in range(4):
                    finite = finite and math.isfinite(cab_out[a, c])
            for i in range(n):
                finite = finite and math.isfinite(x[i])
            if not finite:
                status = NOT_FINITE
                jmeta[slot] = 0
        out_status[b, 0] = status
        out_status[b, 1] = it
        out_status[b, 2] = nr
        out_status[b, 3] = nj
        out_status[b, 4] = 1.0 if bcm_range_ok(x, ncall) else 0.0
        for i in range(n):
            out_x[b, i] = x[i]
        out_ncall[b] = ncall
        out_sig[b] = sig
        if ncall > 0:
            tx, tz, tph = compose(kin[ncall - 1, 3], kin[ncall - 1, 4], kin[ncall - 1, 5], 0.0, tip_length, 0.0)
        else:
            tx, tz, tph = 0.0, tip_length, 0.0
        out_tip[b, 0], out_tip[b, 1], out_tip[b, 2] = tx, tz, tph
        # base wrench in the base frame, then in the sensor frame
        Fb = np.zeros(3)
        Mb = np.zeros(3)
        for a in range(n_cab):
            T0 = cab_out[a, 0]
            gx, gy, gz = T0 * exit_dir[a, 0], T0 * exit_dir[a, 1], T0 * exit_dir[a, 2]
            Fb[0] += gx
            Fb[1] += gy
            Fb[2] += gz
            d = cab[a, 0]  # exit point (d, 0, 0)
            Mb[1] += -d * gz
            Mb[2] += d * gy
        for k in range(K):
            if body[k] >= 0:
                f0, f1, f2 = fcb[k, 0], fcb[k, 1], fcb[k, 2]
                px, py, pz = pc[k, 0], pc[k, 1], pc[k, 2]
                Fb[0] += f0
                Fb[1] += f1
                Fb[2] += f2
                Mb[0] += py * f2 - pz * f1
                Mb[1] += pz * f0 - px * f2
                Mb[2] += px * f1 - py * f0
        for i in range(3):
            Fb[i] += ext_out[i]
            Mb[i] += ext_out[3 + i]
        for i in range(3):
            out_w[b, i] = R_sb[i, 0] * Fb[0] + R_sb[i, 1] * Fb[1] + R_sb[i, 2] * Fb[2]
            out_w[b, 3 + i] = R_sb[i, 0] * Mb[0] + R_sb[i, 1] * Mb[1] + R_sb[i, 2] * Mb[2]
        # moment about the sensor origin: M_s = R M_b + p_sb x F_s
        out_w[b, 3] += p_sb[1] * out_w[b, 2] - p_sb[2] * out_w[b, 1]
        out_w[b, 4] += p_sb[2] * out_w[b, 0] - p_sb[0] * out_w[b, 2]
        out_w[b, 5] += p_sb[0] * out_w[b, 1] - p_sb[1] * out_w[b, 0]
