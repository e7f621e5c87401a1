"""``bayes-proprio bench baseline``: Algorithm 1 estimates per second, against its grid-and-zoom reference.

Two streams of contact states on the NCR preset, each estimate from the true tensions and
displacements and the decoupled wrench with noise (0.002 N on the force, 0.01 N*mm on the
moment, as ``bench filter`` adds):

* ``hold`` - the held pull with a body contact of ``bench filter`` (its harness: every third
  state of the session's contact part, 90 states);
* ``slide`` - the same pull with the contact sliding from 8 to 16 mm along the backbone over
  200 states (0.04 mm per estimate, the contact moving as under a probe).

For each stream and both cost variants (``lengths``: cable lengths only, ``torques``: plus the
contact moment, as :class:`~bayes_proprio.filters.baseline_stream.BaselineEstimator` runs it):

* ``*_per_s`` - :class:`~bayes_proprio.models.baseline.Algorithm1` estimates per second of wall
  time, the best of five runs (a fresh estimator each run, its first estimate untimed);
* ``*_reference_per_s`` - the same for the grid-and-zoom search
  (:class:`~bayes_proprio.models.baseline_reference.GridZoomAlgorithm1`), timed in the same
  run, interleaved with the first;
* ``*_speedup`` - their ratio;
* ``*_max_ds_mm`` - the largest ``|s_c - s_c(reference)|`` over the stream, and
  ``*_max_cost_excess`` the largest ``cost - cost(reference)`` (chi-square units; negative: the
  fast search found the better minimum every time); it must stay below 5e-3, half a percent
  of one sigma squared, the margin ``s_tol`` leaves on a cost this curved (docs/baseline.md);
* ``*_solves`` / ``*_reference_solves`` - chain solves per estimate.

``baseline_per_s`` (the headline, target >= 5,000/s) is the hold stream with lengths only,
the setting ``bench filter`` times; ``speedup`` is its ratio (target >= 5).

``--profile`` instead runs the hold stream (lengths only) for both estimators and prints where
the time goes: the CPU time per estimate and the part of it inside the chain calls (timed
around each call, without a profiler), the chain calls, solves and Newton iterations per
estimate, and under :mod:`cProfile` the shares of the compiled chain kernel, the chain's Python
wrapper (:mod:`bayes_proprio.mechanics.chain`), the measurement model and the estimator's own
code (numpy calls charged to their callers; the profiler inflates Python-heavy code).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import time

import numpy as np

from bayes_proprio.design import load_preset
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.baseline import Algorithm1
from bayes_proprio.models.baseline_reference import GridZoomAlgorithm1
from bayes_proprio.models.decoupling import decouple
from bayes_proprio.models.measurement import MeasurementModel

from ._common import emit, machine, print_figures
from .bench_filter import synthetic_stream

TARGETS = {"baseline_per_s": 5000.0, "speedup": 5.0}
#: F/T noise on the decoupled wrench (force [N], moment [N*mm]), as bench filter adds
WRENCH_NOISE = [0.002] * 3 + [0.01] * 3


def hold_states(design, quick: bool):
    """bench filter's harness: contact states of its held session (every third one)."""
    _, truth = synthetic_stream(design, 0.5 if quick else 3.0)
    idx = np.flatnonzero(np.arange(len(truth.tensions)) > 0.55 * len(truth.tensions))[::3]
    return truth.tensions[idx], truth.wrench[idx], truth.displacements[idx]


def slide_states(design, quick: bool):
    """The held pull with the contact sliding from 8 to 16 mm."""
    n = 40 if quick else 200
    b = ChainModel(design).solve_displacement_batch(
        np.tile([1.8, -1.62], (n, 1)),
        np.tile([-0.15, 0.0, 0.05], (n, 1)),
        np.linspace(8.0, 16.0, n),
        in_contact=np.ones(n, bool),
        side=-1.0,
    )
    if not b.converged.all():
        raise RuntimeError("benchmark stream: a displacement solve did not converge")
    return b.tensions, b.wrench, b.displacements


