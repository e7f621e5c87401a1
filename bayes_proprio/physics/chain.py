"""The exact chain's step: Newton on the multiple-shooting residual, with friction history.

:class:`ExactChain` keeps, between steps, the friction state ``z`` of every cable edge, the
unstretched cable material distal of every edge (whose decrease over a step is that edge's
sliding toward the motor), the slack flags and the last shape (the warm start).  One
:meth:`ExactChain.step`:

1. builds the loads (self-weight lumped per segment, body loads on the surface, weights, tip
   loads, obstacles at their current contact point ``s_c``, bands) and the bodies (a zero-length
   node wherever a load lies inside a flexure);
2. solves ``r(u) = 0`` (:mod:`._kernel`) by Newton with a forward-difference Jacobian and a
   backtracking line search (a rejected trial point is retried with its friction states settled
   onto their Dahl law: ``_Problem.settle_friction`` in :mod:`.problem`), to
   ``max|r| <= params.tol`` (mm, rad, 1: see the kernel), each edge's Dahl law on a fixed sliding
   branch (the last step's direction); edges whose solved sliding has the other sign are
   flipped and the step solved again, until every edge's branch
   matches its sliding (the law is piecewise smooth, this keeps Newton on smooth pieces);
3. solves each obstacle's contact point ``s_c`` with the shape (an unknown of the Newton system:
   the foot of the perpendicular from the obstacle to the backbone, ``(o - p(s_c)) . t(s_c) = 0``)
   and, when ``s_c`` leaves the channel or flexure interval it was put on, re-solves with the
   node moved there;
4. lets a displacement-controlled cable that would need a negative tension go slack (tension 0)
   and takes it up again once the command pulls in more than its zero-tension path;
5. checks whole-chain equilibrium: the base wrench from the elastica (interval 0's force and
   moment plus the loads on the clamped channel) against the free-body sum of every external
   load at the integrated shape's positions; a mismatch above ``1e3 * tol`` (N, N*mm) fails.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._typing import BoolArray, FloatArray
from ..errors import BayesProprioError, InputError
from ._topology import Topology, build_topology, check_s, flexure_nodes, reference_material, self_weight
from .loads import BodyLoad, HangingWeight, Load, PointObstacle, TipBand, TipLoad
from .params import ChainParams
from .problem import _FixedLoad, _History, _ObstacleSlot, _Problem
from .state import ExactState

__all__ = ["ExactChain", "ExactState", "PhysicsConvergenceError"]

#: Edge sliding below this is no sliding [mm] (branch checks of the Dahl law).
_SLIDE_EPS = 1e-13
#: Rounds of flipping edges to their other sliding branch in one solve.
_MAX_BRANCH_ROUNDS = 12


class PhysicsConvergenceError(BayesProprioError, RuntimeError):
    """The exact chain did not reach its tolerance; ``.state`` holds the unconverged state."""

    def __init__(self, message: str, state: ExactState | None = None) -> None:
        super().__init__(message)
        self.state = state


class ExactChain:
    """Quasi-static exact chain with friction history (see the module docstring).

    Parameters
    ----------
    params : ChainParams
    raise_on_failure : bool
        Raise :class:`PhysicsConvergenceError` when a step does not converge (default); else
        return the state with ``converged = False`` and keep the previous friction history.

    Attributes
    ----------
    reference : ExactState
        The reference state (both cables at the pretension, no loads, no friction, under
        ``params.gravity``): the encoders read 0 there, and its ``base_wrench`` is the F/T tare.
    """

    _u: FloatArray | None
    _topo_key: tuple[float, ...] | None
    #: the last Jacobian, by (nodes, unknowns, slack cables, pinned obstacles); None after
    #: the sliding branches kept flipping
    _jac: dict[tuple[object, ...], FloatArray | None]

    def __init__(self, params: ChainParams, raise_on_failure: bool = True) -> None:
        if not isinstance(params, ChainParams):
            raise InputError(f"params must be a ChainParams, got {type(params).__name__}")
        self.params = params
        self.raise_on_failure = raise_on_failure
        self._lam0, self._lamref = self._reference()
        self.reset()

    def _reference(self) -> tuple[FloatArray, FloatArray]:
        """Cable material in the reference state: both cables force-controlled at the pretension, no
        loads, frictionless (uniform tension), under ``params.gravity`` (the rig zeroes its
        encoders with gravity on): straight but for the self-weight sag and the cables' axial
        compression.  Encoders read 0 there."""
        p = self.params
        nc = p.n_cables
        p_ref = dataclasses.replace(p, control=("force",) * nc, edge_mu=np.zeros_like(p.edge_mu))
        lam0, lamref0 = reference_material(p)
        s = np.array([0.0, p.length])
        hist = _History(
            z=np.zeros_like(p.edge_mu),
            lam=lam0,
            slack=np.zeros(nc, bool),
            s=s,
            xzt=np.array([[0.0, 0.0, 0.0], [0.0, p.length, 0.0]]),
            tension=np.full(nc, p.pretension),
            sig=np.ones_like(p.edge_mu),
        )
        topo = build_topology(p_ref, ())
        fixed = [(b, a, f, 0.0) for b, a, f in self_weight(p_ref, topo, p_ref.gravity)]
        prob = _Problem(p_ref, topo, hist, lamref0, np.full(nc, p.pretension), np.zeros(nc, bool), fixed, [], [])
        u, res, _, _ = prob.newton(prob.guess(), p.tol, p.max_iter)
        if not res <= p.tol:
            raise PhysicsConvergenceError(
                f"the reference state (straight, pretension {p.pretension} N) did not converge: residual {res:.3g}"
            )
        prob.u, prob.residual, prob.iterations, prob.converged = u, res, 0, True
        self.reference = ExactState.from_problem(prob, p_ref, [], [], [], 0)
        lam = prob.out["lam"].copy()
        return lam, p.cable_free_length / (1.0 + p.pretension / p.cable_EA) + lam[:, 0]

    def reset(self, z0: ArrayLike = 0.0) -> ExactChain:
        """Back to the reference state: straight, both cables at the pretension, ``z = z0``."""
        p = self.params
        z = np.broadcast_to(np.asarray(z0, float), (p.n_cables, 2 * p.n_joints)).copy()
        if np.any(np.abs(z) > 1):
            raise InputError(f"z0 must lie in [-1, 1], got {z0!r}")
        s = np.array([0.0, p.length])
        xzt = np.array([[0.0, 0.0, 0.0], [0.0, p.length, 0.0]])
        self._hist = _History(
            z=z,
            lam=self._lam0.copy(),
            slack=np.zeros(p.n_cables, bool),
            s=s,
            xzt=xzt,
            tension=np.full(p.n_cables, p.pretension),
            sig=np.ones_like(z),
        )
        self._u = None
        self._topo_key = None
        self._jac = {}
        return self

    # ------------------------------------------------------------------------------------
    def _check_command(self, command: ArrayLike) -> FloatArray:
        p = self.params
        cmd = np.asarray(command, float).reshape(-1)
        if cmd.shape != (p.n_cables,) or not np.all(np.isfinite(cmd)):
            raise InputError(
                f"command must give one finite value per cable ({p.n_cables}): mm reeled in for "
                f"'displacement' cables, N for 'force' cables ({p.control}); got {command!r}"
            )
        for c in range(p.n_cables):
            if p.control[c] == "force" and cmd[c] < 0:
                raise InputError(f"command[{c}] = {cmd[c]} N: a force-controlled cable needs a tension >= 0")
        return cmd

    def _fixed_loads(self, loads: Sequence[Load], g: FloatArray, topo: Topology) -> list[_FixedLoad]:
        p, R = self.params, self.params.outer_radius
        fixed: list[_FixedLoad] = [(b, a, f, 0.0) for b, a, f in self_weight(p, topo, g)]
        for ld in loads:
            if isinstance(ld, BodyLoad):
                b, a = topo.locate(ld.s)
                fixed.append((b, a, np.array(ld.force), R))
            elif isinstance(ld, HangingWeight):
                b, a = topo.locate(ld.s)
                fixed.append((b, a, ld.mass_g * 1e-6 * g, R))
            elif isinstance(ld, TipLoad):
                b = topo.n_bodies - 1
                fixed.append((b, topo.body_len[b], np.array(ld.force), 0.0))
        return fixed

    def _s_guess(self, j: int, ob: PointObstacle) -> float:
        h = self._hist
        if j in h.s_c:
            return h.s_c[j]
        if ob.s_guess is not None:
            return float(np.clip(ob.s_guess, 0.0, self.params.length))
        d = (h.xzt[:, 0] - ob.point[0]) ** 2 + (h.xzt[:, 1] - ob.point[2]) ** 2
        return float(h.s[int(np.argmin(d))]) if len(h.s) > 2 else float(np.clip(ob.point[2], 0, self.params.length))

    def step(self, command: ArrayLike, loads: Iterable[Load] = (), gravity: ArrayLike | None = None) -> ExactState:
        """One quasi-static step to ``command`` under ``loads``; advances the friction history.

        Parameters
        ----------
        command : sequence of float, shape (n_cables,)
            mm reeled in since the reference state for ``"displacement"`` cables, N for ``"force"``.
        loads : sequence of BodyLoad, HangingWeight, TipLoad, PointObstacle, TipBand
        gravity : 3-vector, optional
            [mm/s^2], world axes; default ``params.gravity``.

        Raises
        ------
        InputError
            A command, load or gravity out of range.
        PhysicsConvergenceError
            The step did not reach ``params.tol`` or failed the equilibrium check (unless the
            chain was built with ``raise_on_failure=False``).
        """
        p = self.params
        cmd = self._check_command(command)
        g = p.gravity if gravity is None else np.asarray(gravity, float)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise InputError(f"gravity must be a finite 3-vector in mm/s^2, got {gravity!r}")
        load_list = list(loads)
        for ld in load_list:
            if not isinstance(ld, (BodyLoad, HangingWeight, TipLoad, PointObstacle, TipBand)):
                raise InputError(f"unknown load {ld!r}; use BodyLoad, HangingWeight, TipLoad, PointObstacle or TipBand")
            if isinstance(ld, (BodyLoad, HangingWeight)):
                check_s(ld.s, p, type(ld).__name__)
        obst = [ld for ld in load_list if isinstance(ld, PointObstacle)]
        bands = [ld for ld in load_list if isinstance(ld, TipBand)]
        s_c = [self._s_guess(j, ob) for j, ob in enumerate(obst)]
        pinned = [s <= 0.0 or s >= p.length for s in s_c]
        slack = self._hist.slack.copy()
        total_it = 0
        for _outer in range(20):
            prob = self._solve(cmd, load_list, g, obst, bands, s_c, pinned, slack)
            total_it += prob.iterations
            inside = prob.s_c_inside()
            s_c = [float(np.clip(s, 0.0, p.length)) for s in prob.s_c()]
            for j in range(len(obst)):
                # past an end of the robot the closest backbone point is that end: pin s_c there
                # until the foot of the perpendicular comes back onto the robot
                if not pinned[j] and s_c[j] in (0.0, p.length):
                    pinned[j], inside = True, False
                elif pinned[j]:
                    g_foot = prob.foot_residual(j)
                    if (s_c[j] == p.length and g_foot < 0) or (s_c[j] == 0.0 and g_foot > 0):
                        pinned[j], inside = False, False
                        s_c[j] = float(np.clip(s_c[j] + g_foot, 0.0, p.length))
            changed = self._update_slack(prob, cmd, slack)
            if (inside and not changed) or not prob.converged:
                break
        else:
            prob.converged = False
        state = ExactState.from_problem(prob, p, obst, s_c, load_list, total_it)
        if not state.converged:
            if self.raise_on_failure:
                raise PhysicsConvergenceError(
                    f"exact chain did not converge: residual {state.residual:.3g} (tol {p.tol:g}; mm, rad, 1), "
                    f"equilibrium error {state.equilibrium_error:.3g} (N, N*mm); command {cmd.tolist()}",
                    state,
                )
            return state
        h = self._hist
        h.z = prob.out["zd"].copy()
        h.lam = prob.out["lam"].copy()
        h.slack = slack
        h.s, h.xzt = state.s.copy(), np.column_stack([state.points[:, 0], state.points[:, 2], state.theta])
        h.tension = state.motor_tension.copy()
        moved = np.abs(prob.out["dx"]) > _SLIDE_EPS
        h.sig = np.where(moved, np.sign(prob.out["dx"]), prob.sig)
        h.s_c = {j: s for j, s in enumerate(s_c)}
        self._u = prob.u
        self._topo_key = prob.topo.nodes
        return state

    # ------------------------------------------------------------------------------------
    def _solve(
        self,
        cmd: FloatArray,
        loads: Sequence[Load],
        g: FloatArray,
        obst: Sequence[PointObstacle],
        bands: Sequence[TipBand],
        s_c: Sequence[float],
        pinned: Sequence[bool],
        slack: BoolArray,
    ) -> _Problem:
        p = self.params
        load_s = [ld.s for ld in loads if isinstance(ld, (BodyLoad, HangingWeight))] + list(s_c)
        nodes = flexure_nodes(p, load_s)
        topo = build_topology(p, nodes)
        fixed = self._fixed_loads(loads, g, topo)
        ob: list[_ObstacleSlot] = [
            (*topo.locate(s), o.point, o.stiffness, s, pin) for s, o, pin in zip(s_c, obst, pinned)
        ]
        prob = _Problem(p, topo, self._hist, self._lamref, cmd, slack, fixed, ob, bands)
        if self._u is not None and self._topo_key == nodes and len(self._u) == prob.nu:
            u0 = self._u.copy()
        else:
            u0 = prob.guess()
        key = (nodes, prob.nu, tuple(slack), tuple(pinned))
        J = self._jac.get(key)
        it = 0
        for _branch in range(_MAX_BRANCH_ROUNDS):
            u, res, k, J = prob.newton(u0, p.tol, p.max_iter, J)
            it += k
            if res > p.tol:  # retry once from the plain interpolated guess with a fresh Jacobian
                u, res, k, J = prob.newton(prob.guess(), p.tol, p.max_iter)
                it += k
            wrong = prob.sig * prob.out["dx"] < -_SLIDE_EPS
            if not wrong.any():
                break
            prob.sig[wrong] *= -1.0  # these edges slide the other way: solve on their other branch
            u0, J = (u if res <= p.tol else prob.guess()), None
        else:
            res = max(res, 1.0)  # branches kept flipping: report failure
        self._jac = {key: J}
        prob.u, prob.residual, prob.iterations = u, res, it
        prob.converged = bool(res <= p.tol)
        self._u, self._topo_key = u, nodes
        return prob

    def _update_slack(self, prob: _Problem, cmd: FloatArray, slack: BoolArray) -> bool:
        """Slack a displacement-controlled cable needing T < 0; take it up when pulled past its path."""
        p, changed = self.params, False
        for c in range(p.n_cables):
            if p.control[c] != "displacement":
                continue
            if not slack[c] and prob.out["Tm"][c] < 0.0:
                slack[c], changed = True, True
            elif slack[c] and cmd[c] > prob.out["disp"][c]:
                slack[c], changed = False, True
        return changed
