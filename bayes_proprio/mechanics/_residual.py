r"""The chain residual (compiled; private, used by :mod:`._kernel` and :meth:`ChainModel.element_loads`).

Unknowns per call element ``j`` are ``(y_j, theta_j, zeta_j)`` (BCM normalised tip pose); in
displacement-constraint mode the cable tensions follow.  The residual stacks the BCM equations
of every element under the loads of its distal free body (:mod:`.loads`), which depend on the
whole shape through the cable geometry (:mod:`.cable`), the capstan tensions (:mod:`.capstan`)
and the contact lever; in displacement mode a Fischer-Burmeister function per cable enforces
``T >= 0``, ``gap >= 0``, ``T * gap = 0`` (taut or slack, BC4), smoothed by ``FB_EPS``:

.. math::  \phi(k T, g) = k T + g - \sqrt{(k T)^2 + g^2 + 2\,\epsilon^2} = 0

so that Newton's method also converges at the corner ``T = gap = 0`` (a cable just taut at zero load).
"""

from __future__ import annotations

import math

from numba import njit

from .._typing import FloatArray, IntArray
from .bcm import bcm_residual
from .cable import compliance, span_geometry_cs
from .capstan import capstan_factor
from .external import extra_loads
from .kinematics import compose
from .loads import contact_offset, moment_y
from .material import modulus

__all__ = ["FB_EPS", "residual"]

FB_EPS = 1e-6  # mm: smoothing of the Fischer-Burmeister function (k T * gap = FB_EPS^2 at the solution)


