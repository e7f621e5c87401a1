# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # (g) Two contacts: what base sensing can identify, and what it can detect
#
# Two in-plane contacts carry six unknowns ``theta = [F1x, F1z, s1, F2x, F2z, s2]`` (forces in
# the base frame [N], locations [mm]), plus the friction state ``eta`` of each cable.  The base
# sensors measure the cable displacements, the 6-axis wrench (decoupled from the tensions) and
# the tensions (the chain's input).  The Fisher information of one update is
# ``J = H^T R^-1 H`` with ``H`` the BCM chain's Jacobian with two contacts
# (`bayes_proprio.models.two_contact.TwoContactModel`) and ``R`` the measurement noise of the
# single-contact model (`MeasurementModel.noise`), so both hypotheses meet the same noise.
#
# Two noise models:
#
# * **sensors**: the preset sensors' white noise (Nano17, MLP 10 lb cells, encoder), every
#   model-error term 0: what the sensors could resolve with a perfect model;
# * **model**: the estimator's `NoiseModel`, whose model-error terms (a design a few percent
#   off) repeat over `model_correlation_s` and are not averaged down by the update rate.
#
# Questions: (1) which configurations are identifiable and with what bound, from one static hold
# and from a bending sweep; (2) how far two contacts lie from the best single contact (the
# non-centrality of a likelihood-ratio test), i.e. whether they can be detected at all.

# %%
import json
import sys
import time

import matplotlib

if "ipykernel" not in sys.modules:  # run as a plain script: draw off-screen (Agg)
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bayes_proprio import GRAM_FORCE_N
from bayes_proprio.design import load_preset
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.contact_fit import fit_one_contact
from bayes_proprio.models.measurement import MeasurementModel, NoiseModel
from bayes_proprio.models.multicontact import TwoContactDetector, TwoContactOptions
from bayes_proprio.models.two_contact import CRLB, TwoContactModel, crlb, segment_information, theta_information

