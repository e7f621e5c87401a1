"""The typed containers a batched chain solve is handed (private; :func:`._kernel.solve_batch`).

The kernel takes the design's arrays (:class:`~._design_arrays.DesignArrays`, built once per
model), the per-call loads (:class:`BatchLoads`), the warm starts (:class:`WarmStarts`), the
Newton Jacobians kept across calls (:class:`JacobianCache`), the output buffers
(:class:`BatchOutputs`) and the solver's settings (:class:`SolveSettings`), each a
``NamedTuple`` that numba reads field by field.  Shapes: ``B`` entries, ``K`` contacts each,
``n_el`` design elements, ``n_cab`` cables, ``n_j`` joints, ``n_max = 3 (n_el + K) + n_cab``
unknowns at most; float64 unless said otherwise, all C-contiguous.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .._typing import BoolArray, FloatArray, IntArray

__all__ = ["BatchLoads", "BatchOutputs", "JacobianCache", "SolveSettings", "WarmStarts"]


class BatchLoads(NamedTuple):
    """What each entry is solved under.

    Attributes
    ----------
    tensions : (B, n_cab)  measured cable tensions [N] (force mode) or the initial tension guess
        (displacement mode)
    eta : (B, n_cab)  friction states in [-1, 1]
    force : (B, K, 3)  contact forces [N], base frame
    s_c : (B, K)  contact locations [mm]
    in_contact : (B, K) bool  which contacts act
    side : (B, K)  surface side of each contact (+1 or -1)
    displacements : (B, n_cab)  cable displacements to meet [mm] (displacement mode)
    tip_wrench : (B, 6) or (1, 6)  external tip force [N] and moment [N*mm], base frame (one
        row: the same for every entry)
    """

    tensions: FloatArray
    eta: FloatArray
    force: FloatArray
    s_c: FloatArray
    in_contact: BoolArray
    side: FloatArray
    displacements: FloatArray
    tip_wrench: FloatArray


class WarmStarts(NamedTuple):
    """Where each entry starts.

    Attributes
    ----------
    q : (B, n_el, 3)  design-layout guess ``(y, theta, zeta)``
    x : (B, n_max)  call-layout unknowns of a previous solve, used instead of ``q`` when the
        entry's layout has the same signature
    signature : (B,) int64  that solve's layout signature (-1: none)
    """

    q: FloatArray
    x: FloatArray
    signature: IntArray


class JacobianCache(NamedTuple):
    """One Newton Jacobian per slot (split elements 0..K x mode), kept across calls.

    Attributes
    ----------
    jacobian : (slots, n_max, n_max)  the forward-difference (or Broyden-updated) Jacobian
    lu : (slots, n_max, n_max)  its LU factors
    pivots : (slots, n_max) int64
    valid : (slots,) int64  1 where the slot's Jacobian may be reused
    """

    jacobian: FloatArray
    lu: FloatArray
    pivots: IntArray
    valid: IntArray


class BatchOutputs(NamedTuple):
    """What the kernel writes per entry (see :func:`._kernel.solve_batch`).

    Attributes
    ----------
    q : (B, n_el, 3)  design-layout ``(y, theta, zeta)``
    cables : (B, n_cab, 4)  tension [N], path length [mm], displacement [mm], stretch [mm]
    span_tensions : (B, n_cab, n_j)  [N]
    contact_points : (B, K, 4)  contact point [mm] and theta_c [rad]
    status : (B, 5)  status, iterations, residual, Jacobian evaluations, BCM in range
    unknowns : (B, n_max)  call-layout unknowns
    n_call : (B,) int64  call elements
    contact_body : (B, K) int64, contact_zl : (B, K)  where each contact sits [mm]
    wrench : (B, 6)  the wrench on the F/T sensor, sensor frame [N, N*mm]
    signature : (B,) int64  layout signature
    tip : (B, 3)  tip frame (x, z [mm], phi [rad])
    """

    q: FloatArray
    cables: FloatArray
    span_tensions: FloatArray
    contact_points: FloatArray
    status: FloatArray
    unknowns: FloatArray
    n_call: IntArray
    contact_body: IntArray
    contact_zl: FloatArray
    wrench: FloatArray
    signature: IntArray
    tip: FloatArray

    @classmethod
    def zeros(cls, B: int, n_el: int, n_cab: int, n_j: int, K: int) -> BatchOutputs:
        """Zeroed buffers for ``B`` entries."""
        return cls(
            np.zeros((B, n_el, 3)),
            np.zeros((B, n_cab, 4)),
            np.zeros((B, n_cab, n_j)),
            np.zeros((B, K, 4)),
            np.zeros((B, 5)),
            np.zeros((B, 3 * (n_el + K) + n_cab)),
            np.zeros(B, np.int64),
            np.zeros((B, K), np.int64),
            np.zeros((B, K)),
            np.zeros((B, 6)),
            np.zeros(B, np.int64),
            np.zeros((B, 3)),
        )


class SolveSettings(NamedTuple):
    """The solver's settings of one call.

    Attributes
    ----------
    mode : int  0 force constraint, 1 displacement constraint
    tol : float  residual tolerance (infinity norm)
    max_iterations : int  Newton iterations per entry
    reuse_jacobian : bool  carry the Jacobian from entry to entry (and from the cache)
    shift_warm : bool  start entries ``b > 0`` from their warm solution moved as entry 0's
    """

    mode: int
    tol: float
    max_iterations: int
    reuse_jacobian: bool
    shift_warm: bool
