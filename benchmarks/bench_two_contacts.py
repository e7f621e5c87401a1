"""The two-contact detector on the physics twin's ensembles: threshold, false alarms, detection.

For every scenario, ``--draws N`` members of its ``[exact.ensemble]`` are drawn with root seed
``--seed`` (:func:`bayes_proprio.twin.ensemble.draw_members`), simulated on the exact twin
(rig conventions as ``bench accuracy --physics exact``: :func:`exact_rig.rig_corrected`)
and the two-contact detector (:mod:`bayes_proprio.models.multicontact`) is run on the online
filter's inputs (:func:`replay`: the filter's block means, decoupling, slack rule and contact
test, without the filter itself, which costs several times the detector on these 1.6 kHz streams).  Every
update (a row of the filter's estimates) carries the last window's statistics: the increment
test's ``d^2`` (:mod:`bayes_proprio.models.increment`) where it decided (an anchor existed), the
window GLR's ``Lambda`` where it did (a contact's first window).

The increment threshold ``d^2*`` for a false-alarm rate ``alpha`` (``--alpha``, default 0.05) is
the smallest value (and at least the detector's ``in_place_d2``) at which *every* single-contact
scenario flags at most ``alpha`` of its rows in contact (true contact acting), pooled over its
draws, the GLR's rows counted at the GLR's own threshold (``TwoContactOptions.threshold``).  It
is set on the draws of ``--seed`` and, with ``--test-seed``, applied to fresh draws of that seed,
where the rates are measured; without it the rates are in-sample.

``--curve`` gives the test draws' rates at further increment thresholds (an operating curve).
``--cache DIR`` keeps the simulated members (samples and truth), so that a rerun replays the
detector without the twin.

Figures: per scenario ``false_alarm`` (rows with at most one true contact, flagged), and for
``two_contacts`` also ``detect`` (rows where two true contacts of at least 10 g each act,
flagged), the rows each rests on and the number of draws; on those rows the share where the
window identified the pair (``pair_identifiable_frac``), its location errors
(``pair_s_err_mm``, distal then proximal), the share within 1 mm and the 95% intervals'
coverage.  The last line is JSON.

    PYTHONPATH=$PWD .venv/bin/python -m benchmarks.bench_two_contacts --draws 4 --seed 1 --test-seed 2
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bayes_proprio import GRAM_FORCE_N

from ._common import emit, machine
from .exact_rig import rig_corrected

SINGLE = (
    "passive_contact",
    "active_contact",
    "tip_load",
    "weight_positions",
    "weight_steps",
    "weight_segments",
    "force_3d",
)
TWO = "two_contacts"
MIN_EACH_N = 0.999 * 10.0 * GRAM_FORCE_N  # both contacts at least 10 g (a 10 g weight's own weight counts)


def replay(design, samples, side: float, options=None) -> dict:
    """The detector on the online filter's inputs, without the filter.

    As :meth:`OnlineEstimator._update` prepares them: per tension sample the block means of the
    F/T samples (decoupled with the tensions as measured) and of the encoder samples that
    arrived under the previous tension, the model's tensions (slack cables at 0), the filter's
    contact test (:class:`ContactDetector` on the decoupled force's block mean) gating the
    detector.  Not replayed: the filter's online calibration of the cable offsets.
    Returns per update ``t``, the last window's ``statistic`` (NaN out of contact or before the
    contact's first window) and the contact test's state.
    """
    from bayes_proprio.mechanics.chain import ChainModel
    from bayes_proprio.models.blocks import BlockMean
    from bayes_proprio.models.contact import ContactDetector, ContactRule
    from bayes_proprio.models.decoupling import decouple
    from bayes_proprio.models.measurement import MeasurementModel
    from bayes_proprio.models.multicontact import TwoContactDetector, TwoContactOptions
    from bayes_proprio.models.regime import model_tensions
    from bayes_proprio.samples import Stream

    model = MeasurementModel(ChainModel(design, tol=1e-6, max_contacts=2), side=side)
    det = TwoContactDetector(model, options or TwoContactOptions())
    contact = ContactDetector(ContactRule())
    slack = 2.5 * model.noise_model.tension_std
    wrench, disp = BlockMean(6), BlockMean(design.n_cables)
    info: dict[int, np.ndarray] = {}
    tension = None
    t_out, lam, inc, src, prob, on, pair_s, pair_int, ident = [], [], [], [], [], [], [], [], []
    for smp in samples:
        if smp.stream is Stream.WRENCH:
            if tension is not None:
                wrench.add(smp.values)
        elif smp.stream is Stream.DISPLACEMENT:
            disp.add(smp.values)
        elif smp.stream is Stream.TENSION:
            if tension is not None:
                w_raw, n_ft = wrench.take()
                d, n_enc = disp.take()
                if n_ft:
                    wc = decouple(design, w_raw, tension, np.zeros(6))
                    if n_ft not in info:
                        info[n_ft] = np.linalg.inv(model.noise(("force",), n_ft=n_ft))
                    if contact.update(ContactDetector.force_statistic(wc[:3], info[n_ft])) == "offset":
                        det.reset()
                    if contact.in_contact:
                        det.add(smp.t, wc, n_ft, d if n_enc else None, n_enc, model_tensions(tension, slack))
                t_out.append(smp.t)
                last = det.last if contact.in_contact else None
                lam.append(last.statistic if last is not None else np.nan)
                inc.append(last.increment.statistic if last is not None and last.increment is not None else np.nan)
                src.append(last.source == "increment" if last is not None else False)
                prob.append(last.probability if last is not None else 0.0)
                on.append(contact.in_contact)
                ident.append(bool(last is not None and last.identifiable))
                pair_s.append(last.s if last is not None else np.full(2, np.nan))
                pair_int.append(last.s_interval if last is not None else np.full((2, 2), np.nan))
            tension = smp.values
    return {
        "t": np.asarray(t_out),
        "statistic": np.asarray(lam, float),
        "increment_statistic": np.asarray(inc, float),
        "from_increment": np.asarray(src, bool),
        "probability": np.asarray(prob, float),
        "in_contact_est": np.asarray(on, bool),
        "failed_windows": det.failed_windows,
        "identifiable": np.asarray(ident, bool),
        "pair_s": np.asarray(pair_s, float).reshape(-1, 2),
        "pair_interval": np.asarray(pair_int, float).reshape(-1, 2, 2),
    }


def _simulated(scenario_name: str, member, duration: float | None, cache: str | None):
    """The member's design, rig-corrected samples and truth (from ``cache`` where stored there)."""
    import pickle
    from pathlib import Path

    from bayes_proprio.montecarlo import samples_of
    from bayes_proprio.twin.exact import simulate_exact
    from bayes_proprio.twin.scenario import load_scenario

    path = None
    if cache is not None:
        path = Path(cache) / f"{scenario_name}-n{member.noise_seed}-e{member.index}-d{duration}.pkl"
        if path.exists():
            with path.open("rb") as f:
                return pickle.load(f)
    sc = load_scenario(scenario_name)
    res = simulate_exact(sc, duration_s=duration, seed=member.noise_seed, draws=member.draws)
    out = (res.design, rig_corrected(res, samples_of(res)), res.truth)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as f:
            pickle.dump(out, f)
    return out


def member_rows(
    scenario_name: str, member, duration: float | None, cache: str | None = None, window_s: float | None = None
) -> dict:
    """One ensemble member: the per-update statistics and the truth's contact count."""
    from bayes_proprio.models.multicontact import TwoContactOptions

    t0 = time.perf_counter()
    design, samples, tr = _simulated(scenario_name, member, duration, cache)
    side = float(tr.contact_sides[0]) if len(tr.contact_sides) else -1.0
    out = replay(design, samples, side, None if window_s is None else TwoContactOptions(window_s=window_s))
    out.update(truth_rows(tr, out["t"]), scenario=scenario_name, member=int(member.index))
    out["wall_s"] = time.perf_counter() - t0
    return out


def truth_rows(tr, t: np.ndarray) -> dict:
    """The truth at the replay's rows ``t``: a contact acts, how many, two of at least 10 g each,
    and the acting contacts' locations (distal first, NaN where fewer act)."""
    i = np.clip(np.searchsorted(tr.t, t, side="right") - 1, 0, len(tr.t) - 1)
    mag = np.linalg.norm(tr.contact_forces[i], axis=2)  # (n, K) [N]
    return {
        "truth_contact": np.asarray(tr.in_contact[i], bool),
        "truth_n": np.asarray(tr.n_contacts[i], int),
        "truth_two_10g": (mag >= MIN_EACH_N).sum(axis=1) >= 2,
        "truth_s": -np.sort(-np.where(mag > 0, tr.contact_s_c[i], -np.inf), axis=1)[:, :2],
    }


def _job(args):
    return member_rows(*args)


def simulate_all(
    scenarios,
    n: int,
    seed: int,
    duration: float | None,
    workers: int,
    cache: str | None = None,
    window_s: float | None = None,
) -> list[dict]:
    from bayes_proprio.twin.ensemble import draw_members
    from bayes_proprio.twin.scenario import load_scenario

    jobs = [
        (name, m, duration, cache, window_s) for name in scenarios for m in draw_members(load_scenario(name), n, seed)
    ]
    if workers <= 1:
        return [_job(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_job, jobs))


def flagged(rows: dict, threshold: float, glr_threshold: float) -> np.ndarray:
    """Rows where the detector says two: the increment test's ``d^2`` above ``threshold`` where
    it decided, the window GLR's ``Lambda`` above ``glr_threshold`` where that did."""
    inc = np.where(np.isfinite(rows["increment_statistic"]), rows["increment_statistic"], -np.inf)
    lam = np.where(np.isfinite(rows["statistic"]), rows["statistic"], -np.inf)
    return np.where(rows["from_increment"], inc > threshold, lam > glr_threshold)


def _largest_allowed(vals: np.ndarray, allowed: int) -> float:
    """The smallest threshold that leaves at most ``allowed`` of ``vals`` strictly above it."""
    vals = np.sort(vals[np.isfinite(vals)])[::-1]
    if allowed < 0:
        return float("inf")
    return float(vals[allowed]) if allowed < vals.size else float("-inf")


def threshold_for(runs: list[dict], alpha: float, floor: float, glr_share: float) -> tuple[float, float, dict]:
    """``(d2*, Lambda*)`` for at most ``alpha`` false alarms on every single-contact scenario
    (rows in contact, pooled over the draws): the GLR's rows get ``glr_share`` of the budget
    (``Lambda*`` the smallest that keeps them there on every scenario, at least 0), the
    increment test's rows the rest (``d2*`` the smallest, at least ``floor``).  Per scenario the
    values each allows (inf: the budget is exceeded whatever the threshold)."""
    per: dict[str, dict] = {}
    names = sorted({r["scenario"] for r in runs if r["scenario"] in SINGLE})
    for name in names:
        rs = [r for r in runs if r["scenario"] == name]
        n = int(sum(r["truth_contact"].sum() for r in rs))
        glr = np.concatenate([r["statistic"][r["truth_contact"] & ~r["from_increment"]] for r in rs])
        per[name] = {"rows": n, "glr": _largest_allowed(glr, int(np.floor(glr_share * alpha * n)))}
    lam = max(0.0, *(p["glr"] for p in per.values()))
    for name in names:
        rs = [r for r in runs if r["scenario"] == name]
        n = per[name]["rows"]
        used = int(sum((flagged(r, np.inf, lam) & r["truth_contact"]).sum() for r in rs))
        inc = np.concatenate([r["increment_statistic"][r["truth_contact"] & r["from_increment"]] for r in rs])
        per[name]["increment"] = _largest_allowed(inc, int(np.floor(alpha * n)) - used)
    d2 = max(floor, *(p["increment"] for p in per.values()))
    return d2, lam, per


def rates(runs: list[dict], threshold: float, glr_threshold: float) -> dict:
    out: dict[str, dict] = {}
    for name in sorted({r["scenario"] for r in runs}):
        rs = [r for r in runs if r["scenario"] == name]
        fa_rows = np.concatenate(
            [flagged(r, threshold, glr_threshold)[r["truth_contact"] & (r["truth_n"] <= 1)] for r in rs]
        )
        d = {
            "draws": len(rs),
            "false_alarm": float(fa_rows.mean()) if fa_rows.size else float("nan"),
            "false_alarm_rows": int(fa_rows.size),
        }
        two = np.concatenate([flagged(r, threshold, glr_threshold)[r["truth_two_10g"]] for r in rs])
        if two.size:
            d["detect"] = float(two.mean())
            d["detect_rows"] = int(two.size)
            stat = np.concatenate([r["statistic"][r["truth_two_10g"]] for r in rs])
            d["statistic_median_two"] = float(np.nanmedian(stat)) if np.isfinite(stat).any() else float("nan")
            inc = np.concatenate([r["increment_statistic"][r["truth_two_10g"]] for r in rs])
            d["increment_median_two"] = float(np.nanmedian(inc)) if np.isfinite(inc).any() else float("nan")
        if two.size:  # the pair where the window identified it, against the truth
            sel = [r["truth_two_10g"] & r["identifiable"] for r in rs]
            n_id = int(sum(m.sum() for m in sel))
            d["pair_identifiable_frac"] = n_id / two.size
            if n_id:
                err = np.concatenate([np.abs(r["pair_s"][m] - r["truth_s"][m]) for r, m in zip(rs, sel)])
                cov = np.concatenate(
                    [
                        (r["pair_interval"][m][..., 0] <= r["truth_s"][m])
                        & (r["truth_s"][m] <= r["pair_interval"][m][..., 1])
                        for r, m in zip(rs, sel)
                    ]
                )
                d["pair_s_err_mm"] = np.mean(err, axis=0).tolist()
                d["pair_s_within_1mm"] = float(np.mean(err <= 1.0))
                d["pair_coverage95"] = float(cov.mean())
        one_rows = [r["truth_contact"] & (r["truth_n"] <= 1) for r in rs]
        one = np.concatenate([r["statistic"][m] for r, m in zip(rs, one_rows)])
        if np.isfinite(one).any():
            d["statistic_median_one"] = float(np.nanmedian(one))
        inc = np.concatenate([r["increment_statistic"][m] for r, m in zip(rs, one_rows)])
        if np.isfinite(inc).any():
            d["increment_q95_one"] = float(np.nanquantile(inc, 0.95))
        glr = np.concatenate([(~r["from_increment"] & np.isfinite(r["statistic"]))[m] for r, m in zip(rs, one_rows)])
        d["glr_decided_frac"] = float(glr.mean()) if glr.size else float("nan")
        d["failed_windows"] = int(sum(r["failed_windows"] for r in rs))
        out[name] = d
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=2, help="ensemble members per scenario and seed")
    ap.add_argument("--seed", type=int, default=1, help="root seed of the calibration draws")
    ap.add_argument("--test-seed", type=int, default=None, help="root seed of the test draws (default: in-sample)")
    ap.add_argument("--alpha", type=float, default=0.05, help="false-alarm rate per single-contact scenario")
    ap.add_argument("--duration", type=float, default=None, help="cap every scenario at this length [s]")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scenarios", nargs="*", default=[*SINGLE, TWO])
    ap.add_argument(
        "--curve",
        type=float,
        nargs="*",
        default=[4.0, 9.0, 16.0, 25.0, 50.0, 100.0],
        help="further increment thresholds d2* at which the test draws' rates are given (an operating curve)",
    )
    ap.add_argument("--window", type=float, default=None, help="the detector's window [s] (default: its option's)")
    ap.add_argument("--glr-share", type=float, default=0.5, help="share of the false-alarm budget given to the GLR")
    ap.add_argument("--save-rows", default=None, help="write every member's per-row statistics and truth to this .npz")
    ap.add_argument("--cache", default=None, help="directory keeping the simulated members (reruns skip the twin)")
    a = ap.parse_args(argv)
    from bayes_proprio.models.multicontact import TwoContactOptions

    opt = TwoContactOptions()
    t0 = time.perf_counter()
    if a.window is not None:
        opt = TwoContactOptions(window_s=a.window)
    cal = simulate_all(a.scenarios, a.draws, a.seed, a.duration, a.workers, a.cache, a.window)
    thr, lam, per = threshold_for(cal, a.alpha, opt.in_place_d2, a.glr_share)
    test = (
        cal
        if a.test_seed is None
        else simulate_all(a.scenarios, a.draws, a.test_seed, a.duration, a.workers, a.cache, a.window)
    )
    if a.save_rows:
        keys = (
            "t",
            "statistic",
            "increment_statistic",
            "from_increment",
            "probability",
            "truth_contact",
            "truth_n",
            "truth_two_10g",
        )
        np.savez_compressed(
            a.save_rows,
            **{
                f"{which}/{r['scenario']}/{r['member']}/{k}": r[k]
                for which, runs in (("calibration", cal), ("test", test))
                for r in runs
                for k in keys
            },
        )
    fig = {
        "physics": "exact",
        "detector": "increment test (models/increment.py) where an anchor exists, window GLR before",
        "glr_threshold": lam,
        "glr_share": a.glr_share,
        "window_s": opt.window_s,
        "in_place_d2": opt.in_place_d2,
        "alpha": a.alpha,
        "threshold": thr,
        "threshold_per_scenario": per,
        "calibration_seed": a.seed,
        "test_seed": a.test_seed,
        "draws_per_scenario": a.draws,
        "in_sample": a.test_seed is None,
        "calibration": rates(cal, thr, lam),
        "test": rates(test, thr, lam),
        "curve": {
            f"{c:g}": {
                k: {q: v[q] for q in ("false_alarm", "detect") if q in v} for k, v in rates(test, c, lam).items()
            }
            for c in a.curve
        },
        "wall_s": time.perf_counter() - t0,
        "machine": machine(),
    }
    print(
        f"thresholds d2* = {thr:.2f}, Lambda* = {lam:.2f} for {a.alpha:.0%} false alarms per single-contact scenario "
        f"({a.draws} draws each, seed {a.seed})"
    )
    for name, d in fig["test"].items():
        print(
            f"  {name:18s} " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in d.items())
        )
    print(emit("two_contacts", fig))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
