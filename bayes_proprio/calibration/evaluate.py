"""The chain model evaluated on calibration rows (force-constraint mode, no contact).

Calibration data are contact-free, so every row is the free-bending equilibrium of the measured
tensions ``T`` under the friction state ``eta`` (:meth:`ChainModel.solve_force_batch`).  The
model predicts the tip frame ``(x, z, phi)``, each cable's encoder displacement ``D(T, eta)``
(geometry, elastic stretch and compliance) and stretch, and every flexure's bend angle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..design import RobotDesign
from ..mechanics.chain import ChainModel

__all__ = ["ModelRows", "evaluate_rows", "friction_eta"]


@dataclass(frozen=True)
class ModelRows:
    """Model predictions on ``B`` rows.

    Attributes
    ----------
    tip : (B, 3)  tip ``x``, ``z`` [mm], ``phi`` [rad], base frame
    displacements : (B, n_cab) [mm]
    stretch : (B, n_cab) [mm]
    bends : (B, n_joints)  rotation of every flexure [rad]
    converged : (B,) bool
    q : (B, n_el, 3)  element unknowns (a warm start for the next evaluation)
    """

    tip: np.ndarray
    displacements: np.ndarray
    stretch: np.ndarray
    bends: np.ndarray
    converged: np.ndarray
    q: np.ndarray


def friction_eta(eta: np.ndarray) -> np.ndarray:
    """The friction state handed to the model: unknown (NaN) entries become 0 (mid-band).

    Only slack cables (no tension, so no friction) may be unknown in the rows a fit uses.
    """
    return np.where(np.isfinite(eta), eta, 0.0)


def evaluate_rows(
    design: RobotDesign,
    tensions: np.ndarray,
    eta: np.ndarray,
    warm: np.ndarray | None = None,
    model: ChainModel | None = None,
    gravity: np.ndarray | None = None,
) -> ModelRows:
    """Solve the chain for every row.

    Parameters
    ----------
    design : RobotDesign
    tensions : ndarray, shape (B, n_cab)
        Base tensions [N] (negative: slack).
    eta : ndarray, shape (B, n_cab)
        Friction state (NaN: unknown, used as 0).
    warm : ndarray, shape (B, n_el, 3), optional
        Element unknowns to start from (a previous :attr:`ModelRows.q`).
    model : ChainModel, optional
        A model of ``design`` to reuse.
    gravity : ndarray (3,), optional
        Gravity [m/s^2, base frame] for a new model (:func:`~.data.run_gravity` of the rows'
        runs): the chain then carries the design's weight.

    Returns
    -------
    ModelRows
        Rows that did not converge from the warm start are solved again cold; any still failing
        are reported in :attr:`ModelRows.converged`.
    """
    m = model or ChainModel(design, tol=1e-10, gravity=gravity)
    T = np.ascontiguousarray(tensions, float)
    e = np.ascontiguousarray(friction_eta(eta), float)
    b = m.solve_force_batch(T, eta=e, warm=warm)
    tip, disp, st, q, ok = b.tip.copy(), b.displacements.copy(), b.stretch.copy(), b.q.copy(), b.converged.copy()
    if warm is not None and not ok.all():
        bad = np.flatnonzero(~ok)
        b2 = m.solve_force_batch(T[bad], eta=e[bad])
        tip[bad], disp[bad], st[bad], q[bad], ok[bad] = b2.tip, b2.displacements, b2.stretch, b2.q, b2.converged
    fidx = m._el[:, 4].astype(int)
    bends = np.zeros((T.shape[0], design.n_joints))
    np.add.at(bends.T, fidx, np.moveaxis(q[:, :, 1], 1, 0))
    return ModelRows(tip, disp, st, bends, ok, q)
