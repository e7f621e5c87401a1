"""The chain solvers: BCM statics of the whole robot in both constraint modes.

*Force-constraint mode* (:meth:`ChainModel.solve_force`): the measured cable tensions, a
contact (3-D force and ``s_c``) and the friction state give the shape, the cable lengths (and
so the encoder displacements the model predicts) and the wrench at the F/T sensor.

*Displacement-constraint mode* (:meth:`ChainModel.solve_displacement`): cable displacements
and a contact give the tensions and the shape.  A cable that would have to push goes slack
(zero tension) instead.

Both report convergence (:class:`SolveStatus`, iterations, residual) in every solution; a
solve that did not converge says so and is never silently returned as good.  The batch entry
points (:meth:`ChainModel.solve_force_batch`, :meth:`ChainModel.solve_displacement_batch`)
evaluate many states in one compiled call, for sigma points and Jacobians.

Frames: the robot base frame has z along the straight backbone and x in the bending plane,
origin on the backbone at the proximal face of channel 1.  Contact forces are given in the base
frame; the wrench is returned in the F/T sensor frame (see
:class:`~bayes_proprio.design.FTSensorMount`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._typing import BoolArray, FloatArray
from ..design import RobotDesign
from ..errors import InputError
from . import _kernel, external
from ._batch_arrays import BatchLoads, BatchOutputs, JacobianCache, SolveSettings, WarmStarts
from ._design_arrays import DISK_NORMAL as DISK_NORMAL
from ._design_arrays import design_arrays
from ._inputs import MAX_FORCE_N as MAX_FORCE_N
from ._inputs import ChainInputs, WarmStart
from ._shape import ChainShape
from .solution import ChainBatch, ChainSolution, Contact, SolveStatus

__all__ = ["ChainBatch", "ChainModel", "ChainSolution", "Contact", "SolveStatus"]

#: Tension below which a cable solved in displacement mode is reported slack [N].
SLACK_TENSION_N = 1e-6


class ChainModel(ChainInputs, ChainShape):
    """The compiled chain model of one robot design.

    Parameters
    ----------
    design : RobotDesign
    tol : float
        Residual tolerance (infinity norm of the dimensionless BCM residual; mm for the cable
        constraints in displacement mode).
    max_iterations : int
        Newton iteration limit per solve.
    max_contacts : int
        Most simultaneous contacts one state may carry.
    gravity : array_like, shape (3,), optional
        Gravitational acceleration in the base frame [m/s^2] (e.g. ``(9.80665, 0, 0)`` for a
        robot lying with x down).  It loads the disk masses (:meth:`RobotDesign.disk_masses`
        [g]) and the backbone (``material.density`` [kg/m^3]); the base wrench includes their
        weight.  Omitted: no gravity.
    disk_normal : {"full", "in_plane"}
        What a frictionless disk hole applies to the cable (see :data:`DISK_NORMAL`).

    Notes
    -----
    **Disk-normal convention.**  At an intermediate disk the cable changes direction from
    ``e_in`` to ``e_out`` and pushes on the hole with its kink force ``T (e_out - e_in)``.
    ``"full"`` (default) applies all of it: a sharp-edged frictionless hole touches the cable
    at its edge, where the contact normal bisects the two cable directions, so the whole kink
    force reaches the disk; it is also the only choice under which the cable is in equilibrium,
    so the base wrench follows from the loads at the base alone.  ``"in_plane"`` applies only
    the part in the disk plane, ``T (e_out - e_in) - (T (e_out - e_in) . t) t`` with ``t`` the
    disk normal, as Rao et al. (2021) do in their benchmark models (a hole whose wall is normal
    to the disk can push only in the disk plane); the dropped axial part is then missing from
    the chain, and the base wrench sums what the disks actually receive.  The two agree to
    within the axial kink component, which is small unless the spans bend sharply; near
    buckling (large bends under a compressive tip force) they differ visibly.

    Examples
    --------
    >>> from bayes_proprio.design import load_preset
    >>> model = ChainModel(load_preset("ncr_3p5mm"))
    >>> sol = model.solve_force([4.0, 0.2])
    >>> bool(sol.converged), sol.tip_position().round(1).tolist()  # doctest: +SKIP
    """

    def __init__(
        self,
        design: RobotDesign,
        tol: float = 1e-9,
        max_iterations: int = 60,
        max_contacts: int = 4,
        gravity: ArrayLike | None = None,
        disk_normal: str = "full",
    ) -> None:
        self.design = design
        self.max_contacts = int(max_contacts)
        self.tol = float(tol)
        self.max_iterations = int(max_iterations)
        nj = design.n_joints
        arr = self._arrays = design_arrays(design, gravity, disk_normal)
        self._el, self._ch_len, self._cab, self._mu, self._comp = arr.el, arr.ch_len, arr.cab, arr.mu, arr.comp
        self._exit, self._xi, self._bod, self._opts = arr.exit_dir, arr.xi, arr.bod, arr.opts
        self._R_sb, self._p_sb, self._rest_path = arr.R_sb, arr.p_sb, arr.rest_path
        self.n_elements = arr.n_el
        nc = design.n_cables
        self.gravity = None if gravity is None else self._opts[:3].copy()
        self.disk_normal = disk_normal
        self._no_wrench = np.zeros((1, 6))
        self.length = design.length
        self.n_cables = nc
        self.n_joints = nj
        nmax = 3 * (self.n_elements + self.max_contacts) + nc
        # Newton Jacobian kept across calls (chord / Broyden warm start); see _kernel.solve_one
        slots = 2 * (self.max_contacts + 1)  # (split elements 0..K) x (force, displacement mode)
        self._jf = np.zeros((slots, nmax, nmax))
        self._jlu = np.zeros((slots, nmax, nmax))
        self._jpiv = np.zeros((slots, nmax), np.int64)
        self._jmeta = np.zeros(slots, np.int64)
        self._jac = JacobianCache(self._jf, self._jlu, self._jpiv, self._jmeta)

    # ------------------------------------------------------------------ solves
    def _run(
        self,
        mode: int,
        T: FloatArray,
        B: int,
        F: FloatArray,
        s: FloatArray,
        e: FloatArray,
        on: BoolArray,
        sd: FloatArray,
        W: FloatArray,
        D: FloatArray,
        reuse_jacobian: bool,
        warm: WarmStart = None,
        tipw: FloatArray | None = None,
        shift_warm: bool = False,
    ) -> ChainBatch:
        nc, ne, nj = self.n_cables, self.n_elements, self.n_joints
        K = F.shape[1]
        xw, sw = self._warm_x(warm, B, K)
        out = BatchOutputs.zeros(B, ne, nc, nj, K)
        if tipw is None:
            tipw = self._no_wrench
        extra = self._opts[external.OPT_ACTIVE] > 0.5 or (tipw is not self._no_wrench and bool(np.any(tipw)))
        xl = np.zeros((ne + K, 3)) if extra else None
        jac = self._jac if reuse_jacobian else self._jac._replace(valid=np.zeros_like(self._jmeta))
        _kernel.solve_batch(
            self._arrays,
            BatchLoads(T, e, F, s, on, sd, D, tipw),
            WarmStarts(W, xw, sw),
            jac,
            out,
            xl,
            SolveSettings(mode, self.tol, self.max_iterations, reuse_jacobian, shift_warm),
        )
        out_cab, out_status = out.cables, out.status
        if mode == 1:
            # the complementarity solve leaves a slack cable at T ~ tol; report it as exactly slack
            out_cab[:, :, 0][out_cab[:, :, 0] < SLACK_TENSION_N] = 0.0
        return ChainBatch(
            model=self,
            q=out.q,
            tensions=out_cab[:, :, 0],
            span_tensions=out.span_tensions,
            cable_lengths=out_cab[:, :, 1],
            displacements=out_cab[:, :, 2],
            stretch=out_cab[:, :, 3],
            wrench=out.wrench,
            contact_points=out.contact_points[:, :, :3],
            theta_c=out.contact_points[:, :, 3],
            status=out_status[:, 0].astype(np.int64),
            iterations=out_status[:, 1].astype(np.int64),
            residual=out_status[:, 2],
            jacobian_evaluations=out_status[:, 3].astype(np.int64),
            bcm_in_range=out_status[:, 4] > 0.5,
            call_unknowns=out.unknowns,
            call_layout=out.n_call,
            contact_body=out.contact_body,
            contact_zl=out.contact_zl,
            layout_signature=out.signature,
            tip=out.tip,
            inputs=dict(mode=mode, force=F, s_c=s, eta=e, in_contact=on, side=sd, displacements=D, tip_wrench=tipw),
        )

    def with_design(self, design: RobotDesign) -> ChainModel:
        """A model of ``design`` with this one's solver settings (tolerance, iteration limit,
        contacts), e.g. after a calibration changed the offsets."""
        return ChainModel(
            design,
            tol=self.tol,
            max_iterations=self.max_iterations,
            max_contacts=self.max_contacts,
            gravity=self.gravity,
            disk_normal=self.disk_normal,
        )

    def solve_force_batch(
        self,
        tensions: ArrayLike,
        force: ArrayLike | None = None,
        s_c: ArrayLike | None = None,
        eta: ArrayLike | None = None,
        in_contact: ArrayLike | None = None,
        side: ArrayLike | None = None,
        warm: WarmStart = None,
        reuse_jacobian: bool = True,
        tip_force: ArrayLike | None = None,
        tip_moment: ArrayLike | None = None,
    ) -> ChainBatch:
        """Force-constraint mode for a batch of states.

        Parameters
        ----------
        tensions : array_like, shape (B, n_cab) or (n_cab,)
            Measured cable tensions at the base [N]; a negative value means a slack cable (0).
        force : array_like, shape (B, 3) or (3,), optional
            Contact force in the base frame [N].  Omitted: no contact.
        s_c : array_like, shape (B,) or scalar, optional
            Contact location [mm] in ``[0, length]``.
        eta : array_like, shape (B, n_cab) or (n_cab,), optional
            Friction state in ``[-1, 1]`` (default ``+1``, all cables being pulled in).
        in_contact : array_like of bool, shape (B,), optional
            Whether the contact acts (default: where the force is non-zero).
        side : +1 or -1, or array (B,)
            Surface side of the contact point (see :class:`Contact`).
        warm : ChainSolution, ChainBatch or array_like (n_el, 3) or (B, n_el, 3), optional
            Warm start: a previous solution (exact restart of its unknowns when the contacts sit
            on the same bodies) or its ``q``.
        reuse_jacobian : bool
            Carry the Newton Jacobian from one entry to the next (chord method).
        tip_force : array_like, shape (B, 3) or (3,), optional
            External force at the robot tip [N], base frame (a dead load on the backbone at the
            end of the tip channel).  Its y part only enters the base wrench.
        tip_moment : array_like, shape (B, 3) or (3,), optional
            External moment at the tip [N*mm], base frame; ``M_y`` bends the robot, ``M_x`` and
            ``M_z`` only enter the base wrench.

        Returns
        -------
        ChainBatch
        """
        T, B, F, s, e, on, sd, W = self._inputs(tensions, "tensions", force, s_c, eta, in_contact, side, warm)
        tipw = self._tip_wrench(tip_force, tip_moment, B)
        return self._run(0, T, B, F, s, e, on, sd, W, T, reuse_jacobian, warm, tipw)

    def solve_force_arrays(
        self,
        tensions: FloatArray,
        force: FloatArray,
        s_c: FloatArray,
        eta: FloatArray,
        in_contact: BoolArray,
        side: float,
        warm: WarmStart = None,
        reuse_jacobian: bool = True,
        shift_warm: bool = False,
    ) -> ChainBatch:
        """Force mode for ready-made arrays of one contact per state: the estimators' hot path.

        Shapes are not broadcast: ``tensions`` (B, n_cab), ``force`` (B, 3), ``s_c`` (B,),
        ``eta`` (B, n_cab), ``in_contact`` (B,) bool; values are still checked (finite, in
        range), as in :meth:`solve_force_batch`; ``reuse_jacobian=False`` makes a retry truly cold.

        ``shift_warm`` (with ``warm`` a batch of as many entries): entry 0 is solved first from
        its warm solution, and every other entry starts from its own warm solution moved by as
        much as entry 0's moved, ``x_b + (x_0^{new} - x_0)``: a batch whose entries move together
        (sigma points around their mean, the mean first) starts each entry about as close as the
        mean's own warm start, which halves the chord iterations of a filter update
        (tests/test_chain_warm.py).  The solutions meet the same tolerance either way.
        """
        B = tensions.shape[0]
        if (
            tensions.shape != (B, self.n_cables)
            or force.shape != (B, 3)
            or s_c.shape != (B,)
            or eta.shape != (B, self.n_cables)
            or in_contact.shape != (B,)
        ):
            return self.solve_force_batch(tensions, force, s_c, eta, in_contact, side, warm, reuse_jacobian)
        T = np.ascontiguousarray(tensions, dtype=float)
        F = np.ascontiguousarray(force, dtype=float).reshape(B, 1, 3)
        s = np.ascontiguousarray(s_c, dtype=float).reshape(B, 1)
        e = np.ascontiguousarray(eta, dtype=float)
        on = np.ascontiguousarray(in_contact, dtype=bool).reshape(B, 1)
        sd = np.full((B, 1), float(side))
        W = self._warm_q(warm, B)
        code, b, c, k = _kernel.check_inputs(T, F, s, e, sd, W, self.length, MAX_FORCE_N)
        if code:
            raise InputError(self._input_message(code, b, c, k, "tensions", "N", T, F, s, e, sd))
        return self._run(0, T, B, F, s, e, on, sd, W, T, reuse_jacobian, warm, shift_warm=shift_warm)

    def solve_displacement_batch(
        self,
        displacements: ArrayLike,
        force: ArrayLike | None = None,
        s_c: ArrayLike | None = None,
        eta: ArrayLike | None = None,
        in_contact: ArrayLike | None = None,
        side: ArrayLike | None = None,
        warm: WarmStart = None,
        tension_guess: ArrayLike | None = None,
        reuse_jacobian: bool = True,
        tip_force: ArrayLike | None = None,
        tip_moment: ArrayLike | None = None,
    ) -> ChainBatch:
        """Displacement-constraint mode for a batch of states.

        Parameters
        ----------
        displacements : array_like, shape (B, n_cab) or (n_cab,)
            Cable displacement, pulled in positive [mm].
        tension_guess : array_like, shape (B, n_cab) or (n_cab,), optional
            Initial tensions [N] (default 1 N each).

        Other parameters are those of :meth:`solve_force_batch`.
        """
        Dm, B, F, s, e, on, sd, W = self._inputs(
            displacements, "displacements", force, s_c, eta, in_contact, side, warm
        )
        self._check_displacements(Dm)
        tipw = self._tip_wrench(tip_force, tip_moment, B)
        return self._run(
            1, self._tension_guess(tension_guess, B), B, F, s, e, on, sd, W, Dm, reuse_jacobian, warm, tipw
        )

    def solve_force(
        self,
        tensions: ArrayLike,
        contact: Contact | Sequence[Contact] | None = None,
        eta: ArrayLike | None = None,
        warm: WarmStart = None,
        tip_force: ArrayLike | None = None,
        tip_moment: ArrayLike | None = None,
    ) -> ChainSolution:
        """Force-constraint mode for one state with zero, one or several contacts.

        Parameters
        ----------
        tensions : array_like, shape (n_cab,)
            Measured cable tensions [N] (negative: slack).
        contact : Contact or sequence of Contact, optional
        eta : array_like, shape (n_cab,), optional
            Friction state in [-1, 1] (default +1).
        warm : ChainSolution or array_like (n_el, 3), optional
            A previous solution (or its ``q``) to start from.
        tip_force : array_like, shape (3,), optional
            External tip force [N], base frame (see :meth:`solve_force_batch`).
        tip_moment : array_like, shape (3,), optional
            External tip moment [N*mm], base frame.
        """
        X, F, s, e, on, sd, W = self._single(tensions, "tensions", contact, eta, warm)
        tipw = None if tip_force is None and tip_moment is None else self._tip_wrench(tip_force, tip_moment, 1)
        return self._run(0, X, 1, F, s, e, on, sd, W, X, True, warm, tipw)[0]

    def solve_displacement(
        self,
        displacements: ArrayLike,
        contact: Contact | Sequence[Contact] | None = None,
        eta: ArrayLike | None = None,
        warm: WarmStart = None,
        tension_guess: ArrayLike | None = None,
        tip_force: ArrayLike | None = None,
        tip_moment: ArrayLike | None = None,
    ) -> ChainSolution:
        """Displacement-constraint mode for one state; see :meth:`solve_displacement_batch`
        (``tip_force`` [N] and ``tip_moment`` [N*mm], base frame, as in :meth:`solve_force`)."""
        D, F, s, e, on, sd, W = self._single(displacements, "displacements", contact, eta, warm)
        self._check_displacements(D)
        tipw = None if tip_force is None and tip_moment is None else self._tip_wrench(tip_force, tip_moment, 1)
        return self._run(1, self._tension_guess(tension_guess, 1), 1, F, s, e, on, sd, W, D, True, warm, tipw)[0]
