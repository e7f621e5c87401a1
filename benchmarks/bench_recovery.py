"""bench recovery: the online filter after out-of-range values and a garbage burst on the F/T.

On the twin's ``weight_steps`` (seed 5, 6 s; a 20 g weight at s_c = 11 mm from 2.7 s), the
F/T stream is replaced from 3.0 s to 3.5 s by unflagged garbage, uniform in +-A N (+-10 A
N*mm), for A = 5, 50 and 1e6 (out of range).  The figure is how long after the burst the
force error stays outside 3 sigma of the clean run's (``|e_burst - e_clean| > 3 sd_clean``,
sd the clean estimate's force standard deviation, trace norm); target <= 0.5 s.  The last
line is JSON.

``--clean`` adds the false-alarm check: every shipped scenario simulated and filtered
without faults, with the monitor's counts (suspect blocks, bursts, re-initialisations) and
its mean jump statistic (3 expected).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ._common import emit, machine

G = 0.00980665
T0, T1 = 3.0, 3.5


def _run(samples, design, amp: float):
    from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
    from bayes_proprio.samples import Sample, Stream

    est = OnlineEstimator(design, FilterOptions(kind="ukf"))
    rng = np.random.default_rng(1)
    rows = []
    for s in samples:
        if amp and s.stream is Stream.WRENCH and T0 <= s.t < T1:
            s = Sample(s.stream, s.t, rng.uniform(-amp, amp, 6) * np.array([1, 1, 1, 10, 10, 10]), s.flags, s.seq)
        e = est.process(s)
        if e is not None:
            rows.append((e.t, *e.mean[:3], np.sqrt(np.trace(e.cov[:3, :3]))))
    return np.array(rows), est


def run(quick: bool) -> dict:
    from bayes_proprio.design import loads_design
    from bayes_proprio.drivers.replay import ReplayDriver
    from bayes_proprio.errors import SessionError
    from bayes_proprio.session import read_session
    from bayes_proprio.twin import load_scenario, simulate

    dur = 4.5 if quick else 6.0
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "ws.h5"
        simulate(load_scenario("weight_steps"), duration_s=dur, seed=5).write(p)
        ses = read_session(p)
        samples = list(ReplayDriver(p, speed=None))
    design = loads_design(ses.design_toml, "session")
    R = design.ft_sensor.rotation
    clean, _ = _run(samples, design, 0.0)
    t = clean[:, 0]
    tr = ses.truth
    if tr is None:
        raise SessionError(f"{p}: the simulated weight_steps session holds no ground truth; re-run the benchmark")
    truth = np.array([np.interp(t, tr.t, (tr.contact_force @ R)[:, k]) for k in range(3)]).T
    err_c = np.linalg.norm(clean[:, 1:4] - truth, axis=1)
    out = {}
    for amp in (50.0,) if quick else (5.0, 50.0, 1e6):
        w = time.perf_counter()
        rows, est = _run(samples, design, amp)
        err = np.linalg.norm(rows[:, 1:4] - truth, axis=1)
        outside = (t >= T1) & (np.abs(err - err_c) > 3 * clean[:, 4])
        back = float(t[outside].max() - T1) if outside.any() else 0.0
        later = t >= T1 + 0.5
        out[f"{amp:g}"] = {
            "recovered_after_s": round(back, 4),
            "err_after_g_median": round(float(np.median(err[later])) / G, 3),
            "err_clean_g_median": round(float(np.median(err_c[later])) / G, 3),
            "faults": est.health.counters.as_dict(),
            "rejected": est.counters.rejected,
            "wall_s": round(time.perf_counter() - w, 1),
        }
    return {
        "bursts": out,
        "worst_recovery_s": max(v["recovered_after_s"] for v in out.values()),
        "target_s": 0.5,
        "scenario": "weight_steps",
        "duration_s": dur,
        "quick": quick,
        "machine": machine(),
    }


def clean_runs() -> dict:
    """Monitor counts on every shipped scenario without injected faults."""
    from bayes_proprio.design import loads_design
    from bayes_proprio.drivers.replay import ReplayDriver
    from bayes_proprio.filters.online import OnlineEstimator
    from bayes_proprio.session import read_session
    from bayes_proprio.twin import load_scenario, scenario_names, simulate

    out = {}
    with tempfile.TemporaryDirectory() as d:
        for name in scenario_names():
            p = Path(d) / f"{name}.h5"
            simulate(load_scenario(name)).write(p)
            est = OnlineEstimator(loads_design(read_session(p, truth=False).design_toml, name))
            for s in ReplayDriver(p, speed=None):
                est.process(s)
            c = est.health.counters
            out[name] = {
                "suspect_blocks": c.suspect_blocks,
                "bursts": c.bursts,
                "divergences": c.divergences,
                "reinitialisations": c.reinitialisations,
                "mean_jump_chi2": round(c.mean_jump_chi2, 3),
                "rejected": est.counters.rejected,
            }
            print(f"clean {name:20s} {out[name]}", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench recovery", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="4.5 s and one amplitude (the test suite)")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    p.add_argument("--clean", action="store_true", help="also filter every shipped scenario without faults")
    a = p.parse_args(argv)
    fig = run(a.quick)
    if a.clean:
        fig["clean"] = clean_runs()
        fig["clean_false_alarms"] = sum(v["bursts"] + v["divergences"] for v in fig["clean"].values())
    for amp, v in fig["bursts"].items():
        print(
            f"garbage +-{amp:>6s} N: back within 3 sigma of the clean run {v['recovered_after_s']:.3f} s after the "
            f"burst; median error after {v['err_after_g_median']:.2f} g (clean {v['err_clean_g_median']:.2f} g); "
            f"faults {v['faults']}"
        )
    print(emit("recovery", fig, a.out))
    return 0 if fig["worst_recovery_s"] <= fig["target_s"] else 1


if __name__ == "__main__":
    sys.exit(main())
