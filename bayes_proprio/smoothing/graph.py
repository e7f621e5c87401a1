r"""The factor graph of a session: one state key per keyframe and the factors that touch it.

For keyframe ``k`` with state ``X(k) = [F (3) N base frame, s_c mm, eta (n_cab)]``:

=====================================  ===========================================================
factor                                 when
=====================================  ===========================================================
BCM measurement (:mod:`~bayes_proprio.factors.measurement`)   a block delivered samples: the
                                       displacements always, the force and moment in contact
random walk ``X(k-1) -> X(k)``         always on ``eta``; on ``F, s_c`` while one contact lasts
eta pin ``N(+-1, sigma_pin^2)``        per sliding cable
released eta link (variance 1/3)       first keyframe of a cable's slide (:func:`slide_starts`)
zero force, ``s_c ~ N(L/2, L^2/12)``   no contact
contact onset prior                    first keyframe of a contact: Algorithm 1's ``F, s_c``
initial prior ``eta ~ N(1, 0.5)``      ``k = 0`` (the online filter's initial state)
bounds (hinge)                         always
=====================================  ===========================================================

Every component of every key is tied to a prior or to a neighbour, so the linear systems are
never indeterminate (GTSAM raises ``IndeterminantLinearSystemException`` otherwise).

:func:`plan_graph` is the *front end*: it walks the keyframes once, re-initialises at every
contact onset from the paper's Algorithm 1 (:class:`~bayes_proprio.models.baseline.Algorithm1`,
as the online filter does; the smoother builds it without its own contact threshold, since
the detector has decided; an onset it still rejects is retried at the next keyframe),
propagates an initial guess (the filter's prediction: pinned ``eta`` pulled to +-1, zero
force and mid-length ``s_c`` without contact), and fixes each measurement's noise covariance
at that guess (one batched chain solve for the tension sensitivities of all keyframes).  The
plan is deterministic, so the fixed-lag and the full-batch smoother optimise the same graph.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from ..design import RobotDesign
from ..errors import InputError
from ..factors import (
    BCMLinearization,
    bcm_measurement_factor,
    bounds_factor,
    combined_prior_factor,
    contact_onset_term,
    eta_pin_term,
    free_location_term,
    regime_random_walk_factor,
    zero_force_term,
)
from ..mechanics.chain import ChainSolution
from ..models.baseline import Algorithm1, onset_prior
from ..models.measurement import MeasurementModel
from ..models.process import RegimeRandomWalk
from ..models.regime import Regime
from .keyframes import Keyframes, keyframe_noise

__all__ = ["GraphPlan", "KeyframePlan", "PriorSettings", "keyframe_factors", "plan_graph", "slide_starts", "state_key"]


def state_key(k: int) -> int:
    """GTSAM key of keyframe ``k``'s state: ``gtsam.symbol_shorthand.X(k)``."""
    return X(k)


@dataclass(frozen=True)
class PriorSettings:
    """Priors and bounds of the graph.

    Attributes
    ----------
    eta_initial, eta_initial_var : float
        Prior of every ``eta`` at the first keyframe (the filter's ``x0``, ``P0``).
    zero_force_sigma : float
        Standard deviation of the zero-force prior without contact [N].
    onset_force_var : float
        Added to the decoupled force's single-sample covariance in the onset prior [N^2].
    onset_s_c_sigma : float or None
        Standard deviation of the onset prior on ``s_c`` [mm]; None (default): ``L / sqrt(12)``,
        the spread of a uniform distribution over the backbone (as online: at an onset the
        force is just above the noise and Algorithm 1's ``s_c`` weakly determined).
    bound_sigma_s_c, bound_sigma_eta : float
        Stiffness of the bound penalties (mm, 1), :func:`~bayes_proprio.factors.bounds_factor`.
    bound_width_s_c, bound_width_eta : float
        Their dead bands beyond the bounds (mm, 1).
    variance_floor : float
        Floor of the random-walk variances (:func:`~bayes_proprio.factors.random_walk_variances`).
    slide_release_var : float or None
        Variance of a cable's ``eta`` link into the first keyframe of a slide (the cable stuck,
        was slack or slid the other way before) [1]; default ``2^2 / 12``, uniform over the
        static band.  None: the online filter's link (the pinning's ``q``).  The filter's pin
        reaches +-1 within ``pin_time_s`` of the detection while the true friction state
        crosses the band over a slip length of travel; with the rigid link the smoother
        propagates the pin backwards through the stuck random walk and drifts ``eta`` (and
        ``s_c``, the tip) towards the new sign during the whole hold before a reversal
        (:mod:`~bayes_proprio.factors.motion`).
    """

    eta_initial: float = 1.0
    eta_initial_var: float = 0.5
    zero_force_sigma: float = 1e-5
    onset_force_var: float = 1e-4
    onset_s_c_sigma: float | None = None
    bound_sigma_s_c: float = 0.05
    bound_sigma_eta: float = 0.005
    bound_width_s_c: float = 0.5
    bound_width_eta: float = 0.05
    variance_floor: float = 1e-6
    slide_release_var: float | None = 1.0 / 3.0


