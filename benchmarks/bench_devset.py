"""``bayes-proprio bench devset``: every estimator on the independent simulator's development sessions.

Each session of the devset folder (default ``../shared/devset``; see its README) is imported
into a session file (:mod:`bayes_proprio.session.devset`), then the paper's Algorithm 1
(``baseline``), the UKF, the EKF and the GTSAM fixed-lag smoother run over its streams and
are scored against its truth.  Skipped, with a message and exit code 0, when the folder is
absent.

Rig conventions: the session records them (``ft_tare``, ``encoder_zero``; the importer,
:mod:`bayes_proprio.session.devset`) and :class:`bayes_proprio.models.rig.RigConventions` applies
them, as ``filter`` and ``smooth`` do by default:

* **F/T tare.**  The wrench is tared at the reference state (straight, no contact, both cables
  at the pretension ``T_ref``), so it lacks the cables' pull there; the model's base wrench of
  the reference state, ``W^in(T_ref)``, is added back to each wrench sample:
  ``W^M = W^rec + W^in(T_ref)``, and the estimators' decoupling then leaves
  ``W^C + W_g(q) - W_g(q_ref)``.
* **Encoder zero.**  The encoders read 0 at the reference state; the model's displacement is 0
  with slack cables.  The model's displacement of the reference state ``d_ref`` (straight,
  ``T_ref``, friction state 0) is added to every encoder sample.
* **Not modelled:** the change of the robot's own weight wrench with its shape (the tare holds
  the straight robot's weight; 0.075 g in all), the antagonist's force control (the estimators
  treat both cables alike), the capstan coefficient (not given; the design carries the paper's
  0.33) and the streams' clock offsets (their time stamps are the true sampling instants).
* **Contact side** -1 (the surface facing away from the force: the devset's wire loop lies
  over the tube, its probe pushes on the side it comes from).
* **Noise.**  ``--noise matched`` (default): the estimators' F/T and tension noise from each
  session's sensor specification, ``hypot(sigma, quant / sqrt(12))``; ``default``: the project's
  sensor presets.

Metrics per session and estimator: ``force_err_g`` (mean |F - F_true| in contact),
``s_c_err_mm`` (mean |s_c - s_c_true| where exactly one contact acts; ``s_c_err_after_motion_mm``
from 0.3 s after the cables' last motion on, e.g. after a reciprocating reset), ``tip_err_mm`` (without
contact) and ``tip_err_max_mm``, 95% coverage of each of ``Fx, Fy, Fz`` and ``s_c``
(``coverage95_fx`` ...; ``coverage95_force`` pooled over the axes), ``nees`` (4-dof, /4) and
``mismatch_frac`` (fraction of estimates flagged ``nis-mismatch``; also ``_contact`` and
``_free``).  Samples within 0.2 s of a change of the contact flag are left out.  The last line
is JSON keyed by session, then estimator.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bayes_proprio.metrics import Truth
from bayes_proprio.models.measurement import NoiseModel
from bayes_proprio.models.rig import RigConventions
from bayes_proprio.montecarlo import estimator_series, score
from bayes_proprio.samples import Sample, SampleFlag, Stream

from ._common import emit, machine

ESTIMATORS = ("baseline", "ukf", "ekf", "smoother")
SIDE = -1.0
SETTLE_S = 0.2
#: Settling time after the cables' last motion before ``s_c_err_after_motion_mm`` is scored [s],
#: and the fewest estimates it needs.
STILL_AFTER_S = 0.3
MIN_STILL_ESTIMATES = 20
KEYS = (
    "force_err_g",
    "s_c_err_mm",
    "s_c_err_after_motion_mm",
    "tip_err_mm",
    "tip_err_max_mm",
    "coverage95_fx",
    "coverage95_fy",
    "coverage95_fz",
    "coverage95_s_c",
    "nees",
    "mismatch_frac",
)
NOT_MODELLED = (
    "the robot's self-weight change with its shape (tared straight; 0.075 g in all)",
    "the antagonist cable's force control (both cables treated alike)",
    "the channel friction coefficient (not given; the design carries the paper's 0.33)",
)
APPLIED = (
    "the session's rig conventions (models/rig.py): the tare's reference wrench added back to every wrench sample",
    "encoder samples shifted by the model's displacement at the reference state",
    "contact side -1 (surface facing away from the force)",
    "friction turnover by the estimators' default Dahl rule (models/friction.py)",
)


def default_root() -> Path | None:
    """The devset folder: ``$BAYES_PROPRIO_DEVSET``, else ``../shared/devset`` from the working
    directory or from the source checkout; None if none exists."""
    env = os.environ.get("BAYES_PROPRIO_DEVSET")
    cands = [Path(env)] if env else []
    cands += [Path.cwd().parent / "shared" / "devset", Path(__file__).resolve().parents[2] / "shared" / "devset"]
    return next((p for p in cands if (p / "index.json").is_file()), None)


def matched_noise(session_sensors: dict):
    """The estimators' noise model with the session's F/T and tension noise and quantisation."""
    ft, tn = session_sensors["ft"], session_sensors["tension"]
    f = math.hypot(ft["force_sigma_N"], ft["force_quant_N"] / math.sqrt(12.0))
    m = math.hypot(ft["torque_sigma_Nmm"], ft["torque_quant_Nmm"] / math.sqrt(12.0))
    return dataclasses.replace(
        NoiseModel(),
        ft_std=np.array([f, f, f, m, m, m]),
        tension_std=float(math.hypot(tn["sigma_N"], tn["quant_N"] / math.sqrt(12.0))),
    )


def rig_samples(session, design) -> tuple[list[Sample], dict]:
    """The session's samples with its rig conventions applied
    (:class:`bayes_proprio.models.rig.RigConventions`), time-ordered."""
    from bayes_proprio.mechanics.chain import ChainModel

    rig = RigConventions.from_calibration(ChainModel(design), session.calibration, where=str(session.path))
    out: list[Sample] = []
    for st in (Stream.WRENCH, Stream.TENSION, Stream.DISPLACEMENT):
        r = session.streams[st]
        v = rig.shifted(st, r.values)
        out += [Sample(st, float(t), x, SampleFlag(int(f)), int(q)) for t, x, f, q in zip(r.t, v, r.flags, r.seq)]
    out.sort(key=lambda s: s.t)
    return out, {
        "ft_bias": (-rig.wrench_shift).round(6).tolist(),
        "encoder_zero_mm": rig.displacement_shift.round(6).tolist(),
    }


def truth_of_session(session) -> tuple[Truth, np.ndarray]:
    """The truth in the estimators' frames and the mask of rows with exactly one contact."""
    tr = session.truth
    one = tr.in_contact & np.isfinite(tr.s_c)
    s = np.where(np.isfinite(tr.s_c), tr.s_c, 0.0)
    return Truth(tr.t, tr.contact_force, s, tr.in_contact, tr.tip_pose[:, :3]), one


