"""Step 1: the F/T sensor's bias, the cable offsets and the robot's weight from static poses.

Without contact the base wrench is the cables' pull plus the sensor bias ``b`` and the robot's
weight (:mod:`bayes_proprio.models.decoupling`).  With ``e_a`` the exit direction of cable ``a`` and its
exit point ``p_a = R (d_a, 0, 0) + p`` (``R``, ``p`` the sensor mount, ``d_a`` the signed offset),
the wrench of static pose ``k`` of session ``r`` is, in the sensor frame,

.. math::  W_k = b_r + \\sum_a T_{ka} \\begin{bmatrix} e_a \\\\ p \\times e_a \\end{bmatrix}
           + \\sum_a d_a T_{ka} \\begin{bmatrix} 0 \\\\ (R e_x) \\times e_a \\end{bmatrix}
           + m\\, w_g(\\text{shape}_k) ,

linear in the unknowns: one bias ``b_r`` (6) per session (a bias drifts between sessions), the
offsets ``d_a`` and the mass ``m`` [g] (``w_g`` is :func:`~bayes_proprio.models.decoupling.weight_wrench`
of one gram for the pose's backbone, relative to the straight robot; its constant part is in the
bias).  :func:`fit_ft` solves it by weighted linear least squares, each channel weighted by the
inverse of its noise (``sigma_F`` [N], ``sigma_M`` [N*mm]).

Identifiability.  ``b_r`` needs one static pose of session ``r``.  ``d_a`` is seen in the moment
``M_y = d_a T_a``: it needs static poses at different tensions of cable ``a`` (a range of at
least ``min_range_n``); it then fixes the cable offset independently of ``EI``, which breaks the
near-collinearity of ``EI`` and ``d`` in the tension-displacement curve.  ``m`` needs a gravity
direction and poses whose centre of mass differs; the bias alone then absorbs the weight in the
tare pose.

The robot's own weight.  With the session's gravity (:attr:`~.data.CalibrationRun.gravity`) and
a design that has a mass (disk masses, backbone density), the weight's wrench of each pose
relative to the tare's state (:func:`known_weight`) is known and subtracted from ``W_k`` before
the fit; the lumped mass ``m`` (``gravity=``) is then what the design's mass does not hold.

Noise of the bias.  Over a hold the F/T's own noise averages down fast (the Nano17's 6 mN at
7 kHz is 0.1 mN over 0.5 s), but ``b`` is the wrench *minus the cables' pull*, and the load
cells' noise (20 mN at 1.6 kHz, 0.7 mN over 0.5 s per cable) enters it through ``J``: on the
force channels it dominates.  :attr:`FTFit.bias_noise` propagates both through the fit:
``Cov(y_k) = diag(s_W,k^2) + J_k^T diag(s_T,k^2) J_k`` per pose (``s_W``, ``s_T`` the standard
errors of the pose's mean wrench and tensions, ``J_k`` the cables' wrench per newton at the
fitted offsets), then ``Cov(coef) = A^+ Cov(y) A^+T``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..design import RobotDesign
from ..mechanics.chain import ChainModel
from ..models.decoupling import weight_wrench
from .data import CalibrationDataError, CalibrationRun, StaticPose
from .evaluate import friction_eta
from .params import Params, apply_params

__all__ = ["FTFit", "fit_ft", "known_weight"]


@dataclass
class FTFit:
    """Result of :func:`fit_ft`.

    Attributes
    ----------
    bias : dict of str -> ndarray (6,)
        Per session source, ``[Fx, Fy, Fz] [N], [Tx, Ty, Tz] [N*mm]``, sensor frame.
    bias_std : dict of str -> ndarray (6,)
    offsets, offsets_std : ndarray, shape (n_cab,)  (base value / NaN where not fitted) [mm]
    offsets_fitted : ndarray of bool, shape (n_cab,)
    mass_g, mass_std_g : float  (NaN when not fitted)
    n_poses : int
    rms_before, rms_after : ndarray (6,)
        Residual RMS per channel with the base offsets and the bias only / with everything.
    pose_residuals : ndarray, shape (n_poses, 6)
    pose_tensions : ndarray, shape (n_poses, n_cab)
    notes : list of str
    bias_noise : dict of str -> ndarray (6,)
        Per session, the standard deviation of the fitted bias that the F/T's and the load cells'
        noise over the holds give (module docstring) [N, N*mm].
    """

    bias: dict[str, np.ndarray]
    bias_std: dict[str, np.ndarray]
    offsets: np.ndarray
    offsets_std: np.ndarray
    offsets_fitted: np.ndarray
    mass_g: float
    mass_std_g: float
    n_poses: int
    rms_before: np.ndarray
    rms_after: np.ndarray
    pose_residuals: np.ndarray = field(repr=False)
    pose_tensions: np.ndarray = field(repr=False)
    notes: list[str] = field(default_factory=list)
    bias_noise: dict[str, np.ndarray] = field(default_factory=dict)


def fit_ft(
    runs: list[CalibrationRun],
    design: RobotDesign,
    params: Params,
    fit_offsets: bool = True,
    gravity: np.ndarray | None = None,
    min_range_n: float = 1.0,
    sigma: tuple[float, float] = (0.006, 0.03),
) -> FTFit:
    """Fit the bias per session, the cable offsets and (with ``gravity``) the mass.

    Parameters
    ----------
    runs : list of CalibrationRun
        Their static poses are used (contact-free; see :func:`~.data.prepare_session`).
    design : RobotDesign
        Base design (exit directions, sensor mount).
    params : Params
        Current values; the shapes for the weight use them.
    fit_offsets : bool
        Fit the offsets of cables with a tension range (else keep ``params.offsets``).
    gravity : array_like, shape (3,), optional
        Direction of gravity in the sensor frame; fits the robot's mass.
    min_range_n : float
        Tension range across poses a cable needs for its offset [N].
    sigma : (float, float)
        Noise of the force [N] and moment [N*mm] channels (the weights).

    Raises
    ------
    CalibrationDataError
        No session has a static pose with F/T samples.
    """
    poses = [(k, p) for k, r in enumerate(runs) for p in r.poses]
    if not poses:
        raise CalibrationDataError(
            "the F/T bias needs at least one static pose: every cable held still for at least 0.25 s with F/T "
            "samples and no contact; none of the sessions has one (add holds to the calibration cycle)"
        )
    nc = design.n_cables
    R, p = design.ft_sensor.rotation, design.ft_sensor.offset
    e = np.array([R @ c.exit_direction for c in design.cables])
    J0 = np.hstack([e, np.cross(p, e)])  # (n_cab, 6)
    U = np.hstack([np.zeros((nc, 3)), np.cross(R @ np.array([1.0, 0.0, 0.0]), e)])
    T = np.array([pp.tensions for _, pp in poses]).clip(min=0.0)
    W = np.array([pp.wrench for _, pp in poses])
    sess = np.array([k for k, _ in poses])
    notes: list[str] = []
    fit_d = np.zeros(nc, bool)
    for a, c in enumerate(design.cables):
        rng = float(T[:, a].max() - T[:, a].min())
        if fit_offsets and rng >= min_range_n:
            fit_d[a] = True
        elif fit_offsets:
            notes.append(
                f"offset of cable {c.name!r} is unidentifiable from the F/T moment: its tension varies by only "
                f"{rng:.3g} N across the static poses (need {min_range_n:g} N); hold the robot still at "
                f"different pulls of that cable"
            )
    d_fixed = np.where(fit_d, 0.0, params.offsets)
    w_known = known_weight(runs, design, params, poses)
    y = W - T @ J0 - (T * d_fixed) @ U - w_known  # (P, 6)
    cols = []
    used = sorted(set(sess.tolist()))
    for k in used:
        for ch in range(6):
            col = np.zeros((len(poses), 6))
            col[sess == k, ch] = 1.0
            cols.append(col)
    for a in np.flatnonzero(fit_d).tolist():
        cols.append(T[:, a : a + 1] * U[a][None, :])
    g_col = None
    if gravity is not None:
        g_col = _weight_columns(runs, design, params, poses, np.asarray(gravity, float))
        com_range = float(np.ptp(g_col[:, 3:], axis=0).max()) if len(poses) > 1 else 0.0
        if com_range < 1e-4:  # N*mm per gram: the centre of mass moved less than ~0.01 mm
            notes.append(
                "the robot's mass is unidentifiable: the static poses do not move its centre of mass; hold "
                "it still bent and straight"
            )
            g_col = None
        else:
            cols.append(g_col)
    A = np.stack([c.ravel() for c in cols], axis=1)  # rows: pose-major (P*6)
    w = np.tile(1.0 / np.array([sigma[0]] * 3 + [sigma[1]] * 3), len(poses))
    Aw, yw = A * w[:, None], y.ravel() * w
    coef, *_ = np.linalg.lstsq(Aw, yw, rcond=None)
    res = (yw - Aw @ coef).reshape(len(poses), 6) / w.reshape(len(poses), 6)
    dof = A.shape[0] - A.shape[1]
    s2 = float(np.sum((yw - Aw @ coef) ** 2) / dof) if dof > 0 else float("nan")
    try:
        cov = np.linalg.inv(Aw.T @ Aw) * (s2 if np.isfinite(s2) else 1.0)
        sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        sd = np.full(A.shape[1], np.nan)
    if dof <= 0:
        notes.append(
            f"{len(poses)} static poses leave no redundancy for {A.shape[1]} unknowns; the F/T uncertainties "
            f"are not available (hold more poses)"
        )
    j = 6 * len(used)
    offsets, off_sd = params.offsets.copy(), np.full(nc, np.nan)
    for a in np.flatnonzero(fit_d).tolist():
        offsets[a], off_sd[a] = coef[j], sd[j]
        j += 1
    noise_sd = _bias_noise(runs, poses, Aw, w, J0 + offsets[:, None] * U)
    bias, bias_sd, bias_noise = {}, {}, {}
    for i, k in enumerate(used):
        bias[runs[k].source] = coef[6 * i : 6 * i + 6].copy()
        bias_sd[runs[k].source] = sd[6 * i : 6 * i + 6].copy()
        bias_noise[runs[k].source] = noise_sd[6 * i : 6 * i + 6].copy()
    mass, mass_sd = float("nan"), float("nan")
    if g_col is not None:
        mass, mass_sd = float(coef[j]), float(sd[j])
    # before: the base offsets, the bias only (what a plain tare gives)
    y0 = W - T @ J0 - (T * params.offsets) @ U - w_known
    r0 = np.vstack([y0[sess == k] - y0[sess == k].mean(axis=0) for k in used])
    return FTFit(
        bias,
        bias_sd,
        offsets,
        off_sd,
        fit_d,
        mass,
        mass_sd,
        len(poses),
        np.sqrt(np.mean(r0**2, axis=0)),
        np.sqrt(np.mean(res**2, axis=0)),
        res,
        T,
        notes,
        bias_noise,
    )


def _bias_noise(
    runs: list[CalibrationRun], poses: list[tuple[int, StaticPose]], Aw: np.ndarray, w: np.ndarray, J: np.ndarray
) -> np.ndarray:
    """Standard deviation of every coefficient from the poses' sensor noise (module docstring)."""
    blocks = []
    for k, pp in poses:
        r = runs[k]
        inside = (r.t >= pp.t0) & (r.t <= pp.t1)
        n = int(inside.sum())
        sem_t = r.tensions[inside].std(axis=0, ddof=1) / math.sqrt(n) if n > 1 else np.zeros(J.shape[0])
        cov = np.diag(np.asarray(pp.wrench_sem, float) ** 2) + J.T @ np.diag(sem_t**2) @ J
        blocks.append(cov)
    C = np.zeros((6 * len(poses), 6 * len(poses)))
    for i, b in enumerate(blocks):
        C[6 * i : 6 * i + 6, 6 * i : 6 * i + 6] = b
    Cw = C * np.outer(w, w)
    P = np.linalg.pinv(Aw)
    return np.asarray(np.sqrt(np.clip(np.diag(P @ Cw @ P.T), 0.0, None)), float)


