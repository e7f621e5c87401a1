"""``bayes-proprio bench accuracy``: every estimator on every shipped scenario of the simulated twin.

The twin runs a design perturbed a few percent from the estimator's (each scenario's
``[truth_design]``) with several BCM elements per flexure, so the estimators meet a model that
differs in parameters and in structure.  Estimators: the paper's Algorithm 1 (``baseline``, at
100 Hz on block means), the UKF and the EKF, each with and without the torque channels
(``*_notorque``; Algorithm 1 keeps a stopped cable's last sliding friction state), and the
GTSAM fixed-lag smoother (``smoother``, ``smoother_notorque``).  Metrics
(:func:`bayes_proprio.metrics.accuracy`): ``force_err_g``,
``s_c_err_mm`` (in contact), ``tip_err_mm`` (without contact), ``coverage95`` (also split into
``coverage95_force`` and ``coverage95_s_c``) and ``nees``.

Issue 4's targets: force error <= 0.9 g on tip loads and <= 1.5 g on body contacts; s_c error
<= 0.6 mm on active contacts and <= 0.4 mm after a reciprocating reset; tip error <= 0.3 mm
without contact; 95% coverage in 92-98%.  The last line is JSON keyed by scenario, then
estimator.
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from bayes_proprio.metrics import accuracy
from bayes_proprio.montecarlo import estimator_series, samples_of, truth_of

from ._common import emit, machine

ESTIMATORS = (
    "baseline",
    "baseline_notorque",
    "ukf",
    "ukf_notorque",
    "ekf",
    "ekf_notorque",
    "smoother",
    "smoother_notorque",
)
QUICK_SCENARIOS = ("tip_load", "active_contact")


def evaluate_scenario(name: str, duration: float | None, estimators: tuple[str, ...]) -> dict:
    from bayes_proprio.twin import load_scenario, simulate

    sc = load_scenario(name)
    t0 = time.perf_counter()
    res = simulate(sc, duration_s=duration)
    t_sim = time.perf_counter() - t0
    samples = samples_of(res)
    truth = truth_of(res)
    sides = res.truth.contact_sides
    side = float(sides[0]) if len(sides) else -1.0
    out: dict[str, float | dict[str, float]] = {"_simulate_s": t_sim, "_failed_truth_states": int(res.n_failed)}
    for est in estimators:
        t0 = time.perf_counter()
        r = estimator_series(est, res.design, samples, side)
        t, mean, cov, inc, tip = r["t"], r["mean"], r["cov"], r["in_contact"], r["tip"]
        m = accuracy(t, mean, cov, inc, tip, truth)
        if name == "reciprocating_reset":
            # the target is the error after the reset: from the end of the last stroke on
            t_reset = float(sc.breakpoints(res.duration_s)[-1]) + 0.3
            after = accuracy(
                t[t >= t_reset],
                mean[t >= t_reset],
                None if cov is None else cov[t >= t_reset],
                inc[t >= t_reset],
                tip[t >= t_reset],
                truth,
            )
            m["s_c_err_after_reset_mm"] = after.get("s_c_err_mm", float("nan"))
            before = (t >= t_reset - 3.0) & (t < t_reset - 2.3)
            m["s_c_err_before_reset_mm"] = accuracy(t[before], mean[before], None, inc[before], tip[before], truth).get(
                "s_c_err_mm", float("nan")
            )
        m["run_s"] = time.perf_counter() - t0
        out[est] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()}
    return out


def run(
    quick: bool = False, scenarios: list[str] | None = None, duration: float | None = None, workers: int = 2
) -> dict:
    from bayes_proprio.twin import scenario_names

    names = scenarios or (list(QUICK_SCENARIOS) if quick else scenario_names())
    if quick:
        duration = duration or 3.0
    estimators = ("baseline", "ukf", "ekf_notorque", "smoother") if quick else ESTIMATORS
    t0 = time.perf_counter()
    if workers > 1 and len(names) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            results = dict(
                zip(names, ex.map(evaluate_scenario, names, [duration] * len(names), [estimators] * len(names)))
            )
    else:
        from bayes_proprio.progress import bar

        results = {
            n: evaluate_scenario(n, duration, estimators) for n in bar(names, desc="bench accuracy", unit="scenario")
        }
    results["_meta"] = {
        "quick": quick,
        "machine": machine(),
        "wall_s": time.perf_counter() - t0,
        "duration_override_s": duration,
    }
    return results


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if "--physics=exact" in argv or any(
        a == "--physics" and argv[i + 1 : i + 2] == ["exact"] for i, a in enumerate(argv)
    ):
        from . import bench_accuracy_exact  # the exact-physics twin's ensembles

        return bench_accuracy_exact.main([a for a in argv if a != "--physics=exact"])
    p = argparse.ArgumentParser(prog="bayes-proprio bench accuracy", description=__doc__.split("\n")[0])
    p.add_argument(
        "--physics",
        choices=("bcm", "exact"),
        default="bcm",
        help="the twin: BCM (default) or the exact-physics ensembles (benchmarks/bench_accuracy_exact.py)",
    )
    p.add_argument("--quick", action="store_true", help="two short scenarios and three estimators (the test suite)")
    p.add_argument("--scenario", action="append", help="run only this scenario (repeatable)")
    p.add_argument("--duration", type=float, default=None, help="override every scenario's duration [s]")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    res = run(a.quick, a.scenario, a.duration, a.workers)
    keys = (
        "force_err_g",
        "s_c_err_mm",
        "tip_err_mm",
        "coverage95",
        "coverage95_force",
        "coverage95_s_c",
        "nees",
        "s_c_err_after_reset_mm",
    )
    print(f"{'scenario':22s} {'estimator':18s} " + " ".join(f"{k[:12]:>12s}" for k in keys))
    for sc, per in res.items():
        if sc.startswith("_"):
            continue
        for est, m in per.items():
            if est.startswith("_"):
                continue
            print(f"{sc:22s} {est:18s} " + " ".join(f"{m.get(k, float('nan')):12.3f}" for k in keys))
    print(emit("accuracy", res, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
