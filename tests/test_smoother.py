"""Offline smoother: keyframe aggregation, contact segmentation, marginals against a batch solve,
accuracy and coverage against the online UKF on a synthetic session, session-file output."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import gtsam
import numpy as np
import pytest

from bayes_proprio import GRAM_FORCE_N
from bayes_proprio.errors import InputError, SessionError
from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.contact import ContactDetector, ContactRule
from bayes_proprio.models.decoupling import cable_jacobian, paired_tensions
from bayes_proprio.models.measurement import MeasurementModel
from bayes_proprio.samples import Sample, SampleFlag, Stream
from bayes_proprio.session import SessionWriter, read_estimates
from bayes_proprio.smoothing import (
    SessionSmoother,
    build_keyframes,
    keyframe_noise,
    planar_nodes_batch,
    propagate_shape,
    smooth_session,
    state_key,
    stream_arrays,
    tip_contact_segments,
)
from bayes_proprio.smoothing.smoother import floor_s_c_std

from .synthetic import stream

F_TRUE = np.array([-0.15, 0.0, 0.05])
S_TRUE = 13.0
Z95 = 1.959963984540054


@pytest.fixture(scope="module")
def session(ncr):
    return stream(ncr, duration=3.0, contacts=[(F_TRUE, S_TRUE, -1.0)], onset=1.5, seed=1)


@pytest.fixture(scope="module")
def smoother(ncr, ncr_model):
    return SessionSmoother(ncr, chain=ncr_model)


@pytest.fixture(scope="module")
def smoothed(smoother, session):
    return smoother.run(session[0])


@pytest.fixture(scope="module")
def ukf(ncr, ncr_model, session):
    est = OnlineEstimator(ncr, FilterOptions(kind="ukf", side=-1.0), chain=ncr_model)
    return list(est.run(session[0]))


@pytest.fixture(scope="module")
def short(ncr):
    """1 s: free bending, then a contact from 0.4 s."""
    return stream(ncr, duration=1.0, contacts=[(F_TRUE, S_TRUE, -1.0)], onset=0.4, ramp=0.3, seed=3)


# ---------------------------------------------------------------------------------------- keyframes
def test_keyframes_are_block_means_with_their_counts(ncr, ncr_model):
    """Every valid sample lands in its block; flagged ones are counted, never averaged."""
    mm = MeasurementModel(ncr_model)
    rng = np.random.default_rng(0)
    tT = np.arange(0, 0.03, 1 / 1000)  # 30 tensions
    T = rng.uniform(1.0, 3.0, (len(tT), 2))
    tW = np.arange(0, 0.03, 1 / 5000) + 1e-5
    W = rng.normal(0, 1e-3, (len(tW), 6)) + T[np.searchsorted(tT, tW, side="right") - 1] @ cable_jacobian(ncr).T
    tE = np.arange(0, 0.03, 1 / 1000) + 2e-5
    E = rng.uniform(0, 1, (len(tE), 2))
    samples = (
        [Sample(Stream.TENSION, t, v) for t, v in zip(tT, T)]
        + [Sample(Stream.WRENCH, t, v) for t, v in zip(tW, W)]
        + [Sample(Stream.DISPLACEMENT, t, v) for t, v in zip(tE, E)]
    )
    samples.append(Sample(Stream.WRENCH, 0.0151, np.full(6, 1e3), SampleFlag.SATURATED))
    samples.append(Sample(Stream.DISPLACEMENT, 0.0152, np.array([np.nan, 0.0])))
    rng.shuffle(samples)  # any order
    kf = build_keyframes(stream_arrays(samples, 2), ncr, mm, rate_hz=100.0)
    assert len(kf) == 3
    np.testing.assert_allclose(kf.t, [0.005, 0.015, 0.025])
    assert kf.counters["skipped"] == {"wrench": 1, "tension": 0, "displacement": 1}
    Wc = W - paired_tensions(tW, tT, T) @ cable_jacobian(ncr).T  # the pairing rule (models/decoupling.py)
    for k in range(3):
        inT = (tT >= 0.01 * k) & (tT < 0.01 * (k + 1))
        inW = (tW >= 0.01 * k) & (tW < 0.01 * (k + 1))
        inE = (tE >= 0.01 * k) & (tE < 0.01 * (k + 1))
        assert kf.n_tension[k] == inT.sum() == 10 and kf.n_ft[k] == inW.sum() == 50 and kf.n_encoder[k] == 10
        np.testing.assert_allclose(kf.tensions[k], T[inT].mean(axis=0), atol=1e-12)
        np.testing.assert_allclose(kf.wrench[k], Wc[inW].mean(axis=0), atol=1e-12)
        np.testing.assert_allclose(kf.displacement[k], E[inE].mean(axis=0), atol=1e-12)
    assert not kf.in_contact.any()  # the contact wrench is noise only


def test_keyframe_noise_divides_the_tension_noise_by_the_count(ncr_model):
    mm = MeasurementModel(ncr_model)
    sens = np.array([[0.05, 0.01], [0.0, 0.04]])
    n_T = 16
    R = keyframe_noise(mm, None, 70, 10, n_T, sens)
    nm = dataclasses.replace(mm.noise_model, tension_std=mm.noise_model.tension_std / np.sqrt(n_T))
    ref = MeasurementModel(ncr_model, noise=nm).noise(None, 70, 10, sens)
    np.testing.assert_allclose(R, ref, rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(keyframe_noise(mm, None, 70, 10, 1, sens), mm.noise(None, 70, 10, sens))
    assert np.all(np.linalg.eigvalsh(R) > 0)


def test_regimes_equal_the_detector_fed_every_sample(smoother, session):
    """Feeding only the latest tension before each encoder sample changes no keyframe's regime."""
    from bayes_proprio.models.regime import RegimeDetector

    kf = smoother.keyframes(session[0])
    det = RegimeDetector(2)
    events = sorted(
        [s for s in session[0] if s.stream in (Stream.TENSION, Stream.DISPLACEMENT)],
        key=lambda s: (s.t, 0 if s.stream is Stream.TENSION else 1),
    )
    i, ref, was = 0, [], False
    for k, t in enumerate(kf.t):
        while i < len(events) and events[i].t <= t:
            e = events[i]
            (det.update_tension if e.stream is Stream.TENSION else det.update_displacement)(e.t, e.values)
            i += 1
        if kf.in_contact[k] and not was:
            det.contact_onset()
        elif was and not kf.in_contact[k]:
            det.contact_offset()
        was = bool(kf.in_contact[k])
        ref.append(det.current())
    assert [r.cables for r in kf.regimes] == [r.cables for r in ref]
    assert [r.contact for r in kf.regimes] == [r.contact for r in ref]
    assert len({r.cables for r in ref}) >= 3  # the session visits several regimes


