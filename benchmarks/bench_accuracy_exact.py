"""``bayes-proprio bench accuracy --physics exact``: every estimator on the exact-physics twin's ensembles.

For every scenario, ``--ensemble N`` members (default 8) are drawn from the scenario's
``[exact.ensemble]`` ranges (:mod:`bayes_proprio.twin.ensemble`), simulated on the exact twin
(:mod:`bayes_proprio.twin.exact`) and scored for every estimator with
:func:`bayes_proprio.montecarlo.score`.  The members run on a process pool (``--workers``).
The same scenarios on the BCM twin (one run each, as ``bench accuracy``) are given side by side
under the top-level key ``"bcm"``.

Rig conventions: the exact twin's F/T is tared and its encoders zeroed at the reference state
(cables at the pretension); the session records that (``ft_tare``, ``encoder_zero``) and
:class:`bayes_proprio.models.rig.RigConventions` puts the samples back on the model's scale, as
``filter`` and ``smooth`` do.  The robot's self-weight, the antagonist's force control and the
per-edge friction are not modelled by the estimators.  Contact side: the scenario contact's.

Figures (per scenario and estimator, each the ensemble mean; ``<key>_worst`` the worst draw:
largest error, coverage farthest from 0.95): ``force_err_g``, ``s_c_err_mm``, ``tip_err_mm``,
``coverage95_force``, ``coverage95_s_c``, ``nees`` with its chi-square 95% band for the pooled
count (``nees_band_lo``, ``nees_band_hi``, treating samples as independent), ``mismatch_frac``,
and the multi-contact rates: ``multi_detect`` and ``multi_false_alarm``.  For the online filters
(``ukf``, ``ekf``, ``*_notorque``) on the scenarios ``--two-contact-detector`` names
(``two_contacts``, the default; ``all``: the eight of ``benchmarks/bench_two_contacts.py``, about
6 s more per member; ``off``) they come from the two-contact detector
(``FilterOptions.two_contact``; its increment test and window GLR,
:mod:`bayes_proprio.models.multicontact`), replayed once per member on the filter's inputs:
``multi_detect`` the fraction of rows with two true contacts of at least 10 g each where
``P(two) > 0.5``, ``multi_false_alarm`` the fraction of rows with one true contact acting where
it is.  Otherwise, and for Algorithm 1 and the
smoother, they are the ``nis-mismatch`` flag's (rows with two or more true contacts flagged;
rows with at most one), the smoother having none.  ``multi_source`` (top level) names which.
The last line is JSON keyed by scenario, then estimator, with ``"physics": "exact"``.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from scipy import stats

from bayes_proprio.montecarlo import estimator_series, samples_of, score, truth_of

from ._common import emit, machine
from .exact_rig import rig_corrected

ESTIMATORS = ("baseline", "ukf", "ekf", "smoother")
QUICK_ESTIMATORS = ("baseline", "ukf", "smoother")
QUICK_SCENARIOS = ("tip_load",)
QUICK_DURATION_S = 2.0
KEYS = (
    "force_err_g",
    "s_c_err_mm",
    "tip_err_mm",
    "coverage95_force",
    "coverage95_s_c",
    "nees",
    "mismatch_frac",
    "multi_detect",
    "multi_false_alarm",
)
_COVERAGE = ("coverage95", "coverage95_force", "coverage95_s_c")


def _multi(series, res) -> dict[str, float]:
    tr = res.truth
    ok = tr.converged
    t = np.asarray(series["t"], float)
    j = np.clip(np.searchsorted(tr.t[ok], t, side="right") - 1, 0, max(int(ok.sum()) - 1, 0))
    n_true = tr.n_contacts[ok][j]
    flag = np.asarray(series["mismatch"], bool)
    has_flag = series["cov"] is not None and "nis" in series and np.isfinite(np.asarray(series["nis"], float)).any()
    multi, single = n_true >= 2, n_true <= 1
    nan = float("nan")
    return {
        "multi_detect": float(flag[multi].mean()) if has_flag and multi.any() else nan,
        "multi_false_alarm": float(flag[single].mean()) if has_flag and single.any() else nan,
    }


#: Estimators that carry the two-contact detector (``FilterOptions.two_contact``).
DETECTOR_ESTIMATORS = ("ukf", "ekf", "ukf_notorque", "ekf_notorque")


def detector_scenarios(which: str) -> tuple[str, ...]:
    """The scenarios ``--two-contact-detector`` names: ``off``, ``two_contacts`` or ``all``."""
    from .bench_two_contacts import SINGLE, TWO

    return {"off": (), "two_contacts": (TWO,), "all": (*SINGLE, TWO)}[which]


def _detector_rates(res, samples, side: float) -> dict[str, float]:
    """The two-contact detector replayed on the filter's inputs, its rates against the truth."""
    from .bench_two_contacts import replay, truth_rows

    rows = replay(res.design, samples, side)
    tr = truth_rows(res.truth, rows["t"])
    flag = rows["probability"] > 0.5
    two, one = tr["truth_two_10g"], tr["truth_contact"] & (tr["truth_n"] <= 1)
    nan = float("nan")
    return {
        "multi_detect": float(flag[two].mean()) if two.any() else nan,
        "multi_false_alarm": float(flag[one].mean()) if one.any() else nan,
    }