@dataclass
class KeyframePlan:
    """What the graph holds for one keyframe (see the module docstring).

    Attributes
    ----------
    index : int
    t, dt : float   time and time since the previous keyframe [s]
    x_init : ndarray (dim,)   initial guess
    streams : tuple of str   measurement blocks (empty: no measurement factor)
    z : ndarray (m,)   block-mean measurement (kept rows)
    R : ndarray (m, m)   its noise covariance
    tensions : ndarray (n_cab,)   the model's input [N]
    in_contact : bool   a contact acts in the graph (after Algorithm 1 accepted the onset)
    onset : bool   first keyframe of a contact
    link_contact : bool   F and s_c linked to the previous keyframe
    regime : Regime
    onset_prior : tuple (force (3,), force_cov (3, 3), s_c, s_c_var) or None
    warm : ChainSolution or None   chain solution at ``x_init`` (warm start)
    rows : ndarray of bool   rows of the blocks kept in ``z`` (slack cables' displacements dropped)
    released : ndarray of bool (n_cab,) or None   cables whose slide starts here (:func:`slide_starts`)
    """

    index: int
    t: float
    dt: float
    x_init: np.ndarray
    streams: tuple[str, ...]
    z: np.ndarray
    R: np.ndarray
    tensions: np.ndarray
    in_contact: bool
    onset: bool
    link_contact: bool
    regime: Regime
    onset_prior: tuple[np.ndarray, np.ndarray, float, float] | None = None
    warm: ChainSolution | None = None
    rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    released: np.ndarray | None = None


def slide_starts(previous: Regime | None, regime: Regime) -> np.ndarray:
    """(n_cab,) bool: cables sliding in ``regime`` that did not slide the same way in ``previous``.

    A cable that stuck, was slack or slid the other way starts a slide: its friction state
    leaves the static band's interior for the new sign (see :class:`PriorSettings`).
    """
    now = regime.code()
    if previous is None:
        return np.zeros(len(now), bool)
    starts: np.ndarray = regime.sliding & (previous.code() != now)
    return starts


@dataclass
class GraphPlan:
    """The front end's output: one :class:`KeyframePlan` per keyframe, and what it did."""

    keyframes: Keyframes
    items: list[KeyframePlan]
    refused_onsets: int = 0
    baseline_evaluations: int = 0
    init_solve_failures: int = 0
    notes: list[str] = field(default_factory=list)
    design: RobotDesign | None = None  #: the design the plan was made with (e.g. calibrated offsets)
    offset_std: np.ndarray | None = None  #: its offsets' standard deviations [mm], if calibrated

    def __len__(self) -> int:
        return len(self.items)


def propagate_guess(
    x_prev: np.ndarray,
    regime: Regime,
    dt: float,
    in_contact: bool,
    onset_values: tuple[np.ndarray, float] | None,
    process: RegimeRandomWalk,
) -> np.ndarray:
    """The filter's prediction of the mean (:meth:`~bayes_proprio.models.process.RegimeRandomWalk.predict_mean`),
    with a contact's onset values ``(force (3,), s_c)`` from Algorithm 1 if given."""
    x = process.predict_mean(x_prev, dt, regime, in_contact)
    if in_contact and onset_values is not None:
        lay = process.layout
        x[lay.force] = onset_values[0]
        x[lay.s_c] = onset_values[1]
        x = lay.clip(x)
    return x


