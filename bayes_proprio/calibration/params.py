"""The calibrated quantities and how they change a design.

:class:`Params` holds every quantity the calibration can change:

* ``stiffness`` ``k_E``: a factor on both moduli, ``E_A -> k_E E_A`` and ``E_M -> k_E E_M``
  (the twin's ``[truth_design] stiffness``), so ``EI -> k_E EI`` at a constant austenite fraction;
* ``xi``: the austenite law ``xi(|bend|)`` (BC3, ``E = E_A xi + E_M (1 - xi)``) as a table
  ``(bend [rad], xi [-])`` or None (keep the base design's law);
* ``mu``: the capstan friction coefficient of each cable (its channels; the guide and any
  per-channel overrides are scaled by the same ratio ``mu / mu_base``);
* ``offsets``: the signed cable offsets [mm];
* ``compliance``: each cable's transmission-compliance table ``(tension [N], extra
  displacement [mm])`` or None (keep the base design's);
* ``presliding``: each cable's pre-sliding length ``x_ps`` [mm] of its friction turnover (the
  Dahl rule, :mod:`bayes_proprio.models.friction`).

:func:`apply_params` builds the design with these values in memory (for the fits); the
calibrated TOML is written by :func:`bayes_proprio.calibration.toml_edit.calibrated_toml`
from the same :class:`Params`, so the two agree.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..design import CableSpec, Material, RobotDesign
from ..materials import TabulatedAustenite

__all__ = ["Params", "apply_params", "base_params"]


@dataclass
class Params:
    """Calibrated values (see the module docstring).

    Attributes
    ----------
    stiffness : float
        ``k_E`` [-].
    mu : ndarray, shape (n_cab,)
    offsets : ndarray, shape (n_cab,) [mm]
    xi : ndarray of shape (k, 2) or None
    compliance : list of (ndarray (k, 2) or None), length n_cab
    presliding : ndarray, shape (n_cab,) [mm], or None (the base design's)
    """

    stiffness: float
    mu: np.ndarray
    offsets: np.ndarray
    xi: np.ndarray | None = None
    compliance: list[np.ndarray | None] = field(default_factory=list)
    presliding: np.ndarray | None = None

    def copy(self) -> Params:
        return Params(
            float(self.stiffness),
            np.array(self.mu, float),
            np.array(self.offsets, float),
            None if self.xi is None else np.array(self.xi, float),
            [None if c is None else np.array(c, float) for c in self.compliance],
            None if self.presliding is None else np.array(self.presliding, float),
        )


def base_params(design: RobotDesign) -> Params:
    """The base design's own values (nothing calibrated yet)."""
    return Params(
        1.0,
        np.array([c.friction for c in design.cables], float),
        np.array([c.offset for c in design.cables], float),
        None,
        [None] * design.n_cables,
        np.array([c.presliding for c in design.cables], float),
    )


def _cable(
    c: CableSpec, mu: float, offset: float, compliance: np.ndarray | None, presliding: float | None = None
) -> CableSpec:
    r = mu / c.friction if c.friction > 0 else None
    guide = c.guide_friction * r if r is not None else (mu if c.guide_friction == c.friction else c.guide_friction)
    sites = {k: v * r for k, v in c.site_friction.items()} if r is not None else dict(c.site_friction)
    comp = c.compliance if compliance is None else np.asarray(compliance, float).reshape(-1, 2)
    return dataclasses.replace(
        c,
        friction=float(mu),
        guide_friction=float(guide),
        site_friction=sites,
        offset=float(offset),
        compliance=comp,
        presliding=float(c.presliding if presliding is None else presliding),
    )


def apply_params(design: RobotDesign, p: Params, drop_compliance: bool = False) -> RobotDesign:
    """The base ``design`` with the values of ``p`` (in memory; its ``toml_text`` is the base's).

    Parameters
    ----------
    drop_compliance : bool
        Give every cable an empty compliance table (to fit one against the bare model).
    """
    m = design.material
    law = m.austenite if p.xi is None else TabulatedAustenite(p.xi[:, 0].copy(), np.clip(p.xi[:, 1], 0.0, 1.0))
    mat = Material(m.E_A * p.stiffness, m.E_M * p.stiffness, law, m.density)
    cables = []
    for a, c in enumerate(design.cables):
        comp = np.zeros((0, 2)) if drop_compliance else (p.compliance[a] if a < len(p.compliance) else None)
        xps = None if p.presliding is None else float(p.presliding[a])
        cables.append(_cable(c, float(p.mu[a]), float(p.offsets[a]), comp, xps))
    return dataclasses.replace(design, material=mat, cables=tuple(cables))
