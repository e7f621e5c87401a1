"""The smoother's offline calibration of the cable offsets from a session's contact-free keyframes.

Offline the whole session is known, before and after each contact: every contact-free
keyframe with an F/T block, away from the contacts by the calibration's hold-off (a contact's
force rises and decays below the threshold), feeds
:class:`~bayes_proprio.models.offsets.OffsetSelfCalibration`, moving or still: the keyframes'
wrenches are decoupled with each F/T sample's own tension (the pairing rule of
:mod:`~bayes_proprio.models.decoupling`), so a ramping cable does not read as a force.
"""

from __future__ import annotations

import numpy as np

from ..design import RobotDesign
from ..models.measurement import NoiseModel
from ..models.offsets import OffsetSelfCalibration
from .keyframes import Keyframes

__all__ = ["calibrate_offsets", "calibrated_bias"]


def calibrate_offsets(kf: Keyframes, design: RobotDesign, noise: NoiseModel) -> OffsetSelfCalibration | None:
    """The offsets' calibration from the contact-free keyframes of ``kf`` (None: no block to learn from)."""
    cal = OffsetSelfCalibration(design, noise)
    free = ~kf.in_contact & (kf.n_ft > 0)
    for t_on, t_off in kf.segments:  # the hold-off: a contact's force rises and decays below the threshold
        free &= ~((kf.t >= t_on - cal.holdoff_s) & (kf.t <= t_off + cal.holdoff_s))
    for k in np.flatnonzero(free):
        cal.add(
            kf.wrench[k, 3:],
            kf.tensions[k],
            int(kf.n_ft[k]),
            n_tension=int(kf.n_tension[k]),
            force=kf.wrench[k, :3],
        )
    return cal if cal.blocks else None


def calibrated_bias(bias: np.ndarray | None, cal: OffsetSelfCalibration) -> np.ndarray:
    """The F/T bias (6,) [N, N*mm] to decouple with under the calibrated offsets: ``bias`` (the
    tare's; None: zero) plus the calibration's moment bias (the offsets and the moment bias
    together fit the contact-free moments) and its settled force bias (what the contact-free
    forces share)."""
    out = np.zeros(6) if bias is None else np.array(bias, dtype=float)
    if cal.moment_bias is not None:
        out[3:] += cal.moment_bias
    if cal.settled_force_bias is not None:
        out[:3] += cal.settled_force_bias
    return out
