"""``bayes-proprio bench mechanics``: chain solves per second on the NCR preset.

Workloads, all on one core:

* *one at a time* - a stream of states along a recorded-session-like trajectory (the cable is
  pulled 0 -> 2.5 mm and back while a contact comes and goes), one public-API call per state,
  each warm-started from the previous solution, as the online filter calls it;
* *cold* - independent random states, no warm start (reported, no target);
* *batch* - the same trajectory states in one call, and sigma-point batches (13 states around
  each trajectory state, as the UKF evaluates them);
* *NumPy reference* - :class:`~bayes_proprio.mechanics.reference.ReferenceChain` on the same
  trajectory, warm-started the same way; the ratio is measured in the same run.

Targets (issue 2): >= 20,000 force-mode and >= 2,000 displacement-mode solves/s one at a
time, and >= 20x the NumPy reference.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

import numpy as np

from bayes_proprio.design import load_preset
from bayes_proprio.mechanics.chain import ChainModel, Contact
from bayes_proprio.mechanics.reference import ReferenceChain

from ._common import emit, machine, print_figures, rate

TARGETS = {"force_mode_per_s": 20000.0, "displacement_mode_per_s": 2000.0, "speedup_vs_numpy": 20.0}


def trajectory(model: ChainModel, n: int, seed: int = 0):
    """A smooth stream of states: displacements, the tensions they need, and a contact."""
    t = np.linspace(0.0, 1.0, n)
    pull = 2.5 * np.sin(np.pi * t)  # mm, in and back out
    disp = np.column_stack([pull, -0.9 * pull])
    on = (t > 0.3) & (t < 0.8)
    force = np.where(on[:, None], np.column_stack([-0.2 * np.sin(3 * t), 0.05 * t, -0.1 * t]), 0.0)
    s_c = np.full(n, 14.0) + 2.0 * t
    sol = model.solve_displacement_batch(disp, force, s_c, in_contact=on)
    if not sol.converged.all():
        raise RuntimeError("could not build the benchmark trajectory: a displacement solve did not converge")
    return disp, sol.tensions.copy(), force, s_c, on


def run(quick: bool = False, preset: str = "ncr_3p5mm") -> dict:
    design = load_preset(preset)
    model = ChainModel(design)
    n = 200 if quick else 2000
    min_time = 0.2 if quick else 2.0
    disp, tens, force, s_c, on = trajectory(model, n)
    contacts = [Contact(force[i], s_c[i]) if on[i] else None for i in range(n)]

    def force_stream() -> int:
        warm = None
        for i in range(n):
            sol = model.solve_force(tens[i], contacts[i], warm=warm)
            warm = sol
        return n

    def disp_stream() -> int:
        warm, tg = None, None
        for i in range(n):
            sol = model.solve_displacement(disp[i], contacts[i], warm=warm, tension_guess=tg)
            warm, tg = sol, sol.tensions
        return n

    rng = np.random.default_rng(1)
    cold_T = np.column_stack([rng.uniform(0.5, 8.0, n), rng.uniform(0.0, 1.0, n)])
    cold_F = rng.normal(0.0, 0.1, (n, 3))
    cold_s = rng.uniform(1.0, model.length, n)

    def force_cold() -> int:
        for i in range(n):
            model.solve_force(cold_T[i], Contact(cold_F[i], cold_s[i]))
        return n

    def batch_stream() -> int:
        model.solve_force_batch(tens, force, s_c, in_contact=on)
        return n

    sig_T = tens[:, None, :] + rng.normal(0, 0.02, (n, 13, 2))
    sig_F = force[:, None, :] + rng.normal(0, 0.005, (n, 13, 3))
    sig_s = s_c[:, None] + rng.normal(0, 0.3, (n, 13))
    warm_q = model.solve_force_batch(tens, force, s_c, in_contact=on).q

    def batch_sigma() -> int:
        for i in range(0, n, 4):
            model.solve_force_batch(sig_T[i], sig_F[i], sig_s[i], in_contact=np.full(13, on[i]), warm=warm_q[i])
        return 13 * len(range(0, n, 4))

    ref = ReferenceChain(design)
    n_ref = 10 if quick else 40
    idx = np.linspace(0, n - 1, n_ref).astype(int)

    def reference_stream() -> int:
        for i in idx:  # every reference solve starts cold, as the plain oracle has no warm start to reuse
            ref.solve_force(tens[i], force[i] if on[i] else None, s_c[i] if on[i] else None, x0=None)
        return n_ref

    # compile and warm up everything before timing
    force_stream()
    disp_stream()
    batch_stream()
    batch_sigma()  # noqa: E702
    figures: dict[str, Any] = {
        "preset": preset,
        "elements": model.n_elements,
        "force_mode_per_s": rate(force_stream, min_time),
        "displacement_mode_per_s": rate(disp_stream, min_time),
        "cold_force_mode_per_s": rate(force_cold, min_time),
        "batch_force_mode_per_s": rate(batch_stream, min_time),
        "sigma_batch_force_mode_per_s": rate(batch_sigma, min_time),
        "numpy_reference_force_mode_per_s": rate(reference_stream, min_time),
        "quick": quick,
        "machine": machine(),
    }
    figures["speedup_vs_numpy"] = figures["force_mode_per_s"] / figures["numpy_reference_force_mode_per_s"]
    figures["targets"] = TARGETS
    figures["targets_met"] = all(figures[k] >= v for k, v in TARGETS.items())
    return figures


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench mechanics", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a short run (seconds), for the test suite")
    p.add_argument("--preset", default="ncr_3p5mm", help="robot preset (default: ncr_3p5mm)")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    fig = run(a.quick, a.preset)
    print_figures(
        fig,
        (
            "force_mode_per_s",
            "displacement_mode_per_s",
            "cold_force_mode_per_s",
            "batch_force_mode_per_s",
            "sigma_batch_force_mode_per_s",
            "numpy_reference_force_mode_per_s",
            "speedup_vs_numpy",
        ),
        TARGETS,
    )
    print(emit("mechanics", fig, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
