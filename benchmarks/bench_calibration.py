"""``bayes-proprio bench calibration``: the calibration on exact-twin draws whose parameters are known.

For each of ``--ensemble N`` members drawn from the ``free_bending`` scenario's
``[exact.ensemble]`` ranges (:mod:`bayes_proprio.twin.ensemble`: friction per edge, pre-sliding
length, backbone and cable moduli, cable offsets, F/T and tension biases, sensor noise), the
exact-physics twin (:mod:`bayes_proprio.twin.exact`) records

1. a **calibration session**: ``free_bending`` (cable 0 pulled 0 -> 2.5 mm and released, its
   antagonist force-controlled at the pretension, holds at the start, at the top and at the
   end), no tracker, no contact;
2. a **contact session** of the same draw: ``passive_contact`` (an obstacle pushes the bent
   robot's body at 13 mm).

:func:`bayes_proprio.calibration.calibrate` runs on session 1 from the nominal ``ncr_3p5mm``
with its tube's mass (:func:`with_tube_mass`: NiTi's density and the tube's geometry; the
preset is massless) and the session's gravity (``fit_xi=False``: no tracker).  Against the
draw's truth it scores, per identified quantity, the relative error of the recovered value:

* ``mu``: against the mean of the cable's drawn edge coefficients (the design has one ``mu``
  per cable);
* the cable offset ``d`` (the drawn offset added to the nominal one);
* the cable compliance: the cable-side stretch the recovered design predicts over the
  calibration data's tension range, ``T L_os / (E_c A_c) + c(T)`` (nominal modulus plus the
  fitted table), against the twin's ``T L_os / (E_c^true A_c)``, both from the lowest tension of
  the range; the error is the largest difference over the range relative to the true stretch
  across it; ``compliance_err_rel_<law>`` is the same with the table of the other compliance law
  (``--compliance-law``) fitted to the same data (a diagnostic: the design keeps its own);
* the F/T bias of the session against the bias the calibration's model has on the twin,
  ``b = b_sensor - W_c(T_ref + b_T)`` (the drawn sensor bias minus the true cables' wrench at
  the tare's pretension and at the tension sensors' drawn bias: the rig tares the F/T at the
  reference state), in units of its noise over the holds (``FTFit.bias_noise``); and
  (``ft_bias_err_sigma_given_offsets``) against the bias the model should find with the offsets
  it uses (:func:`bias_truth_given_offsets`: an offset it cannot identify puts its error times
  the cable's constant tension into the bias);
* ``x_ps`` (diagnostic; only with ``--fit-presliding``): against the drawn edge length, which is
  not the same quantity as the Dahl rule's effective ``x_ps`` (``docs/calibration.md``).

Then the UKF and the EKF (``--estimator``) run over the contact session with the **recovered**
design (the calibrated design if it was written, else the base design the user keeps) and
with the **true** design (the nominal design with the draw's parameters:
:func:`true_design`), with the rig conventions of ``bench accuracy --physics exact`` (the
tare's pretension wrench removed, the encoders moved to the model's reference-state zero, each
with its own design).  ``s_c_err_ratio`` and ``force_err_ratio`` are the recovered design's
error over the true design's; ``s_c_err_excess_mm`` is the difference (recovered minus true) and
``s_c_err_within_proposed`` whether it is within ``max(10 %, 0.1 mm)`` of the true design's
error on every draw and estimator (:func:`s_c_allowance_mm`).

The last line is JSON: ``mu_err_rel``, ``offset_err_rel``, ``compliance_err_rel`` (worst over
draws and identified cables), ``ft_bias_err_sigma`` and ``ft_bias_err_sigma_given_offsets`` (worst
channel and draw, in units of the bias's noise), ``s_c_err_ratio``, ``s_c_err_excess_mm``,
``force_err_ratio`` (worst draw and estimator), ``s_c_err_within_proposed``,
``never_worse`` (no written design predicts its held-out check data worse than the base),
``n_written``, ``n_draws`` (the draws that ran), ``n_failed_draws`` (a twin that did not
converge: recorded with the reason, left out of the figures), and per draw the details under
``draws``.

    bayes-proprio bench calibration                  # 8 draws
    bayes-proprio bench calibration -- --quick       # 1 draw, UKF, a short contact session
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ._common import emit, machine

CAL_SCENARIO = "free_bending"
CONTACT_SCENARIO = "passive_contact"
BASE_DESIGN = "ncr_3p5mm"
ESTIMATORS = ("ukf", "ekf")
QUICK_ESTIMATORS = ("ukf",)
QUICK_CONTACT_S = 5.0
#: The floor of the proposed ``s_c`` criterion (:func:`s_c_allowance_mm`) [mm].
S_C_EXCESS_FLOOR_MM = 0.1
#: Targets of issue 17 (relative errors; ratios; the bias in units of its noise, two-sided 95 %).
TARGETS = {
    "mu_err_rel": 0.10,
    "offset_err_rel": 0.01,
    "compliance_err_rel": 0.15,
    "ft_bias_err_sigma": 1.96,
    "s_c_err_ratio": 1.10,
    "force_err_ratio": 1.10,
}


#: NiTi's density [kg/m^3] (datasheet; the exact twin's ``ChainParams.from_design`` default).
NITI_DENSITY_KG_M3 = 6450.0


def with_tube_mass(base, density_kg_m3: float = NITI_DENSITY_KG_M3):
    """``base`` (a notched tube) with its tube's mass: ``material.density`` for the flexures and
    ``[disks] mass`` = ``rho pi (r_o^2 - r_i^2) L_ch`` [g] for each rigid channel (the tip channel
    as ``tip_mass``), from the design's geometry and the material's density.

    The preset ``ncr_3p5mm`` is massless; the calibration's chain carries the robot's weight
    under the session's gravity only for a design that has one.  This is the mass a user gives
    from the tube's drawing and material, not a drawn or fitted quantity.
    """
    import tomllib

    from bayes_proprio.calibration.toml_edit import dumps
    from bayes_proprio.design import loads_design

    data = tomllib.loads(base.toml_text)
    sec = data.get("section", {})
    ro, ri = float(sec["outer_diameter"]) / 2.0, float(sec["inner_diameter"]) / 2.0
    ch = {j.channel_length for j in base.joints}
    if len(ch) != 1:
        raise ValueError(f"{base.name}: channels of different lengths {sorted(ch)} mm need per-channel masses")
    rho = density_kg_m3 * 1e-6  # g/mm^3
    area = math.pi * (ro * ro - ri * ri)
    data.setdefault("material", {})["density"] = float(density_kg_m3)
    data["disks"] = {"mass": rho * area * ch.pop(), "tip_mass": rho * area * base.tip_length}
    return loads_design(dumps(data), f"{base.source} with its tube's mass")


def true_design(base, physics_params: dict):
    """The nominal design with an exact-twin draw's parameters, as far as a design can hold them.

    Friction: the guide edge's coefficient as ``guide_friction``, each channel's two edges'
    mean as its ``site_friction`` and the mean over the cable's channel edges as ``friction``;
    ``presliding`` the edges' mean ``x_ps``; offsets, cable moduli and the backbone modulus
    (a factor on ``E_A`` and ``E_M``) as drawn.
    """
    from bayes_proprio.design import Material

    mu = np.asarray(physics_params["edge_mu"], float)
    nj = base.n_joints
    k = float(physics_params["EI"][0]) / (base.material.E_A * base.joints[0].section.I)
    m = base.material
    mat = Material(m.E_A * k, m.E_M * k, m.austenite, m.density)
    cables = []
    for a, c in enumerate(base.cables):
        # edge e >= 1 of the exact chain lies on channel (e - 1) // 2 + 1 (odd e) or e // 2 + 1
        channel = [((e - 1) // 2 if e % 2 else e // 2) + 1 for e in range(1, 2 * nj)]
        site = {
            ch: float(np.mean([mu[a, e] for e, c_ in zip(range(1, 2 * nj), channel) if c_ == ch]))
            for ch in set(channel)
        }
        cables.append(
            dataclasses.replace(
                c,
                offset=float(physics_params["offset"][a]),
                friction=float(mu[a, 1:].mean()),
                guide_friction=float(mu[a, 0]),
                site_friction=site,
                modulus=float(physics_params["cable_EA"][a]) / c.area,
                presliding=float(np.mean(physics_params["x_ps"][a])),
            )
        )
    return dataclasses.replace(base, material=mat, cables=tuple(cables), name=f"{base.name} (draw's truth)")


def rig_samples(res, design) -> list:
    """The session's samples with its rig conventions for ``design``
    (:class:`~bayes_proprio.models.rig.RigConventions`, as ``filter`` applies them)."""
    from bayes_proprio.mechanics.chain import ChainModel
    from bayes_proprio.models.rig import RigConventions
    from bayes_proprio.montecarlo import samples_of

    rig = RigConventions.from_calibration(ChainModel(design), res.rig_calibration(), where=design.name)
    return list(rig.samples(samples_of(res)))


def bias_truth(truth, draws: dict, pretension: float) -> np.ndarray:
    """The F/T bias in the calibration's model on the twin (module docstring), (6,) [N, N*mm]."""
    from bayes_proprio.models.decoupling import cable_wrench

    nc = truth.n_cables
    tb = np.asarray(draws.get("tension_bias_n", np.zeros(nc)), float) * np.ones(nc)
    b = np.asarray(draws.get("ft_bias", np.zeros(6)), float) * np.ones(6)
    return b - cable_wrench(truth, np.full(nc, pretension) + tb)