def plan_graph(
    kf: Keyframes,
    model: MeasurementModel,
    process: RegimeRandomWalk,
    baseline: Algorithm1,
    priors: PriorSettings,
    model_scale: float = 1.0,
    tension_step: float = 1e-3,
) -> GraphPlan:
    """The front end (see the module docstring): per keyframe, factors' data and a guess.

    Parameters
    ----------
    kf : Keyframes
    model : MeasurementModel
    process : RegimeRandomWalk
    baseline : Algorithm1
        Re-initialisation at contact onsets.
    priors : PriorSettings
    model_scale : float
        Factor on the model-error variances (:meth:`MeasurementModel.noise`): the number of
        keyframes within the model error's correlation time, so that a systematic error is
        counted once per correlation time, not once per keyframe.
    tension_step : float
        Step of the tension sensitivity ``dDelta/dT`` [N].
    """
    lay = model.layout
    nc = lay.n_cables
    K = len(kf)
    x = lay.pack(np.zeros(3), lay.length / 2.0, np.full(nc, priors.eta_initial))
    items: list[KeyframePlan] = []
    eff = False
    refused = evals = 0
    last_disp = None
    T_in = kf.model_tensions  # the model's input: slack cables at 0
    for k in range(K):
        regime = kf.regimes[k]
        dt = float(kf.t[k] - kf.t[k - 1]) if k else 0.0
        if kf.n_encoder[k]:
            last_disp = kf.displacement[k]
        onset = False
        prior_k = None
        if kf.in_contact[k] and not eff and kf.n_ft[k] and last_disp is not None:
            guess = propagate_guess(x, regime, dt, False, None, process)
            b = baseline.estimate(T_in[k], kf.wrench[k], last_disp, eta=guess[lay.eta])
            evals += b.evaluations
            if b.in_contact and np.isfinite(b.s_c):
                onset = True
                op = onset_prior(model, b, priors.onset_force_var, priors.onset_s_c_sigma)
                prior_k = (op.force, op.force_cov, op.s_c, op.s_c_var)
            else:
                refused += 1
        in_k = bool(kf.in_contact[k] and (eff or onset))
        link = bool(in_k and eff and not onset)
        x = propagate_guess(x, regime, dt, in_k, None if prior_k is None else (prior_k[0], prior_k[2]), process)
        eff = in_k
        streams: list[str] = []
        z_parts = []
        if kf.n_encoder[k]:
            streams.append("displacement")
            z_parts.append(kf.displacement[k])
        if in_k and kf.n_ft[k]:
            streams += ["force", "moment"] if model.use_torques else ["force"]
            z_parts.append(kf.wrench[k][:3])
            if model.use_torques:
                z_parts.append(kf.wrench[k][3:])
        z = np.concatenate(z_parts) if z_parts else np.zeros(0)
        rows = np.ones(len(z), bool)
        if kf.n_encoder[k]:
            # a slack cable's displacement is the commanded pay-out, not the shape (as online)
            rows[:nc] = T_in[k] > 0.0
        if not rows.any():
            streams, z, rows = [], np.zeros(0), rows[:0]
        released = slide_starts(kf.regimes[k - 1] if k else None, regime)
        items.append(
            KeyframePlan(
                k,
                float(kf.t[k]),
                dt,
                x.copy(),
                tuple(streams),
                z[rows],
                np.zeros((0, 0)),
                T_in[k].copy(),
                in_k,
                onset,
                link,
                regime,
                prior_k,
                rows=rows,
                released=released if released.any() else None,
            )
        )
    # one batched solve at every guess, with each tension nudged: sensitivities and warm starts
    Xs = np.repeat(np.array([it.x_init for it in items]), nc + 1, axis=0)
    Ts = np.repeat(T_in, nc + 1, axis=0) + np.tile(np.vstack([np.zeros(nc), np.eye(nc) * tension_step]), (K, 1))
    on = np.repeat([it.in_contact for it in items], nc + 1)
    batch = model.solve(Xs, Ts, on)
    D = batch.displacements.reshape(K, nc + 1, nc)
    conv = np.asarray(batch.converged.reshape(K, nc + 1).all(axis=1))
    fails = 0
    for k, it in enumerate(items):
        sens = None
        if conv[k]:
            # a slack cable's input is 0 whatever its sensor reads: its noise does not enter the model
            sens = (D[k, 1:] - D[k, 0]).T / tension_step * (T_in[k] > 0.0)
            it.warm = batch[k * (nc + 1)]
        else:
            fails += 1
        if it.streams:
            R = keyframe_noise(
                model,
                it.streams,
                int(kf.n_ft[k]),
                int(kf.n_encoder[k]),
                int(kf.n_tension[k]),
                sens,
                displacement=D[k, 0] if conv[k] else None,
                tensions=T_in[k],
                force=it.x_init[lay.force],
                model_scale=model_scale,
            )
            it.R = R[np.ix_(it.rows, it.rows)]
    notes = []
    if refused:
        notes.append(f"{refused} contact onset(s) rejected by Algorithm 1 and retried at the next keyframe")
    return GraphPlan(kf, items, refused, evals, fails, notes)


