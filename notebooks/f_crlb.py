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
# # (f) Cramer-Rao lower bound against the achieved RMSE
#
# How close does the online UKF come to what the sensors allow?  The Fisher information of one
# update is ``J = H^T R^-1 H`` with ``H = MeasurementModel.jacobian`` (the BCM chain's forward
# differences at the true state) and ``R = MeasurementModel.noise`` (the sensors' white noise and
# the tension noise propagated through the model and the decoupling).  Over a static segment the
# information of the updates adds up, and ``inv(J_segment)`` bounds the covariance of any
# unbiased estimator of ``[F, s_c, eta]`` from that segment.  We compare it with the filter's
# RMSE over Monte Carlo runs of the twin.
#
# To make the comparison fair the twin here runs the estimator's own design (2 BCM elements
# per flexure, all design factors 1) and its sensors have white noise only (no quantisation of
# the F/T and tension channels: a constant signal's quantisation error is a bias, not noise,
# and no bound on noise covers it).  The encoder keeps its 1e-4 mm resolution.
#
# Second question: at a single sample, which share of the information on ``s_c`` do the torque
# channels carry?  (The issue quotes 77-97 % for this robot.)  We compute it and report what we
# find.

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
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.measurement import MeasurementModel, NoiseModel
from bayes_proprio.montecarlo import matched_noise_model, run_monte_carlo
from bayes_proprio.twin import loads_scenario, simulate

N_RUNS = 6  # Monte Carlo runs
WORKERS = 2  # processes
SEGMENT = (1.9, 3.0)  # static segment [s]: the push is fully on at 1.7 s
T_START = time.perf_counter()

# %%
SCENARIO = """
name = "static_push_exact"
description = "bent to 1.5 mm, pushed at s_c = 13 mm to (-0.25, 0, 0.1) N and held; exact twin"
robot = "ncr_3p5mm"
duration_s = 3.0
seed = 7
elements_per_flexure = 2
[truth_design]
stiffness = 1.0
friction = 1.0
offset = 1.0
cable_modulus = 1.0
[[cables]]
profile = [ { hold_s = 0.2 }, { to_mm = 1.5, duration_s = 0.8 } ]
[[cables]]
antagonist_of = 0
[[contacts]]
type = "push"
name = "pusher"
s_c_mm = 13.0
window_s = [1.2, "end"]
ramp_s = 0.5
force_n = [-0.25, 0.0, 0.1]
[sensors.wrench]
resolution = 0.0
[sensors.tension]
resolution = 0.0
"""
sc = loads_scenario(SCENARIO, "static_push_exact")
res = simulate(sc)
tr = res.truth
R_ft = res.design.ft_sensor.rotation
i = int(np.searchsorted(tr.t, 2.5))
x_true = np.concatenate([tr.contact_force[i] @ R_ft, [tr.s_c[i]], tr.eta[i]])
T_true = tr.tensions[i]
print("true state [F (N, base frame), s_c (mm), eta]:", np.round(x_true, 4), " tensions [N]:", np.round(T_true, 3))

# %% [markdown]
# ## Fisher information of one update
#
# An update of the online filter takes the block means of the F/T samples (7 kHz) and encoder
# samples (1 kHz) that arrived since the previous tension sample (1.6 kHz): ``n_ft = 7000/1600``
# F/T samples, and one encoder sample in 1000/1600 of the updates.  The displacement of a slack
# cable is not used (the filter drops it), and the friction state of a slack cable has no effect
# on any measurement, so its column of ``H`` is zero: it is left out of the parameters.
# Noise: the twin's sensor noise (:func:`matched_noise_model`) with every model-error term 0.

# %%
RATE_T, RATE_FT, RATE_ENC = 1600.0, 7000.0, 1000.0
n_ft = RATE_FT / RATE_T
p_enc = RATE_ENC / RATE_T
white = matched_noise_model(
    sc,
    NoiseModel(
        model_displacement_std=0.0,
        model_displacement_rel=0.0,
        model_force_std=0.0,
        model_moment_std=0.0,
        model_offset_rel=0.0,
        model_contact_position_std=0.0,
    ),
)
model_white = MeasurementModel(ChainModel(res.design), use_torques=True, side=-1.0, noise=white)
nc = res.design.n_cables
ROWS = {"displacement": np.arange(nc), "force": np.arange(nc, nc + 3), "moment": np.arange(nc + 3, nc + 6)}