def evaluate(res, estimators, side: float | None = None, detector: tuple[str, ...] = ()) -> dict:
    """Every estimator on one simulated run (exact or BCM), scored against its truth; on the
    scenarios ``detector`` names the filters' multi-contact rates from the two-contact detector."""
    samples = samples_of(res)
    if res.metadata().get("physics") == "exact":
        samples = rig_corrected(res, samples)
    truth = truth_of(res)
    sides = res.truth.contact_sides
    side = side if side is not None else (float(sides[0]) if len(sides) else -1.0)
    out = {}
    run_det = res.scenario.name in detector and any(e in DETECTOR_ESTIMATORS for e in estimators)
    det = _detector_rates(res, samples, side) if run_det else {}
    for est in estimators:
        t0 = time.perf_counter()
        ser = estimator_series(est, res.design, samples, side)
        m = score(ser, truth)
        m.update(_multi(ser, res))
        if det and est in DETECTOR_ESTIMATORS:
            m.update(det)
        for k in KEYS:  # every figure named, NaN where the estimator has none (no covariance, no NIS)
            m.setdefault(k, float("nan"))
        m["run_s"] = time.perf_counter() - t0
        out[est] = m
    return out


def member_job(member, scenario_name: str, duration: float | None, estimators, detector: tuple[str, ...] = ()) -> dict:
    """One ensemble member: simulate it on the exact twin and score every estimator (picklable).

    A member whose exact chain cannot be solved (its reference state, or fewer than two states)
    is returned as ``{"_failed": reason}``: it is counted and named, and the others go on."""
    from bayes_proprio.errors import BayesProprioError
    from bayes_proprio.twin import load_scenario
    from bayes_proprio.twin.exact import simulate_exact

    t0 = time.perf_counter()
    try:
        res = simulate_exact(
            load_scenario(scenario_name), duration_s=duration, seed=member.noise_seed, draws=member.draws
        )
    except BayesProprioError as exc:
        return {"_failed": f"member {member.index}: {type(exc).__name__}: {exc}"}
    t_sim = time.perf_counter() - t0
    out = evaluate(res, estimators, detector=detector)
    out["_simulate_s"] = t_sim
    out["_failed_states"] = int(res.n_failed)
    return out


def bcm_job(scenario_name: str, duration: float | None, estimators, detector: tuple[str, ...] = ()) -> dict:
    from bayes_proprio.twin import load_scenario, simulate

    res = simulate(load_scenario(scenario_name), duration_s=duration)
    return evaluate(res, estimators, detector=detector)


def _nees_band(nees_count_total: float) -> tuple[float, float]:
    k = 4.0 * nees_count_total
    if not k > 0:
        return float("nan"), float("nan")
    return float(stats.chi2.ppf(0.025, k) / k), float(stats.chi2.ppf(0.975, k) / k)


def aggregate(members: list[dict], estimators) -> dict:
    """Ensemble mean of every figure and the worst draw (``<key>_worst``)."""
    out = {}
    for est in estimators:
        rows = [m[est] for m in members]
        agg: dict = {"n_members": len(rows)}
        for k in sorted({k for r in rows for k in r}):
            v = np.array([r.get(k, np.nan) for r in rows], float)
            fin = v[np.isfinite(v)]
            agg[k] = round(float(fin.mean()), 4) if len(fin) else float("nan")
            if len(fin):
                worst = fin[np.argmax(np.abs(fin - 0.95))] if k in _COVERAGE else fin.max()
                agg[f"{k}_worst"] = round(float(worst), 4)
        lo, hi = _nees_band(float(np.nansum([r.get("nees_count", np.nan) for r in rows])))
        agg["nees_band_lo"], agg["nees_band_hi"] = round(lo, 4), round(hi, 4)
        out[est] = agg
    return out