def test_contact_segments_follow_the_debounced_online_rule():
    tT = np.arange(101) * 1e-3
    tW = np.arange(100) * 1e-3 + 5e-4  # one F/T sample per tension interval
    F = np.zeros((100, 3))
    F[20:60, 0] = 1.0  # far above the noise in intervals 20..59
    cov = np.eye(3) * 1e-4
    # online: onset at the 8th update above (interval 27, closed by tension 28), offset at the 16th below
    det = ContactDetector(ContactRule(6.0, 8, 16))

    def block_cov(n):
        return cov / n

    assert det.segments(tT, tW, F, block_cov, backdate=False) == [(tT[28], tT[76])]
    # offline: moved back to where the runs started
    assert det.segments(tT, tW, F, block_cov, backdate=True) == [(tT[20], tT[60])]
    F[60:, 0] = 1.0
    assert det.segments(tT, tW, F, block_cov) == [(tT[20], float("inf"))]
    F[25, 0] = 0.0  # a single dip restarts the onset count
    assert det.segments(tT, tW, F, block_cov, backdate=False)[0][0] == tT[34]


@pytest.mark.slow
def test_contact_onset_matches_the_online_estimator(smoother, session, ukf):
    kf = smoother.keyframes(session[0])
    online_onset = next(e.t for e in ukf if e.in_contact)
    s = stream_arrays(session[0], 2)
    late = build_keyframes(s, smoother.design, smoother.model, 100.0, backdate=False)
    assert len(late.segments) == 1 and len(kf.segments) == 1
    assert late.segments[0][0] == pytest.approx(online_onset, abs=1.5 / 1600)
    # backdated by the debounce (8 tension updates) to where the force rises: the truth is
    # solved at 200 Hz and interpolated, so it ramps from 1.495 s to 1.5 s
    assert kf.segments[0][0] < late.segments[0][0] - 6 / 1600
    assert 1.495 - 1e-3 < kf.segments[0][0] < 1.5 + 1e-3