def update_information(model, x, T, streams, n_ft=1.0, n_enc=1, model_scale=0.0):
    """Fisher information (dim, dim) of one update with the given measurement blocks."""
    streams = tuple(streams)
    _, H, b = model.jacobian(x, T, ("displacement", "force", "moment"), True)
    sens = model.tension_sensitivity(b, T, x, 0, True)
    keep = np.concatenate([ROWS[s] for s in streams])
    Rm = model.noise(streams, n_ft, n_enc, sens, b.displacements[0], T, x[:3], model_scale)
    if "displacement" in streams:  # a slack cable's displacement is not used
        live = np.ones(len(keep), bool)
        live[:nc] = T > 1e-3
        keep, Rm = keep[live], Rm[np.ix_(live, live)]
    Hs = H[keep]
    return Hs.T @ np.linalg.solve(Rm, Hs)


live_eta = [4 + a for a in range(nc) if T_true[a] > 1e-3]
PARAMS = [0, 1, 2, 3] + live_eta  # F, s_c, eta of the taut cables
with_enc = update_information(model_white, x_true, T_true, ("displacement", "force", "moment"), n_ft, 1)
without_enc = update_information(model_white, x_true, T_true, ("force", "moment"), n_ft, 1)
J1 = p_enc * with_enc + (1 - p_enc) * without_enc  # mean information of one update
n_updates = RATE_T * (SEGMENT[1] - SEGMENT[0])
J_seg = n_updates * J1[np.ix_(PARAMS, PARAMS)]
crlb_sd = np.sqrt(np.diag(np.linalg.inv(J_seg)))[:4]
crlb_sd_known_eta = np.sqrt(np.diag(np.linalg.inv(n_updates * J1[:4, :4])))
single_sd = np.sqrt(np.diag(np.linalg.inv(J1[np.ix_(PARAMS, PARAMS)])))[:4]
print(f"one update:   sd F = {np.round(single_sd[:3] / GRAM_FORCE_N, 3)} g, s_c = {single_sd[3]:.3f} mm")
print(
    f"segment ({n_updates:.0f} updates): CRLB sd F = {np.round(crlb_sd[:3] / GRAM_FORCE_N, 4)} g, "
    f"s_c = {crlb_sd[3]:.4f} mm (eta known: s_c {crlb_sd_known_eta[3]:.4f} mm)"
)

# %% [markdown]
# ## The filter's RMSE over Monte Carlo runs
#
# ``N_RUNS`` runs of the same scenario with different sensor-noise seeds; the UKF with the
# twin's sensor noise (``noise="matched"``) and its default model-error terms.  The RMSE at the
# end of the segment is over runs and the last 0.2 s (the errors within 0.2 s are strongly
# correlated, so this is about ``N_RUNS`` independent samples: an RMSE known to ~30 %).

# %%
mc = run_monte_carlo(sc, N_RUNS, ("ukf",), workers=WORKERS, keep_series=True, noise="matched")
errs, sds = [], []
for s in mc.series("ukf"):
    sel = (s["t"] > SEGMENT[1] - 0.2) & (s["t"] <= SEGMENT[1])
    errs.append(np.column_stack([s["mean"][sel, :3] - s["truth_force"][sel], s["mean"][sel, 3] - s["truth_s_c"][sel]]))
    sds.append(np.sqrt(np.diagonal(s["cov"][sel][:, :4, :4], axis1=1, axis2=2)))
E, S = np.concatenate(errs), np.concatenate(sds)
rmse = np.sqrt(np.mean(E**2, axis=0))
bias = E.mean(axis=0)
run_means = np.array([e.mean(axis=0) for e in errs])  # one error per run (time-averaged)
reported = np.sqrt(np.mean(S**2, axis=0))
scale = np.array([GRAM_FORCE_N] * 3 + [1.0])
print("component       RMSE        CRLB   RMSE/CRLB   reported sd   mean error")
for k, lab in enumerate(["Fx [g]", "Fy [g]", "Fz [g]", "s_c [mm]"]):
    print(
        f"{lab:10s} {rmse[k] / scale[k]:10.4f} {crlb_sd[k] / scale[k]:10.4f} {rmse[k] / crlb_sd[k]:10.1f} "
        f"{reported[k] / scale[k]:12.4f} {bias[k] / scale[k]:12.4f}"
    )