T_START = time.perf_counter()
design = load_preset("ncr_3p5mm")
chain = ChainModel(design, tol=1e-9)
SENSORS = NoiseModel(
    model_displacement_std=0.0,
    model_displacement_rel=0.0,
    model_force_std=0.0,
    model_moment_std=0.0,
    model_offset_rel=0.0,
    model_contact_position_std=0.0,
)
MODELS = {
    "sensors": TwoContactModel(MeasurementModel(chain, side=-1.0, noise=SENSORS)),
    "model": TwoContactModel(MeasurementModel(chain, side=-1.0, noise=NoiseModel())),
}
RATE_T, RATE_FT = 1600.0, 7000.0  # tension (update) and F/T rates [Hz] of the paper's rig
N_FT = int(RATE_FT // RATE_T)  # whole F/T samples per update (7000/1600 = 4.4; the noise model counts whole ones)
HOLD_S = 1.0  # a static hold of one second
N_HOLD = RATE_T * HOLD_S
# the model error repeats within model_correlation_s: counted once per that time (as the filter does)
MODEL_SCALE = {"sensors": 0.0, "model": NoiseModel().model_correlation_s * RATE_T}
# the configuration of the two_contacts scenario's hold on the physics twin: cable 0 pulled to
# 4.3 N (1.2 mm), the antagonist at its 0.2 N pretension, friction states near +-0.93
T_HOLD = np.array([4.3, 0.2])
ETA_HOLD = np.array([0.93, -0.92])
GRAVITY_X = -1.0  # weights hang along -x (base frame)


def params(f1_g, s1, f2_g, s2, eta=ETA_HOLD):
    """[F1x, F1z, s1, F2x, F2z, s2, eta] for two weights hanging along -x [g, mm]."""
    return np.concatenate([[GRAVITY_X * f1_g * GRAM_FORCE_N, 0.0, s1, GRAVITY_X * f2_g * GRAM_FORCE_N, 0.0, s2], eta])


# known directions: theta = D q with q = [|F1|, s1, |F2|, s2]
D_KNOWN = np.zeros((6, 4))
D_KNOWN[0, 0], D_KNOWN[2, 1], D_KNOWN[3, 2], D_KNOWN[5, 3] = GRAVITY_X, 1.0, GRAVITY_X, 1.0


def bounds(J6):
    """CRLB of the 6 in-plane parameters and of the 4 with the forces' directions known."""
    return crlb(J6), crlb(D_KNOWN.T @ J6 @ D_KNOWN)


# %% [markdown]
# ## One static hold: rank and bound
#
# Per update the wrench has three in-plane rows (``F_x, F_z, M_y``; ``F_y, M_x, M_z`` vanish for
# in-plane loads) and there are two displacement rows: five rows against six unknowns, and two
# more (``eta``) unless the friction state is known.  One hold cannot identify the six
# in-plane parameters, whatever the noise.  With the forces' directions known (hanging weights)
# four unknowns remain.

# %%
p0 = params(20.0, 16.0, 10.0, 8.0)
hold = {}
for name, tcm in MODELS.items():
    J = N_HOLD * tcm.information(p0, T_HOLD, n_ft=N_FT, model_scale=MODEL_SCALE[name])
    for eta_known in (False, True):
        b6, b4 = bounds(theta_information(J, eta_known))
        hold[(name, eta_known)] = (b6, b4)
        print(
            f"{name:8s} eta {'known  ' if eta_known else 'unknown'}: rank {b6.rank}/6; directions known: rank "
            f"{b4.rank}/4, sd |F1| {b4.std[0] / GRAM_FORCE_N:.3g} g, s1 {b4.std[1]:.3g} mm, "
            f"|F2| {b4.std[2] / GRAM_FORCE_N:.3g} g, s2 {b4.std[3]:.3g} mm"
        )

# %% [markdown]
# ## A grid of configurations, hold and bending sweep
#
# Weights along -x: the distal one ``F1`` = 20 g at ``s1``, the proximal one ``F2`` at ``s2``
# (ratio ``F2/F1``).  Per configuration, directions known, ``eta`` unknown:
#
# * *hold*: one second at the hold's tensions;
# * *sweep*: the loads held at their material points while cable 0 is pulled through five
#   tensions (1-5 N, 0.2 s each, the same second of data); every state has its own unknown
#   friction state;
# * *onset*: one second of hold after the second contact appeared while the first one, held
#   since before, is known (its force and location fixed at the single-contact estimate): the
#   bound on the second contact alone (the first contact's columns dropped, ``eta`` unknown).

# %%
S1 = [12.0, 16.0, 20.0, 21.9]
S2 = [4.0, 8.0, 12.0]
RATIOS = [0.5, 1.0, 2.0]
SWEEP_T = np.column_stack([np.linspace(1.0, 5.0, 5), np.full(5, 0.2)])
rows = []
for s1 in S1:
    for s2 in S2:
        if s1 - s2 < 2.0:
            continue
        for ratio in RATIOS:
            p = params(20.0, s1, 20.0 * ratio, s2)
            for name, tcm in MODELS.items():
                Jh = N_HOLD * theta_information(tcm.information(p, T_HOLD, n_ft=N_FT, model_scale=MODEL_SCALE[name]))
                P = np.repeat(p[None], len(SWEEP_T), axis=0)
                Js = segment_information(
                    tcm, P, SWEEP_T, N_HOLD / len(SWEEP_T), n_ft=N_FT, model_scale=MODEL_SCALE[name]
                )
                for kind, J in (("hold", Jh), ("sweep", Js), ("onset", Jh)):
                    b6, b4 = bounds(J)
                    if kind == "onset":  # the first contact known (held since before the onset)
                        b6, b4 = crlb(J[3:, 3:]), crlb(D_KNOWN[3:, 2:].T @ J[3:, 3:] @ D_KNOWN[3:, 2:])
                        b6 = CRLB(np.r_[np.zeros(3), b6.std], b6.cov, b6.rank + 3, b6.null, b6.identifiable)
                        b4 = CRLB(np.r_[0.0, 0.0, b4.std], b4.cov, b4.rank + 2, b4.null, b4.identifiable)
                    rows.append(
                        {
                            "noise": name,
                            "data": kind,
                            "s1": s1,
                            "s2": s2,
                            "ratio": ratio,
                            "rank6": b6.rank,
                            "rank4": b4.rank,
                            "sd_s1_mm": float(b4.std[1]),
                            "sd_s2_mm": float(b4.std[3]),
                            "sd_f1_g": float(b4.std[0] / GRAM_FORCE_N),
                            "sd_f2_g": float(b4.std[2] / GRAM_FORCE_N),
                            "sd6_s1_mm": float(b6.std[2]),
                            "sd6_s2_mm": float(b6.std[5]),
                        }
                    )


def identifiable(r, tol_mm=1.0, tol_g=1.0):
    """The issue's accuracy targets are reachable in principle: 2-sigma bound below 1 mm and 1 g."""
    return bool(2 * max(r["sd_s1_mm"], r["sd_s2_mm"]) < tol_mm and 2 * max(r["sd_f1_g"], r["sd_f2_g"]) < tol_g)


summary = {}
for name in MODELS:
    for kind in ("hold", "sweep", "onset"):
        sel = [r for r in rows if r["noise"] == name and r["data"] == kind]
        ok = [identifiable(r) for r in sel]
        summary[f"{name}/{kind}"] = {
            "configurations": len(sel),
            "identifiable": int(sum(ok)),
            "rank6_max": max(r["rank6"] for r in sel),
            "median_sd_s1_mm": float(np.median([r["sd_s1_mm"] for r in sel])),
            "median_sd_s2_mm": float(np.median([r["sd_s2_mm"] for r in sel])),
            "median_sd_f_g": float(np.median([max(r["sd_f1_g"], r["sd_f2_g"]) for r in sel])),
        }
        print(f"{name:8s} {kind:5s}: {summary[f'{name}/{kind}']}")
print("\n noise     data   s1    s2  F2/F1   sd s1 [mm]  sd s2 [mm]  sd F1 [g]  sd F2 [g]")
for r in rows:
    if r["ratio"] == 0.5:
        print(
            f" {r['noise']:8s} {r['data']:5s} {r['s1']:5.1f} {r['s2']:5.1f} {r['ratio']:4.1f} "
            f"{r['sd_s1_mm']:11.3g} {r['sd_s2_mm']:11.3g} {r['sd_f1_g']:10.3g} {r['sd_f2_g']:10.3g}"
        )

# %%
fig, axes = plt.subplots(1, 2, figsize=(9, 3), sharey=True)
for ax, kind in zip(axes, ("hold", "sweep")):
    for name, mk in (("sensors", "o"), ("model", "s")):
        sel = [r for r in rows if r["noise"] == name and r["data"] == kind and r["ratio"] == 0.5]
        sep = [r["s1"] - r["s2"] for r in sel]
        ax.semilogy(sep, [max(r["sd_s1_mm"], r["sd_s2_mm"]) for r in sel], mk, label=name)
    ax.axhline(0.5, color="k", ls="--", lw=0.8)
    ax.set_title(f"{kind} (directions known, eta unknown)")
    ax.set_xlabel("separation s1 - s2 [mm]")
axes[0].set_ylabel("CRLB sd of the worse location [mm]")
axes[0].legend(fontsize=8)
plt.show()

# %% [markdown]
# ## Detectability: how far two contacts lie from the best single contact
#
# The single-contact fit (`fit_one_contact`, ``x = [F, s_c, eta]``) to the exact two-contact
# measurement of one hold, with the hold's noise (sensor noise averaged over the hold, the model
# error once): its ``chi^2`` is the non-centrality ``lambda`` of a generalised likelihood-ratio
# test of one against two contacts.  ``eta`` either free (in ``[-1, 1]``) or held to a prior
# of sd 0.05 around the truth (a friction state known from the cable's history).

# %%
tests = []
for s1, s2, ratio in [(16.0, 8.0, 0.5), (21.9, 8.0, 1.0), (20.0, 4.0, 1.0), (16.0, 12.0, 1.0)]:
    p = params(20.0, s1, 20.0 * ratio, s2)
    for name in ("model", "sensors"):
        tcm = MODELS[name]
        mm = tcm.model
        z, _, b = tcm.jacobian(p, T_HOLD)
        F = p[[0, 1]].copy() + p[[3, 4]]
        Ftot = np.array([F[0], 0.0, F[1]])
        # the hold's mean: sensor and tension noise averaged over its updates, the model error
        # over its correlation times (MODEL_SCALE / N_HOLD of one draw)
        R = mm.noise(None, N_FT, 1, None, b.displacements[0], T_HOLD, Ftot, MODEL_SCALE[name]) / N_HOLD
        s_eq = (p[0] * p[2] + p[3] * p[5]) / (p[0] + p[3])
        x0 = mm.layout.pack(Ftot, s_eq, ETA_HOLD)
        if name == "model":
            # the signature: the displacements of the two contacts minus those of the equivalent
            # single point (same wrench, same eta) [um]
            Rw = mm.noise(("force", "moment"), N_FT, 1) / N_HOLD
            nc = design.n_cables
            feq = fit_one_contact(mm, z[nc:], T_HOLD, Rw, x0, ("force", "moment"), ETA_HOLD, 1e-6)
            z_eq = mm.predict(feq.p[None], T_HOLD)[0][0]
            signature_um = 1e3 * (z[:nc] - z_eq[:nc])
            allowance_um = 1e3 * np.sqrt(np.diag(R)[:nc])
            print(
                f"s1 {s1:5.1f} s2 {s2:4.1f} F2/F1 {ratio:3.1f}: equivalent point {feq.p[3]:.2f} mm, "
                f"displacement signature {np.round(signature_um, 2)} um against the model's allowance "
                f"{np.round(allowance_um, 1)} um (1 s hold)"
            )
        for prior in (None, 0.05):
            f = fit_one_contact(mm, z, T_HOLD, R, x0, eta_mean=None if prior is None else ETA_HOLD, eta_std=prior)
            tests.append(
                {
                    "s1": s1,
                    "s2": s2,
                    "ratio": ratio,
                    "noise": name,
                    "eta_prior_sd": prior,
                    "lambda": float(f.chi2),
                    "converged": bool(f.converged),
                    "s_c_fit_mm": float(f.p[3]),
                    "signature_um": signature_um.tolist(),
                    "allowance_um": allowance_um.tolist(),
                }
            )
            print(
                f"s1 {s1:5.1f} s2 {s2:4.1f} F2/F1 {ratio:3.1f} {name:8s} eta prior {prior}: lambda = {f.chi2:10.3g}"
                f" (s_c fit {f.p[3]:.2f} mm, eta {np.round(f.p[4:], 3)}, converged {f.converged})"
            )

# %% [markdown]
# ## The detector on the history
#
# What the analysis leaves to a detector is the history: a contact that appears while another is
# held.  `TwoContactDetector` (`bayes_proprio.models.multicontact`, its increment test in
# `bayes_proprio.models.increment`) locates a change of the resultant as one contact beside the
# held one (the *anchor*) and tests its distance from the anchor's location,
# ``d2 = (s_new - s_anchor)^2 / (e^T P e + (sigma_M / |F_anchor|)^2)``, with the moment-bias
# allowance ``sigma_M`` (the anchor's location carries a constant moment bias, the increment
# cancels it).  Here on the estimator's own model (windows of the model's prediction plus the
# sensors' noise, 200 updates/s): the `two_contacts` loads (20 g held at 16 mm, 10 g more at
# 8 mm), a second 20 g at 8 mm, and one contact growing in place (10 g steps at 11 mm).  The
# rates on the physics twin are `benchmarks/bench_two_contacts.py`'s (docs/two-contacts.md).

# %%
det_model = MeasurementModel(ChainModel(design, tol=1e-9, max_contacts=2), side=-1.0)
rng = np.random.default_rng(11)


def windows(det, zs, rate=200.0, n_ft=35):
    """Feed one window per prediction in ``zs``; return every window's (source, state, d2, P)."""
    nc = det.n_cables
    sd_ft = np.asarray(det_model.noise_model.ft_std) / np.sqrt(n_ft)
    t, out = 0.0, []
    for z in zs:
        while True:
            t += 1.0 / rate
            w = z[nc:] + rng.normal(0.0, sd_ft)
            d = z[:nc] + rng.normal(0.0, det_model.noise_model.encoder_std, nc)
            r = det.add(t, w, n_ft, d, 1, T_HOLD)
            if r is not None:
                out.append(
                    (r.source, r.increment.state, round(float(r.increment.statistic), 2), round(r.probability, 3))
                )
                break
    return out


def one_z(g, s):
    x = det_model.layout.pack(np.array([GRAVITY_X * g * GRAM_FORCE_N, 0.0, 0.0]), s, ETA_HOLD)
    return det_model.predict(x[None], T_HOLD)[0][0]


def two_z(g1, s1, g2, s2):
    p = np.concatenate([[g1 * GRAVITY_X * GRAM_FORCE_N, 0.0, s1, g2 * GRAVITY_X * GRAM_FORCE_N, 0.0, s2], ETA_HOLD])
    return TwoContactModel(det_model).predict(p[None], T_HOLD)[0][0]


detector_runs = {
    "20g@16 then +10g@8 (two_contacts)": windows(
        TwoContactDetector(det_model), [one_z(20, 16)] * 2 + [two_z(20, 16, 10, 8)] * 2 + [one_z(20, 16)]
    ),
    "20g@16 then +20g@8": windows(TwoContactDetector(det_model), [one_z(20, 16)] * 2 + [two_z(20, 16, 20, 8)] * 2),
    "10g steps at 11 mm": windows(TwoContactDetector(det_model), [one_z(g, 11) for g in (10, 10, 20, 30, 40)]),
}
print(f"thresholds: d2* = {TwoContactOptions().increment_threshold}, Lambda* = {TwoContactOptions().threshold}")
for name, ws in detector_runs.items():
    print(name)
    for src, state, d2, prob in ws:
        print(f"   source {src:9s} state {state:9s} d2 {d2:6.2f}  P(two) {prob:.3f}")

# %% [markdown]
# ## What we find
#
# * **One static hold never identifies two contacts.**  The six in-plane parameters get at most
#   rank 4-5 of information (five informative rows, one of them nearly degenerate), rank 3 with
#   the friction state unknown.  With the forces' directions known (hanging weights) and ``eta``
#   known, the four remaining unknowns are formally identifiable with the sensors' noise, but
#   with bounds of ~17 g and 4-7 mm; with the model-error allowance or with ``eta`` unknown they
#   are not identifiable at all.
# * **A bending sweep with the loads held** (five shapes in one second) identifies the four with
#   the sensors' noise alone (median bound 1.5 mm on ``s1``, 2.5 mm on ``s2``, 7 g), never to the
#   issue's 1 mm / 1 g, and not at all (tens of mm) with the model-error allowance.
# * **The second contact of a sequential onset is identifiable**: with the first contact known
#   from before (single-contact bound 0.016 mm, `f_crlb`), the increment is one contact; its
#   bound with the model-error allowance is 0.3-0.85 mm on ``s2`` (roughly proportional to
#   ``1/F2``: 10 g 0.8 mm, 20 g 0.5 mm, 40 g 0.35 mm) and 0.008 g on its force.  This is what an
#   estimator can use: it rests on the assumption that the first contact does not change when
#   the second appears.
# * **Detection at a hold rests on the displacement rows alone**: the wrench of two in-plane
#   contacts is reproduced exactly by one force on its line of action (the equivalent single
#   point), so the single-contact fit explains the whole wrench, and only the shape differs.
#   The displacement signature (two contacts minus their equivalent point) is 8 um (16 + 12 mm)
#   to 110 um (20 + 4 mm) against the model's 1-s allowance of 11-17 um: ``lambda`` 0.4-1.4 for
#   the `two_contacts` scenario's 20 g at 16 mm + 10 g at 8 mm (undetectable), 27-50 for
#   20 g + 20 g spread over 14-16 mm (detectable), and ~0 for contacts 4 mm apart.  With the
#   sensors' noise alone ``lambda`` is 60 to 4e5 (the fit stops on ``eta``'s bound, so these are
#   upper bounds of the minimum): the sensors see the difference, the model's error hides it.
# * **The detector on the history** (on the model): the `two_contacts` loads' second contact
#   gives ``d2`` ~6 (``P(two)`` 0.75 at ``d2* = 3.84``), 20 g more at 8 mm ~8, the in-place
#   steps 0.01-0.05; it is released when the second contact leaves.  The scale is set by the
#   moment-bias allowance (2.5 mm sd on a 20 g anchor), not by the sensors.

# %% [markdown]
# ## Key numbers

# %%
RESULTS = {
    "notebook": "g_two_contacts",
    "hold_s": HOLD_S,
    "tensions_n": T_HOLD.tolist(),
    "hold": {
        f"{name}/eta_{'known' if ek else 'unknown'}": {
            "rank6": b6.rank,
            "rank4": b4.rank,
            "sd4": [
                float(b4.std[0] / GRAM_FORCE_N),
                float(b4.std[1]),
                float(b4.std[2] / GRAM_FORCE_N),
                float(b4.std[3]),
            ],
        }
        for (name, ek), (b6, b4) in hold.items()
    },
    "grid_summary": summary,
    "grid": rows,
    "detectability": tests,
    "detector_on_the_model": detector_runs,
    "wall_s": time.perf_counter() - T_START,
}
print(json.dumps(RESULTS, indent=1, sort_keys=True))