def known_weight(
    runs: list[CalibrationRun], design: RobotDesign, params: Params, poses: list[tuple[int, StaticPose]]
) -> np.ndarray:
    """The design's own weight wrench of every static pose, relative to the tare's state, (P, 6).

    With the session's gravity ``g`` (:attr:`~.data.CalibrationRun.gravity`) the chain carries
    the design's disk masses and backbone density; the weight's wrench of pose ``k`` is the
    chain's base wrench with gravity minus that without, at the pose's tensions and friction
    state, minus the same at the tare's reference state (:attr:`~.data.CalibrationRun.tare_tensions`,
    friction state 0; without one, the slack robot): the tare took the weight of that state
    out, and what is left is the weight's change with the shape,

    .. math::  w_k = [W_g - W_0](T_k, \\eta_k) - [W_g - W_0](T_{ref}, 0) .

    Zeros for runs without gravity or a massless design.  [N, N*mm], sensor frame.

    Raises
    ------
    CalibrationDataError
        The chain does not converge at a pose or at the reference state.
    """
    out = np.zeros((len(poses), 6))
    d = apply_params(design, params)
    if not (np.any(d.disk_masses() > 0.0) or d.material.density > 0.0):
        return out
    models: dict[tuple[float, ...], tuple[ChainModel, ChainModel]] = {}

    def weight(k: int, tensions: np.ndarray, eta: np.ndarray, what: str) -> np.ndarray:
        g = runs[k].gravity
        if g is None:
            return np.zeros(6)
        key = tuple(float(v) for v in g)
        if key not in models:
            models[key] = (ChainModel(d, tol=1e-10, gravity=g), ChainModel(d, tol=1e-10))
        mg, m0 = models[key]
        sg, s0 = mg.solve_force(tensions, eta=eta), m0.solve_force(tensions, eta=eta)
        if not (sg.converged and s0.converged):
            raise CalibrationDataError(
                f"{runs[k].source}: the chain did not converge at {what} (tensions "
                f"{np.round(tensions, 3).tolist()} N) with gravity {list(key)} m/s^2; it cannot give the "
                f"robot's weight there (pass use_gravity=False / --no-session-gravity to fit without it)"
            )
        return np.asarray(np.asarray(sg.wrench, float) - np.asarray(s0.wrench, float), float)

    refs: dict[int, np.ndarray] = {}
    for i, (k, pp) in enumerate(poses):
        if runs[k].gravity is None:
            continue
        if k not in refs:
            t_ref = runs[k].tare_tensions
            t_ref = np.zeros(design.n_cables) if t_ref is None else t_ref
            refs[k] = weight(k, t_ref, np.zeros(design.n_cables), "the tare's reference state")
        out[i] = (
            weight(k, pp.tensions.clip(min=0.0), friction_eta(pp.eta), f"the static pose {pp.t0:.3f}-{pp.t1:.3f} s")
            - refs[k]
        )
    return out


def _weight_columns(
    runs: list[CalibrationRun],
    design: RobotDesign,
    params: Params,
    poses: list[tuple[int, StaticPose]],
    gravity: np.ndarray,
) -> np.ndarray:
    """Weight wrench of one gram per pose, relative to the straight robot, (P, 6)."""
    model = ChainModel(apply_params(design, params), tol=1e-10)
    out = np.zeros((len(poses), 6))
    for i, (_, pp) in enumerate(poses):
        sol = model.solve_force(pp.tensions, eta=friction_eta(pp.eta))
        if not sol.converged:
            raise CalibrationDataError(
                f"the chain did not converge for the static pose at {pp.t0:.3f}-{pp.t1:.3f} s "
                f"(tensions {pp.tensions.round(3).tolist()} N); it cannot give the pose's shape"
            )
        out[i] = weight_wrench(design, sol.backbone(), 1.0, gravity)
    return out