def bias_truth_given_offsets(
    truth, draws: dict, pretension: float, offsets: np.ndarray, tensions: np.ndarray
) -> np.ndarray:
    """The F/T bias the calibration's model should find on the twin **with the offsets it uses**,
    (6,) [N, N*mm]: :func:`bias_truth` plus the moment that the offsets' errors give at the holds'
    mean measured tensions ``tensions`` (n_cab,) [N],
    ``W_c(T, d_true) - W_c(T, d_used)`` (:func:`~bayes_proprio.models.decoupling.cable_wrench`).

    A cable whose offset the calibration cannot identify (the antagonist, force-controlled at
    the pretension at every hold) keeps its base offset; its error times its constant tension is
    a constant moment that the data cannot tell from the sensor's bias, so the fit puts it in
    the bias.  This is the bias that makes the calibrated design's wrench right at the holds.
    """
    from bayes_proprio.models.decoupling import cable_wrench

    used = dataclasses.replace(
        truth, cables=tuple(dataclasses.replace(c, offset=float(d)) for c, d in zip(truth.cables, offsets))
    )
    T = np.asarray(tensions, float)
    return bias_truth(truth, draws, pretension) + cable_wrench(truth, T) - cable_wrench(used, T)


def compliance_error(rec, truth, a: int, t_range: tuple[float, float]) -> float:
    """Largest error of the recovered cable-side stretch over ``t_range``, relative (module docstring)."""
    T = np.linspace(t_range[0], t_range[1], 50)

    def stretch(d) -> np.ndarray:
        c = d.cables[a]
        s = T * c.unloaded_length / c.axial_stiffness
        tab = np.asarray(c.compliance, float).reshape(-1, 2)
        if tab.shape[0]:
            s = s + np.interp(T, tab[:, 0], tab[:, 1])
        return s - s[0]

    s_true = stretch(truth)
    return float(np.max(np.abs(stretch(rec) - s_true)) / max(abs(s_true[-1]), 1e-12))


