r"""Rig conventions: how a rig's recorded streams differ from the model's quantities.

A rig tares its F/T sensor and zeroes its encoders in a **reference state** (straight, no
contact, every cable at a known tension ``T_ref``, friction state 0), so a recorded reading is
the true one minus its value there:

.. math::  W^{rec} = W - W_{ref} - b_{extra},\qquad d^{rec} = d - d_{ref} .

The model's quantities are absolute (:mod:`bayes_proprio.models.decoupling`: ``W^M`` holds the
cables' pull; the chain's displacement is 0 with slack cables), so the conventions map a
recorded sample back onto the model's scale with the model's own prediction of the reference
state (:meth:`~bayes_proprio.mechanics.chain.ChainModel.solve_force` at ``T_ref``, no contact,
``eta = 0``):

.. math::  W^M = W^{rec} + \hat W_{ref} + b_{extra},\qquad d = d^{rec} + \hat d_{ref} .

``\hat W_{ref}`` is the base wrench the chain predicts there: the cables' pull ``W^in(T_ref)``
and, with gravity, the straight robot's weight.  What the tare absorbed beyond the model (the
sensor's own offset) stays removed.  ``b_extra`` is a further bias the user states
(``--bias``).  Tensions are never shifted (load cells read absolute tension).

The conventions are data of the session (``calibration_json``, ``docs/session-format.md``):

``ft_tare``
    ``{"reference_state": {"pose": "straight", "contact": "none", "tensions_N": [...]}, ...}``;
``encoder_zero``
    ``{"state": "reference_state", "tensions_N": [...]}``;
``ft_bias``
    optional, 6 floats [N, N*mm]: ``b_extra``;
``gravity_m_s2`` or ``gravity_dir`` (with ``g`` [m/s^2], default standard gravity)
    gravity in the base frame (:func:`session_gravity`): the estimators' chain then carries the
    robot's weight (the design's disk masses and backbone density), so the measurement model
    predicts the weight's wrench change with the shape and the reference state holds the
    straight robot's weight, as the tare did.

A session without them (the BCM twin's, a raw recording) is taken as recorded.  ``filter``,
``smooth`` and ``filter --kind baseline`` apply them (:mod:`bayes_proprio.pipeline`);
``--tare-reference`` and ``--bias`` override them.  Units: N, N*mm, mm.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, ShapeError
from ..mechanics.chain import ChainModel
from ..samples import Sample, Stream

__all__ = ["RigConventions", "session_gravity"]

#: Standard gravity [m/s^2].
STANDARD_GRAVITY = 9.80665


def _vector(name: str, value: Any, n: int, unit: str, where: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {name} = {value!r} is not a list of numbers [{unit}]") from None
    if v.shape != (n,):
        raise ShapeError(f"{where}: {name} needs {n} values [{unit}], got {v.shape[0]}: {v.tolist()}")
    if not np.all(np.isfinite(v)):
        raise InputError(f"{where}: {name} = {v.tolist()} has a non-finite value; give finite {unit}")
    return v


@dataclass(frozen=True)
class RigConventions:
    """The shifts that put recorded samples on the model's scale (module docstring).

    Attributes
    ----------
    wrench_shift : ndarray (6,)
        Added to every wrench sample: ``W_ref_model + b_extra`` [N, N*mm], sensor frame.
    displacement_shift : ndarray (n_cables,)
        Added to every encoder sample: the model's displacement at the reference state [mm].
    tare_reference_N : ndarray (n_cables,) or None
        The reference state's tensions (None: the session is taken as recorded).
    extra_bias : ndarray (6,)
        The stated further bias ``b_extra`` [N, N*mm].
    source : str
        Where they came from: ``"session"``, ``"options"`` or ``"none"``.
    """

    wrench_shift: np.ndarray
    displacement_shift: np.ndarray
    tare_reference_N: np.ndarray | None
    extra_bias: np.ndarray
    source: str

    @property
    def identity(self) -> bool:
        """True if no sample changes."""
        return not (np.any(self.wrench_shift) or np.any(self.displacement_shift))

    @classmethod
    def none(cls, n_cables: int, extra_bias: Sequence[float] | np.ndarray | None = None) -> RigConventions:
        """Samples as recorded (with ``extra_bias`` [N, N*mm] added back, if given)."""
        b = np.zeros(6) if extra_bias is None else _vector("bias", extra_bias, 6, "N, N*mm", "rig conventions")
        return cls(b.copy(), np.zeros(n_cables), None, b, "none" if extra_bias is None else "options")

    @classmethod
    def from_reference(
        cls,
        chain: ChainModel,
        tensions_N: Sequence[float] | np.ndarray,
        *,
        zero_encoders: bool = True,
        extra_bias: Sequence[float] | np.ndarray | None = None,
        source: str = "options",
    ) -> RigConventions:
        """Conventions of a rig tared (and, with ``zero_encoders``, zeroed) at ``tensions_N``.

        Raises
        ------
        InputError
            A tension is negative or not finite, or the reference state's chain solve did not
            converge (the message gives its residual).
        """
        n = chain.n_cables
        T = _vector("tare reference tensions", tensions_N, n, "N", "rig conventions")
        if np.any(T < 0):
            raise InputError(f"rig conventions: tare reference tensions {T.tolist()} N must be >= 0")
        b = np.zeros(6) if extra_bias is None else _vector("bias", extra_bias, 6, "N, N*mm", "rig conventions")
        ref = chain.solve_force(T, eta=np.zeros(n))
        if not ref.converged:
            raise InputError(
                f"rig conventions: the reference state (tensions {T.tolist()} N, straight, no contact) did not "
                f"converge (residual {ref.residual:.2e}); check the design and the tare's tensions"
            )
        d_ref = np.asarray(ref.displacements, float) if zero_encoders else np.zeros(n)
        return cls(np.asarray(ref.wrench, float) + b, d_ref, T, b, source)

    @classmethod
    def from_calibration(
        cls,
        chain: ChainModel,
        calibration: Mapping[str, Any] | None,
        *,
        tare_reference: Sequence[float] | np.ndarray | str | None = None,
        extra_bias: Sequence[float] | np.ndarray | None = None,
        where: str = "session",
    ) -> RigConventions:
        """The session's conventions, with the user's overrides.

        Parameters
        ----------
        chain : ChainModel
            The estimators' chain (its gravity, if any, is the reference's).
        calibration : dict or None
            The session's ``calibration_json``.
        tare_reference : sequence of float, ``"session"``, ``"none"`` or None
            Tensions of the reference state [N] (overrides the session's), ``"none"`` (take the
            samples as recorded) or ``"session"``/None (the session's, if it states them).
        extra_bias : sequence of 6 floats, optional
            ``b_extra`` [N, N*mm]; overrides the session's ``ft_bias``.
        where : str
            Named in error messages.
        """
        cal = dict(calibration or {})
        if extra_bias is None and "ft_bias" in cal:
            extra_bias = _vector("calibration_json.ft_bias", cal["ft_bias"], 6, "N, N*mm", where)
        if isinstance(tare_reference, str):
            mode = tare_reference.strip().lower()
            if mode == "none":
                return cls.none(chain.n_cables, extra_bias)
            if mode != "session":
                raise InputError(f"{where}: tare_reference = {tare_reference!r}; use 'session', 'none' or tensions [N]")
            tare_reference = None
        if tare_reference is not None:
            return cls.from_reference(chain, tare_reference, extra_bias=extra_bias, source="options")
        tare = cal.get("ft_tare")
        if not tare:
            return cls.none(chain.n_cables, extra_bias)
        try:
            t_ref = tare["reference_state"]["tensions_N"]
        except (KeyError, TypeError):
            raise InputError(
                f"{where}: calibration_json.ft_tare needs reference_state.tensions_N (the tare's cable "
                f"tensions [N]); got {tare!r}"
            ) from None
        zero = cal.get("encoder_zero")
        if zero is not None:
            z = _vector("calibration_json.encoder_zero.tensions_N", zero.get("tensions_N"), chain.n_cables, "N", where)
            if not np.allclose(z, _vector("ft_tare tensions", t_ref, chain.n_cables, "N", where)):
                raise InputError(
                    f"{where}: the encoders were zeroed at tensions {z.tolist()} N, the F/T tared at {list(t_ref)} N; "
                    "a different encoder zero state is not supported: give --tare-reference to choose one"
                )
        return cls.from_reference(chain, t_ref, zero_encoders=zero is not None, extra_bias=extra_bias, source="session")

    def apply(self, sample: Sample) -> Sample:
        """``sample`` on the model's scale (wrench and encoder samples shifted; others as they are)."""
        if sample.stream is Stream.WRENCH:
            shift = self.wrench_shift
        elif sample.stream is Stream.DISPLACEMENT:
            shift = self.displacement_shift
        else:
            return sample
        if sample.values.shape != shift.shape:
            return sample  # malformed: the estimator's screen names and counts it
        return dataclasses.replace(sample, values=sample.values + shift)

    def samples(self, source: Iterable[Sample]) -> Iterator[Sample]:
        """Every sample of ``source`` through :meth:`apply` (lazily; a live source stays live)."""
        if self.identity:
            yield from source
            return
        for s in source:
            yield self.apply(s) if isinstance(s, Sample) else s

    def shifted(self, stream: Stream, values: np.ndarray) -> np.ndarray:
        """A stream's value block (m, width) on the model's scale."""
        shift = {Stream.WRENCH: self.wrench_shift, Stream.DISPLACEMENT: self.displacement_shift}.get(stream)
        if shift is None or not np.any(shift):
            return values
        shifted: np.ndarray = np.asarray(values, float) + shift
        return shifted

    def applied_to(self, session: Any) -> Any:
        """A copy of a read session (:class:`~bayes_proprio.session.Session`) whose wrench and
        encoder streams are on the model's scale; the session itself is left as it is."""
        if self.identity:
            return session
        streams = {
            st: dataclasses.replace(data, values=self.shifted(st, data.values)) if len(data.t) else data
            for st, data in session.streams.items()
        }
        return dataclasses.replace(session, streams=streams)

    def describe(self) -> dict[str, Any]:
        """What was applied, for an estimate set's metadata."""
        return {
            "source": self.source,
            "tare_reference_N": None if self.tare_reference_N is None else self.tare_reference_N.tolist(),
            "wrench_shift": self.wrench_shift.round(9).tolist(),
            "displacement_shift_mm": self.displacement_shift.round(9).tolist(),
            "extra_bias": self.extra_bias.tolist(),
        }


def session_gravity(calibration: Mapping[str, Any] | None, where: str = "session") -> np.ndarray | None:
    """Gravity in the base frame [m/s^2] from a session's ``calibration_json``, or None.

    ``gravity_m_s2`` (3 floats) is taken as it is; else ``gravity_dir`` (a direction, scaled to
    unit length) times ``g`` [m/s^2] (default :data:`STANDARD_GRAVITY`).  A zero direction, or
    neither key, means no gravity.

    Raises
    ------
    InputError
        A value is not finite, or ``g`` is negative.
    """
    cal = dict(calibration or {})
    if "gravity_m_s2" in cal:
        g = _vector("calibration_json.gravity_m_s2", cal["gravity_m_s2"], 3, "m/s^2", where)
        return g if np.any(g) else None
    if "gravity_dir" not in cal:
        return None
    d = _vector("calibration_json.gravity_dir", cal["gravity_dir"], 3, "unit direction", where)
    norm = float(np.linalg.norm(d))
    if norm == 0.0:
        return None
    mag = float(cal.get("g", STANDARD_GRAVITY))
    if not (np.isfinite(mag) and mag >= 0):
        raise InputError(f"{where}: calibration_json.g = {cal.get('g')!r} must be a magnitude >= 0 [m/s^2]")
    g_dir: np.ndarray = d / norm * mag
    return g_dir
