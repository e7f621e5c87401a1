"""``bayes-proprio bench filter``: online estimator speed and latency on one core, measured in the same run.

The stream is a synthetic pull-and-hold session with a body contact from mid-way
(:func:`synthetic_stream`: 7 kHz F/T, 1.6 kHz tension, 1 kHz encoder; one update per tension
sample, 13 sigma points and two tension-sensitivity rows per UKF update in one compiled solve;
without contact only the 5 that move ``eta``).  Every sample's :meth:`OnlineEstimator.process`
is timed; the time of a phase includes ingesting all of its samples.

* ``ukf_per_s`` / ``ekf_per_s`` - measurement updates per second in contact (the issue's
  figure), the best of five runs (all in ``*_runs_per_s``, their median in ``*_median_per_s``).
  The best, as :mod:`timeit` advises: other load on the machine only ever slows a run down;
* ``*_free_per_s`` - the same without contact, ``*_stream_per_s`` over the whole stream;
* ``latency_p50_ms``, ``latency_p99_ms``, ``latency_max_ms`` - from a tension sample's arrival
  (``process()`` entry) to its estimate (its return), over the whole session of the UKF's best
  run (``ekf_latency_*`` the EKF's); ``latency_cpu_*`` the same on the thread's CPU clock (the
  update's own cost: on a shared machine the wall-clock tail is the scheduler's);
* ``*_ft_sample_us``, ``*_encoder_sample_us`` - the median time to ingest one F/T and one
  encoder sample (screening, block accumulation, the regime detector), best run;
* ``margin_vs_1600hz`` - the slower of the UKF's contact and contact-free estimate rates over
  the 1.6 kHz tension rate (> 1: it keeps up);
* ``baseline_per_s`` - Algorithm 1 estimates per second (global bracketing over ``s_c``), its
  public :meth:`~bayes_proprio.models.baseline.Algorithm1.estimate` on contact states;
* ``reference_ukf_per_s`` - filterpy's own ``UnscentedKalmanFilter.predict``/``update`` with the
  same compiled chain (one ``MeasurementModel.predict`` call per sigma point, as filterpy calls
  ``hx``, warm-started from the previous call's solution) on the same contact states, the
  in-run reference; ``ukf_speedup_vs_reference`` the ratio.

Targets (issue 19, in contact, best of five): UKF >= 7,000 updates/s, EKF >= 10,000/s, >= 5x
the filterpy-driven reference, latency p99 <= 1 ms, Algorithm 1 >= 5,000 estimates/s.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from bayes_proprio.design import load_preset
from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.baseline import Algorithm1
from bayes_proprio.models.decoupling import decouple
from bayes_proprio.models.measurement import MeasurementModel
from bayes_proprio.samples import Sample, Stream

from ._common import emit, machine, print_figures

TARGETS = {
    "ukf_per_s": 7000.0,
    "ekf_per_s": 10000.0,
    "ukf_speedup_vs_reference": 5.0,
    "baseline_per_s": 5000.0,
}
#: upper bounds (lower is better)
LATENCY_TARGETS = {"latency_p99_ms": 1.0}
TENSION_RATE_HZ = 1600.0


def synthetic_stream(design, duration: float, seed: int = 0):
    """A pull-and-hold session with a body contact from mid-way; sensor noise as the presets."""
    rng = np.random.default_rng(seed)
    model = ChainModel(design)
    ts = np.arange(0.0, duration, 1 / 200)
    p = np.minimum(ts / (0.4 * duration), 1.0) * 1.8
    on = ts > 0.5 * duration
    b = model.solve_displacement_batch(
        np.column_stack([p, -0.9 * p]),
        np.tile([-0.15, 0.0, 0.05], (len(ts), 1)),
        np.full(len(ts), 13.0),
        in_contact=on,
        side=-1.0,
    )
    if not b.converged.all():
        raise RuntimeError("benchmark session: a displacement solve did not converge")

    def interp(tq, Y):
        return np.column_stack([np.interp(tq, ts, Y[:, k]) for k in range(Y.shape[1])])

    out = []
    for stream, rate, Y, std in (
        (Stream.WRENCH, 7000, b.wrench, [0.006] * 3 + [0.03] * 3),
        (Stream.TENSION, 1600, b.tensions, 0.02),
        (Stream.DISPLACEMENT, 1000, b.displacements, 0),
    ):
        t = np.arange(0.0, duration, 1 / rate)
        V = interp(t, Y) + rng.normal(0, 1, (len(t), Y.shape[1])) * np.asarray(std)
        out += [Sample(stream, ti, v) for ti, v in zip(t, V)]
    out.sort(key=lambda s: s.t)
    return out, b


def _timed_run(design, kind: str, samples, chain) -> dict:
    """One run of the online estimator over ``samples``, every ``process()`` call timed."""
    est = OnlineEstimator(design, FilterOptions(kind=kind, side=-1.0), chain=chain)
    spent = {True: 0.0, False: 0.0}
    updates = {True: 0, False: 0}
    latency = []
    cpu = []
    ingest: dict[Stream, list[float]] = {Stream.WRENCH: [], Stream.DISPLACEMENT: []}
    clock = time.perf_counter
    thread_clock = time.thread_time
    tension = Stream.TENSION
    for s in samples:
        phase = est.in_contact
        u = est.counters.updates
        c0 = thread_clock() if s.stream is tension else 0.0
        t0 = clock()
        e = est.process(s)
        dt = clock() - t0
        spent[phase] += dt
        updates[phase] += est.counters.updates - u
        if e is not None:
            latency.append(dt)
            cpu.append(thread_clock() - c0)
        elif s.stream in ingest:
            ingest[s.stream].append(dt)
    total = spent[True] + spent[False]
    return {
        "contact": updates[True] / spent[True] if spent[True] else float("nan"),
        "free": updates[False] / spent[False] if spent[False] else float("nan"),
        "stream": (updates[True] + updates[False]) / total,
        "estimates": len(latency),
        "latency_ms": np.asarray(latency) * 1e3,
        "cpu_ms": np.asarray(cpu) * 1e3,
        "ft_sample_us": float(np.median(ingest[Stream.WRENCH])) * 1e6,
        "encoder_sample_us": float(np.median(ingest[Stream.DISPLACEMENT])) * 1e6,
    }


def _filter_figures(design, kind: str, samples, repeats: int) -> tuple[dict, OnlineEstimator]:
    warm = OnlineEstimator(design, FilterOptions(kind=kind, side=-1.0))
    list(warm.run(samples))  # compile every code path (onset, baseline) before timing
    runs = [_timed_run(design, kind, samples, warm.chain) for _ in range(repeats)]
    best = max(runs, key=lambda r: r["contact"])
    lat = best["latency_ms"]
    pre = "" if kind == "ukf" else "ekf_"
    fig = {
        f"{kind}_per_s": best["contact"],
        f"{kind}_median_per_s": float(np.median([r["contact"] for r in runs])),
        f"{kind}_runs_per_s": [r["contact"] for r in runs],
        f"{kind}_free_per_s": max(r["free"] for r in runs),
        f"{kind}_stream_per_s": max(r["stream"] for r in runs),
        f"{kind}_estimates": best["estimates"],
        f"{pre}latency_p50_ms": float(np.percentile(lat, 50)),
        f"{pre}latency_p99_ms": float(np.percentile(lat, 99)),
        f"{pre}latency_max_ms": float(np.max(lat)),
        # the same on the thread's CPU clock: the update's own cost, without the time the
        # scheduler gave other processes (on a shared machine the wall-clock tail is theirs)
        f"{pre}latency_cpu_p50_ms": float(np.percentile(best["cpu_ms"], 50)),
        f"{pre}latency_cpu_p99_ms": float(np.percentile(best["cpu_ms"], 99)),
        f"{pre}latency_cpu_max_ms": float(np.max(best["cpu_ms"])),
        f"{kind}_ft_sample_us": min(r["ft_sample_us"] for r in runs),
        f"{kind}_encoder_sample_us": min(r["encoder_sample_us"] for r in runs),
    }
    return fig, warm


def _contact_states(design, truth):
    """Contact states of the session (every third from 55% on), their decoupled wrenches with
    F/T noise, for Algorithm 1 and the reference."""
    idx = np.flatnonzero(np.arange(len(truth.tensions)) > 0.55 * len(truth.tensions))[::3]
    rng = np.random.default_rng(1)
    wc = decouple(design, truth.wrench[idx], truth.tensions[idx]) + rng.normal(
        0, [0.002] * 3 + [0.01] * 3, (len(idx), 6)
    )
    return idx, wc


def _baseline_rate(mm: MeasurementModel, truth, idx, wc, n: int) -> float:
    alg = Algorithm1(mm)
    alg.estimate(truth.tensions[idx[0]], wc[0], truth.displacements[idx[0]])  # compile, warm
    n = min(len(idx), n)
    t0 = time.perf_counter()
    for i in range(n):
        alg.estimate(truth.tensions[idx[i]], wc[i], truth.displacements[idx[i]])
    return n / (time.perf_counter() - t0)


def _reference_rate(mm: MeasurementModel, truth, idx, wc, n: int, repeats: int) -> float:
    """filterpy's ``UnscentedKalmanFilter`` predict/update on the contact states, its ``hx``
    calling the same compiled chain for one sigma point per call (as filterpy calls it)."""
    lay = mm.layout
    streams = mm.streams()
    nc = mm.chain.n_cables
    warm = [None]
    T = [truth.tensions[idx[0]]]

    def hx(x):
        Z, b = mm.predict(x[None], T[0], streams, True, warm[0])
        warm[0] = b[0]
        return Z[0]

    n = min(len(idx), n)
    rates = []
    for _ in range(repeats):
        ukf = UnscentedKalmanFilter(
            lay.dim, nc + 6, 1 / 1600, hx, lambda x, dt: x, MerweScaledSigmaPoints(lay.dim, 0.5, 2.0, 0.0)
        )
        ukf.x = lay.pack([-0.15, 0.0, 0.05], 13.0, np.ones(nc))
        ukf.P = np.diag([1e-4] * 3 + [1.0] + [0.01] * nc)
        ukf.Q = np.diag([1e-6] * 3 + [1e-4] + [1e-6] * nc)
        ukf.R = np.diag([1e-4] * nc + [1e-4] * 3 + [1e-2] * 3)
        t0 = time.perf_counter()
        for i in range(n):
            T[0] = truth.tensions[idx[i]]
            ukf.predict()
            ukf.x = lay.clip(ukf.x)
            ukf.update(np.concatenate([truth.displacements[idx[i]], wc[i]]))
            ukf.x = lay.clip(ukf.x)
        rates.append(n / (time.perf_counter() - t0))
    return max(rates)


def run(quick: bool = False) -> dict:
    design = load_preset("ncr_3p5mm")
    duration = 0.5 if quick else 3.0
    samples, truth = synthetic_stream(design, duration)
    fig: dict = {"quick": quick, "machine": machine(), "duration_s": duration}
    repeats = 1 if quick else 5
    from bayes_proprio.progress import bar

    for kind in bar(("ukf", "ekf"), desc="bench filter", unit="filter"):  # between timed runs only
        f, warm = _filter_figures(design, kind, samples, repeats)
        fig.update(f)
    fig["margin_vs_1600hz"] = min(fig["ukf_per_s"], fig["ukf_free_per_s"]) / TENSION_RATE_HZ
    mm = MeasurementModel(warm.chain, side=-1.0)  # the last timed filter's warmed-up chain
    idx, wc = _contact_states(design, truth)
    fig["baseline_per_s"] = _baseline_rate(mm, truth, idx, wc, 20 if quick else 200)
    fig["reference_ukf_per_s"] = _reference_rate(mm, truth, idx, wc, 5 if quick else 60, 1 if quick else 3)
    fig["ukf_speedup_vs_reference"] = fig["ukf_per_s"] / fig["reference_ukf_per_s"]
    fig["targets"] = {**TARGETS, **LATENCY_TARGETS}
    met = {k: fig[k] >= v for k, v in TARGETS.items()}
    met.update({k: fig[k] <= v for k, v in LATENCY_TARGETS.items()})
    fig["targets_met_each"] = met
    fig["targets_met"] = all(met.values())
    return fig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench filter", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="a short run, for the test suite")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    fig = run(a.quick)
    print_figures(
        fig,
        (
            "ukf_per_s",
            "ukf_median_per_s",
            "ukf_free_per_s",
            "ukf_stream_per_s",
            "ekf_per_s",
            "ekf_free_per_s",
            "baseline_per_s",
            "reference_ukf_per_s",
            "ukf_speedup_vs_reference",
            "margin_vs_1600hz",
            "ukf_ft_sample_us",
            "ukf_encoder_sample_us",
        ),
        TARGETS,
    )
    print_figures(
        fig,
        (
            "latency_p50_ms",
            "latency_p99_ms",
            "latency_max_ms",
            "latency_cpu_p50_ms",
            "latency_cpu_p99_ms",
            "latency_cpu_max_ms",
            "ekf_latency_p99_ms",
            "ekf_latency_cpu_p99_ms",
        ),
        LATENCY_TARGETS,
        True,
    )
    print(emit("filter", fig, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