def _timed(alg, T, W, D) -> tuple[float, list]:
    alg.estimate(T[0], W[0], D[0])  # the first estimate has no stream to start from: untimed
    t0 = time.perf_counter()
    out = [alg.estimate(T[i], W[i], D[i]) for i in range(1, len(T))]
    return (len(T) - 1) / (time.perf_counter() - t0), out


def compare(design, states, use_torques: bool, repeats: int) -> dict:
    """Rates of both searches on one stream (interleaved runs) and their agreement."""
    T, wrench, D = states
    W = decouple(design, wrench, T) + np.random.default_rng(1).normal(0, WRENCH_NOISE, (len(T), 6))
    mm = MeasurementModel(ChainModel(design), side=-1.0)
    fast, ref = [], []
    for _ in range(repeats):
        r_fast, e_fast = _timed(Algorithm1(mm, use_torques=use_torques), T, W, D)
        r_ref, e_ref = _timed(GridZoomAlgorithm1(mm, use_torques=use_torques), T, W, D)
        fast.append(r_fast)
        ref.append(r_ref)
    ds = np.array([a.s_c - b.s_c for a, b in zip(e_fast, e_ref)])
    excess = np.array([a.cost - b.cost for a, b in zip(e_fast, e_ref)])
    return {
        "per_s": float(np.max(fast)),
        "runs_per_s": fast,
        "reference_per_s": float(np.max(ref)),
        "reference_runs_per_s": ref,
        "speedup": float(np.max(fast) / np.max(ref)),
        "max_ds_mm": float(np.max(np.abs(ds))),
        "max_cost_excess": float(np.max(excess)),
        "converged": float(np.mean([e.search_converged for e in e_fast])),
        "solves": float(np.mean([e.evaluations for e in e_fast])),
        "reference_solves": float(np.mean([e.evaluations for e in e_ref])),
        "estimates": len(e_fast),
    }


#: profile groups: the file name fragments of each (the rest is numpy and the standard library)
GROUPS = {
    "kernel": ("mechanics/_kernel.py",),
    "chain_wrapper": ("mechanics/chain.py",),
    "measurement_model": ("models/measurement.py", "models/state.py", "models/decoupling.py"),
    "estimator": ("models/baseline.py", "models/baseline_reference.py", "models/residual_search.py"),
}