def motion_end(session, tol_mm: float = 2e-3) -> float:
    """The last time [s] at which any cable's encoder is more than ``tol_mm`` from its final value."""
    d = session.streams[Stream.DISPLACEMENT]
    away = np.any(np.abs(d.values - d.values[-1]) > tol_mm, axis=1)
    return float(d.t[np.flatnonzero(away)[-1]]) if away.any() else float(d.t[0])


def score_devset(series: dict, truth: Truth, one: np.ndarray, t_still: float = float("inf")) -> dict[str, float]:
    """:func:`bayes_proprio.montecarlo.score` plus per-axis coverage, ``s_c`` over exactly one
    contact, ``s_c`` from ``t_still`` [s] on (``s_c_err_after_motion_mm``: the cables have stopped,
    e.g. after a reciprocating reset) and the largest contact-free tip error (module docstring)."""
    m = score(series, truth, SETTLE_S)
    t = np.asarray(series["t"], float)
    mean, cov = np.asarray(series["mean"], float), series.get("cov")
    tr = truth.at(t)
    idx = np.clip(np.searchsorted(truth.t, t, side="right") - 1, 0, len(truth.t) - 1)
    changes = truth.t[np.flatnonzero(np.diff(truth.in_contact.astype(int)) != 0) + 1]
    near = np.zeros(len(t), bool)
    for c in changes:
        near |= (t >= c) & (t < c + SETTLE_S)
    contact, single, free = tr.in_contact & ~near, one[idx] & ~near, ~tr.in_contact & ~near
    nan = float("nan")
    m["n_single"] = float(single.sum())
    m["s_c_err_mm"] = float(np.abs(mean[single, 3] - tr.s_c[single]).mean()) if single.any() else nan
    still = single & (t >= t_still)
    m["s_c_err_after_motion_mm"] = (
        float(np.abs(mean[still, 3] - tr.s_c[still]).mean()) if still.sum() >= MIN_STILL_ESTIMATES else nan
    )
    m["tip_err_max_mm"] = nan
    if free.any():
        e = np.linalg.norm(np.asarray(series["tip"], float)[free] - tr.tip[free], axis=1)
        m["tip_err_max_mm"] = float(np.nanmax(e)) if np.isfinite(e).any() else nan
    for k in ("coverage95_fx", "coverage95_fy", "coverage95_fz", "coverage95_s_c"):
        m[k] = nan
    if cov is not None:
        sd = np.sqrt(np.clip(np.diagonal(np.asarray(cov, float), axis1=1, axis2=2)[:, :4], 0, None))
        if contact.any():
            inside = np.abs(mean[contact, :3] - tr.force[contact]) <= 1.959963984540054 * sd[contact, :3]
            m["coverage95_fx"], m["coverage95_fy"], m["coverage95_fz"] = (float(v) for v in inside.mean(axis=0))
        if single.any():
            m["coverage95_s_c"] = float(
                np.mean(np.abs(mean[single, 3] - tr.s_c[single]) <= 1.959963984540054 * sd[single, 3])
            )
    return m