# ---------------------------------------------------------------------------------------- marginals
def test_fixed_lag_marginals_equal_a_batch_solve_of_the_same_graph(ncr, ncr_model, short):
    """Lag beyond the session: iSAM2's marginals = gtsam.Marginals after Levenberg-Marquardt on the graph
    (the design's consider term, added to the output, left out: it is not in the graph)."""
    # eta relinearised past 1e-3 (default 1e-2) and s_c past 0.01 mm (default 0.1): the test
    # compares the marginals, not iSAM2's linearisation threshold (at the defaults some eta means
    # differ from LM's by 0.02 sd, and the s_c sd of the first contact keyframes by 6 %)
    sm = SessionSmoother(
        ncr,
        lag_s=5.0,
        chain=ncr_model,
        consider_design=False,
        relinearize_threshold=np.array([1e-3, 1e-3, 1e-3, 0.01, 1e-3, 1e-3]),
    )
    plan = sm.plan(short[0])
    res = sm.run(plan, "isam2")
    graph, values, _ = sm.build_graph(plan)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, sm._lm_params())
    ref = opt.optimize()
    marg = gtsam.Marginals(graph, ref)
    K = len(plan)
    m_ref = sm.layout.clip(np.array([ref.atVector(state_key(k)) for k in range(K)]))
    c_ref = np.array([marg.marginalCovariance(state_key(k)) for k in range(K)])
    # the reported covariances carry the s_c floor in contact, which is not in the graph
    c_ref = floor_s_c_std(c_ref, res.in_contact, sm.layout.s_c, sm.s_c_std_floor)
    s_ref = np.sqrt(np.diagonal(c_ref, axis1=1, axis2=2))
    assert res.in_contact.sum() > 20 and (~res.in_contact).sum() > 20
    np.testing.assert_array_less(np.abs(res.mean - m_ref)[:, :5] / s_ref[:, :5], 0.01)
    np.testing.assert_allclose(res.std[:, :5], s_ref[:, :5], rtol=0.05)
    # and the full-batch back end is that solve
    full = sm.run(plan, "full")
    # atol: the held (slack) cables' eta variances are ~1e-10, below LM's convergence tolerance;
    # the force variances are ~4e-6 N^2, so 1e-9 still checks them to 0.03%
    np.testing.assert_allclose(full.cov, c_ref, rtol=1e-6, atol=1e-9)
    assert full.converged and full.diagnostics["lm_iterations"] < sm.lm_max_iterations


def test_short_lag_agrees_with_the_full_smoother_and_is_never_more_confident(ncr, ncr_model, short):
    sm = SessionSmoother(ncr, lag_s=0.2, chain=ncr_model)
    plan = sm.plan(short[0])
    fl = sm.run(plan, "isam2")
    full = sm.run(plan, "full")
    z = np.abs(fl.mean - full.mean) / full.std
    assert z[:, :4].max() < 0.1, z[:, :4].max(axis=0)
    assert np.all(fl.std[:, :4] >= 0.95 * full.std[:, :4])


def test_batch_fixed_lag_back_end_agrees(ncr, ncr_model):
    samples, _ = stream(ncr, duration=0.5, contacts=[(F_TRUE, S_TRUE, -1.0)], onset=0.2, ramp=0.15, seed=4)
    sm = SessionSmoother(ncr, lag_s=0.15, chain=ncr_model)
    plan = sm.plan(samples)
    a = sm.run(plan, "batch-fixed-lag")
    b = sm.run(plan, "isam2")
    assert a.converged and a.diagnostics["back_end"] == "BatchFixedLagSmoother"
    np.testing.assert_array_less(np.abs(a.mean - b.mean)[:, :4] / b.std[:, :4], 0.05)
    # The covariances agree to 5 %, except over the first keyframes of the contact: there s_c is
    # strongly nonlinear and the two back ends' marginal factors are linearised at different
    # points (iSAM2 at its lazily relinearised ones, batch LM at the window's optimum), so they
    # agree to 12 %; neither is more confident than the full batch with all the data.
    onset = int(np.argmax(a.in_contact))
    late = np.ones(len(a.t), bool)
    late[onset : onset + 5] = False
    np.testing.assert_allclose(a.std[late, :4], b.std[late, :4], rtol=0.05)
    np.testing.assert_allclose(a.std[~late, :4], b.std[~late, :4], rtol=0.12)
    full = sm.run(plan, "full")
    assert np.all(a.std[~late, :4] >= 0.97 * full.std[~late, :4])
    assert np.all(b.std[~late, :4] >= 0.97 * full.std[~late, :4])


