r"""The increment test: does a new load sit where the held contact is, or elsewhere?

One static hold cannot tell two contacts from their equivalent single point
(``docs/two-contacts.md``), but a load that *appears while another is held* can be located by
itself: the held contact (the *anchor*, the single-contact fit of a window before the change)
is known from before, and the change is one contact.  The test compares the increment's
location with the anchor's,

.. math::  d^2 = \frac{(\hat s_\Delta - \hat s_a)^2}{e^T P e + (\sigma_M / |F_a|)^2}, \qquad
    e = \partial (s_\Delta - s_a) / \partial p,

``s_Delta`` the increment's location and ``s_a`` the anchor's in the sequential two-contact fit
(:func:`~.contact_fit.fit_two_contacts` with the anchor's fit as a Gaussian prior on one
contact), ``P`` that fit's covariance (the window's noise ``R`` with the design's model-error
terms of :class:`~.measurement.NoiseModel`, counted once per window, and the anchor's own
covariance through the prior), and ``sigma_M`` [N*mm] an allowance for a constant bias of the
decoupled contact moment (the cable offsets' error times the tension, the F/T's own bias): it
moves the anchor's fitted location by ``b / |F_a|`` (``|F_a|`` the anchor's in-plane force),
while the increment, fitted beside the anchor in the same window, carries the same bias and
cancels it.  A contact that grew or shrank in place (``weight_steps``) gives
``d^2`` of order one (the fit keeps two contacts :data:`~.two_contact.MIN_SEPARATION_MM`
apart, so an in-place increment sits at that gap from the anchor); a second contact elsewhere
gives ``d^2`` of order ``(Delta s / sd)^2``.

The anchor's life (the history the test rests on):

* no increment (``|Delta F| < change_n``, in-plane resultant [N] against the anchor's): the
  anchor follows the current window, so slow changes of one contact never accumulate;
* an increment at a hold: tested; ``d^2 < in_place_d2`` (one contact changed in place) moves
  the anchor to the current window, otherwise the anchor is *frozen*: the two-contact state
  lasts while the resultant differs from the anchor's, every held window re-testing the
  increment against the same anchor, until the resultant returns to it (the second contact
  left) or the contact ends (:meth:`IncrementTest.reset`);
* the robot moving (the caller's motion test: every cable's displacement moved by more than
  ``motion_mm`` within the window, :meth:`~.multicontact.TwoContactDetector.add`; an actuator
  moved, which moves every cable, while a load at a hold moves only the force-controlled ones,
  and a window that is steady after a load step is tested at once): no test, since the model
  error of a changing shape is not the one the anchor was fitted with.  An unfrozen anchor
  follows the window (a contact that slides along an obstacle, ``active_contact``, or a band
  stretched by the bending, ``force_3d``), a frozen one stays and the last statistic is
  carried; an anchor taken while the robot moved is replaced, untested, by the first still
  window (a moving window's mean mixes shapes and loads).  A second contact that appears
  during motion is therefore absorbed into the anchor and never seen (stated in
  ``docs/two-contacts.md``).

A weight moved to a new place goes through contact-off (the estimator's contact test resets
the detector) or, if the gap is shorter than the contact test, leaves the in-plane resultant
unchanged: no increment, the anchor follows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from .contact_fit import FitResult, fit_two_contacts
from .two_contact import MIN_SEPARATION_MM, TwoContactModel

__all__ = ["IncrementOutcome", "IncrementTest"]

#: Relative decrease of the cost at which the sequential fit stops.
_RTOL = 1e-4


@dataclass(frozen=True)
class IncrementOutcome:
    """One window's outcome of :class:`IncrementTest`.

    Attributes
    ----------
    state : str
        ``"no_anchor"`` (the first window of a contact: nothing to compare with), ``"anchor"``
        (no increment; the anchor follows), ``"motion"`` (the robot moved; no test),
        ``"tested"`` (an increment at a hold, tested), ``"failed"`` (the sequential fit did not
        converge; the last statistic carried).
    statistic : float
        ``d^2`` [-]: this window's (``"tested"``), the last test's while the anchor is frozen,
        0 without an increment, NaN with no anchor.
    frozen : bool
        The anchor is held while an increment exists (a second contact is being tested).
    fit : FitResult or None
        The sequential fit ``[F1x, F1z, s1, F2x, F2z, s2, eta]`` (``"tested"`` only).
    known_contact : int
        Which contact of ``fit`` is the anchor (0 distal, 1 proximal).
    s_increment, s_anchor, sd : float
        The increment's and the anchor's location [mm] in the fit and the standard deviation
        of their difference [mm] (NaN unless ``"tested"``).
    """

    state: str
    statistic: float
    frozen: bool
    fit: FitResult | None = None
    known_contact: int = 0
    s_increment: float = float("nan")
    s_anchor: float = float("nan")
    sd: float = float("nan")


class IncrementTest:
    """The anchor and the test of a load increment against it (module docstring).

    Parameters
    ----------
    model : TwoContactModel
        The two-contact model of the estimator's measurement model.
    change_n : float
        In-plane resultant change [N] that makes an increment.
    in_place_d2 : float
        ``d^2`` under which an increment is one contact changing in place (the anchor follows).
    moment_bias_nmm : float
        ``sigma_M`` [N*mm], the allowance for a constant bias of the decoupled moment.
    max_iterations : int
        Levenberg-Marquardt iterations of the sequential fit.
    """

    def __init__(
        self,
        model: TwoContactModel,
        change_n: float,
        in_place_d2: float,
        moment_bias_nmm: float,
        max_iterations: int,
    ):
        for name, v in (("change_n", change_n), ("in_place_d2", in_place_d2)):
            if not np.isfinite(v) or v <= 0:
                raise InputError(f"IncrementTest {name} = {v!r} must be a positive number")
        if not np.isfinite(moment_bias_nmm) or moment_bias_nmm < 0:
            raise InputError(f"IncrementTest moment_bias_nmm = {moment_bias_nmm!r} must be a number >= 0 [N*mm]")
        self.moment_bias_nmm = float(moment_bias_nmm)
        self.model = model
        self.change_n = float(change_n)
        self.in_place_d2 = float(in_place_d2)
        self.max_iterations = int(max_iterations)
        self.reset()

    def reset(self) -> None:
        """Forget the anchor (the contact ended)."""
        self.anchor: tuple[np.ndarray, np.ndarray] | None = None  # [Fx, Fz, s] [N, N, mm], covariance
        self.frozen = False
        self._last = 0.0
        self._anchor_moving = False  # the anchor comes from a window in motion

    def _set_anchor(self, cur: np.ndarray, cov: np.ndarray, moving: bool) -> None:
        # a fit stopped by its iteration limit still gives the anchor: its parameters and their
        # covariance are what the next window's prior needs (its chi2 is not used)
        if np.all(np.diag(cov) > 0) and np.isfinite(cov).all() and np.isfinite(cur).all():
            self.anchor = (cur, cov)
            self._anchor_moving = moving
        self.frozen = False
        self._last = 0.0

    def update(
        self,
        one: FitResult,
        s_index: int,
        moving: bool,
        z: np.ndarray,
        R: np.ndarray,
        streams: tuple[str, ...],
        tensions: np.ndarray,
        rows_map: np.ndarray,
    ) -> IncrementOutcome:
        """One window: ``one`` its single-contact fit (``s_index`` the location's index in it),
        ``moving`` whether the robot moved during it, ``z``, ``R``, ``streams``, ``tensions``, ``rows_map`` the
        window's measurement as the fits take it (:func:`~.contact_fit.fit_two_contacts`)."""
        idx = [0, 2, s_index]
        cur = one.p[idx]
        cov = one.cov[np.ix_(idx, idx)]
        if self.anchor is None:
            self._set_anchor(cur, cov, moving)
            return IncrementOutcome("no_anchor", float("nan"), False)
        am, ac = self.anchor
        dF = cur[:2] - am[:2]
        if np.linalg.norm(dF) < self.change_n or (self._anchor_moving and not moving and not self.frozen):
            self._set_anchor(cur, cov, moving)  # nothing changed, the second contact left, or the robot stopped
            return IncrementOutcome("anchor", 0.0, False)
        if moving:
            if not self.frozen:
                self._set_anchor(cur, cov, moving)
            return IncrementOutcome("motion", self._last, self.frozen)
        seq = self._sequential_fit(cur, one.p[s_index + 1 :], z, R, streams, tensions, rows_map)
        if seq is None:
            return IncrementOutcome("failed", self._last, self.frozen)
        fit, known = seq
        i_known, i_new = (2, 5) if known == 0 else (5, 2)
        e = np.zeros(fit.p.size)
        e[i_new], e[i_known] = 1.0, -1.0
        var = float(e @ fit.cov @ e) + (self.moment_bias_nmm / max(float(np.linalg.norm(am[:2])), 1e-9)) ** 2
        gap = float(fit.p[i_new] - fit.p[i_known])
        if not (np.isfinite(var) and var > 0):
            return IncrementOutcome("failed", self._last, self.frozen)
        d2 = gap**2 / var
        out = IncrementOutcome(
            "tested",
            d2,
            d2 >= self.in_place_d2,
            fit,
            known,
            float(fit.p[i_new]),
            float(fit.p[i_known]),
            float(np.sqrt(var)),
        )
        if d2 < self.in_place_d2:
            self._set_anchor(cur, cov, moving)  # one contact that grew or shrank in place
        else:
            self.frozen = True
            self._last = d2
        return out

    def _sequential_fit(
        self,
        cur: np.ndarray,
        eta: np.ndarray,
        z: np.ndarray,
        R: np.ndarray,
        streams: tuple[str, ...],
        tensions: np.ndarray,
        rows_map: np.ndarray,
    ) -> tuple[FitResult, int] | None:
        """The two-contact fit with the anchor as a known contact (its fit's covariance as the
        prior), the new contact started where the added moment puts it."""
        if self.anchor is None:
            return None
        am, ac = self.anchor
        model = self.model
        dF = cur[:2] - am[:2]
        L = model.chain.length
        s_new = float(
            np.clip((np.linalg.norm(cur[:2]) * cur[2] - np.linalg.norm(am[:2]) * am[2]) / np.linalg.norm(dF), 0.0, L)
        )
        gap = MIN_SEPARATION_MM + 0.2
        known = 1 if s_new > am[2] else 0  # the anchor is the distal contact unless the new one lies beyond it
        s_new = max(s_new, am[2] + gap) if known == 1 else min(s_new, am[2] - gap)
        if not (0.0 <= s_new <= L):
            # no room on that side: start on the other
            known = 1 - known
            s_new = am[2] + gap if known == 1 else am[2] - gap
            if not (0.0 <= s_new <= L):
                return None
        first, second = (am, np.r_[dF, s_new]) if known == 0 else (np.r_[dF, s_new], am)
        p0 = np.concatenate([first, second, eta])
        try:
            fit = fit_two_contacts(
                model,
                z,
                tensions,
                R,
                p0,
                streams,
                max_iterations=self.max_iterations,
                rtol=_RTOL,
                known=am,
                known_cov=ac,
                known_contact=known,
                rows_map=rows_map,
            )
        except InputError:
            return None
        return fit, known