def _score(res, design, estimators) -> dict:
    from bayes_proprio.montecarlo import estimator_series, score, truth_of

    samples = rig_samples(res, design)
    truth = truth_of(res)
    side = float(res.truth.contact_sides[0]) if len(res.truth.contact_sides) else -1.0
    out = {}
    for est in estimators:
        m = score(estimator_series(est, design, samples, side), truth)
        out[est] = {"s_c_err_mm": float(m["s_c_err_mm"]), "force_err_g": float(m["force_err_g"])}
    return out


def member_job(member, opts: dict) -> dict:
    """One draw (:func:`score_member`); a draw whose twin does not converge is recorded as failed,
    with the reason, and the others go on."""
    from bayes_proprio.errors import BayesProprioError

    try:
        row = score_member(member, opts)
    except (BayesProprioError, RuntimeError) as exc:  # the twin's or a model's solve failed
        row = {"index": member.index, "failed": f"{type(exc).__name__}: {exc}"}
    print(f"bench calibration: draw {member.index}: " + json.dumps(row, default=str)[:400], flush=True)
    return row


def score_member(member, opts: dict) -> dict:
    """One draw: simulate both sessions, calibrate, score the parameters and the estimators."""
    from bayes_proprio.calibration import calibrate
    from bayes_proprio.calibration.validation import worse_predictions
    from bayes_proprio.design import resolve_design
    from bayes_proprio.twin import load_scenario
    from bayes_proprio.twin.exact import simulate_exact

    t0 = time.perf_counter()
    base = with_tube_mass(resolve_design(BASE_DESIGN))
    cal_sc = load_scenario(CAL_SCENARIO)
    with tempfile.TemporaryDirectory() as tmp:
        sim = simulate_exact(cal_sc, seed=member.noise_seed, draws=member.draws)
        path = sim.write(Path(tmp) / "calibration.h5", overwrite=True)
        meta = sim.metadata()
        truth = true_design(base, meta["physics_params"])
        t_sim = time.perf_counter() - t0
        cal = calibrate(
            [path],
            base,
            out_toml=Path(tmp) / "calibrated.toml",
            fit_xi=False,
            keep_without_tracker=opts["keep"],
            fit_presliding=opts["fit_presliding"],
            compliance_law=opts["compliance_law"],
        )
        alt_law, alt = _other_law_compliance(cal, base, opts["compliance_law"])
        t_cal = time.perf_counter() - t0 - t_sim
    written = not cal.refused
    row: dict[str, Any] = {
        "index": member.index,
        "written": written,
        "refused": cal.refused,
        "worse_on_check": bool(written and worse_predictions(cal.check)),
        "check": {k: [e.base, e.calibrated] for k, e in cal.check.items()},
        "gravity_m_s2": None if cal.runs[0].gravity is None else cal.runs[0].gravity.tolist(),
        "warnings": list(cal.warnings),
        "cables": {},
    }
    q = {x.key: x for x in cal.quantities}
    for a, c in enumerate(base.cables):
        r: dict[str, float] = {}
        extra: dict[str, list[float]] = {}
        if q.get(f"mu:{a}") is not None and q[f"mu:{a}"].identified:
            r["mu"], r["mu_true"] = float(cal.params.mu[a]), truth.cables[a].friction
            r["mu_err_rel"] = abs(r["mu"] / r["mu_true"] - 1.0)
        if q.get(f"offset:{a}") is not None and q[f"offset:{a}"].identified:
            r["offset"], r["offset_true"] = float(cal.params.offsets[a]), truth.cables[a].offset
            r["offset_err_rel"] = abs(r["offset"] / r["offset_true"] - 1.0)
        if cal.compliance is not None and q.get(f"compliance:{a}") is not None and q[f"compliance:{a}"].identified:
            lo, hi = (float(v) for v in cal.compliance.tension_range[a])
            r["compliance_err_rel"] = compliance_error(cal.design, truth, a, (lo, hi))
            extra["tension_range_n"] = [lo, hi]
            if alt.tables[a] is not None:
                r[f"compliance_err_rel_{alt_law}"] = compliance_error(
                    _with_table(cal.design, a, alt.tables[a]), truth, a, (lo, hi)
                )
        if q.get(f"presliding:{a}") is not None and q[f"presliding:{a}"].identified:
            r["presliding_mm"], r["presliding_true_mm"] = (
                float(cal.design.cables[a].presliding),
                truth.cables[a].presliding,
            )
        row["cables"][c.name] = {**r, **extra}
    if cal.ft is not None and str(path) in cal.ft.bias:
        b_true = bias_truth(truth, member.draws, float(meta["reference_state"]["pretension_n"]))
        err = cal.ft.bias[str(path)] - b_true
        noise = cal.ft.bias_noise[str(path)]
        row["ft_bias_err"] = err.tolist()
        row["ft_bias_noise"] = noise.tolist()
        row["ft_bias_err_sigma"] = float(np.max(np.abs(err) / noise))
        b_used = bias_truth_given_offsets(
            truth,
            member.draws,
            float(meta["reference_state"]["pretension_n"]),
            cal.params.offsets,
            cal.ft.pose_tensions.mean(axis=0),
        )
        err_used = cal.ft.bias[str(path)] - b_used
        row["ft_bias_err_given_offsets"] = err_used.tolist()
        row["ft_bias_err_sigma_given_offsets"] = float(np.max(np.abs(err_used) / noise))
    recovered = cal.design if written else base
    t1 = time.perf_counter()
    con = simulate_exact(
        load_scenario(CONTACT_SCENARIO), duration_s=opts["contact_s"], seed=member.noise_seed + 1, draws=member.draws
    )
    row["estimators"] = {
        "recovered": _score(con, recovered, opts["estimators"]),
        "true": _score(con, truth, opts["estimators"]),
    }
    ratios = {}
    for est in opts["estimators"]:
        rec, tru = row["estimators"]["recovered"][est], row["estimators"]["true"][est]
        excess = rec["s_c_err_mm"] - tru["s_c_err_mm"]
        ratios[est] = {
            "s_c_err_ratio": rec["s_c_err_mm"] / tru["s_c_err_mm"],
            "s_c_err_excess_mm": excess,
            "s_c_err_within_proposed": bool(excess <= s_c_allowance_mm(tru["s_c_err_mm"])),
            "force_err_ratio": rec["force_err_g"] / tru["force_err_g"],
        }
    row["ratios"] = ratios
    row["wall_s"] = {"simulate_calibration": t_sim, "calibrate": t_cal, "contact": time.perf_counter() - t1}
    return row


