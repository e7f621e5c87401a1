"""The exact twin's samples on the model's scale, for the benches that score estimators on it.

The exact twin records its rig conventions (a tared F/T, encoders zeroed at the pretension) in
the session's calibration; :func:`rig_corrected` undoes them as ``filter`` and ``smooth`` do by
default (:class:`bayes_proprio.models.rig.RigConventions`).
"""

from __future__ import annotations

__all__ = ["rig_corrected"]


def rig_corrected(res, samples):
    """Samples on the model's scale: the exact twin's tare and encoder zero undone by the rig
    conventions it records (:class:`bayes_proprio.models.rig.RigConventions`)."""
    from bayes_proprio.mechanics.chain import ChainModel
    from bayes_proprio.models.rig import RigConventions

    rig = RigConventions.from_calibration(ChainModel(res.design), res.rig_calibration(), where=res.scenario.name)
    return list(rig.samples(samples))
