"""Smooth a session file and write the estimates back into it (the command line's entry point)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..design import RobotDesign, loads_design
from ..mechanics.chain import ChainModel
from ..models.rig import RigConventions, session_gravity
from .result import SmootherResult
from .smoother import SessionSmoother

__all__ = ["smooth_session"]


def smooth_session(
    path: str | os.PathLike[str],
    name: str = "smoother",
    design: RobotDesign | None = None,
    overwrite: bool = False,
    write: bool = True,
    tare_reference: Sequence[float] | np.ndarray | str | None = None,
    bias: Sequence[float] | np.ndarray | None = None,
    **settings: Any,
) -> SmootherResult:
    """Smooth a session file and write the estimates back into it.

    Parameters
    ----------
    path : str or Path
        A finished session file (:mod:`bayes_proprio.session`).
    name : str
        Estimate set to write (``/estimates/<name>``).
    design : RobotDesign, optional
        Default: the design stored in the file.
    overwrite : bool
        Replace an existing estimate set of that name.
    write : bool
        Write the result (False: only return it).
    tare_reference, bias
        The rig conventions' overrides (:meth:`~bayes_proprio.models.rig.RigConventions.from_calibration`):
        by default the session's tare and encoder zero are applied; the result's diagnostics
        name what was applied (``rig_conventions``).  The session's gravity
        (:func:`~bayes_proprio.models.rig.session_gravity`) loads the smoother's chain.
    **settings
        Keyword arguments of :class:`SessionSmoother` (``rate_hz``, ``lag_s``, ``method``, ...).
        An unknown keyword raises TypeError.

    Returns
    -------
    SmootherResult
    """
    from ..session import read_session

    ses = read_session(path, truth=False)
    if design is None:
        design = loads_design(ses.design_toml, f"{path}:/design_toml")
    if "chain" not in settings:
        settings["chain"] = ChainModel(design, gravity=session_gravity(ses.calibration, f"{path}:/calibration_json"))
    smoother = SessionSmoother(design, **settings)
    rig = RigConventions.from_calibration(
        smoother.chain,
        ses.calibration,
        tare_reference=tare_reference,
        extra_bias=bias,
        where=f"{path}:/calibration_json",
    )
    result = smoother.run(rig.applied_to(ses))
    result.diagnostics["rig_conventions"] = rig.describe()
    if write:
        result.write(path, name, overwrite=overwrite)
    return result