def s_c_allowance_mm(true_err_mm: float) -> float:
    """The proposed bound on the recovered design's ``s_c`` error above the true design's [mm]:
    ``max(10 % of the true design's error, 0.1 mm)``.  The issue's ratio (within 10 %) is
    ill-posed where the true design's error is itself a few hundredths of a millimetre (0.116 vs
    0.063 mm is a ratio of 1.84); 0.1 mm is below the paper's hardware errors (0.43-0.63 mm)."""
    return max(0.1 * float(true_err_mm), S_C_EXCESS_FLOOR_MM)


def _with_table(design, a: int, table: np.ndarray):
    """``design`` with cable ``a``'s compliance table replaced."""
    cables = list(design.cables)
    cables[a] = dataclasses.replace(cables[a], compliance=np.asarray(table, float))
    return dataclasses.replace(design, cables=tuple(cables))


def _other_law_compliance(cal, base, law: str):
    """The compliance fit with the other law on the same fit data and mechanics (diagnostic)."""
    from bayes_proprio.calibration.compliance import COMPLIANCE_LAWS, fit_compliance
    from bayes_proprio.calibration.validation import split_run

    other = next(x for x in COMPLIANCE_LAWS if x != law)
    runs = [split_run(r, 0.3, 4)[0] for r in cal.runs]
    return other, fit_compliance(runs, base, cal.params, law=other)


