"""Step 1, force decoupling (paper F1): the contact wrench from the base wrench and the tensions.

The F/T sensor under the robot measures everything that acts on the robot's free body: the
contact force and the pull of every cable where it leaves the base,

.. math::  W^M = W^C + W^{in}(T) + b + W_g ,

with ``W^in`` the cables' resultant force ``sum_a T_a e_a`` and its moment
``sum_a p_a x T_a e_a`` about the sensor origin (``p_a`` the cable exit point, ``e_a`` its exit
direction), ``b`` the sensor bias and ``W_g`` the robot's own weight.  Hence
``F^C = F^M - F^in`` (F1) and, using the torque channels the paper leaves unused,
``M^C = M^M - M^in``: the moment of the contact force about the sensor, which fixes its line of
action.  All in the F/T sensor frame; forces in N, moments in N*mm.

The sensor is tared in a known pose without contact (:func:`tare`): the bias then also absorbs
the robot's weight in that pose.  The weight's change with the shape (its centre of mass moves
as the robot bends) is :func:`weight_wrench`, which a caller that knows the robot's mass subtracts
from the decoupled wrench.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from ..design import RobotDesign
from ..errors import InputError, ShapeError

__all__ = ["cable_jacobian", "cable_wrench", "contact_wrench", "decouple", "tare", "weight_wrench"]


def _cable_geometry(design: RobotDesign) -> tuple[FloatArray, FloatArray]:
    """Exit points (n_cab, 3) [mm] and exit directions (n_cab, 3) in the sensor frame."""
    R, p = design.ft_sensor.rotation, design.ft_sensor.offset
    pts = np.array([[c.offset, 0.0, 0.0] for c in design.cables]) @ R.T + p
    dirs = np.array([c.exit_direction for c in design.cables]) @ R.T
    return pts, dirs


def cable_jacobian(design: RobotDesign) -> FloatArray:
    """``dW^in/dT`` (6, n_cab): each cable's unit pull and its moment about the sensor origin.

    ``W^in`` is linear in the tensions, so this matrix is all the decoupling needs; it is
    cached per design.
    """
    key = id(design)
    J = _JACOBIANS.get(key)
    if J is None or J[0] is not design:
        pts, dirs = _cable_geometry(design)
        J = (design, np.vstack([dirs.T, np.cross(pts, dirs).T]))
        _JACOBIANS[key] = J
    return J[1]


_JACOBIANS: dict[int, tuple[RobotDesign, FloatArray]] = {}


def cable_wrench(design: RobotDesign, tensions: ArrayLike) -> FloatArray:
    """The cables' wrench ``W^in`` on the F/T sensor, shape (..., 6) [N, N*mm].

    Parameters
    ----------
    tensions : ndarray, shape (..., n_cab)
        Base tensions [N], as measured.  They are *not* clipped at zero: a slack cable's load
        cell reads zero plus symmetric noise, and clipping that noise would bias the decoupled
        force (by ``E[max(0, n)] = sigma / sqrt(2 pi)``, about 0.4 sigma, per slack cable).
    """
    T = np.asarray(tensions, dtype=float)
    if T.shape[-1] != design.n_cables:
        raise ShapeError(f"tensions must have {design.n_cables} columns (one per cable), got shape {T.shape}")
    w_in: FloatArray = T @ cable_jacobian(design).T
    return w_in


def decouple(design: RobotDesign, wrench: ArrayLike, tensions: ArrayLike, bias: ArrayLike | None = None) -> FloatArray:
    """Contact wrench ``W^C = W^M - W^in(T) - b``, shape (..., 6) [N, N*mm], sensor frame, from
    measured wrenches (checked: six finite columns; :func:`contact_wrench` computes it).

    Parameters
    ----------
    wrench : ndarray, shape (..., 6)
        Measured F/T wrench [N, N*mm].
    tensions : ndarray, shape (..., n_cab)
        Cable tensions at the same times [N], as measured (:func:`cable_wrench`).
    bias : ndarray, shape (6,), optional
        Sensor bias from :func:`tare`.

    Raises
    ------
    ShapeError
        ``wrench`` has not 6 columns, or ``tensions`` not one per cable.
    InputError
        ``wrench`` holds NaN or inf (a flagged sample: skip it before decoupling).
    """
    W = np.asarray(wrench, dtype=float)
    if W.shape[-1] != 6:
        raise ShapeError(f"wrench must have 6 columns (Fx, Fy, Fz [N], Tx, Ty, Tz [N*mm]), got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise InputError("wrench contains NaN or inf; flag and skip the sample before decoupling")
    return contact_wrench(design, W, tensions, bias)


def contact_wrench(
    design: RobotDesign, wrench: FloatArray, tensions: ArrayLike, bias: ArrayLike | None = None
) -> FloatArray:
    """``W^C = W^M - W^in(T) - b``, shape (..., 6) [N, N*mm]: the decoupling, for wrenches the
    caller has checked or predicted (a chain solve that did not converge gives NaN, which passes
    through); :func:`decouple` checks measured ones first.  ``W^in`` is linear in ``T``
    (:func:`cable_jacobian`)."""
    out = wrench - cable_wrench(design, tensions)
    if bias is not None:
        out = out - np.asarray(bias, dtype=float)
    return out


def tare(design: RobotDesign, wrench: ArrayLike, tensions: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Bias of the F/T sensor from samples taken in a known pose without contact.

    Parameters
    ----------
    wrench : ndarray, shape (n, 6)
        F/T samples over a static, contact-free interval [N, N*mm].
    tensions : ndarray, shape (n, n_cab)
        Tensions at the same times [N].

    Returns
    -------
    bias : ndarray, shape (6,)
        Mean of ``W^M - W^in`` (sensor offset plus the robot's weight in this pose).
    std : ndarray, shape (6,)
        Standard error of the bias estimate.
    """
    W = np.asarray(wrench, dtype=float)
    if W.ndim != 2 or W.shape[0] < 2:
        raise InputError(f"tare needs at least 2 wrench samples of shape (n, 6), got shape {W.shape}")
    r = decouple(design, W, tensions)
    return r.mean(axis=0), r.std(axis=0, ddof=1) / np.sqrt(r.shape[0])


def weight_wrench(
    design: RobotDesign,
    backbone: ArrayLike,
    mass_g: float,
    gravity_dir: ArrayLike = (0.0, 0.0, -1.0),
    reference: ArrayLike | None = None,
) -> FloatArray:
    """Wrench of the robot's weight on the sensor for a backbone shape, minus that at ``reference``.

    Parameters
    ----------
    backbone : ndarray, shape (n_points, 3)
        Backbone points [mm], base frame, uniformly spread along the robot.
    mass_g : float
        Mass of the bending part [g], spread uniformly along the backbone.
    gravity_dir : sequence of 3 floats
        Direction of gravity in the sensor frame.
    reference : ndarray, shape (n_points, 3), optional
        Backbone of the tare pose (default: straight).
    """
    g = np.asarray(gravity_dir, float)
    g = g / np.linalg.norm(g) * mass_g * 9.80665e-3  # N
    R, p = design.ft_sensor.rotation, design.ft_sensor.offset

    def w(pts: ArrayLike) -> FloatArray:
        com = np.asarray(pts, float).mean(axis=0) @ R.T + p
        return np.concatenate([g, np.cross(com, g)])

    if reference is None:
        reference = np.column_stack([np.zeros(2), np.zeros(2), [0.0, design.length]])
    return w(backbone) - w(reference)
