"""Which ensemble draws the exact chain solves: the reference state and the first steps of each.

``python -m benchmarks.scan_exact_solves [--members N] [--seed S] [--t-max S] [--scenario NAME ...]``

For every shipped scenario (or those named), the first ``N`` members of its exact-twin ensemble
(:func:`bayes_proprio.twin.ensemble.draw_members`, the draws ``bench accuracy --physics exact``
and ``simulate --ensemble`` use) are built as the twin builds them
(:func:`bayes_proprio.twin.exact.exact_params`), and for each:

1. the chain's own reference state (both cables force-controlled at the pretension, no loads, no
   friction: :class:`~bayes_proprio.physics.ExactChain`'s constructor) is solved;
2. the rig's reference step (cable 0 at 0 mm, the antagonist at the pretension, no load) is solved;
3. the scenario's solve grid is stepped up to ``--t-max`` seconds with its loads.

A member *fails* when any of these does not converge to the chain's tolerance (residual
``<= params.tol`` and the equilibrium check passed).  One process; no timing is asserted.  The last
line is JSON: per scenario the members scanned, the members failing the reference state, the
members with a failed step, the failed steps, the worst residual and equilibrium error of the
converged solves, and the failing members' indices.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

import bayes_proprio.physics as ph
from bayes_proprio.physics import ExactChain, PhysicsConvergenceError
from bayes_proprio.twin.ensemble import draw_members
from bayes_proprio.twin.exact import G_MM_S2, _loads, _solve_grid, exact_params
from bayes_proprio.twin.scenario import Scenario, load_scenario, scenario_names


def scan_member(sc: Scenario, draws: dict[str, Any], t_max: float) -> dict[str, Any]:
    """Solve one member's reference states and its first steps; what failed and how closely the rest solved."""
    params = exact_params(sc, draws)
    out: dict[str, Any] = {"reference": True, "rig_reference": True, "failed_steps": 0, "steps": 0}
    try:
        chain = ExactChain(params, raise_on_failure=False)
    except PhysicsConvergenceError as exc:
        out.update(reference=False, rig_reference=False, error=str(exc))
        return out
    res, eq = [chain.reference.residual], [chain.reference.equilibrium_error]
    force_ctl = np.array([c.antagonist_of is not None for c in sc.cables])
    g = G_MM_S2 * sc.exact.gravity
    chain.reset()
    ref = chain.step(np.where(force_ctl, sc.exact.pretension_n, 0.0), loads=[], gravity=g)
    if not ref.converged:
        out.update(rig_reference=False, error=f"rig reference residual {ref.residual:.3g}")
        return out
    res.append(ref.residual)
    eq.append(ref.equilibrium_error)
    chain.reset()
    tg = _solve_grid(sc)
    tg = tg[tg <= t_max + 1e-12]
    D = sc.displacements(tg)
    for k, t in enumerate(tg):
        loads, _ = _loads(ph, sc, float(t), sc.design.length)
        st = chain.step(np.where(force_ctl, sc.exact.pretension_n, D[k]), loads=loads, gravity=g)
        out["steps"] += 1
        if not st.converged:
            out["failed_steps"] += 1
            continue
        res.append(st.residual)
        eq.append(st.equilibrium_error)
    out["worst_residual"] = float(max(res))
    out["worst_equilibrium_error"] = float(max(eq))
    return out


def run(names: list[str], n: int, seed: int, t_max: float) -> dict[str, Any]:
    fig: dict[str, Any] = {"members": n, "seed": seed, "t_max_s": t_max, "scenarios": {}}
    t0 = time.perf_counter()
    for name in names:
        sc = load_scenario(name)
        rows = [scan_member(sc, m.draws, t_max) for m in draw_members(sc, n, seed)]
        ok = [r for r in rows if "worst_residual" in r]
        fig["scenarios"][name] = {
            "members": n,
            "reference_failed": [i for i, r in enumerate(rows) if not (r["reference"] and r["rig_reference"])],
            "step_failed": [i for i, r in enumerate(rows) if r["failed_steps"]],
            "failed_steps": int(sum(r["failed_steps"] for r in rows)),
            "steps": int(sum(r["steps"] for r in rows)),
            "worst_residual": max((r["worst_residual"] for r in ok), default=float("nan")),
            "worst_equilibrium_error": max((r["worst_equilibrium_error"] for r in ok), default=float("nan")),
        }
        s = fig["scenarios"][name]
        print(
            f"{name:22s} reference failed {len(s['reference_failed']):2d} {s['reference_failed']}  "
            f"members with failed steps {len(s['step_failed']):2d} ({s['failed_steps']} of {s['steps']} steps)  "
            f"worst residual {s['worst_residual']:.2e}, equilibrium {s['worst_equilibrium_error']:.2e}",
            flush=True,
        )
    fig["wall_s"] = time.perf_counter() - t0
    return fig


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--members", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--t-max", type=float, default=1.0, help="step the solve grid up to this time [s]")
    ap.add_argument("--scenario", action="append", help="a shipped scenario (default: every one)")
    a = ap.parse_args(argv)
    fig = run(a.scenario or scenario_names(), a.members, a.seed, a.t_max)
    print(json.dumps(fig, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