def _ok(rows: list[dict]) -> list[dict]:
    return [r for r in rows if "failed" not in r]


def _worst(rows: list[dict], key: str) -> float:
    v = [c[key] for r in rows for c in r["cables"].values() if key in c and math.isfinite(c[key])]
    return float(max(v)) if v else float("nan")


def aggregate(rows: list[dict]) -> dict:
    """The worst draw of every figure over the draws that ran (module docstring)."""
    failed = [r for r in rows if "failed" in r]
    rows = _ok(rows)
    keys = ("mu_err_rel", "offset_err_rel", "compliance_err_rel")
    fig: dict[str, Any] = {k: _worst(rows, k) for k in keys}
    for k in sorted({k for r in rows for c in r["cables"].values() for k in c if k.startswith("compliance_err_rel_")}):
        fig[k] = _worst(rows, k)
    for k in ("ft_bias_err_sigma", "ft_bias_err_sigma_given_offsets"):
        s = [r[k] for r in rows if k in r]
        fig[k] = float(max(s)) if s else float("nan")
    v = [e["s_c_err_excess_mm"] for r in rows for e in r["ratios"].values() if math.isfinite(e["s_c_err_excess_mm"])]
    fig["s_c_err_excess_mm"] = float(max(v)) if v else float("nan")
    fig["s_c_err_within_proposed"] = all(e["s_c_err_within_proposed"] for r in rows for e in r["ratios"].values())
    for k in ("s_c_err_ratio", "force_err_ratio"):
        v = [e[k] for r in rows for e in r["ratios"].values() if math.isfinite(e[k])]
        fig[k] = float(max(v)) if v else float("nan")
    fig["never_worse"] = not any(r["worse_on_check"] for r in rows)
    fig["n_written"] = int(sum(r["written"] for r in rows))
    fig["n_draws"] = len(rows)
    fig["n_failed_draws"] = len(failed)
    return fig


