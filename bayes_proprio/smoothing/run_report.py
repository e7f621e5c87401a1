"""What a smoother run reports besides its estimates: the status and the diagnostics.

:func:`run_status` names what went wrong (the optimiser did not converge, chain solves failed,
onsets were rejected, shape or consider solves failed); a run with failed chain solves is not
converged whatever the optimiser says.  :func:`run_diagnostics` gathers the counts, the contact
segments, the offsets in use and the stage times [s] of :attr:`SmootherResult.diagnostics`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from ..design import RobotDesign
from ..models.offsets import OffsetSelfCalibration
from .graph import GraphPlan
from .uncertainty import ShapeBounds

__all__ = ["run_diagnostics", "run_status"]


def run_status(
    diag: dict[str, Any], counts: dict[str, int], plan: GraphPlan, shape: ShapeBounds, consider_failures: int
) -> tuple[list[str], bool]:
    """The run's status entries and whether it converged; pops the back end's ``converged`` and
    ``not_converged`` entries from ``diag``."""
    status = []
    converged = bool(diag.pop("converged", True))
    why = diag.pop("not_converged", "optimiser-not-converged")
    if not converged:
        status.append(why)
    failures = counts["chain_failures"]
    if failures:
        status.append(f"chain-solve-failures={failures}")
        converged = False
    if plan.refused_onsets:
        status.append(f"onsets-rejected={plan.refused_onsets}")
    if shape.failed.any():
        status.append(f"shape-solve-failures={int(shape.failed.sum())}")
    if consider_failures:
        status.append(f"consider-solve-failures={consider_failures}")
    return status, converged


def run_diagnostics(
    plan: GraphPlan,
    counts: dict[str, int],
    consider_failures: int,
    tips: Sequence[tuple[int, int, float]],
    design: RobotDesign,
    calibration: OffsetSelfCalibration | None,
    times: tuple[float, float, float, float],
) -> dict[str, Any]:
    """The run's diagnostics: keyframes and solve counts, the contact segments and the tip
    contacts (``tips``: first and end keyframe, and the tip test's distance), the offsets [mm]
    and biases [N*mm, N] in use, and the front-end, back-end and shape times [s] from the
    stage boundaries ``times`` (perf_counter readings)."""
    t0, t1, t2, t3 = times
    cal = calibration
    return {
        "keyframes": len(plan.items),
        **counts,
        "consider_failures": consider_failures,
        "baseline_evaluations": plan.baseline_evaluations,
        "refused_onsets": plan.refused_onsets,
        "init_solve_failures": plan.init_solve_failures,
        "counters": plan.keyframes.counters,
        "segments": [list(s) for s in plan.keyframes.segments],
        "tip_contacts": [
            {"t_on": float(plan.keyframes.t[a]), "t_off": float(plan.keyframes.t[b - 1]), "d": d} for a, b, d in tips
        ],
        "offsets_mm": [c.offset for c in design.cables],
        "offsets_std_mm": None if cal is None else cal.std.tolist(),
        "moment_bias_nmm": None if cal is None or cal.moment_bias is None else cal.moment_bias.tolist(),
        "force_bias_n": None if cal is None or cal.settled_force_bias is None else cal.settled_force_bias.tolist(),
        "time_front_end_s": t1 - t0,
        "time_back_end_s": t2 - t1,
        "time_shape_s": t3 - t2,
        "time_total_s": t3 - t0,
    }
