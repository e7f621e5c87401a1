r"""How each cable's friction state turns over: a pre-sliding (Dahl) law driven by the encoder.

The friction state ``eta`` in [-1, 1] of a cable scales its capstan exponent (``T_out = T_in
exp(-eta mu phi)``, :mod:`bayes_proprio.mechanics.capstan`).  A real cable does not flip it at
a reversal: after the motor reverses, the friction turns over over a few hundred microns of
travel, the proximal edges first, and a hold freezes it.  Two rules give the target towards
which a sliding cable's ``eta`` is pulled (:class:`~bayes_proprio.models.regime.Regime`,
:class:`~bayes_proprio.models.process.RegimeRandomWalk`):

* ``"sign"``: the paper's rule, ``eta = sign(dx)`` at once (Sec. III-E);
* ``"dahl"`` (default): per cable, ``n_zones`` friction zones from the proximal to the distal
  end, each obeying Dahl's law in the cable's own measured sliding ``x`` (the encoder, positive
  pulled in, as the control input),

  .. math::  \frac{dz_j}{dx} = \frac{1 - z_j\,\mathrm{sign}(\dot x)}{\ell_j}, \qquad
             z_j(x_0 + \Delta x) = \mathrm{sign}(\Delta x)
               - \big(\mathrm{sign}(\Delta x) - z_j(x_0)\big)\, e^{-|\Delta x| / \ell_j}

  (the exact integral over a monotone slide, :func:`dahl`), and ``eta = mean_j z_j``.  A hold
  (``dx = 0``) leaves every ``z_j`` unchanged.

Zone lengths.  The encoder measures the motor; an edge slides only once the cable between the
motor and it has given up the stretch its tension change needs.  Turning the friction over
changes the cable's tension by a fraction of order one of the tension ``T_r`` it had at the last
reversal, so before the edges slide the motor takes up the free length's stretch
``c T_r``, ``c = L_os / (E_c A_c)`` (the cable's compliance between motor and base, from the
design), and the edges further out wait for the joints between to move.  Zone ``j`` (0 the
proximal) gets

.. math::  \ell_j = x_{ps} + c\, T_r\, \frac{2 j + 1}{n_z},

so the zones' mean length is ``x_ps + c T_r`` and the proximal zone turns first.  ``x_ps`` is
the contact's own pre-sliding length (the cable's ``presliding`` in the design TOML, default
0.05 mm: tens of microns for steel wire on a metal channel, Dahl 1968 and Al-Bender et al. 2004
report pre-sliding displacements of 1-100 um).  Both come from physics, not from a fit to
estimator errors; ``docs/friction.md`` compares the law with the exact chain
(:mod:`bayes_proprio.physics`), whose per-edge turnover it summarises.  Calibration may fit
``x_ps`` and ``c`` (:class:`FrictionTurnover` takes both per cable).

Encoder quantisation.  The sliding is taken through a play operator of width ``deadband_mm``
(default 1 um, ten encoder counts of 0.1 um): a count flickering during a hold would otherwise
be read as tiny back-and-forth slides, which the Dahl law turns into a slow drift of ``z``
towards zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from .._typing import FloatArray
from ..design import RobotDesign
from ..errors import InputError

__all__ = ["FRICTION_RULES", "DahlFriction", "FrictionTurnover", "dahl"]

#: The friction rules a filter or smoother can be given.
FRICTION_RULES = ("dahl", "sign")


def dahl(z0: ArrayLike, dx: ArrayLike, length: ArrayLike) -> FloatArray:
    """Exact integral of Dahl's law ``dz/dx = (1 - z sign(dx)) / length`` over a monotone slide.

    Parameters
    ----------
    z0 : float or ndarray  the state before the slide [-], in [-1, 1]
    dx : float or ndarray  the slide [mm] (positive: pulled in)
    length : float or ndarray  the pre-sliding length [mm], > 0

    Returns
    -------
    z : same shape  ``sign(dx) - (sign(dx) - z0) exp(-|dx| / length)``; ``z0`` where ``dx = 0``
    """
    z0, dx, length = np.broadcast_arrays(np.asarray(z0, float), np.asarray(dx, float), np.asarray(length, float))
    s = np.sign(dx)
    z: FloatArray = s - (s - z0) * np.exp(-np.abs(dx) / length)
    return z


@njit(cache=True)
def _advance(
    play: FloatArray,
    d: FloatArray,
    h: float,
    z: FloatArray,
    direction: FloatArray,
    T: FloatArray,
    T_rev: FloatArray,
    presliding: FloatArray,
    compliance: FloatArray,
) -> bool:
    """One encoder sample ``d`` (n_cab,) [mm] in place: the play operator's output ``play``
    follows ``d`` out of its band ``+-h``; a cable whose output moved by ``dx`` records the
    tension ``T`` at a reversal of its direction in ``T_rev`` and slides every zone ``j`` of ``z``
    (n_cab, n_zones) by Dahl's law (:func:`dahl`) with the zone length
    ``l_j = presliding + compliance * max(T_rev, 0) * (2 j + 1) / n_zones``
    (:meth:`FrictionTurnover.zone_lengths`).  A sample with a non-finite value is ignored;
    returns whether any cable moved."""
    n = d.shape[0]
    for a in range(n):
        if not math.isfinite(d[a]):
            return False
    nz = z.shape[1]
    moved = False
    for a in range(n):
        new = min(max(play[a], d[a] - h), d[a] + h)
        dx = new - play[a]
        play[a] = new
        if dx == 0.0:
            continue
        moved = True
        s = 1.0 if dx > 0.0 else -1.0
        if s != direction[a]:
            T_rev[a] = T[a]
        direction[a] = s
        tr = max(T_rev[a], 0.0)
        for j in range(nz):
            length = presliding[a] + compliance[a] * tr * (2.0 * j + 1.0) / nz
            z[a, j] = s - (s - z[a, j]) * math.exp(-abs(dx) / length)
    return moved


@dataclass(frozen=True)
class FrictionTurnover:
    """The friction rule and the Dahl law's parameters (see the module docstring).

    Attributes
    ----------
    rule : {"dahl", "sign"}
    presliding_mm : tuple of float
        ``x_ps`` per cable [mm] (> 0).
    compliance_mm_per_n : tuple of float
        ``c`` per cable [mm/N] (>= 0): the motor travel per newton of tension change before the
        edges slide (default from the design: ``L_os / (E_c A_c)``).
    n_zones : int
        Friction zones per cable (default 3: proximal, middle, distal third).
    deadband_mm : float
        Width of the play operator on the encoder [mm].
    """

    rule: str = "dahl"
    presliding_mm: tuple[float, ...] = (0.05, 0.05)
    compliance_mm_per_n: tuple[float, ...] = (0.0, 0.0)
    n_zones: int = 3
    deadband_mm: float = 1e-3

    def __post_init__(self) -> None:
        if self.rule not in FRICTION_RULES:
            raise InputError(
                f"friction rule {self.rule!r} is not one of {FRICTION_RULES}: 'dahl' turns friction "
                "over with the cable's sliding, 'sign' flips it at once (the paper's rule)"
            )
        xps = np.asarray(self.presliding_mm, float)
        c = np.asarray(self.compliance_mm_per_n, float)
        if xps.ndim != 1 or not (np.isfinite(xps).all() and (xps > 0).all()):
            raise InputError(
                f"presliding_mm = {self.presliding_mm!r} must give one length > 0 mm per cable "
                "(e.g. 0.05: tens of microns of pre-sliding)"
            )
        if c.shape != xps.shape or not (np.isfinite(c).all() and (c >= 0).all()):
            raise InputError(
                f"compliance_mm_per_n = {self.compliance_mm_per_n!r} must give one compliance >= 0 "
                f"mm/N per cable ({xps.size}), e.g. L_os / (E_c A_c)"
            )
        if int(self.n_zones) != self.n_zones or self.n_zones < 1:
            raise InputError(f"n_zones = {self.n_zones!r} must be a whole number >= 1")
        if not (np.isfinite(self.deadband_mm) and self.deadband_mm >= 0):
            raise InputError(f"deadband_mm = {self.deadband_mm!r} must be a length >= 0 mm")
        object.__setattr__(self, "presliding_mm", tuple(float(v) for v in xps))
        object.__setattr__(self, "compliance_mm_per_n", tuple(float(v) for v in c))

    @classmethod
    def from_design(cls, design: RobotDesign, rule: str = "dahl", **changes: Any) -> FrictionTurnover:
        """The design's ``presliding`` per cable and the free cable's compliance
        ``L_os / (E_c A_c)`` [mm/N] (``A_c = pi d^2 / 4``)."""
        xps = tuple(float(getattr(c, "presliding", 0.05)) for c in design.cables)
        comp = tuple(float(c.unloaded_length / (c.modulus * np.pi * c.diameter**2 / 4.0)) for c in design.cables)
        kw: dict[str, Any] = {"rule": rule, "presliding_mm": xps, "compliance_mm_per_n": comp}
        kw.update(changes)
        return cls(**kw)

    def zone_lengths(self, reversal_tension: ArrayLike) -> FloatArray:
        """``l_j`` (n_cab, n_zones) [mm] for the tensions at the last reversal (n_cab,) [N]."""
        T = np.maximum(np.asarray(reversal_tension, float), 0.0)
        j = (2.0 * np.arange(self.n_zones) + 1.0) / self.n_zones
        lengths: FloatArray = (
            np.asarray(self.presliding_mm)[:, None]
            + np.asarray(self.compliance_mm_per_n)[:, None] * T[:, None] * j[None, :]
        )
        return lengths


class DahlFriction:
    """The zones' states of every cable, advanced by the encoder (see the module docstring).

    Parameters
    ----------
    turnover : FrictionTurnover
    z0 : float
        Initial state of every zone (0: the reference state, friction relaxed).
    """

    def __init__(self, turnover: FrictionTurnover, z0: float = 0.0):
        self.turnover = turnover
        n = len(turnover.presliding_mm)
        self.z = np.full((n, turnover.n_zones), float(z0))
        self._play: np.ndarray | None = None  # the play operator's output (n,) [mm]
        self._dir = np.zeros(n)  # the last slide's direction
        self._T = np.zeros(n)  # the latest tension [N]
        self._T_rev = np.zeros(n)  # the tension at the last reversal [N]
        self._eta: np.ndarray | None = None  # the zones' mean, cached until a zone moves
        self.moves = 0  #: encoder samples that moved a zone
        self._xps = np.asarray(turnover.presliding_mm, float)
        self._comp = np.asarray(turnover.compliance_mm_per_n, float)

    @property
    def eta(self) -> np.ndarray:
        """The cables' effective friction state, the mean over their zones (n_cab,); the same
        read-only array until an encoder sample moves a zone (:attr:`moves` counts them)."""
        if self._eta is None:
            self._eta = self.z.mean(axis=1)
            self._eta.setflags(write=False)
        return self._eta

    def update_tension(self, T: np.ndarray) -> None:
        """The latest measured tensions (n_cab,) [N]; non-finite entries are ignored."""
        T = np.asarray(T, float)
        self._T = T.copy() if np.isfinite(T).all() else np.where(np.isfinite(T), T, self._T)

    def update_displacement(self, d: np.ndarray) -> None:
        """One encoder sample (n_cab,) [mm]: the play operator's output moves when the encoder leaves
        its band, and every zone slides by that move."""
        d = np.asarray(d, float)
        if self._play is None:
            if np.isfinite(d).all():
                self._play = d.copy()
            return
        # one compiled step (an encoder sample at 1 kHz must cost microseconds): the play
        # operator, the reversal tensions and Dahl's law of every zone that moved
        if _advance(
            self._play,
            d,
            0.5 * self.turnover.deadband_mm,
            self.z,
            self._dir,
            self._T,
            self._T_rev,
            self._xps,
            self._comp,
        ):
            self._eta = None
            self.moves += 1