# ---------------------------------------------------------------------------------------- behaviour
def test_without_contact_s_c_is_unobservable(ncr, ncr_model):
    samples, truth = stream(ncr, duration=0.6, contacts=[], seed=2)
    res = SessionSmoother(ncr, chain=ncr_model).run(samples)
    assert not res.in_contact.any() and res.status == "ok"
    np.testing.assert_allclose(res.std[:, 3], ncr.length / np.sqrt(12), rtol=1e-6)
    np.testing.assert_allclose(res.mean[:, 3], ncr.length / 2, atol=1e-9)
    np.testing.assert_allclose(res.mean[:, :3], 0.0, atol=1e-6)
    assert np.all(res.std[:, :3] < 1e-4)
    lo, hi = res.bounds95()
    assert np.all(lo[:, 3] == 0.0) and np.all(hi[:, 3] == ncr.length)  # the whole backbone
    # the cable pulled in slides: its eta pinned towards +1, by the Dahl zones (from the reference
    # state's 0, over their lengths at the pretension: within 5% on the ramp, rising to +1) or,
    # with the paper's sign rule, at once
    ramp = (res.t > 0.1) & (res.t < 0.55)
    eta = res.mean[ramp, 4]
    assert eta.min() > 0.94 and eta[-1] > 0.998 and np.all(np.diff(eta) > -1e-3), eta
    tip = truth["interp"](res.t, truth["tip"])
    assert np.linalg.norm(res.shape.tip - tip, axis=1).mean() < 0.05  # mm
    sign = SessionSmoother(ncr, chain=ncr_model, friction_rule="sign").run(samples)
    np.testing.assert_allclose(sign.mean[ramp, 4], 1.0, atol=0.02)


def _errors(t, mean, std, tip, tip_sd, truth, late):
    F_err = np.linalg.norm(mean[late, :3] - F_TRUE, axis=1) / GRAM_FORCE_N
    s_err = np.abs(mean[late, 3] - S_TRUE)
    tip_true = truth["interp"](t, truth["tip"])
    tip_err = np.linalg.norm(tip - tip_true, axis=1)
    cover = {
        "F": np.mean(np.abs(mean[late, :3] - F_TRUE) <= Z95 * std[late, :3], axis=0),
        "s_c": np.mean(np.abs(mean[late, 3] - S_TRUE) <= Z95 * std[late, 3]),
        "tip": None
        if tip_sd is None
        else np.mean(np.abs(tip - tip_true)[:, [0, 2]] <= Z95 * tip_sd[:, [0, 2]] + 1e-9, axis=0),
    }
    return F_err.mean(), s_err.mean(), np.nanmean(tip_err), cover


@pytest.mark.slow
def test_smoother_errors_are_no_larger_than_the_ukfs_and_its_bounds_cover_the_truth(smoothed, ukf, session):
    _, truth = session
    r = smoothed
    assert r.status == "ok" and r.converged and r.onset.sum() == 1
    t_u = np.array([e.t for e in ukf])
    m_u = np.array([e.mean for e in ukf])
    s_u = np.array([e.std for e in ukf])
    tip_u = np.array([e.tip_position for e in ukf])
    tip_sd = np.sqrt(np.diagonal(r.shape.tip_cov, axis1=1, axis2=2))
    # in contact and past the onset transient, as tests/test_filters.py
    Fs, ss, ts, cov_s = _errors(r.t, r.mean, r.std, r.shape.tip, tip_sd, truth, r.t > 2.2)
    Fu, su, tu, _ = _errors(t_u, m_u, s_u, tip_u, None, truth, t_u > 2.2)
    print(f"\nsmoother: F {Fs:.3f} g, s_c {ss:.3f} mm, tip {ts:.4f} mm; coverage {cov_s}")
    print(f"ukf:      F {Fu:.3f} g, s_c {su:.3f} mm, tip {tu:.4f} mm")
    assert Fs <= Fu and ss <= su and ts <= tu
    # the whole contact (from the onset keyframe on): coverage of the 95% bounds
    on = r.in_contact & (r.t > 1.5)
    _, _, _, cov_all = _errors(r.t, r.mean, r.std, r.shape.tip, tip_sd, truth, on)
    print(f"coverage over the whole contact: {cov_all}")
    assert np.all(cov_all["F"] >= 0.9) and cov_all["s_c"] >= 0.9 and np.all(cov_s["tip"] >= 0.9)
    # ... bought with bounds no wider than the filter's
    late_u = t_u > 2.2
    assert r.std[r.t > 2.2, :4].mean(axis=0).sum() <= s_u[late_u, :4].mean(axis=0).sum()


