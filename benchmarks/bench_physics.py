"""``bayes-proprio bench physics``: the exact-physics chain's quasi-static steps per second.

Workload, one core: a 15 s session at 100 Hz quasi-static steps (1500 steps) on the NCR preset
with friction (mu = 0.3, x_ps = 0.05 mm) and self-weight along -x.  Cable A is pulled
0 -> 2.5 -> 1.0 -> 2.0 -> 0 mm with holds (friction reversals); a 15 g weight hangs at
s = 16.5 mm for 3-7 s, a 25 g probe pushes at s = 7.5 mm for 8-10 s, a compliant point obstacle
meets the bending robot for 10.5-13 s.  Every step warm-starts from the one before and carries the
friction history.

Reference in the same run: the estimator's BCM chain (:class:`~bayes_proprio.mechanics.chain.ChainModel`,
displacement mode, warm-started) on the same cable commands, no contact; the ratio says how much
slower the referee is than the estimator's model.

Target (issue 15): the 15 s session in under 180 s, i.e. <= 120 ms a step.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bayes_proprio.design import load_preset
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.physics import BodyLoad, ChainParams, ExactChain, HangingWeight, PointObstacle

from ._common import emit, machine, print_figures

TARGETS = {"session_15s_wall_s": 180.0}
G = 9.80665e-3


def session(rate_hz: float = 100.0, duration_s: float = 15.0):
    """Cable-A commands [mm] and the loads of every step."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    d = np.interp(
        t,
        [0, 0.5, 2.5, 3.5, 5.0, 6.0, 7.5, 8.0, 10.5, 12.5, 13.5, 15.0],
        [0, 0, 2.5, 2.5, 1.0, 1.0, 2.0, 1.2, 1.2, 2.0, 2.0, 0.0],
    )
    loads = []
    for tk in t:
        ld: list[HangingWeight | BodyLoad | PointObstacle] = []
        if 3.0 <= tk < 7.0:
            ld.append(HangingWeight(16.5, 15.0))
        if 8.0 <= tk < 10.0:
            ld.append(BodyLoad(7.5, np.array([-25.0 * G * min(1.0, (tk - 8.0) / 0.5), 0.0, 0.0])))
        if 10.5 <= tk < 13.0:
            ld.append(PointObstacle(np.array([9.5, 0.0, 17.5]), 2.0))
        loads.append(ld)
    return t, d, loads


def run(quick: bool = False) -> dict:
    design = load_preset("ncr_3p5mm")
    params = ChainParams.from_design(design, mu=0.3, x_ps=0.05)
    t, d, loads = session(duration_s=1.5 if quick else 15.0)
    chain = ExactChain(params)
    chain.step([0.0, 0.2])  # compile / warm the caches outside the timing
    chain.reset()
    its, worst_res, worst_eq = [], 0.0, 0.0
    t0 = time.perf_counter()
    for k in range(len(t)):
        st = chain.step([d[k], params.pretension], loads[k])
        its.append(st.iterations)
        worst_res, worst_eq = max(worst_res, st.residual), max(worst_eq, st.equilibrium_error)
    wall = time.perf_counter() - t0
    model = ChainModel(design)
    model.solve_displacement([0.1, -0.09], None)  # compile outside the timing
    warm, tg = None, None
    t1 = time.perf_counter()
    for k in range(len(t)):
        sol = model.solve_displacement([d[k], -0.9 * d[k]], None, warm=warm, tension_guess=tg)
        warm, tg = sol, sol.tensions
    bcm = time.perf_counter() - t1
    n = len(t)
    return {
        "steps": n,
        "session_s": float(t[-1] + t[1] - t[0]),
        "wall_s": wall,
        "session_15s_wall_s": wall * 1500.0 / n,
        "ms_per_step": 1e3 * wall / n,
        "newton_iterations_mean": float(np.mean(its)),
        "newton_iterations_max": int(max(its)),
        "worst_residual": worst_res,
        "worst_equilibrium_error": worst_eq,
        "bcm_ms_per_step": 1e3 * bcm / n,
        "exact_over_bcm": wall / bcm,
        "machine": machine(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench physics", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="1.5 s of the session instead of 15 s")
    p.add_argument("--out", default=None, help="folder for the JSON figures")
    a = p.parse_args(argv)
    fig = run(a.quick)
    print_figures(
        fig,
        [
            "steps",
            "wall_s",
            "session_15s_wall_s",
            "ms_per_step",
            "newton_iterations_mean",
            "bcm_ms_per_step",
            "exact_over_bcm",
        ],
        TARGETS,
        lower_is_better=True,
    )
    print(emit("physics", fig, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