def profile(design, quick: bool) -> dict:
    """Where an estimate's time goes, for both searches (hold stream, lengths only)."""
    T, wrench, D = hold_states(design, quick)
    W = decouple(design, wrench, T) + np.random.default_rng(1).normal(0, WRENCH_NOISE, (len(T), 6))
    mm = MeasurementModel(ChainModel(design), side=-1.0)
    out: dict = {}
    for name, alg in (("fast", Algorithm1(mm)), ("reference", GridZoomAlgorithm1(mm))):
        alg.estimate(T[0], W[0], D[0])
        chain = alg.model.chain
        solve = chain.solve_force_arrays
        count = {"calls": 0, "solves": 0, "iterations": 0, "chain_s": 0.0}

        def counted(*args, solve=solve, count=count, **kw):
            t0 = time.process_time()
            b = solve(*args, **kw)
            count["chain_s"] += time.process_time() - t0
            count["calls"] += 1
            count["solves"] += len(b)
            count["iterations"] += int(b.iterations.sum())
            return b

        # the instance's attribute; the class is untouched (mypy: a method is not assignable)
        chain.solve_force_arrays = counted  # type: ignore[method-assign]
        # without the profiler: CPU time per estimate, and the part inside the chain calls
        t0 = time.process_time()
        for i in range(1, len(T)):
            alg.estimate(T[i], W[i], D[i])
        cpu = time.process_time() - t0
        chain_cpu = count["chain_s"]
        pr = cProfile.Profile(time.process_time)
        pr.enable()
        for i in range(1, len(T)):
            alg.estimate(T[i], W[i], D[i])
        pr.disable()
        del chain.solve_force_arrays
        st = pstats.Stats(pr)
        raw = st.stats  # type: ignore[attr-defined]  # pstats' documented table, missing from typeshed
        total = sum(v[2] for v in raw.values())
        shares = dict.fromkeys(GROUPS, 0.0)
        shares["numpy_and_other"] = 0.0
        for (fname, _, _), (_, _, tt, _, callers) in raw.items():
            group = next((g for g, keys in GROUPS.items() if any(k in fname for k in keys)), None)
            if group is None:
                # numpy and builtins: charge the caller that made the call
                by: dict[str, float] = {}
                for (cf, _, _), cv in callers.items():
                    g = next((g for g, keys in GROUPS.items() if any(k in cf for k in keys)), "numpy_and_other")
                    by[g] = by.get(g, 0.0) + cv[2]
                norm = sum(by.values()) or 1.0
                for g, v in by.items():
                    shares[g] += tt * v / norm
            else:
                shares[group] += tt
        n = len(T) - 1
        out[name] = {
            "cpu_us_per_estimate": 1e6 * cpu / n,
            "chain_call_us_per_estimate": 1e6 * chain_cpu / n,
            "profiled_us_per_estimate": 1e6 * total / n,
            "shares": {g: v / total for g, v in shares.items()},
            **{f"{k}_per_estimate": v / (2 * n) for k, v in count.items() if k != "chain_s"},
        }
        print(f"--- {name}: {1e6 * total / n:.0f} us per estimate under the profiler (CPU time)")
        st.sort_stats("tottime").print_stats(12)
    return out


def run(quick: bool = False) -> dict:
    design = load_preset("ncr_3p5mm")
    repeats = 1 if quick else 5
    fig: dict = {"quick": quick, "machine": machine(), "repeats": repeats}
    for stream, states in (("hold", hold_states(design, quick)), ("slide", slide_states(design, quick))):
        for cost, tq in (("lengths", False), ("torques", True)):
            for k, v in compare(design, states, tq, repeats).items():
                fig[f"{stream}_{cost}_{k}"] = v
    fig["baseline_per_s"] = fig["hold_lengths_per_s"]
    fig["reference_per_s"] = fig["hold_lengths_reference_per_s"]
    fig["speedup"] = fig["hold_lengths_speedup"]
    fig["targets"] = TARGETS
    fig["targets_met"] = all(fig[k] >= v for k, v in TARGETS.items())
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench baseline", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a short run, for the test suite")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    p.add_argument("--profile", action="store_true", help="where the time goes (cProfile), instead of the timing")
    a = p.parse_args(argv)
    if a.profile:
        prof = profile(load_preset("ncr_3p5mm"), a.quick)
        for name, v in prof.items():
            print(
                f"{name}: {v['cpu_us_per_estimate']:.0f} us CPU per estimate, "
                f"{v['chain_call_us_per_estimate']:.0f} us of it in {v['calls_per_estimate']:.2f} chain calls "
                f"({v['solves_per_estimate']:.1f} solves, {v['iterations_per_estimate']:.1f} Newton iterations); "
                "under the profiler: " + " ".join(f"{g} {100 * x:.0f}%" for g, x in v["shares"].items())
            )
        print(emit("baseline_profile", {"quick": a.quick, "machine": machine(), **prof}, a.out))
        return 0
    fig = run(a.quick)
    keys = ["baseline_per_s", "reference_per_s", "speedup"]
    for stream in ("hold", "slide"):
        for cost in ("lengths", "torques"):
            keys += [
                f"{stream}_{cost}_{k}"
                for k in ("per_s", "reference_per_s", "speedup", "max_ds_mm", "max_cost_excess", "solves")
            ]
    print_figures(fig, keys, TARGETS, width=34)
    print(emit("baseline", fig, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