@pytest.mark.slow
def test_shape_bounds_agree_between_propagation_methods(smoother, smoothed, session):
    r = smoothed
    idx = np.r_[40:45, 200:205]  # free bending and in contact
    kf = smoother.keyframes(session[0])
    T = kf.model_tensions[idx]  # as the smoother: a slack cable's input is 0, and noiseless
    SigT = (
        (smoother.model.noise_model.tension_std**2 / kf.n_tension[idx])[:, None, None]
        * np.eye(2)
        * (T > 0.0)[:, None, :]
    )
    out = {
        m: propagate_shape(smoother.model, r.mean[idx], r.cov[idx], T, r.in_contact[idx], m, tension_cov=SigT)
        for m in ("linear", "unscented")
    }
    tip_sd = {m: np.sqrt(np.diagonal(o.tip_cov, axis1=1, axis2=2))[:, [0, 2]] for m, o in out.items()}
    lin_sd = np.sqrt(np.diagonal(r.shape.tip_cov[idx], axis1=1, axis2=2))[:, [0, 2]]
    for m in out:
        np.testing.assert_allclose(out[m].tip, r.shape.tip[idx], atol=2e-3)
        np.testing.assert_allclose(tip_sd[m], lin_sd, rtol=0.15)
    assert r.shape.method == "linearization" and not r.shape.failed.any()
    assert r.shape.nodes.shape == (len(r), smoother.chain.n_elements + 2, 3)
    np.testing.assert_allclose(r.shape.nodes[:, -1], r.shape.tip)
    np.testing.assert_allclose(r.shape.nodes[:, 0], 0.0, atol=1e-12)


def test_planar_nodes_batch_matches_the_chain(ncr_model):
    b = ncr_model.solve_force_batch(
        np.array([[3.0, 0.3], [5.0, 0.0]]),
        np.array([[-0.1, 0, 0.05], [0, 0, 0]]),
        np.array([12.0, 5.0]),
        in_contact=np.array([True, False]),
    )
    nodes = planar_nodes_batch(ncr_model, b.q)
    for i in range(2):
        np.testing.assert_allclose(nodes[i], ncr_model.planar_nodes(b.q[i]), atol=1e-12)
    np.testing.assert_allclose(nodes[:, -1, :2], b.tip[:, :2], atol=1e-9)


