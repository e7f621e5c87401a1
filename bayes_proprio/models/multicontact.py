r"""The two-contact detector: an increment test on the history, a window GLR before it.

One place for the filters and the smoother: the caller feeds the block means it already has
(the decoupled contact wrench, the encoder displacements, the tensions) while a contact is on,
and every ``window_s`` the detector tests the window.  Once a single contact has been held (an
*anchor*), ``P(two)`` comes from the **increment test** (:mod:`.increment`): a change of the
resultant is located as one contact beside the anchor, and its distance from the anchor's
location, in standard deviations of the sequential fit with the model error's allowance,
decides whether one contact changed in place or a second one appeared (and the two-contact
state lasts while the change does),

.. math::  P(\text{two}) = \frac{1}{1 + \exp(-(d^2 - d^{2*})/2)},

``d^{2*}`` the threshold ``TwoContactOptions.increment_threshold`` (no increment: ``d^2 = 0``,
one contact).  In a contact's first window (no anchor yet) it comes from a generalised
likelihood-ratio test of the window: the detector fits one contact and two contacts to the
window's mean (:mod:`.contact_fit`) with the same noise and compares them,

.. math::  \Lambda = \chi^2_1 - \chi^2_2, \qquad
    P(\text{two}) = \frac{1}{1 + \exp(-(\Lambda - \Lambda^*)/2)},

``chi2_k`` the minimised weighted cost of hypothesis ``k`` (the friction state free in
``[-1, 1]`` in both), ``Lambda*`` the threshold (``TwoContactOptions.threshold``), set for a
stated false-alarm rate on the physics-twin ensemble's single-contact scenarios
(``docs/two-contacts.md``, ``benchmarks/bench_two_contacts.py``).  ``P`` is the posterior
probability of two contacts for the likelihood ratio ``exp(Lambda / 2)`` and prior odds
``exp(-Lambda* / 2)``, the odds that put the decision ``P > 0.5`` at the threshold.

Noise of the window's mean ``R_w``: the sensors' noise averaged over the window's samples, the
tension noise (through the model and the decoupling) averaged over its updates, and the model's
error counted once (a window no longer than ``NoiseModel.model_correlation_s``), i.e.
:meth:`~.measurement.MeasurementModel.noise` with the window's sample counts less the
averaged-out part of the tension term.

The two-contact estimate (:class:`TwoContactEstimate`) reports both forces and locations with
their covariance only where the fit's information identifies them (:func:`~.two_contact.crlb`
with every location's standard deviation under ``identifiable_std_mm``); otherwise it reports
the resultant (measured directly: the decoupled force) with the single-contact covariance, and
for the locations the whole backbone as the interval.  ``docs/two-contacts.md`` says why a
static window mostly is not identifiable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError, ShapeError
from .contact_fit import FitResult, fit_one_contact, fit_two_contacts
from .increment import IncrementOutcome, IncrementTest
from .measurement import MeasurementModel
from .two_contact import MIN_SEPARATION_MM, N_THETA, TwoContactModel, crlb

__all__ = ["TwoContactDetector", "TwoContactEstimate", "TwoContactOptions"]

#: Relative decrease of the cost at which a fit stops (the statistic to ~1e-4 of the cost).
_RTOL = 1e-4


@dataclass(frozen=True)
class TwoContactOptions:
    """Settings of :class:`TwoContactDetector`.

    Attributes
    ----------
    window_s : float
        Length of the test window [s] (at most ``NoiseModel.model_correlation_s``, so the model
        error is counted once).
    threshold : float
        ``Lambda*``: the window GLR's statistic at which ``P(two) = 0.5`` (the decision in a
        contact's first window).  Default: the largest first-window statistic of the
        single-contact scenarios on the physics-twin ensemble's calibration draws (4 per
        scenario, seed 1; set by ``weight_positions``), with the command and the rates it gives
        on fresh draws in ``docs/two-contacts.md``.
    increment_threshold : float
        ``d^2*``: the increment test's statistic at which ``P(two) = 0.5`` (:mod:`.increment`).
        Default: ``in_place_d2``, the smallest the calibration allows (at most 5% false alarms
        on every single-contact scenario of the physics-twin ensemble's calibration draws
        needed no more; ``docs/two-contacts.md``).
    in_place_d2 : float
        ``d^2`` under which an increment is one contact that changed in place: the anchor moves
        to the current window (a fixed 95% point of chi-square with one degree of freedom, not
        the decision threshold, so the anchor's history does not depend on it).
    moment_bias_nmm : float
        Allowance [N*mm] for a constant bias of the decoupled contact moment, which moves the
        anchor's fitted location by ``bias / |F|`` and cancels in the increment
        (:mod:`.increment`).  Default: the size of that error on the physics twin's calibration
        draws (on one draw each of ``weight_steps`` and ``two_contacts`` a 10-20 g load at a
        hold is placed 3-5 mm off by the single-contact fit, ``|F| Delta s`` ~0.5 N*mm;
        ``docs/two-contacts.md``); the estimator's own ``NoiseModel`` allows 0.06 N*mm for it
        (``model_offset_rel`` times the offsets and tensions).
    motion_mm : float
        Spread [mm] of every cable's displacement over the window (the largest minus the
        smallest of its four quarter-means) that marks the robot as moving: an actuator moved
        (no increment test while it moves).  A load at a hold moves only the force-controlled
        cables, so one steady cable is enough for a test.
    min_force_n : float
        Smallest resultant [N] the test runs on (below it there is nothing to split).
    s2_starts : tuple of float
        Starts of the proximal contact of the two-contact fit, as fractions of the equivalent
        single point's location (the distal one placed to keep the moment); after the first
        window the previous window's fit and the first of these.
    max_iterations : int
        Levenberg-Marquardt iterations per fit.
    identifiable_std_mm : float
        Largest standard deviation of a location [mm] at which both contacts are reported
        individually (with their covariance; docs/two-contacts.md gives the bound a single
        contact's own location has in one window).
    change_n : float
        Change of the in-plane resultant [N] from the *anchor* (the single contact of the last
        window before the change) that makes the estimate a sequential one: the anchor held as
        a known contact (its fit's covariance as the prior) and the change as a second contact.
    """

    window_s: float = 0.5
    threshold: float = 32.0
    increment_threshold: float = 3.84
    in_place_d2: float = 3.84
    moment_bias_nmm: float = 0.5
    motion_mm: float = 0.02
    change_n: float = 0.03
    min_force_n: float = 0.02
    s2_starts: tuple[float, ...] = (0.3, 0.7)
    max_iterations: int = 12
    identifiable_std_mm: float = 1.0

    def __post_init__(self) -> None:
        for name in ("window_s", "min_force_n", "identifiable_std_mm", "change_n", "in_place_d2", "motion_mm"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"TwoContactOptions.{name} = {v!r} must be a positive number")
        if not np.isfinite(self.moment_bias_nmm) or self.moment_bias_nmm < 0:
            raise InputError(f"TwoContactOptions.moment_bias_nmm = {self.moment_bias_nmm!r} must be >= 0 [N*mm]")
        for name in ("threshold", "increment_threshold"):
            if not np.isfinite(getattr(self, name)):
                raise InputError(f"TwoContactOptions.{name} = {getattr(self, name)!r} must be finite")
        if not self.s2_starts or any(not (0.0 < u < 1.0) for u in self.s2_starts):
            raise InputError(f"TwoContactOptions.s2_starts = {self.s2_starts!r} must be fractions in (0, 1)")
        if int(self.max_iterations) < 1:
            raise InputError(f"TwoContactOptions.max_iterations = {self.max_iterations!r} must be >= 1")


@dataclass(frozen=True)
class TwoContactEstimate:
    """The outcome of one window's test.

    Attributes
    ----------
    t : float  end of the window [s]
    statistic : float  the window GLR's ``Lambda = chi2_1 - chi2_2`` (may be negative: two
        in-plane contacts cannot explain an out-of-plane wrench)
    probability : float  ``P(two)`` in [0, 1], from the test named by ``source``
    resultant : ndarray (3,)  the resultant contact force [N], base frame: the window's mean
        decoupled force (measured directly)
    resultant_cov : ndarray (3, 3)  its covariance [N^2] (the window's noise of the force block)
    equivalent_s_c : float  the equivalent single point [mm]
    identifiable : bool  both contacts are reported individually
    forces : ndarray (2, 3)  the two forces [N], base frame (distal first; NaN unless identifiable)
    s : ndarray (2,)  their locations [mm] (NaN unless identifiable)
    cov : ndarray (6, 6)  covariance of ``[F1x, F1z, s1, F2x, F2z, s2]`` (inf unless identifiable)
    s_interval : ndarray (2, 2)  95% intervals of the locations [mm]; ``[0, L]`` unless identifiable
    sequential : bool  the pair comes from the sequential fit: it rests on the assumption that the
        contact known before the change did not change (nothing in one window tests it)
    one, two : FitResult  the fits (``two``: the sequential fit where there is one)
    source : str  which test gave ``probability``: ``"increment"`` or ``"glr"``
    increment : IncrementOutcome or None  the increment test's outcome (``statistic`` its ``d^2``)
    """

    t: float
    statistic: float
    probability: float
    resultant: np.ndarray
    resultant_cov: np.ndarray
    equivalent_s_c: float
    identifiable: bool
    forces: np.ndarray
    s: np.ndarray
    cov: np.ndarray
    s_interval: np.ndarray
    sequential: bool
    one: FitResult
    two: FitResult
    source: str = "glr"
    increment: IncrementOutcome | None = None


class TwoContactDetector:
    """GLR test of one against two contacts over a sliding window (module docstring).

    Parameters
    ----------
    model : MeasurementModel
        The estimator's single-contact model (its chain needs ``max_contacts >= 2``; a chain
        of its own keeps the filter's Jacobian cache apart).
    options : TwoContactOptions, optional
    """

    def __init__(self, model: MeasurementModel, options: TwoContactOptions | None = None):
        self.options = options or TwoContactOptions()
        self.model = model
        self.two_model = TwoContactModel(model)
        self.n_cables = model.chain.n_cables
        self.last: TwoContactEstimate | None = None
        #: windows whose fits did not converge from any start (no test, ``last`` cleared)
        self.failed_windows = 0
        self._one_prev: np.ndarray | None = None
        self._two_prev: np.ndarray | None = None
        o = self.options
        self.increment = IncrementTest(self.two_model, o.change_n, o.in_place_d2, o.moment_bias_nmm, o.max_iterations)
        self._resultant_cov = np.zeros((3, 3))
        self._reset_window()

    @property
    def probability(self) -> float:
        """``P(two)`` of the last window (0 before the first window of a contact)."""
        return 0.0 if self.last is None else self.last.probability

    def reset(self) -> None:
        """Forget the window and the fits (a contact ended)."""
        self.last = None
        self._one_prev = self._two_prev = None
        self.increment.reset()
        self._reset_window()

    def _reset_window(self) -> None:
        nc = self.n_cables
        self._t0: float | None = None
        self._w = np.zeros(6)
        self._n_ft = 0
        self._d = np.zeros(nc)
        self._n_enc = 0
        self._d_blocks: list[tuple[float, np.ndarray]] = []  # (t, block mean) for the motion test
        self._T = np.zeros(nc)
        self._n_up = 0

    def add(
        self,
        t: float,
        wrench: np.ndarray,
        n_ft: int,
        displacement: np.ndarray | None,
        n_encoder: int,
        tensions: np.ndarray,
    ) -> TwoContactEstimate | None:
        """One update's block means: the decoupled contact wrench (6,) [N, N*mm] over ``n_ft``
        F/T samples, the displacements (n_cab,) [mm] over ``n_encoder`` samples (None: none),
        the model's tensions (n_cab,) [N].  Returns the test when the window closed."""
        # shapes checked here, values once per window on the sums (a NaN anywhere makes them NaN)
        nc = self.n_cables
        if np.shape(tensions) != (nc,) or (n_ft > 0 and np.shape(wrench) != (6,)):
            raise ShapeError(
                f"tensions must have shape ({nc},) [N] and wrench (6,) [N, N*mm], got "
                f"{np.shape(tensions)} and {np.shape(wrench)}"
            )
        if displacement is not None and np.shape(displacement) != (nc,):
            raise ShapeError(f"displacement must have shape ({nc},) [mm], got {np.shape(displacement)}")
        self._T += tensions
        if n_ft > 0:
            self._w += n_ft * np.asarray(wrench, float)
            self._n_ft += int(n_ft)
        if displacement is not None and n_encoder > 0:
            self._d += n_encoder * np.asarray(displacement, float)
            self._n_enc += int(n_encoder)
            self._d_blocks.append((float(t), np.asarray(displacement, float)))
        self._n_up += 1
        if self._t0 is None:
            self._t0 = float(t)
        if t - self._t0 < self.options.window_s or self._n_ft == 0:
            return None
        if not (np.isfinite(self._w).all() and np.isfinite(self._d).all() and np.isfinite(self._T).all()):
            bad = [
                n
                for n, a in (("wrench", self._w), ("displacement", self._d), ("tensions", self._T))
                if not np.isfinite(a).all()
            ]
            self._reset_window()
            raise InputError(
                f"the window ending at t = {t} s has NaN or inf in its {', '.join(bad)}; pass finite block means"
            )
        est = self._test(float(t))
        self._reset_window()
        return est

    # ------------------------------------------------------------------ the test
    def _moving(self) -> bool:
        """Every cable's displacement spread over the window's quarters exceeds ``motion_mm``
        (no encoder blocks: taken as still)."""
        if len(self._d_blocks) < 4:
            return False
        t = np.array([b[0] for b in self._d_blocks])
        d = np.array([b[1] for b in self._d_blocks])
        q = np.minimum((4 * (t - t[0]) / max(t[-1] - t[0], 1e-12)).astype(int), 3)
        means = np.array([d[q == k].mean(axis=0) for k in range(4) if (q == k).any()])
        spread = means.max(axis=0) - means.min(axis=0)
        return bool(np.min(spread) > self.options.motion_mm)

    def _measurement(self) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], np.ndarray, np.ndarray]:
        m = self.model
        nc = self.n_cables
        T = self._T / self._n_up
        w = self._w / self._n_ft
        streams: tuple[str, ...] = ("force", "moment") if m.use_torques else ("force",)
        z = w if m.use_torques else w[:3]
        d = None
        if self._n_enc:
            d = self._d / self._n_enc
            streams = ("displacement", *streams)
            z = np.concatenate([d, z])
        F_base = w[:3] @ m._R
        R = m.noise(streams, self._n_ft, max(self._n_enc, 1), None, d, T, F_base, 1.0)
        # the tension noise averages over the window's updates
        G = m.tension_gain(streams)
        R = R - (1.0 - 1.0 / self._n_up) * m.noise_model.tension_std**2 * (G @ G.T)
        if d is not None:  # a slack cable's displacement is the commanded pay-out, not the shape
            live = np.ones(len(z), bool)
            live[:nc] = T > 1e-3
            slack = np.flatnonzero(~live[:nc])
            R[slack, slack] += 1e6  # uninformative rather than dropped: one layout for both fits
        # the in-plane rows in the base frame: displacements, F_x, F_z, M_y.  Two in-plane contacts
        # cannot make F_y, M_x, M_z: there an F/T bias or an out-of-plane load would decide the
        # test, not the number of contacts
        C = self._in_plane_map(streams)
        j = nc if d is not None else 0
        Rs = m._R
        self._resultant_cov = Rs.T @ R[j : j + 3, j : j + 3] @ Rs  # the measured force's, base frame
        return C @ z, C @ R @ C.T, streams, T, C

    def _in_plane_map(self, streams: tuple[str, ...]) -> np.ndarray:
        """(k, m): the base frame's in-plane rows of the blocks ``streams`` (sensor frame)."""
        nc = self.n_cables
        Rs = self.model._R  # F_sensor = Rs F_base, so F_base = Rs^T F_sensor (moments alike)
        width = {"displacement": nc, "force": 3, "moment": 3}
        m = sum(width[st] for st in streams)
        out = []
        j = 0
        for st in streams:
            if st == "displacement":
                out += [np.eye(m)[j + i] for i in range(nc)]
            else:
                for axis in (0, 2) if st == "force" else (1,):
                    r = np.zeros(m)
                    r[j : j + 3] = Rs[:, axis]
                    out.append(r)
            j += width[st]
        return np.array(out)

    def _test(self, t: float) -> TwoContactEstimate | None:
        opt = self.options
        m = self.model
        z, R, streams, T, C = self._measurement()
        F_base = (self._w[:3] / self._n_ft) @ m._R
        if np.linalg.norm(F_base) < opt.min_force_n:
            self.increment.reset()  # nothing held: the anchor is gone
            return None
        L = m.chain.length
        fresh = m.layout.pack(F_base, 0.5 * L, np.zeros(self.n_cables))
        one: FitResult | None = None
        for x0 in [fresh] if self._one_prev is None else [self._one_prev, fresh]:
            try:
                x0 = x0.copy()
                x0[1] = F_base[1]  # F_y: measured, not compared (in-plane rows only)
                one = fit_one_contact(
                    m, z, T, R, x0, streams, max_iterations=opt.max_iterations, rtol=_RTOL, rows_map=C, fixed=(1,)
                )
                break
            except InputError:  # the chain did not converge from this start
                continue
        if one is None:  # no test this window: said by the counter and by no new estimate
            self.failed_windows += 1
            self.last = None
            return None
        self._one_prev = one.p
        s_eq = float(one.p[m.layout.s_c])
        F = one.p[:3]
        starts = [] if self._two_prev is None else [self._two_prev]
        gap = MIN_SEPARATION_MM + 0.2
        for u in opt.s2_starts if self._two_prev is None else opt.s2_starts[:1]:
            s2 = u * s_eq
            s1 = min(2.0 * s_eq - s2, L)
            if s1 - s2 < gap:
                continue
            starts.append(np.concatenate([[F[0] / 2, F[2] / 2, s1, F[0] / 2, F[2] / 2, s2], one.p[m.layout.eta]]))
        two: FitResult | None = None
        for p0 in starts:
            try:
                f = fit_two_contacts(
                    self.two_model, z, T, R, p0, streams, max_iterations=opt.max_iterations, rtol=_RTOL, rows_map=C
                )
            except InputError:  # a start outside the model's reach
                continue
            if two is None or f.chi2 < two.chi2:
                two = f
        if two is None:
            self.failed_windows += 1
            self.last = None
            return None
        self._two_prev = two.p
        lam = float(one.chi2 - two.chi2)
        inc = self.increment.update(one, m.layout.s_c, self._moving(), z, R, streams, T, C)
        if inc.state == "no_anchor":  # a contact's first window: nothing held before it
            source, score = "glr", lam - opt.threshold
        else:
            source, score = "increment", inc.statistic - opt.increment_threshold
        prob = float(1.0 / (1.0 + np.exp(-np.clip(score / 2.0, -700.0, 700.0))))
        # the resultant is measured directly: the window's mean decoupled force and its noise
        cov_one = self._resultant_cov
        # the sequential pair where the increment test holds a second contact (an increment in
        # place is one contact: the pair there is the window's own two-contact fit)
        seq = inc.fit if inc.frozen else None
        pair = two if seq is None else seq
        # both contacts individually only where the fit's information pins both locations
        # (the rank test on the fit's whole information, eta included: a location along an
        # undetermined direction has an infinite bound)
        bound = crlb(pair.information)
        ident = bool(max(bound.std[2], bound.std[5]) < opt.identifiable_std_mm)
        if ident:
            p = pair.p
            forces = np.array([[p[0], 0.0, p[1]], [p[3], 0.0, p[4]]])
            s = p[[2, 5]].copy()
            cov = bound.cov[:N_THETA, :N_THETA]
            sd = bound.std[[2, 5]]
            s_int = np.column_stack([np.clip(s - 1.96 * sd, 0, L), np.clip(s + 1.96 * sd, 0, L)])
        else:
            forces = np.full((2, 3), np.nan)
            s = np.full(2, np.nan)
            cov = np.full((N_THETA, N_THETA), np.inf)
            s_int = np.array([[0.0, L], [0.0, L]])
        self.last = TwoContactEstimate(
            t=t,
            statistic=lam,
            probability=prob,
            resultant=F_base.copy(),
            resultant_cov=cov_one,
            equivalent_s_c=s_eq,
            identifiable=ident,
            forces=forces,
            s=s,
            cov=cov,
            s_interval=s_int,
            sequential=seq is not None,
            one=one,
            two=pair,
            source=source,
            increment=inc,
        )
        return self.last