def run(
    scenarios,
    n_members: int,
    seed: int,
    duration: float | None,
    estimators,
    workers: int,
    with_bcm: bool = True,
    detector: tuple[str, ...] = ("two_contacts",),
) -> dict:
    from concurrent.futures import ProcessPoolExecutor

    from bayes_proprio.twin import load_scenario
    from bayes_proprio.twin.ensemble import draw_members, run_ensemble

    t0 = time.perf_counter()
    res: dict = {"physics": "exact", "multi_source": _multi_source(estimators, detector)}
    for name in scenarios:
        members = draw_members(load_scenario(name), n_members, seed)
        done = run_ensemble(member_job, members, name, duration, tuple(estimators), detector, workers=workers)
        per = [p for p in done if "_failed" not in p]
        failed = [p["_failed"] for p in done if "_failed" in p]
        if not per:
            raise RuntimeError(f"{name}: no member of the ensemble could be simulated: {failed}")
        res[name] = aggregate(per, estimators)
        res[name]["_simulate_s"] = round(float(np.mean([p["_simulate_s"] for p in per])), 2)
        res[name]["_failed_states"] = int(sum(p["_failed_states"] for p in per))
        res[name]["_failed_members"] = failed
    if with_bcm:
        if workers > 1 and len(scenarios) > 1:
            with ProcessPoolExecutor(max_workers=workers) as ex:
                k = len(scenarios)
                bcm = list(ex.map(bcm_job, scenarios, [duration] * k, [tuple(estimators)] * k, [detector] * k))
        else:
            bcm = [bcm_job(n, duration, tuple(estimators), detector) for n in scenarios]
        res["bcm"] = {
            n: {
                e: {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v) for k, v in b[e].items()}
                for e in b
            }
            for n, b in zip(scenarios, bcm)
        }
    res["_meta"] = {
        "ensemble": n_members,
        "seed": seed,
        "duration_override_s": duration,
        "workers": workers,
        "machine": machine(),
        "wall_s": time.perf_counter() - t0,
    }
    return res


def _multi_source(estimators, detector: tuple[str, ...]) -> dict[str, str]:
    """Which signal gives every estimator's ``multi_detect`` / ``multi_false_alarm``."""
    own = {e: "none" if e.startswith("smoother") else "nis-mismatch" for e in estimators}
    if not detector:
        return own
    on = f"two-contact detector (increment test + window GLR, models/multicontact.py) on {', '.join(detector)}"
    return {e: f"{on}; elsewhere {own[e]}" if e in DETECTOR_ESTIMATORS else own[e] for e in estimators}


def print_table(res: dict) -> None:
    print(f"{'scenario':22s} {'twin':5s} {'estimator':14s} " + " ".join(f"{k[:12]:>12s}" for k in KEYS))
    for name, per in res.items():
        if name in ("physics", "bcm", "multi_source") or name.startswith("_"):
            continue
        for twin, rows in (("exact", per), ("bcm", res.get("bcm", {}).get(name, {}))):
            for est, m in rows.items():
                if est.startswith("_"):
                    continue
                print(f"{name:22s} {twin:5s} {est:14s} " + " ".join(f"{m.get(k, float('nan')):12.3f}" for k in KEYS))


def main(argv: list[str] | None = None) -> int:
    from bayes_proprio.twin import scenario_names

    p = argparse.ArgumentParser(prog="bayes-proprio bench accuracy --physics exact", description=__doc__.split("\n")[0])
    p.add_argument("--physics", choices=("exact",), default="exact")
    p.add_argument(
        "--quick", action="store_true", help="tip_load for 2 s, 2 members, baseline, UKF and smoother (the test suite)"
    )
    p.add_argument("--scenario", action="append", help="only this scenario (repeatable)")
    p.add_argument("--ensemble", type=int, default=None, help="members per scenario (default 8; --quick 2)")
    p.add_argument(
        "--estimator",
        action="append",
        help="only this estimator (repeatable; default baseline, ukf, ekf, smoother; each also *_notorque)",
    )
    p.add_argument("--seed", type=int, default=0, help="the ensemble's root seed")
    p.add_argument("--duration", type=float, default=None, help="override every scenario's duration [s]")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--no-bcm", action="store_true", help="leave out the BCM twin's rows")
    p.add_argument(
        "--two-contact-detector",
        choices=("off", "two_contacts", "all"),
        default="two_contacts",
        help="scenarios where the filters' multi-contact rates come from the two-contact detector "
        "(default two_contacts; all: every scenario of bench_two_contacts, ~6 s more per member)",
    )
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    names = a.scenario or (list(QUICK_SCENARIOS) if a.quick else scenario_names())
    n = a.ensemble or (2 if a.quick else 8)
    duration = a.duration or (QUICK_DURATION_S if a.quick else None)
    est = tuple(a.estimator) if a.estimator else (QUICK_ESTIMATORS if a.quick else ESTIMATORS)
    det = detector_scenarios(a.two_contact_detector)
    res = run(names, n, a.seed, duration, est, a.workers, with_bcm=not a.no_bcm, detector=det)
    print_table(res)
    print(emit("accuracy_exact", res, a.out))
    return 0