def evaluate_session(
    entry, estimators: tuple[str, ...], noise: str = "matched", t_max: float | None = None, workdir: str | None = None
) -> dict:
    """Import one devset session, run ``estimators`` on it and score them."""
    from bayes_proprio.design import loads_design
    from bayes_proprio.session import read_session
    from bayes_proprio.session.devset import import_devset

    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        path = import_devset(entry, Path(tmp) / f"{entry.name}.h5", t_max=t_max)
        ses = read_session(path)
    design = loads_design(ses.design_toml, f"{entry.name}:design_toml")
    samples, applied = rig_samples(ses, design)
    truth, one = truth_of_session(ses)
    t_still = motion_end(ses) + STILL_AFTER_S
    sensors = entry.meta["robot"]["sensors"]
    nm = matched_noise(sensors) if noise == "matched" else None
    out: dict = {
        "_conventions": applied,
        "_duration_s": float(truth.t[-1]),
        "_motion_end_s": t_still - STILL_AFTER_S,
    }
    for est in estimators:
        t0 = time.perf_counter()
        ser = estimator_series(est, design, samples, SIDE, noise=nm)
        m = score_devset(ser, truth, one, t_still)
        m["run_s"] = time.perf_counter() - t0
        out[est] = {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v) for k, v in m.items()}
    return out


def run(
    root: Path,
    sessions: list[str] | None = None,
    estimators: tuple[str, ...] = ESTIMATORS,
    noise: str = "matched",
    t_max: float | None = None,
    workers: int = 1,
) -> dict:
    """Every estimator on every (or the named) devset session; figures keyed session -> estimator."""
    from concurrent.futures import ProcessPoolExecutor

    from bayes_proprio.errors import InputError
    from bayes_proprio.session.devset import devset_entries

    entries = devset_entries(root)
    if sessions:
        unknown = sorted(set(sessions) - {e.name for e in entries})
        if unknown:
            raise InputError(
                f"--session {', '.join(unknown)}: not in {root}/index.json; "
                f"its sessions are {', '.join(e.name for e in entries)}"
            )
        entries = [e for e in entries if e.name in sessions]
    t0 = time.perf_counter()
    if workers > 1 and len(entries) > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            res = dict(
                zip(
                    [e.name for e in entries],
                    ex.map(
                        evaluate_session,
                        entries,
                        [estimators] * len(entries),
                        [noise] * len(entries),
                        [t_max] * len(entries),
                    ),
                )
            )
    else:
        res = {e.name: evaluate_session(e, estimators, noise, t_max) for e in entries}
    res["_meta"] = {
        "root": str(root),
        "noise": noise,
        "t_max_s": t_max,
        "side": SIDE,
        "applied": list(APPLIED),
        "not_modelled": list(NOT_MODELLED),
        "machine": machine(),
        "wall_s": time.perf_counter() - t0,
    }
    return res


def print_table(res: dict) -> None:
    print(f"{'session':36s} {'estimator':10s} " + " ".join(f"{k[:14]:>14s}" for k in KEYS))
    for name, per in res.items():
        if name.startswith("_"):
            continue
        for est, m in per.items():
            if est.startswith("_"):
                continue
            print(f"{name:36s} {est:10s} " + " ".join(f"{m.get(k, float('nan')):14.3f}" for k in KEYS))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bayes-proprio bench devset", description=__doc__.split("\n")[0])
    p.add_argument("path", nargs="?", default=None, help="the devset folder (default ../shared/devset)")
    p.add_argument("--quick", action="store_true", help="the first 3 s of each session")
    p.add_argument("--session", action="append", help="only this session (repeatable)")
    p.add_argument(
        "--estimator",
        action="append",
        choices=(
            "baseline",
            "ukf",
            "ekf",
            "smoother",
            "baseline_notorque",
            "ukf_notorque",
            "ekf_notorque",
            "smoother_notorque",
        ),
        help="only this estimator (repeatable; default baseline, ukf, ekf, smoother)",
    )
    p.add_argument(
        "--noise",
        choices=("matched", "default"),
        default="matched",
        help="estimator sensor noise: from the session's sensor specs (default) or the project's presets",
    )
    p.add_argument("--t-max", type=float, default=None, help="use only the first T_MAX seconds of each session")
    p.add_argument("--workers", type=int, default=1, help="processes, one session each (default 1)")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    root = Path(a.path) if a.path else default_root()
    if root is None or not (root / "index.json").is_file():
        print(
            f"bench devset: skipped, no devset folder with index.json at {a.path or '../shared/devset'} "
            "(give its path, or set BAYES_PROPRIO_DEVSET)"
        )
        return 0
    t_max = a.t_max if a.t_max is not None else (3.0 if a.quick else None)
    res = run(root, a.session, tuple(a.estimator or ESTIMATORS), a.noise, t_max, a.workers)
    print("applied:      " + "; ".join(APPLIED))
    print("not modelled: " + "; ".join(NOT_MODELLED))
    print_table(res)
    print(emit("devset", res, a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
