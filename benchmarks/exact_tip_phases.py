"""Where in a bending cycle the estimators' tip error is largest, on the exact twin's ensemble.

``python -m benchmarks.exact_tip_phases [--scenario free_bending] [--members 8] [--seed 0]``

Each member (drawn as ``bench accuracy --physics exact`` draws it) is simulated on the exact twin,
its samples put on the model's scale by the session's rig conventions, and the UKF and the
smoother run over it.  Each estimate's tip error [mm] (distance to the true end-face centre) is
binned by what cable 0's command does at that instant: ``loading`` (pulled in), ``unloading``
(paid out), ``hold``.  Printed per member and estimator: the mean and the largest error of each
phase and the time of the largest error after the last reversal of the command before it
(``after_reversal_s``; a reversal is a change of the command's direction, holds between
excluded).  The last line is JSON: per estimator the ensemble mean and worst of each figure.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np

from bayes_proprio.montecarlo import estimator_series, samples_of, truth_of
from bayes_proprio.twin import load_scenario
from bayes_proprio.twin.ensemble import draw_members
from bayes_proprio.twin.exact import simulate_exact

from .exact_rig import rig_corrected

ESTIMATORS = ("ukf", "smoother")


def _phases(sc: Any, t: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Phase masks of the samples at ``t`` and the last reversal instant before each [s]."""
    h = 1e-3
    rate = (sc.displacements(t + h)[:, 0] - sc.displacements(t - h)[:, 0]) / (2 * h)
    sign = np.where(rate > 1e-6, 1, np.where(rate < -1e-6, -1, 0))
    tg = np.arange(0.0, float(t.max()) + 2e-3, 1e-3)
    rg = (sc.displacements(tg + h)[:, 0] - sc.displacements(tg - h)[:, 0]) / (2 * h)
    sg = np.where(rg > 1e-6, 1, np.where(rg < -1e-6, -1, 0))
    moving = np.flatnonzero(sg)
    rev = [tg[moving[i]] for i in range(1, len(moving)) if sg[moving[i]] != sg[moving[i - 1]]]
    rev_t = np.array([0.0] + rev)
    last = rev_t[np.searchsorted(rev_t, t, side="right") - 1]
    return {"loading": sign > 0, "unloading": sign < 0, "hold": sign == 0}, last


def member_figures(sc: Any, member: Any) -> dict[str, dict[str, float]]:
    res = simulate_exact(sc, seed=member.noise_seed, draws=member.draws)
    samples = rig_corrected(res, samples_of(res))
    truth = truth_of(res)
    out: dict[str, dict[str, float]] = {}
    for est in ESTIMATORS:
        ser = estimator_series(est, res.design, samples, -1.0)
        t = np.asarray(ser["t"], float)
        err = np.linalg.norm(np.asarray(ser["tip"], float) - truth.at(t).tip, axis=1)
        ok = np.isfinite(err)
        masks, last_rev = _phases(sc, t)
        row = {"mean": float(err[ok].mean()), "max": float(err[ok].max())}
        k = int(np.flatnonzero(ok)[np.argmax(err[ok])])
        row["t_max_s"] = float(t[k])
        row["after_reversal_s"] = float(t[k] - last_rev[k])
        for name, m in masks.items():
            mm = m & ok
            row[f"{name}_mean"] = float(err[mm].mean()) if mm.any() else float("nan")
            row[f"{name}_max"] = float(err[mm].max()) if mm.any() else float("nan")
        out[est] = row
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="free_bending")
    ap.add_argument("--members", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    sc = load_scenario(a.scenario)
    rows = []
    for m in draw_members(sc, a.members, a.seed):
        r = member_figures(sc, m)
        rows.append(r)
        print(f"member {m.index}: " + json.dumps({e: {k: round(v, 3) for k, v in r[e].items()} for e in r}), flush=True)
    fig: dict[str, Any] = {"scenario": a.scenario, "members": a.members, "seed": a.seed}
    for est in ESTIMATORS:
        keys = rows[0][est].keys()
        fig[est] = {k: round(float(np.nanmean([r[est][k] for r in rows])), 4) for k in keys}
        fig[est].update({f"{k}_worst": round(float(np.nanmax([r[est][k] for r in rows])), 4) for k in keys})
    print(json.dumps(fig, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