# %% [markdown]
# Bias or noise?  The run-to-run spread at the end of the segment (below) separates the two.
# One bias this comparison is sensitive to: cable 1 is slack (0 N), and if the decoupling
# clipped the tension cells' zero-mean noise on it at 0 N (reading negative tensions as slack),
# the clipped noise's mean ``sigma_T / sqrt(2 pi)`` (8 mN for 0.02 N) would be removed from the
# measured wrench as if it were a cable's pull - a bias in ``F_z`` that no averaging removes
# and no bound on the noise covers.  The decoupling uses the tensions as measured (it does not
# clip them); the check below computes the bias clipping would cause and compares it with the
# measured mean error.

# %%
from bayes_proprio.models.decoupling import cable_jacobian

sigma_T = float(np.ravel(sc.sensors.tension.noise_std)[0])
rectified = np.zeros(nc)
rectified[T_true <= 1e-3] = sigma_T / np.sqrt(2 * np.pi)
predicted_bias = -(cable_jacobian(res.design) @ rectified)[:3] @ R_ft  # decoupled force error, base frame [N]
end_err = []
for s in mc.series("ukf"):
    j = np.searchsorted(s["t"], SEGMENT[1], side="right") - 1
    end_err.append(np.concatenate([s["mean"][j, :3] - s["truth_force"][j], [s["mean"][j, 3] - s["truth_s_c"][j]]]))
run_sd = np.std(np.array(end_err), axis=0, ddof=1)
print("bias if the slack cable's tension noise were clipped, F [g]:", np.round(predicted_bias / GRAM_FORCE_N, 3))
print("measured mean error, F [g]:                                 ", np.round(bias[:3] / GRAM_FORCE_N, 3))
print(
    "run-to-run sd at the segment end / CRLB:", np.round(run_sd / crlb_sd, 1), "(F x, y, z, s_c; from", N_RUNS, "runs)"
)

# %%
# the bound as it accumulates over the segment, against the run-to-run RMSE at each time
tq = np.linspace(SEGMENT[0] + 0.01, SEGMENT[1], 60)
rm_t = []
for tt in tq:
    e = []
    for s in mc.series("ukf"):
        j = np.searchsorted(s["t"], tt, side="right") - 1
        e.append(s["mean"][j, 3] - s["truth_s_c"][j])
    rm_t.append(np.sqrt(np.mean(np.square(e))))
crlb_t = [np.sqrt(np.linalg.inv(RATE_T * (tt - SEGMENT[0]) * J1[np.ix_(PARAMS, PARAMS)])[3, 3]) for tt in tq]
fig, ax = plt.subplots(figsize=(6, 3))
ax.semilogy(tq, rm_t, label=f"UKF RMSE over {N_RUNS} runs")
ax.semilogy(tq, crlb_t, "k--", label="CRLB accumulated from the segment start")
ax.set_xlabel("t [s]")
ax.set_ylabel("s_c error [mm]")
ax.legend(fontsize=8)
ax.grid(alpha=0.3)
plt.show()

# %% [markdown]
# ## Share of the s_c information carried by the torque channels (one sample)
#
# ``share = 1 - I(s_c | without moment rows) / I(s_c | all rows)`` for one update, in two
# readings of "information on s_c":
#
# * *raw*: the diagonal entry ``J[s_c, s_c]`` - the information if every other state were known;
# * *effective*: ``1 / inv(J)[s_c, s_c]`` over ``[F, s_c]`` with ``eta`` known (pinned, e.g.
#   after a reciprocating reset).  With ``eta`` unknown a single sample without the torque
#   channels cannot determine ``s_c`` at all (4 measurements - a taut cable's displacement and
#   the force - for 5 unknowns), so the share is 100 %.
#
# And under three noise models: the twin's white sensor noise (``sensor``); the estimator's
# noise model with the model error counted once (``model x1``); and as the online filter uses it
# in each update, the model error counted once per correlation time (``filter``: model-error
# variances times ``model_correlation_s x 1600 Hz``).  Contact locations 6-21.9 mm with the
# push of the segment and its tensions.

# %%
default_nm = matched_noise_model(sc)
model_default = MeasurementModel(ChainModel(res.design), use_torques=True, side=-1.0, noise=default_nm)
filter_scale = default_nm.model_correlation_s * RATE_T
S_C_GRID = [6.0, 10.0, 14.0, 18.0, 21.9]
NOISES = {"sensor": (model_white, 0.0), "model x1": (model_default, 1.0), "filter": (model_default, filter_scale)}
share = {k: {"raw": [], "effective": []} for k in NOISES}
for s_c in S_C_GRID:
    x = x_true.copy()
    x[3] = s_c
    for name, (m, ms) in NOISES.items():
        Ja = update_information(m, x, T_true, ("displacement", "force", "moment"), n_ft, 1, ms)
        Jn = update_information(m, x, T_true, ("displacement", "force"), n_ft, 1, ms)
        share[name]["raw"].append(1.0 - Jn[3, 3] / Ja[3, 3])
        Ie_a = 1.0 / np.linalg.inv(Ja[:4, :4])[3, 3]
        Ie_n = 1.0 / np.linalg.inv(Jn[:4, :4])[3, 3]
        share[name]["effective"].append(1.0 - Ie_n / Ie_a)