def test_chain_solve_failures_are_reported_in_the_status(ncr, short, monkeypatch):
    sm = SessionSmoother(ncr)
    calls = {"n": 0, "fail": ()}
    real = MeasurementModel.jacobian

    def flaky(x, *a, **k):
        calls["n"] += 1
        h, H, b = real(sm.model, x, *a, **k)
        if calls["n"] in calls["fail"]:  # the warm try and the cold retry of one evaluation
            h = h * np.nan
        return h, H, b

    plan = sm.plan(short[0])
    monkeypatch.setattr(sm.model, "jacobian", flaky)
    assert sm.run(plan).converged
    n = calls["n"]
    calls["n"], calls["fail"] = 0, (n // 2, n // 2 + 1)
    res = sm.run(plan)
    assert not res.converged and "chain-solve-failures=1" in res.status
    assert np.all(np.isfinite(res.mean))


@pytest.mark.slow
def test_isam2_linearisations_are_batched_before_its_updates(smoothed):
    """Every new factor's Jacobian and every relinearisation iSAM2 decides on is solved in the
    batch before its update (iSAM2's threshold test replayed): GTSAM's own linearize calls find
    them in the caches and almost never solve the chain one factor at a time."""
    d = smoothed.diagnostics
    with_measurement = sum(1 for s in smoothed.streams if s)
    assert d["relinearizations_batched"] > 0.1 * len(smoothed)
    assert d["chain_jacobians_batched"] >= with_measurement + d["relinearizations_batched"] - d["chain_solves"]
    assert d["chain_solves"] <= 0.02 * d["chain_jacobians_batched"], d["chain_solves"]
    assert d["cache_hits"] >= 0.95 * d["chain_jacobians_batched"]


@pytest.mark.slow
def test_an_unsettled_isam2_run_is_reported(ncr, ncr_model, short):
    """Settled means the last extra update moved no state beyond the relinearisation threshold."""
    plan = SessionSmoother(ncr, chain=ncr_model).plan(short[0])
    ok = SessionSmoother(ncr, chain=ncr_model).run(plan)
    assert ok.converged and ok.status == "ok"
    strict = SessionSmoother(
        ncr, chain=ncr_model, relinearize_threshold=np.full(6, 1e-14), relinearize_skip=1, final_updates=1
    ).run(plan)
    assert not strict.converged and "isam2-not-settled" in strict.status
    # the same MAP up to what the default relinearisation threshold (1e-3 N, 0.1 mm) leaves
    diff = np.abs(strict.mean[:, :4] - ok.mean[:, :4]).max(axis=0)
    assert np.all(diff < [2e-4, 2e-4, 2e-4, 0.02]), diff


def test_input_errors(ncr, tmp_path):
    with pytest.raises(InputError, match="method"):
        SessionSmoother(ncr, method="kalman")
    with pytest.raises(InputError, match="rate_hz"):
        SessionSmoother(ncr, rate_hz=0.0)
    with pytest.raises(InputError, match="lag_s"):
        SessionSmoother(ncr, lag_s=-1.0)
    with pytest.raises(InputError, match="shape_method"):
        SessionSmoother(ncr, shape_method="sigma")
    with pytest.raises(InputError, match="no valid tension"):
        SessionSmoother(ncr).run([Sample(Stream.WRENCH, 0.0, np.zeros(6))])
    with pytest.raises(InputError, match="Sample"):
        stream_arrays([1, 2], 2)


# ---------------------------------------------------------------------------------------- session file
def _write(path: Path, design, samples) -> None:
    with SessionWriter(path, design.n_cables, design.toml_text, design.name, background_flush=False) as w:
        for s in (Stream.WRENCH, Stream.TENSION, Stream.DISPLACEMENT):
            sel = [x for x in samples if x.stream is s]
            w.append_block(s, np.array([x.t for x in sel]), np.array([x.values for x in sel]))


def test_smooth_session_writes_estimates_and_bounds_into_the_file(ncr, tmp_path):
    samples, _ = stream(ncr, duration=0.8, contacts=[(F_TRUE, S_TRUE, -1.0)], onset=0.4, ramp=0.3, seed=5)
    path = tmp_path / "run.h5"
    _write(path, ncr, samples)
    res = smooth_session(path, lag_s=0.3)
    est = read_estimates(path, "smoother")
    K = len(res)
    assert est.mean.shape == (K, 6) and est.cov.shape == (K, 6, 6) and est.labels == res.layout.labels
    np.testing.assert_allclose(est.mean, res.mean)
    for name, shape in {
        "tip_pos": (K, 3),
        "tip_lo95": (K, 3),
        "tip_hi95": (K, 3),
        "in_contact": (K,),
        "bounds95_lo": (K, 6),
        "backbone": res.shape.nodes.shape,
        "backbone_hi95": res.shape.nodes.shape,
        "regime": (K, 2),
    }.items():
        assert est.extra[name].shape == shape, name
    assert np.all(est.extra["tip_lo95"] <= est.extra["tip_pos"] + 1e-12)
    assert np.all(est.extra["tip_pos"] <= est.extra["tip_hi95"] + 1e-12)
    assert est.extra["in_contact"].any() and not est.extra["in_contact"].all()
    assert est.meta["method"] == "isam2" and est.meta["status"] == res.status
    assert est.meta["settings"]["lag_s"] == 0.3
    json.dumps(est.meta)
    with pytest.raises(SessionError):
        smooth_session(path, lag_s=0.3)
    smooth_session(path, lag_s=0.3, overwrite=True)
    with pytest.raises(TypeError):
        smooth_session(path, overwrite=True, lag=0.3)


@pytest.mark.slow
def test_benchmark_quick_runs_and_reports(tmp_path, capsys):
    from benchmarks.bench_smoother import main

    assert main(["--quick", "--out", str(tmp_path)]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    fig = json.loads(last)
    assert fig["realtime_factor"] > 0 and fig["keyframes_per_s"] > 0 and fig["keyframes"] == 400
    assert fig["status"] == "ok" and fig["force_error_g_mean"] < 2.0
    assert (tmp_path / "smoother.json").exists()


def test_slide_starts_and_the_s_c_floor():
    """A cable starts a slide when it slides now and did not slide the same way before; the
    reported s_c variance is raised to the floor in contact only."""
    from bayes_proprio.models.regime import CableRegime as C
    from bayes_proprio.models.regime import Regime
    from bayes_proprio.smoothing.graph import slide_starts
    from bayes_proprio.smoothing.smoother import floor_s_c_std

    prev = Regime((C.STUCK, C.PULLING_IN, C.PULLING_IN, C.SLACK, C.PAYING_OUT))
    now = Regime((C.PAYING_OUT, C.PULLING_IN, C.PAYING_OUT, C.PULLING_IN, C.STUCK))
    np.testing.assert_array_equal(slide_starts(prev, now), [True, False, True, True, False])
    assert not slide_starts(None, now).any()
    cov = np.tile(np.diag([1e-6, 1e-6, 1e-6, 0.01, 0.1, 0.1]), (3, 1, 1))
    out = floor_s_c_std(cov, np.array([True, False, True]), 3, 0.4)
    np.testing.assert_allclose(out[:, 3, 3], [0.16, 0.01, 0.16])
    np.testing.assert_array_equal(np.delete(out.reshape(3, -1), 21, axis=1), np.delete(cov.reshape(3, -1), 21, axis=1))
    assert floor_s_c_std(cov, np.ones(3, bool), 3, 0.0) is cov


@pytest.mark.slow
def test_the_smoother_calibrates_the_offsets_from_the_contact_free_keyframes(ncr, ncr_model):
    """Truth with offsets 2% short: the smoother calibrates them from the free bend (and the end
    of the session after the contact) before smoothing, and smooths with them; off, it keeps the
    nominal offsets and places the contact worse."""
    truth = ncr.scaled(offset=0.98)
    samples, tr = stream(truth, duration=2.4, contacts=[(F_TRUE, S_TRUE, -1.0)], onset=1.4, seed=6)
    d_nom = np.array([c.offset for c in ncr.cables])
    res = {}
    for cal in (True, False):
        res[cal] = SessionSmoother(ncr, chain=ncr_model, self_calibrate_offsets=cal).run(samples)
    on = res[True].diagnostics
    assert on["offsets_mm"][0] / d_nom[0] == pytest.approx(0.98, abs=2e-3)
    assert on["offsets_std_mm"][0] < 0.005 * abs(d_nom[0])
    assert res[False].diagnostics["offsets_mm"] == pytest.approx(d_nom.tolist())
    assert res[False].diagnostics["offsets_std_mm"] is None
    late = res[True].t > 1.9
    err = {k: np.mean(np.abs(r.mean[late, 3] - S_TRUE)) for k, r in res.items()}
    assert err[True] < 0.5 * err[False], err


def test_design_consider_widens_only_the_contact_marginals(ncr, ncr_model, short):
    """The consider term is added to the contact keyframes' covariances, positive semi-definite,
    and changes neither the estimate nor the contact-free keyframes."""
    plan = SessionSmoother(ncr, chain=ncr_model).plan(short[0])
    on_ = SessionSmoother(ncr, chain=ncr_model).run(plan)
    off = SessionSmoother(ncr, chain=ncr_model, consider_design=False).run(plan)
    np.testing.assert_allclose(on_.mean, off.mean)
    extra = on_.cov - off.cov
    assert np.all(extra[~on_.in_contact] == 0.0)
    c = on_.in_contact
    assert c.sum() > 20 and np.all(extra[c, 3, 3] >= 0) and np.median(extra[c, 3, 3]) > 0
    assert np.linalg.eigvalsh(extra[c]).min() > -1e-9
    assert on_.settings["consider_design"] and not off.settings["consider_design"]


def test_tip_test_keeps_a_contact_whose_interval_holds_the_tip_and_moves_no_body_contact(ncr, ncr_model):
    L, K = 21.9, 40
    on = np.r_[np.zeros(5, bool), np.ones(15, bool), np.zeros(5, bool), np.ones(15, bool)]
    mean = np.zeros((K, 6))
    cov = np.tile(np.eye(6), (K, 1, 1))
    cov[:, 3, 3] = 0.4**2
    mean[5:20, 3] = L - 0.5  # 1.25 sd from the tip: a tip contact pulled inside
    mean[25:40, 3] = L - 1.0  # 2.5 sd: a body contact near the tip
    segs = tip_contact_segments(mean, cov, on, 3, L, 1.96)
    assert [(a, b) for a, b, _ in segs] == [(5, 20)]
    assert segs[0][2] == pytest.approx(1.25)
    assert tip_contact_segments(mean, cov, on, 3, L, 3.0)[1][:2] == (25, 40)
    with pytest.raises(InputError, match="tip_test_z|threshold"):
        tip_contact_segments(mean, cov, on, 3, L, 0.0)
    with pytest.raises(InputError, match="tip_test_z"):
        SessionSmoother(ncr, chain=ncr_model, tip_test_z=-1.0)


@pytest.mark.slow
def test_a_tip_load_is_smoothed_at_the_tip_and_flagged(ncr, ncr_model, smoothed):
    samples, _ = stream(
        ncr, duration=2.0, contacts=[(np.array([-0.1, 0.0, 0.0]), ncr.length, -1.0)], onset=1.0, ramp=0.8, seed=5
    )
    stiff = ncr.scaled(stiffness=1.03)  # the estimator's backbone 3 % too stiff: the MAP lies inside the tip
    chain = ChainModel(stiff)
    on = SessionSmoother(stiff, chain=chain).run(samples)
    off = SessionSmoother(stiff, chain=chain, tip_test_z=None).run(samples)
    c = on.in_contact
    assert c.sum() > 20 and np.array_equal(on.at_tip, c)
    np.testing.assert_array_equal(on.mean[c, 3], ncr.length)
    assert off.at_tip.sum() == 0 and np.mean(off.mean[c, 3]) < ncr.length - 0.05  # 21.79 mm
    np.testing.assert_array_equal(on.cov, off.cov)  # the covariance is the marginal's
    assert len(on.diagnostics["tip_contacts"]) == 1 and on.diagnostics["tip_contacts"][0]["d"] < 1.96
    assert all("tip-contact" in e.updates for e, k in zip(on.estimates(), c) if k)
    # the body contact at 13 mm stays where the data put it, and so does one 1.9 mm from the tip
    assert smoothed.at_tip.sum() == 0 and smoothed.diagnostics["tip_contacts"] == []
    near, _ = stream(
        ncr, duration=2.0, contacts=[(np.array([-0.1, 0.0, 0.0]), 20.0, -1.0)], onset=1.0, ramp=0.8, seed=5
    )
    res = SessionSmoother(ncr, chain=ncr_model).run(near)
    # 0.25 mm, well short of the tip at 21.9 mm: the force bias learnt from the contact-free
    # second (posterior sd ~1 mN in F_z) tilts the frictionless contact's normal by up to 1e-2
    # rad, which on this bend moves s_c by ~0.1-0.2 mm
    assert res.at_tip.sum() == 0 and abs(np.mean(res.mean[res.in_contact, 3]) - 20.0) < 0.25


def test_a_plan_that_starts_a_contact_without_its_onset_prior_is_refused(ncr, ncr_model, short):
    """A keyframe marked as a contact onset must carry Algorithm 1's prior: a hand-built plan
    without it is an error naming the keyframe, not a contact started from nothing."""
    import dataclasses

    from bayes_proprio.errors import InputError
    from bayes_proprio.smoothing.graph import keyframe_factors

    sm = SessionSmoother(ncr, lag_s=5.0, chain=ncr_model, consider_design=False)
    plan = sm.plan(short[0])
    onset = next(it for it in plan.items if it.onset and it.in_contact)
    keyframe_factors(onset, sm.model, sm.process, sm.priors)  # as planned: accepted
    broken = dataclasses.replace(onset, onset_prior=None)
    with pytest.raises(InputError, match=f"keyframe {onset.index} starts a contact"):
        keyframe_factors(broken, sm.model, sm.process, sm.priors)
