"""Validation and broadcasting of the inputs of a chain solve (private; a base of
:class:`~bayes_proprio.mechanics.chain.ChainModel`).

Every public solve checks its inputs here before the kernel sees them: shapes are broadcast to
a batch of ``B`` states with ``K`` contacts each, values are checked in one compiled pass
(:func:`~._layout.check_inputs`: finite, forces within :data:`MAX_FORCE_N`, ``s_c`` on the
backbone, ``eta`` in [-1, 1], sides +-1) and a failure becomes an
:class:`~bayes_proprio.errors.InputError` that names the input, its value and the fix.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from .._typing import BoolArray, FloatArray, IntArray
from ..errors import InputError, ShapeError
from . import _kernel
from .solution import ChainBatch, ChainSolution, Contact

__all__ = ["MAX_FORCE_N", "ChainInputs", "WarmStart"]

#: Largest contact force accepted [N] (far beyond any surgical contact and the Nano17 range).
MAX_FORCE_N = 100.0

#: A warm start: a previous solution or batch (exact restart of its unknowns), or a ``q``
#: array (n_el, 3) or (B, n_el, 3), or None (straight start).
WarmStart: TypeAlias = "ChainSolution | ChainBatch | ArrayLike | None"
#: What :meth:`ChainInputs._inputs` hands the kernel: first input (B, n_cab), B, forces
#: (B, K, 3), s_c (B, K), eta (B, n_cab), contact flags (B, K), sides (B, K), warm q (B, n_el, 3).
_BatchInputs: TypeAlias = tuple[FloatArray, int, FloatArray, FloatArray, FloatArray, BoolArray, FloatArray, FloatArray]
#: What :meth:`ChainInputs._single` hands the kernel: :data:`_BatchInputs` with B = 1 and without B.
_StateInputs: TypeAlias = tuple[FloatArray, FloatArray, FloatArray, FloatArray, BoolArray, FloatArray, FloatArray]


class ChainInputs:
    """The input checks of :class:`~bayes_proprio.mechanics.chain.ChainModel`, which sets the
    attributes declared here."""

    n_cables: int
    n_elements: int
    max_contacts: int
    length: float  #: backbone length [mm]
    _no_wrench: FloatArray  #: the shared zero tip wrench (1, 6)
    _rest_path: FloatArray  #: each cable's whole path in the robot (n_cab,) [mm]

    def _tip_wrench(self, tip_force: ArrayLike | None, tip_moment: ArrayLike | None, B: int) -> FloatArray:
        """(B, 6) tip wrench [N, N*mm], base frame, checked: finite, |F| within MAX_FORCE_N; the
        model's shared zero row (1, 6) when neither is given (the kernel reads a single row as
        the same wrench for every entry, and never writes it)."""
        if tip_force is None and tip_moment is None:
            return self._no_wrench
        out = np.zeros((B, 6))
        for name, v, sl, unit in (
            ("tip_force", tip_force, slice(0, 3), "N"),
            ("tip_moment", tip_moment, slice(3, 6), "N*mm"),
        ):
            if v is None:
                continue
            a = self._rows(name, v, 3, B, unit)
            bad = ~np.isfinite(a)
            if np.any(bad):
                b, k = np.argwhere(bad)[0]
                raise InputError(
                    f"{name}[{k}] = {float(a[b, k])!r}{f' (batch entry {b})' if B > 1 else ''} is not "
                    f"finite; give a finite {name.replace('_', ' ')} in {unit} (base frame)"
                )
            if name == "tip_force" and np.any(np.abs(a) > MAX_FORCE_N):
                b, k = np.argwhere(np.abs(a) > MAX_FORCE_N)[0]
                raise InputError(
                    f"tip_force[{k}] = {float(a[b, k])!r} N exceeds +-{MAX_FORCE_N} N; check the units (N, not g or mN)"
                )
            out[:, sl] = a
        return out

    @staticmethod
    def _rows(name: str, value: ArrayLike, width: int, B: int | None, unit: str) -> FloatArray:
        a = np.asarray(value, dtype=float)
        if a.ndim == 1:
            a = a.reshape(1, -1)
        if a.ndim != 2 or a.shape[1] != width:
            raise ShapeError(f"{name} must have shape (B, {width}) or ({width},) [{unit}], got {np.shape(value)}")
        if B is not None and a.shape[0] != B:
            if a.shape[0] != 1:
                raise ShapeError(f"{name} has {a.shape[0]} rows, but the batch has {B}")
            a = np.repeat(a, B, axis=0)
        return np.ascontiguousarray(a)

    @staticmethod
    def _vector(name: str, value: ArrayLike | None, default: float, B: int, unit: str) -> FloatArray:
        if value is None:
            return np.full(B, default)
        a = np.asarray(value, dtype=float).reshape(-1)
        if a.shape[0] == 1 and B > 1:
            return np.full(B, a[0])
        if a.shape[0] != B:
            raise ShapeError(f"{name} must be a scalar or have shape ({B},) [{unit}], got {np.shape(value)}")
        return np.ascontiguousarray(a)

    def _inputs(
        self,
        first: ArrayLike,
        first_name: str,
        force: ArrayLike | None,
        s_c: ArrayLike | None,
        eta: ArrayLike | None,
        in_contact: ArrayLike | None,
        side: ArrayLike | None,
        warm: WarmStart,
    ) -> _BatchInputs:
        """Arrays for the kernel.  Contacts: ``force`` (3,), (B, 3) for one contact per state, or
        (B, K, 3) for K; ``s_c``, ``side`` and ``in_contact`` scalar, (B,) or (B, K)."""
        nc = self.n_cables
        unit = "N" if first_name != "displacements" else "mm"
        X = self._rows(first_name, first, nc, None, unit)
        F = None if force is None else np.asarray(force, dtype=float)
        force_shape = None if F is None else F.shape
        if F is not None and F.ndim == 1:
            F = F.reshape(1, 1, -1)
        elif F is not None and F.ndim == 2:
            F = F[:, None, :]
        if F is not None and (F.ndim != 3 or F.shape[2] != 3):
            raise ShapeError(f"contact force must have shape (3,), (B, 3) or (B, K, 3) [N], got {force_shape}")
        B = max(
            [X.shape[0]]
            + ([F.shape[0]] if F is not None else [])
            + [np.shape(v)[0] for v in (eta,) if v is not None and np.ndim(v) == 2]
            + [np.shape(v)[0] for v in (s_c, side, in_contact) if v is not None and np.ndim(v) >= 1]
        )
        K = 1 if F is None else F.shape[1]
        if K > self.max_contacts:
            raise ShapeError(
                f"{K} contacts per state exceed max_contacts = {self.max_contacts}; "
                f"build the ChainModel with max_contacts >= {K}"
            )
        if X.shape[0] != B:
            X = self._rows(first_name, X, nc, B, unit)
        if F is None:
            F = np.zeros((B, 1, 3))
            in_contact = False if in_contact is None else in_contact
        elif F.shape[0] != B:
            if F.shape[0] != 1:
                raise ShapeError(f"contact force has {F.shape[0]} entries, but the batch has {B}")
            F = np.repeat(F, B, axis=0)
        F = np.ascontiguousarray(F)
        s = self._per_contact("s_c", s_c, 0.0, B, K, "mm")
        sd = self._per_contact("side", side, 1.0, B, K, "+1 or -1")
        e = np.ones((B, nc)) if eta is None else self._rows("eta", eta, nc, B, "-")
        if in_contact is None:
            on = np.any(F != 0.0, axis=2)
        else:
            on = np.asarray(in_contact, dtype=bool)
            on = np.ascontiguousarray(
                np.broadcast_to(on.reshape(on.shape + (1,) * (2 - on.ndim)) if on.ndim < 2 else on, (B, K))
            )
        W = self._warm_q(warm, B)
        code, b, c, k = _kernel.check_inputs(X, F, s, e, sd, W, self.length, MAX_FORCE_N)
        if code:
            raise InputError(self._input_message(code, b, c, k, first_name, unit, X, F, s, e, sd))
        return X, B, F, s, e, on, sd, W

    def _warm_q(self, warm: WarmStart, B: int) -> FloatArray:
        if warm is None:
            return np.zeros((B, self.n_elements, 3))
        if isinstance(warm, (ChainSolution, ChainBatch)):
            warm = warm.q
        W = np.asarray(warm, dtype=float)
        if W.shape == (self.n_elements, 3):
            W = W.reshape(1, self.n_elements, 3)
            if B > 1:
                W = np.repeat(W, B, axis=0)
        if W.shape != (B, self.n_elements, 3):
            raise ShapeError(
                f"warm start must have shape ({self.n_elements}, 3) or (B, {self.n_elements}, 3), "
                f"got {W.shape}; pass a previous solution or its q"
            )
        return np.ascontiguousarray(W)

    def _warm_x(self, warm: WarmStart, B: int, K: int) -> tuple[FloatArray, IntArray]:
        """Call-layout unknowns and layout signatures of a previous solve, for an exact warm start."""
        x = np.zeros((B, 3 * (self.n_elements + K) + self.n_cables))
        sig = np.full(B, -1, np.int64)
        if isinstance(warm, ChainSolution):
            src_x = warm._batch.call_unknowns[warm._i]
            n = min(src_x.shape[0], x.shape[1])
            x[:, :n] = src_x[:n]
            sig[:] = warm._batch.layout_signature[warm._i]
        elif isinstance(warm, ChainBatch) and len(warm) == B:
            n = min(warm.call_unknowns.shape[1], x.shape[1])
            x[:, :n] = warm.call_unknowns[:, :n]
            sig[:] = warm.layout_signature
        return x, sig

    @staticmethod
    def _per_contact(name: str, value: ArrayLike | None, default: float, B: int, K: int, unit: str) -> FloatArray:
        if value is None:
            return np.full((B, K), default)
        a = np.asarray(value, dtype=float)
        try:
            if a.ndim == 1 and K > 1 and a.shape[0] == K and B == 1:
                a = a.reshape(1, K)
            elif a.ndim <= 1:
                a = a.reshape(-1, 1)
            return np.ascontiguousarray(np.broadcast_to(a, (B, K)))
        except ValueError:
            raise ShapeError(
                f"{name} must be a scalar, (B,) or (B, K) [{unit}] with B = {B}, K = {K}; got shape {np.shape(value)}"
            ) from None

    def _input_message(
        self,
        code: int,
        b: int,
        c: int,
        k: int,
        first_name: str,
        unit: str,
        X: FloatArray,
        F: FloatArray,
        s: FloatArray,
        e: FloatArray,
        sd: FloatArray,
    ) -> str:
        where = f" (batch entry {b})" if X.shape[0] > 1 else ""
        if code == 1:
            return (
                f"{first_name}[{k}] = {float(X[b, k])!r}{where} is not finite; every entry must be a finite value "
                f"in {unit}: drop or repair the sample before solving"
            )
        if code == 2:
            return f"contact {c} force[{k}] = {float(F[b, c, k])!r}{where} is not finite; give a finite force in N"
        if code == 3:
            return (
                f"contact {c} force[{k}] = {float(F[b, c, k])!r} N{where} exceeds +-{MAX_FORCE_N} N; "
                f"check the units (N, not g or mN)"
            )
        if code == 4:
            return f"s_c = {float(s[b, c])!r} mm{where} is outside the backbone [0, {self.length:.4g}] mm"
        if code == 5:
            return f"eta[{k}] = {float(e[b, k])!r}{where} must lie in [-1, 1] (friction state, u = eta * mu)"
        if code == 6:
            return f"side = {float(sd[b, c])!r}{where} must be +1 (pulling contact) or -1 (pushing contact)"
        return f"warm start{where} element {k} is not finite; pass a previous solution's q or None"

    def _single(
        self,
        first: ArrayLike,
        first_name: str,
        contact: Contact | Sequence[Contact] | None,
        eta: ArrayLike | None,
        warm: WarmStart,
    ) -> _StateInputs:
        """Kernel arrays for one state: the lean path of :meth:`solve_force`/:meth:`solve_displacement`."""
        nc = self.n_cables
        X = np.array(first, dtype=float, ndmin=2)
        if X.shape != (1, nc):
            raise ShapeError(f"{first_name} must have shape ({nc},), got {np.shape(first)}")
        cs = () if contact is None else ((contact,) if isinstance(contact, Contact) else tuple(contact))
        K = max(len(cs), 1)
        if K > self.max_contacts:
            raise ShapeError(
                f"{K} contacts exceed max_contacts = {self.max_contacts}; build the ChainModel with max_contacts >= {K}"
            )
        F = np.zeros((1, K, 3))
        s = np.zeros((1, K))
        sd = np.ones((1, K))
        on = np.zeros((1, K), dtype=bool)
        for k, ct in enumerate(cs):
            F[0, k] = ct.force
            s[0, k] = ct.s_c
            sd[0, k] = ct.side
            on[0, k] = True
        if eta is None:
            e = np.ones((1, nc))
        else:
            e = np.array(eta, dtype=float, ndmin=2)
            if e.shape != (1, nc):
                raise ShapeError(f"eta must have shape ({nc},), got {np.shape(eta)}")
        W = self._warm_q(warm, 1)
        code, b, c, k = _kernel.check_inputs(X, F, s, e, sd, W, self.length, MAX_FORCE_N)
        if code:
            raise InputError(
                self._input_message(
                    code, b, c, k, first_name, "N" if first_name == "tensions" else "mm", X, F, s, e, sd
                )
            )
        return X, F, s, e, on, sd, W

    def _check_displacements(self, Dm: FloatArray) -> None:
        over = np.abs(Dm) > self._rest_path
        if np.any(over):
            b, a = np.argwhere(over)[0]
            raise InputError(
                f"displacements[{a}] = {float(Dm[b, a])!r} mm exceeds the cable's whole path in the robot "
                f"({self._rest_path[a]:.4g} mm); check the units (mm)"
            )

    def _tension_guess(self, tension_guess: ArrayLike | None, B: int) -> FloatArray:
        if tension_guess is None:
            return np.ones((B, self.n_cables))
        T0 = self._rows("tension_guess", tension_guess, self.n_cables, B, "N")
        if not np.all(np.isfinite(T0)):
            raise InputError(f"tension_guess {T0.tolist()} must be finite [N]; pass None for the default")
        T0 = np.maximum(T0, 0.0)
        return T0
