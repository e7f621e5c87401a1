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

**Pairing in time.**  ``W^in(T)`` must be taken with the tensions at the F/T sample's time.  The
F/T stream (7 kHz) is faster than the tension stream (1.6 kHz): an F/T sample at ``t`` follows
the last tension sample ``(t_j, T_j)`` by up to a tension period, and holding ``T_j`` lags the
tension by half a period on average (0.3 ms at 1.6 kHz), which reads as a force
``(dF^in/dT) (dT/dt) (t - t_j)`` while a cable ramps: a bias during motion that is not the
sensor's.  The tension is carried to the sample's time with its recent rate,

.. math::  T(t) = T_j + (t - t_j)\\,\\dot T_j ,

``dot T_j`` the least-squares slope of the last :data:`TENSION_RATE_SAMPLES` tension samples
up to ``t_j`` (causal, so online and offline agree; :class:`TensionRate` streaming,
:func:`tension_rates` vectorised, :func:`paired_tensions` for F/T samples).  The slope over
10 ms carries ``(t - t_j)/10 ms`` of the tension noise into it, so the paired tension keeps one
sample's noise, as the measurement model assumes (an interpolation to the next sample would
halve it and correlate neighbouring blocks).  ``W^in`` is linear in ``T``, so a block mean of
F/T samples is decoupled with the tension at the block's mean time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from ..design import RobotDesign
from ..errors import InputError, ShapeError

__all__ = [
    "TENSION_RATE_SAMPLES",
    "TensionRate",
    "cable_jacobian",
    "cable_wrench",
    "contact_wrench",
    "decouple",
    "paired_tensions",
    "tare",
    "tension_rates",
    "weight_wrench",
]

#: Tension samples in the causal slope that carries a tension to an F/T sample's time (10 ms at
#: 1.6 kHz: long against the pairing gap, short against a motion's ramp).
TENSION_RATE_SAMPLES = 16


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


def _slope(t: FloatArray, T: FloatArray) -> FloatArray:
    """Least-squares slope (n_cab,) [N/s] of tensions ``T`` (w, n_cab) over times ``t`` (w,);
    zero for fewer than two distinct times."""
    tc = t - t.mean()
    den = float(tc @ tc)
    if not den > 0.0:
        return np.zeros(T.shape[1])
    return np.asarray((tc @ (T - T.mean(axis=0))) / den, dtype=np.float64)


class TensionRate:
    """Streaming :func:`tension_rates`: :meth:`add` each valid tension sample, :attr:`rate` is
    the slope (n_cab,) [N/s] of the last :data:`TENSION_RATE_SAMPLES` samples up to it."""

    __slots__ = ("_t", "_T", "_n", "_i", "rate")

    def __init__(self, n_cables: int, window: int = TENSION_RATE_SAMPLES):
        if int(window) < 2:
            raise InputError(f"window = {window}: the tension rate needs at least 2 samples")
        self._t = np.zeros(int(window))
        self._T = np.zeros((int(window), int(n_cables)))
        self._n = 0
        self._i = 0
        self.rate = np.zeros(int(n_cables))

    def add(self, t: float, tension: ArrayLike) -> None:
        """Add the sample of time ``t`` [s] and tensions (n_cab,) [N]; refreshes :attr:`rate`."""
        w = self._t.shape[0]
        self._t[self._i], self._T[self._i] = t, tension
        self._i = (self._i + 1) % w
        self._n = min(self._n + 1, w)
        n = self._n
        self.rate = _slope(self._t[:n], self._T[:n])  # the slope does not depend on the samples' order

    def paired(self, t_sample: float, tension: FloatArray, t: float) -> FloatArray:
        """The tensions (n_cab,) [N] at time ``t`` [s] from the last sample (``t_sample``,
        ``tension``), carried with :attr:`rate` (``t`` before the sample: the sample)."""
        return np.asarray(tension + max(t - t_sample, 0.0) * self.rate, dtype=np.float64)


def tension_rates(t_tension: ArrayLike, tension: ArrayLike, window: int = TENSION_RATE_SAMPLES) -> FloatArray:
    """The causal tension rate at every tension sample, shape (m, n_cab) [N/s]: the
    least-squares slope of the last ``window`` samples up to and including each (fewer at the
    start; zero at the first).  ``t_tension`` (m,) [s] sorted, ``tension`` (m, n_cab) [N]."""
    tt = np.asarray(t_tension, dtype=float)
    T = np.asarray(tension, dtype=float)
    if T.ndim != 2 or T.shape[0] != tt.shape[0]:
        raise ShapeError(f"tension must have shape (m, n_cab) with m = len(t_tension) = {tt.shape[0]}, got {T.shape}")
    m, w = tt.shape[0], int(window)
    out = np.zeros(T.shape)
    for j in range(min(w - 1, m)):  # the first windows are short
        out[j] = _slope(tt[: j + 1], T[: j + 1])
    if m >= w:
        tw = np.lib.stride_tricks.sliding_window_view(tt, w)  # (m-w+1, w)
        Tw = np.lib.stride_tricks.sliding_window_view(T, w, axis=0)  # (m-w+1, n_cab, w)
        tc = tw - tw.mean(axis=1, keepdims=True)
        den = np.einsum("kw,kw->k", tc, tc)
        num = np.einsum("kw,kcw->kc", tc, Tw - Tw.mean(axis=2, keepdims=True))
        with np.errstate(invalid="ignore", divide="ignore"):
            out[w - 1 :] = np.where(den[:, None] > 0.0, num / den[:, None], 0.0)
    return out


def paired_tensions(
    t: ArrayLike, t_tension: ArrayLike, tension: ArrayLike, rates: ArrayLike | None = None
) -> FloatArray:
    """The tensions [N] at F/T sample times ``t`` (n,) [s], shape (n, n_cab), by the module's
    pairing rule: the last tension sample before each, carried with its causal rate
    (:func:`tension_rates`, computed if ``rates`` is None); NaN before the first sample
    (nothing to pair with: the caller drops those)."""
    tt = np.asarray(t_tension, dtype=float)
    T = np.asarray(tension, dtype=float)
    tf = np.asarray(t, dtype=float)
    R = tension_rates(tt, T) if rates is None else np.asarray(rates, dtype=float)
    j = np.searchsorted(tt, tf, side="right") - 1
    out = np.full((tf.shape[0], T.shape[1]), np.nan)
    ok = j >= 0
    jo = j[ok]
    out[ok] = T[jo] + np.maximum(tf[ok] - tt[jo], 0.0)[:, None] * R[jo]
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
