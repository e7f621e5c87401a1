"""A robot design as the arrays the compiled chain kernel reads (private; built once per
:class:`~bayes_proprio.mechanics.chain.ChainModel`).

:func:`design_arrays` flattens a :class:`~bayes_proprio.design.RobotDesign` into
:class:`DesignArrays`: the beam elements, the channels, the cables (offset, stiffness, path,
friction, compliance, exit direction), the NiTi table, the bodies (start, contact radius, disk
mass), the external-load options (gravity, density, disk-normal convention) and the F/T mount.
Lengths in mm, forces in N, masses in kg, gravity in m/s^2, density in kg/mm^3.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from ..design import RobotDesign
from ..errors import InputError
from . import external

__all__ = ["DISK_NORMAL", "DesignArrays", "design_arrays"]

#: Disk-normal conventions (see :class:`~bayes_proprio.mechanics.chain.ChainModel`): the kernel's flag for each.
DISK_NORMAL = {"full": 0.0, "in_plane": 1.0}


class DesignArrays(NamedTuple):
    """The design's arrays of the chain kernel (all float64, C-contiguous).

    Attributes
    ----------
    el : (n_el, 6)  per beam element: length, straight channel before it [mm], I [mm^4],
        A [mm^2], flexure index, start along the backbone [mm]
    ch_len : (n_joints + 1,)  channel lengths, the tip channel last [mm]
    cab : (n_cab, 8)  per cable: offset [mm], axial stiffness [N], unloaded length [mm], end
        joint, guide friction, guide angle [rad], rows of its compliance table (column 7 unused)
    mu : (n_cab, n_joints + 1)  friction coefficient at each channel
    comp : (n_cab, k, 2)  the transmission compliance table (tension [N], compliance [mm])
    exit_dir : (n_cab, 3)  the cable's exit direction at the base
    xi : 2-D  the NiTi law's austenite table (``material.austenite.table()``)
    bod : (n_joints + 1, 3)  per joint (last: tip channel) start [mm], contact radius [mm], disk mass [kg]
    opts : (N_OPTS,)  gravity [m/s^2], density [kg/mm^3], disk-normal convention, active flag
        (:mod:`.external`)
    R_sb : (3, 3), p_sb : (3,)  the F/T sensor's rotation and offset [mm] (base to sensor)
    rest_path : (n_cab,)  each cable's whole path in the robot [mm]
    n_el, n_flex : int  beam elements and flexures
    tip_length : float  [mm]
    E_A, E_M : float  austenite and martensite moduli [N/mm^2]
    """

    el: FloatArray
    ch_len: FloatArray
    cab: FloatArray
    mu: FloatArray
    comp: FloatArray
    exit_dir: FloatArray
    xi: FloatArray
    bod: FloatArray
    opts: FloatArray
    R_sb: FloatArray
    p_sb: FloatArray
    rest_path: FloatArray
    n_el: int
    n_flex: int
    tip_length: float
    E_A: float
    E_M: float


def design_arrays(design: RobotDesign, gravity: ArrayLike | None, disk_normal: str) -> DesignArrays:
    """The kernel's arrays of ``design`` under ``gravity`` [m/s^2, base frame] (None: none) and
    the ``disk_normal`` convention (a key of :data:`DISK_NORMAL`)."""
    nj = design.n_joints
    rows = []
    s = 0.0
    for f, jt in enumerate(design.joints):
        Le = jt.beam_length / jt.elements
        for e in range(jt.elements):
            pre = jt.channel_length if e == 0 else 0.0
            s += pre
            rows.append([Le, pre, jt.section.I, jt.section.A, f, s])
            s += Le
    el = np.ascontiguousarray(rows, dtype=float)
    ch_len = np.array([j.channel_length for j in design.joints] + [design.tip_length])
    nc = design.n_cables
    cab = np.zeros((nc, 8))
    mu = np.zeros((nc, nj + 1))
    kmax = max([c.compliance.shape[0] for c in design.cables] + [1])
    comp = np.zeros((nc, kmax, 2))
    exit_dir = np.zeros((nc, 3))
    for a, c in enumerate(design.cables):
        cab[a, :7] = [
            c.offset,
            c.axial_stiffness,
            c.unloaded_length,
            c.end_joint,
            c.guide_friction,
            c.guide_angle,
            c.compliance.shape[0],
        ]
        mu[a, :] = c.friction
        for ch, m in c.site_friction.items():
            mu[a, ch - 1] = m
        comp[a, : c.compliance.shape[0]] = c.compliance
        exit_dir[a] = c.exit_direction
    rest_path = np.array(
        [sum(j.channel_length + j.beam_length for j in design.joints[: c.end_joint]) for c in design.cables]
    )
    bod, opts = _body_arrays(design, gravity, disk_normal)
    return DesignArrays(
        el=el,
        ch_len=ch_len,
        cab=cab,
        mu=mu,
        comp=comp,
        exit_dir=exit_dir,
        xi=np.ascontiguousarray(design.material.austenite.table(), dtype=float),
        bod=bod,
        opts=opts,
        R_sb=np.ascontiguousarray(design.ft_sensor.rotation, dtype=float),
        p_sb=np.ascontiguousarray(design.ft_sensor.offset, dtype=float),
        rest_path=rest_path,
        n_el=len(rows),
        n_flex=nj,
        tip_length=float(design.tip_length),
        E_A=float(design.material.E_A),
        E_M=float(design.material.E_M),
    )


def _body_arrays(design: RobotDesign, gravity: ArrayLike | None, disk_normal: str) -> tuple[FloatArray, FloatArray]:
    """Kernel arrays ``bod`` (n_joints + 1, 3: start [mm], contact radius [mm], disk mass
    [kg]) and ``opts`` (gravity [m/s^2], density [kg/mm^3], convention, active flag)."""
    if disk_normal not in DISK_NORMAL:
        raise InputError(f"disk_normal = {disk_normal!r} is not a convention; use one of {sorted(DISK_NORMAL)}")
    nj = design.n_joints
    bod = np.zeros((nj + 1, 3))
    s = 0.0
    for i, j in enumerate(design.joints):
        bod[i, 0] = s
        s += j.channel_length + j.beam_length
    bod[nj, 0] = s
    bod[:, 1] = design.contact_radii()
    bod[:, 2] = design.disk_masses() * 1e-3
    opts = np.zeros(external.N_OPTS)
    if gravity is not None:
        g = np.asarray(gravity, dtype=float)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) > 1e3:
            raise InputError(
                f"gravity = {np.asarray(gravity).tolist()!r} must be a finite 3-vector in m/s^2 "
                f"(base frame), e.g. (9.80665, 0, 0); got shape {g.shape}"
            )
        opts[:3] = g
    opts[external.OPT_RHO] = design.material.density * 1e-9
    opts[external.OPT_INPLANE] = DISK_NORMAL[disk_normal]
    weighty = np.any(opts[:3] != 0.0) and (np.any(bod[:, 2] > 0.0) or opts[external.OPT_RHO] > 0.0)
    opts[external.OPT_ACTIVE] = 1.0 if (weighty or opts[external.OPT_INPLANE] > 0.5) else 0.0
    return np.ascontiguousarray(bod), opts