def main(argv: list[str] | None = None) -> int:
    from bayes_proprio.twin import load_scenario
    from bayes_proprio.twin.ensemble import draw_members, run_ensemble

    p = argparse.ArgumentParser(prog="bayes-proprio bench calibration", description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="1 draw, the UKF, a 5 s contact session (the test suite)")
    p.add_argument("--ensemble", type=int, default=None, help="draws (default 8; --quick 1)")
    p.add_argument("--seed", type=int, default=0, help="the ensemble's root seed")
    p.add_argument("--estimator", action="append", choices=("ukf", "ekf", "baseline", "smoother"))
    p.add_argument("--keep", choices=("stiffness", "compliance"), default="stiffness", help="calibrate's --keep")
    p.add_argument("--fit-presliding", action="store_true", help="calibrate with fit_presliding=True")
    p.add_argument(
        "--compliance-law",
        choices=("nonnegative", "stretch"),
        default="nonnegative",
        help="calibrate's --compliance-law",
    )
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--out", default=None, help="folder for the JSON figures (default: out/bench)")
    a = p.parse_args(argv)
    n = a.ensemble or (1 if a.quick else 8)
    opts = {
        "estimators": tuple(a.estimator) if a.estimator else (QUICK_ESTIMATORS if a.quick else ESTIMATORS),
        "contact_s": QUICK_CONTACT_S if a.quick else None,
        "keep": a.keep,
        "fit_presliding": a.fit_presliding,
        "compliance_law": a.compliance_law,
    }
    t0 = time.perf_counter()
    members = draw_members(load_scenario(CAL_SCENARIO), n, a.seed)
    rows = run_ensemble(member_job, members, opts, workers=a.workers)
    fig = aggregate(rows)
    for k, target in TARGETS.items():
        ok = fig[k] <= target
        print(f"{k:22s} {fig[k]:10.4f}  (target <= {target:g}: {'met' if ok else 'NOT met'})")
    print(
        f"{'s_c_err_excess_mm':22s} {fig['s_c_err_excess_mm']:10.4f}  (proposed: <= max(10 % of the true "
        f"design's, {S_C_EXCESS_FLOOR_MM:g} mm): {'met' if fig['s_c_err_within_proposed'] else 'NOT met'})"
    )
    print(f"{'ft_bias_err_sigma_given_offsets':22s} {fig['ft_bias_err_sigma_given_offsets']:10.4f}")
    print(f"{'never_worse':22s} {fig['never_worse']!s:>10s}  ({fig['n_written']} of {fig['n_draws']} designs written)")
    for r in rows:
        if "failed" in r:
            print(f"draw {r['index']} failed: {r['failed']}")
    fig["draws"] = rows
    fig["_meta"] = {
        "ensemble": n,
        "seed": a.seed,
        "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.items()},
        "machine": machine(),
        "wall_s": time.perf_counter() - t0,
    }
    print(emit("calibration", fig, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