@njit(cache=True)
def residual(
    x: FloatArray,
    mode: int,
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
) -> None:
    """Evaluate the residual into ``res``; fill the work/output arrays as a side effect.

    Contacts: ``Fc`` (K, 3) [N], ``body`` (K,), ``zl`` (K,), ``side`` (K,), from :func:`layout`.
    ``kin`` rows (ncall): base x, z, phi, tip x, z, phi.  ``span`` (n_cab, n_flex, 7): phi_a,
    phi_b, length, ex, ez, Bx, Bz.  ``tch`` channel tensions (n_cab, n_flex + 1), ``tsp`` span
    tensions (n_cab, n_flex).  ``pc`` (K, 4): contact x, y, z [mm], theta_c.  ``cab_out`` (n_cab, 4):
    input tension, path length, predicted displacement, stretch.  ``eload`` (ncall, 3): tip
    load F_r, F_z [N], M_y [N*mm] in the element's base frame.  ``crad`` (K,): contact radius
    of each contact [mm].  ``opts``, ``bod`` and ``tipw`` (6,) feed :func:`~.external.extra_loads` (gravity,
    the tip wrench, the disk-normal convention), called when ``extra``; ``xl`` (ncall, 3) and
    ``ext_out`` (6,) are its outputs; with ``xl = None`` no extra load is evaluated.
    """
    n_cab = cab.shape[0]
    # ---- kinematics (M9); kin[:, 6:10] caches cos/sin of the base and tip angles
    ox, oz, ph = 0.0, 0.0, 0.0
    c, sn = 1.0, 0.0
    for j in range(ncall):
        L = cl[j, 0]
        pre = cl[j, 1]
        bx, bz = ox + sn * pre, oz + c * pre
        r, zz = x[3 * j] * L, L * (1.0 + x[3 * j + 2])
        tx, tz = bx + c * r + sn * zz, bz - sn * r + c * zz
        kin[j, 0], kin[j, 1], kin[j, 2] = bx, bz, ph
        kin[j, 6], kin[j, 7] = c, sn
        ph = ph + x[3 * j + 1]
        c, sn = math.cos(ph), math.sin(ph)
        kin[j, 3], kin[j, 4], kin[j, 5] = tx, tz, ph
        kin[j, 8], kin[j, 9] = c, sn
        ox, oz = tx, tz
    # ---- contact points (M10)
    for k in range(body.shape[0]):
        if body[k] >= 0:
            if body[k] == 0:
                box, boz, bph = 0.0, 0.0, 0.0
            else:
                box, boz, bph = kin[body[k] - 1, 3], kin[body[k] - 1, 4], kin[body[k] - 1, 5]
            offx, offy, thc = contact_offset(bph, Fc[k, 0], Fc[k, 1], Fc[k, 2], crad[k], side[k])
            px, pz, _ = compose(box, boz, bph, offx, zl[k], 0.0)
            pc[k, 0], pc[k, 1], pc[k, 2], pc[k, 3] = px, offy, pz, thc
    # ---- cables: geometry (M3_1-M5), capstan tensions (M2, M3, M6), length and stretch (B3)
    for a in range(n_cab):
        d, EA, Los, nend = cab[a, 0], cab[a, 1], cab[a, 2], int(cab[a, 3])
        if mode == 1:
            T0 = x[3 * ncall + a]
        else:
            T0 = max(T_meas[a], 0.0)
        t = T0 * capstan_factor(eta[a], cab[a, 4], cab[a, 5])
        stretch_sum = T0 * Los
        path = 0.0
        rest = 0.0
        for f in range(nend):
            tch[a, f] = t
            j0, j1 = fidx[f, 0], fidx[f, 1]
            pa, pb, ln, ex, ez, Bx, Bz = span_geometry_cs(
                d,
                kin[j0, 0],
                kin[j0, 1],
                kin[j0, 6],
                kin[j0, 7],
                kin[j1, 3],
                kin[j1, 4],
                kin[j1, 8],
                kin[j1, 9],
                kin[j1, 5] - kin[j0, 2],
            )
            span[a, f, 0], span[a, f, 1], span[a, f, 2] = pa, pb, ln
            span[a, f, 3], span[a, f, 4], span[a, f, 5], span[a, f, 6] = ex, ez, Bx, Bz
            t = t * capstan_factor(eta[a], c_mu[a, f], pa)
            tsp[a, f] = t
            stretch_sum += tch[a, f] * ch_len[f] + t * ln
            path += ch_len[f] + ln
            for j in range(j0, j1 + 1):
                rest += cl[j, 0]
            rest += ch_len[f]
            t = t * capstan_factor(eta[a], c_mu[a, f + 1], pb)
        tch[a, nend] = t
        stretch = stretch_sum / EA
        disp = rest - path + stretch + compliance(c_comp[a], int(cab[a, 6]), T0)
        cab_out[a, 0], cab_out[a, 1], cab_out[a, 2], cab_out[a, 3] = T0, path, disp, stretch
        if mode == 1:
            k = (Los + rest) / EA
            u, g = k * T0, disp - disp_set[a]
            res[3 * ncall + a] = u + g - math.sqrt(u * u + g * g + 2.0 * FB_EPS * FB_EPS)
    # ---- loads on each element from its distal free body (M7, M8)
    for j in range(ncall):
        f = int(cl[j, 4])
        tx, tz = kin[j, 3], kin[j, 4]
        Fx, Fz, My = 0.0, 0.0, 0.0
        for a in range(n_cab):
            if f < int(cab[a, 3]):
                T = tsp[a, f]
                gx, gz = T * span[a, f, 3], T * span[a, f, 4]
                Fx += gx
                Fz += gz
                My += moment_y(span[a, f, 5] - tx, span[a, f, 6] - tz, gx, gz)
        for k in range(body.shape[0]):
            if body[k] > j:
                Fx += Fc[k, 0]
                Fz += Fc[k, 2]
                My += moment_y(pc[k, 0] - tx, pc[k, 2] - tz, Fc[k, 0], Fc[k, 2])
        eload[j, 0], eload[j, 1], eload[j, 2] = Fx, Fz, My
    # ---- gravity, tip wrench, disk-normal convention: distal sums per element
    # (``xl`` None: numba compiles this function without the branch, so the plain chain pays
    # nothing for it)
    if xl is not None:
        if extra:
            extra_loads(ncall, cl, fidx, ch_len, cab, kin, span, tsp, opts, bod, tipw, xl, ext_out)
            for j in range(ncall):
                eload[j, 0] += xl[j, 0]
                eload[j, 1] += xl[j, 1]
                eload[j, 2] += xl[j, 2] - moment_y(kin[j, 3], kin[j, 4], xl[j, 0], xl[j, 1])
    # ---- BCM residual of each element under its loads, in its base frame (B5)
    for j in range(ncall):
        f = int(cl[j, 4])
        Fx, Fz, My = eload[j, 0], eload[j, 1], eload[j, 2]
        c, sn = kin[j, 6], kin[j, 7]
        Fr, Fa = c * Fx - sn * Fz, sn * Fx + c * Fz
        eload[j, 0], eload[j, 1] = Fr, Fa
        L, I, As = cl[j, 0], cl[j, 2], cl[j, 3]
        bend = kin[fidx[f, 1], 5] - kin[fidx[f, 0], 2]
        EI = modulus(E_A, E_M, xi_table, bend) * I
        r0, r1, r2 = bcm_residual(
            x[3 * j], x[3 * j + 1], x[3 * j + 2], Fr * L * L / EI, My * L / EI, Fa * L * L / EI, I / (As * L * L)
        )
        res[3 * j], res[3 * j + 1], res[3 * j + 2] = r0, r1, r2