print("torque share of the s_c information at one sample, s_c =", S_C_GRID, "mm")
for name in NOISES:
    for kind in ("raw", "effective"):
        v = np.array(share[name][kind])
        print(f"  {name:9s} {kind:9s}: " + " ".join(f"{100 * a:6.1f}%" for a in v))

# %%
fig, ax = plt.subplots(figsize=(6, 3))
for name, ls in zip(NOISES, ["-", "--", ":"]):
    ax.plot(S_C_GRID, 100 * np.array(share[name]["raw"]), "o" + ls, label=f"raw, {name}")
    ax.plot(S_C_GRID, 100 * np.array(share[name]["effective"]), "s" + ls, label=f"effective, {name}")
ax.set_xlabel("s_c [mm]")
ax.set_ylabel("torque share of s_c information [%]")
ax.legend(fontsize=7, ncol=2)
ax.grid(alpha=0.3)
plt.show()

# %% [markdown]
# ## What we find
#
# * The bound over the 1.1 s segment is tiny: ~0.01 g on the in-plane force components, 0.07 g
#   on ``F_z`` (the tension noise enters it through the decoupling) and 0.016 mm on ``s_c``.
# * The UKF's location error reaches the bound in its *spread* (run-to-run sd about 1-1.5x the
#   bound) but carries a bias of about 0.1 mm, so its RMSE is several times the bound.  The
#   force components are far from it (10-150x): the filter discounts the torque channels, which
#   determine ``F_y`` and ``F_x`` best, by its model-error allowance for a design it cannot
#   know to be exact, and its force random walk forgets old data.  Its reported std is wider
#   than its error (conservative).
# * The torque channels carry most of the ``s_c`` information of a single update for proximal
#   and mid-body contacts and less for distal ones: with the filter's own noise model 97 % at
#   6 mm down to ~50 % at the tip, the 77-97 % of the issue over 6-14 mm.  With the sensors'
#   white noise alone the *effective* share (after removing what the force components must
#   also explain) is much smaller, because the noise-free model makes the displacement
#   channel very informative; which number is "the share" depends on how much the model is
#   trusted.

# %% [markdown]
# ## Key numbers

# %%
RESULTS = {
    "notebook": "f_crlb",
    "n_runs": N_RUNS,
    "segment_s": list(SEGMENT),
    "n_updates": float(n_updates),
    "crlb_force_g": (crlb_sd[:3] / GRAM_FORCE_N).tolist(),
    "crlb_s_c_mm": float(crlb_sd[3]),
    "crlb_s_c_eta_known_mm": float(crlb_sd_known_eta[3]),
    "single_update_sd_force_g": (single_sd[:3] / GRAM_FORCE_N).tolist(),
    "single_update_sd_s_c_mm": float(single_sd[3]),
    "rmse_force_g": (rmse[:3] / GRAM_FORCE_N).tolist(),
    "rmse_s_c_mm": float(rmse[3]),
    "mean_error_force_g": (bias[:3] / GRAM_FORCE_N).tolist(),
    "mean_error_s_c_mm": float(bias[3]),
    "reported_sd_force_g": (reported[:3] / GRAM_FORCE_N).tolist(),
    "reported_sd_s_c_mm": float(reported[3]),
    "rmse_over_crlb": (rmse / crlb_sd).tolist(),
    "run_sd_end_force_g": (run_sd[:3] / GRAM_FORCE_N).tolist(),
    "run_sd_end_s_c_mm": float(run_sd[3]),
    "run_sd_over_crlb": (run_sd / crlb_sd).tolist(),
    "rectification_bias_force_g": (predicted_bias / GRAM_FORCE_N).tolist(),
    "s_c_grid_mm": S_C_GRID,
    "torque_share": {name: {k: [float(v) for v in vals] for k, vals in d.items()} for name, d in share.items()},
    "wall_s": time.perf_counter() - T_START,
}
print(json.dumps(RESULTS, indent=1, sort_keys=True))
