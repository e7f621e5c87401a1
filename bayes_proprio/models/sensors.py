"""Sensor specifications: what each sensor of the rig does to an ideal signal.

:class:`SensorSpec` holds a sensor's rate, noise, bias, resolution, range, clock jitter and
drop probability; :data:`NANO17` (F/T), :data:`MLP_10LB_TENSION` (cable tensions) and
:data:`ENCODER` (cable displacements) are the rig's presets.  The drivers read the ranges and
resolutions, the twin (:func:`~bayes_proprio.drivers.sensor_model.apply_sensor`) applies a spec
to an ideal signal, and the measurement model takes its default noise from them
(:class:`~bayes_proprio.models.measurement.NoiseModel`).  Units are those of the stream (N,
N*mm, mm; :data:`bayes_proprio.samples.STREAM_UNITS`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError, ShapeError

__all__ = [
    "ENCODER",
    "LBF_TO_N",
    "MLP_10LB_RANGE_N",
    "MLP_10LB_RESOLUTION_N",
    "MLP_10LB_TENSION",
    "NANO17",
    "NANO17_FORCE_RESOLUTION_N",
    "NANO17_RANGES",
    "NANO17_TORQUE_RESOLUTION_NMM",
    "ChannelParam",
    "SensorSpec",
]

#: One pound-force in newtons.
LBF_TO_N = 4.4482216152605
#: Nano17 (SI-12-0.12 calibration) sensing ranges: Fx, Fy, Fz [N]; Tx, Ty, Tz [N*mm].
NANO17_RANGES: tuple[float, ...] = (12.0, 12.0, 17.0, 120.0, 120.0, 120.0)
#: Range of an MLP 10 lb load cell [N].
MLP_10LB_RANGE_N = 10.0 * LBF_TO_N
#: Resolution of the MLP 10 lb cells as read in the paper (0.01 lb) [N].
MLP_10LB_RESOLUTION_N = 0.01 * LBF_TO_N

#: A per-channel parameter as given to :class:`SensorSpec`; ``__post_init__`` stores it as a read-only
#: float64 array (0-D for a scalar, 1-D per channel), so readers take ``np.asarray`` of the field.
ChannelParam = float | Sequence[float] | np.ndarray


def _channel_array(
    name: str, field_name: str, value: ChannelParam, *, lo: float, lo_inclusive: bool, allow_inf: bool
) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(
            f"SensorSpec {name!r}: {field_name} must be a number or a 1-D sequence of numbers "
            f"(one per channel), got {value!r}"
        ) from None
    if a.ndim > 1:
        raise ShapeError(
            f"SensorSpec {name!r}: {field_name} must be a scalar or 1-D (one per channel), got shape {a.shape}"
        )
    if np.any(np.isnan(a)) or (not allow_inf and np.any(np.isinf(a))):
        raise InputError(f"SensorSpec {name!r}: {field_name} must be finite, got {a.tolist()}")
    bad = (a < lo) if lo_inclusive else (a <= lo)
    if np.any(bad):
        op = ">=" if lo_inclusive else ">"
        raise InputError(f"SensorSpec {name!r}: {field_name} must be {op} {lo:g} in every channel, got {a.tolist()}")
    a = a.copy()
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class SensorSpec:
    """What a sensor does to an ideal signal.

    Per-channel parameters are a scalar (same for every channel) or one value per channel;
    units are those of the stream (N, N*mm, mm; see :data:`bayes_proprio.samples.STREAM_UNITS`).

    Parameters
    ----------
    name : str
        Sensor name, used in error messages.
    rate_hz : float
        Sample rate [Hz] (> 0).  Informational for :func:`apply_sensor`; used by
        :func:`sample_times`.
    noise_std : float or array, shape (width,)
        Standard deviation of the additive white Gaussian noise, >= 0.
    bias : float or array, shape (width,)
        Constant offset added to every sample.
    resolution : float or array, shape (width,)
        Quantisation step, >= 0 (0 = not quantised).
    range : float or array, shape (width,)
        Saturation level, > 0 (``inf`` = never saturates).
    jitter_std_s : float
        Standard deviation of the time-stamp jitter [s], >= 0.
    drop_prob : float
        Probability that a sample is lost, in [0, 1).
    """

    name: str
    rate_hz: float
    noise_std: ChannelParam = 0.0
    bias: ChannelParam = 0.0
    resolution: ChannelParam = 0.0
    range: ChannelParam = math.inf
    jitter_std_s: float = 0.0
    drop_prob: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"SensorSpec name must be a non-empty string, got {self.name!r}")
        n = self.name
        rate = _scalar(n, "rate_hz", self.rate_hz)
        if not math.isfinite(rate) or rate <= 0:
            raise InputError(f"SensorSpec {n!r}: rate_hz must be a positive finite rate in Hz, got {self.rate_hz!r}")
        jit = _scalar(n, "jitter_std_s", self.jitter_std_s)
        if not math.isfinite(jit) or jit < 0:
            raise InputError(
                f"SensorSpec {n!r}: jitter_std_s must be a finite std >= 0 in s, got {self.jitter_std_s!r}"
            )
        p = _scalar(n, "drop_prob", self.drop_prob)
        if not (0.0 <= p < 1.0):
            raise InputError(f"SensorSpec {n!r}: drop_prob must be a probability in [0, 1), got {self.drop_prob!r}")
        object.__setattr__(self, "rate_hz", rate)
        object.__setattr__(self, "jitter_std_s", jit)
        object.__setattr__(self, "drop_prob", p)
        object.__setattr__(
            self,
            "noise_std",
            _channel_array(n, "noise_std", self.noise_std, lo=0.0, lo_inclusive=True, allow_inf=False),
        )
        object.__setattr__(
            self, "bias", _channel_array(n, "bias", self.bias, lo=-math.inf, lo_inclusive=True, allow_inf=False)
        )
        object.__setattr__(
            self,
            "resolution",
            _channel_array(n, "resolution", self.resolution, lo=0.0, lo_inclusive=True, allow_inf=False),
        )
        object.__setattr__(
            self, "range", _channel_array(n, "range", self.range, lo=0.0, lo_inclusive=False, allow_inf=True)
        )

    def width(self) -> int | None:
        """Number of channels fixed by the per-channel parameters, or None if all are scalars."""
        params = (self.noise_std, self.bias, self.resolution, self.range)
        sizes = {np.shape(a)[0] for a in params if np.ndim(a) == 1}
        if len(sizes) > 1:
            raise ShapeError(
                f"SensorSpec {self.name!r}: per-channel parameters have different lengths "
                f"{sorted(sizes)}; give each one value per channel or a scalar"
            )
        return sizes.pop() if sizes else None

    def replace(self, **changes: Any) -> SensorSpec:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _scalar(name: str, field_name: str, value: object) -> float:
    if isinstance(value, bool):
        raise InputError(f"SensorSpec {name!r}: {field_name} must be a number, got {value!r}")
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"SensorSpec {name!r}: {field_name} must be a number, got {value!r}") from None


#: Nano17 force resolution (SI-12-0.12 calibration) [N].
NANO17_FORCE_RESOLUTION_N = 1.0 / 320.0
#: Nano17 torque resolution (SI-12-0.12 calibration) [N*mm].
NANO17_TORQUE_RESOLUTION_NMM = 1.0 / 64.0

#: ATI Nano17 through a Net F/T at 7 kHz.  Ranges and resolutions from the SI-12-0.12
#: calibration; the noise std (about two counts of resolution) and the jitter are assumed.
NANO17 = SensorSpec(
    name="nano17",
    rate_hz=7000.0,
    noise_std=(0.006, 0.006, 0.006, 0.03, 0.03, 0.03),
    bias=0.0,
    resolution=(NANO17_FORCE_RESOLUTION_N,) * 3 + (NANO17_TORQUE_RESOLUTION_NMM,) * 3,
    range=NANO17_RANGES,
    jitter_std_s=10e-6,
    drop_prob=0.0,
)

#: MLP 10 lb load cells on the cables at 1.6 kHz: 0.01 lb resolution, 10 lb range; noise
#: std (0.02 N, about half a count) and jitter assumed.  Any number of cables.
MLP_10LB_TENSION = SensorSpec(
    name="mlp_10lb_tension",
    rate_hz=1600.0,
    noise_std=0.02,
    bias=0.0,
    resolution=MLP_10LB_RESOLUTION_N,
    range=MLP_10LB_RANGE_N,
    jitter_std_s=20e-6,
    drop_prob=0.0,
)

#: Motor encoders giving cable displacement at 1 kHz; 0.1 um (1e-4 mm) resolution assumed,
#: no noise beyond quantisation, no range limit.  Any number of cables.
ENCODER = SensorSpec(
    name="encoder",
    rate_hz=1000.0,
    noise_std=0.0,
    bias=0.0,
    resolution=1e-4,
    range=math.inf,
    jitter_std_s=0.0,
    drop_prob=0.0,
)