def keyframe_factors(
    item: KeyframePlan,
    model: MeasurementModel,
    process: RegimeRandomWalk,
    priors: PriorSettings,
    reuse_within: np.ndarray | None = None,
) -> tuple[gtsam.NonlinearFactorGraph, BCMLinearization | None]:
    """The factors added with keyframe ``item.index`` (those on ``X(k)`` and ``X(k-1), X(k)``);
    ``reuse_within``: the measurement factor's first-order reuse (:class:`~bayes_proprio.factors.BCMLinearization`)."""
    lay = model.layout
    k = item.index
    key = state_key(k)
    g = gtsam.NonlinearFactorGraph()
    lin = None
    if item.streams:
        f, lin = bcm_measurement_factor(
            key, item.z, model, item.tensions, item.streams, item.in_contact, item.R, item.warm, item.rows, reuse_within
        )
        g.add(f)
    terms = []
    if k == 0:
        terms.append(
            (
                np.arange(lay.eta.start, lay.eta.stop),
                np.full(lay.n_cables, priors.eta_initial),
                np.eye(lay.n_cables) * priors.eta_initial_var,
            )
        )
    else:
        # at the start of a slide the eta link is released (PriorSettings.slide_release_var)
        if priors.slide_release_var is None:
            g.add(
                regime_random_walk_factor(
                    state_key(k - 1), key, process, item.dt, item.regime, item.link_contact, priors.variance_floor
                )
            )
        else:
            g.add(
                regime_random_walk_factor(
                    state_key(k - 1),
                    key,
                    process,
                    item.dt,
                    item.regime,
                    item.link_contact,
                    priors.variance_floor,
                    released=item.released,
                    release_var=priors.slide_release_var,
                )
            )
    pin = eta_pin_term(lay, item.regime, process.sigma_eta_pinned)
    if pin is not None and k == 0:  # the pin replaces the initial prior of a sliding cable
        keep = ~np.isin(terms[0][0], pin[0])
        terms[0] = (terms[0][0][keep], terms[0][1][keep], terms[0][2][np.ix_(keep, keep)])
    if pin is not None:
        terms.append(pin)
    if not item.in_contact:
        terms += [zero_force_term(lay, priors.zero_force_sigma), free_location_term(lay)]
    elif item.onset:
        if item.onset_prior is None:
            raise InputError(
                f"keyframe {item.index} starts a contact but carries no onset prior; build the plan with "
                "plan_graph, which sets both"
            )
        F, C, s, v = item.onset_prior
        terms.append(contact_onset_term(lay, F, C, s, v))
    # the unary Gaussian priors of the keyframe in one factor (same information, fewer callbacks)
    prior = combined_prior_factor(key, [t for t in terms if len(t[0])], "keyframe priors")
    if prior is not None:
        g.add(prior)
    g.add(
        bounds_factor(
            key, lay, priors.bound_sigma_s_c, priors.bound_sigma_eta, priors.bound_width_s_c, priors.bound_width_eta
        )
    )
    return g, lin
