"""Tip covariance of the online filters and the NIS monitor's flags, stored with the estimates."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints

from bayes_proprio.errors import InputError
from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
from bayes_proprio.filters.tip_covariance import (
    PosteriorTipTransform,
    linearised_tip_covariance,
    unscented_tip_covariance,
)
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.pipeline import ListSink, SessionSink, run_online
from bayes_proprio.samples import Stream
from bayes_proprio.session import SessionWriter, read_estimates

from .synthetic import stream


def test_linear_tip_gets_the_exact_posterior():
    rng = np.random.default_rng(1)
    n = 5
    A = rng.normal(size=(3, n))
    L = rng.normal(size=(n, n))
    P = L @ L.T + np.eye(n)
    P_post = 0.3 * P  # any posterior
    x = rng.normal(size=n)
    pts = MerweScaledSigmaPoints(n, alpha=0.5, beta=2.0, kappa=0.0)
    sig = pts.sigma_points(x, P)
    C = unscented_tip_covariance(sig, sig @ A.T, pts.Wm, pts.Wc, P, P_post)
    np.testing.assert_allclose(C, A @ P_post @ A.T, atol=1e-9)
    h = np.full(n, 1e-3)
    tips = np.vstack([A @ x, (x + np.diag(h)) @ A.T])
    np.testing.assert_allclose(linearised_tip_covariance(tips, h, P_post), A @ P_post @ A.T, atol=1e-9)


@pytest.fixture(scope="module")
def contact_stream(ncr):
    return stream(ncr, duration=1.6, contacts=[(np.array([-0.15, 0, 0.05]), 13.0, -1.0)], onset=0.8, seed=5)


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
@pytest.mark.slow
def test_tip_covariance_covers_the_tip_in_contact(ncr, contact_stream, kind):
    samples, truth = contact_stream
    est = list(OnlineEstimator(ncr, FilterOptions(kind=kind)).run(samples))
    C = np.array([e.tip_cov for e in est])
    ok = np.isfinite(C).all(axis=(1, 2))
    assert ok.mean() > 0.95  # from the first update on
    C = C[ok]
    assert np.all(np.linalg.eigvalsh(C) > -1e-9)
    np.testing.assert_allclose(C[:, 1, :], 0.0)  # planar chain: no y
    inc = np.array([e.in_contact for e in est])[ok]
    t = np.array([e.t for e in est])[ok]
    tip = np.array([e.tip_position for e in est])[ok]
    tt = np.column_stack([np.interp(t, truth["t"], truth["tip"][:, k]) for k in range(3)])
    sd = np.sqrt(np.einsum("nii->ni", C))
    # in contact the force and s_c are uncertain and move the tip: tenths of a mm, covering the error
    assert 0.05 < np.median(sd[inc, 0]) < 1.0
    z = np.abs(tip - tt)[:, [0, 2]] / sd[:, [0, 2]]
    assert np.mean(z[inc] < 3) > 0.95
    # without contact the tension sensors' noise is most of it (eta is pinned while the cables
    # slide): smaller, and still covering the error
    assert np.median(sd[~inc, 0]) < 0.5 * np.median(sd[inc, 0])
    assert np.mean(z[~inc] < 3) > 0.95


@pytest.mark.slow
def test_session_sink_stores_tip_cov_and_nis_flags(ncr, contact_stream, tmp_path):
    samples, _ = contact_stream
    path = tmp_path / "s.h5"
    with SessionWriter(path, ncr.n_cables, ncr.toml_text, ncr.name) as w:
        for st in Stream:
            rows = [s for s in samples if s.stream is st]
            if rows:
                w.append_block(st, np.array([s.t for s in rows]), np.array([s.values for s in rows]))
    est = OnlineEstimator(ncr, FilterOptions(kind="ukf", nis_window=20))
    # a monitor that flags everything it sees in contact: ratio 0 and a quantile of 0
    est.nis_monitor.ratio = 0.0
    est.nis_monitor.alpha = 1.0 - 1e-12
    keep = ListSink()
    run_online(samples, est, [SessionSink(path, "ukf"), keep])
    e = read_estimates(path, "ukf")
    flags = np.array([x.nis_mismatch for x in keep.estimates])
    assert flags.any() and not flags.all()
    np.testing.assert_array_equal(e.extra["nis_mismatch"], flags)
    assert e.extra["nis_mismatch"].dtype == bool
    assert not e.extra["solve_failed"].any()
    assert e.extra["tip_cov"].shape == (len(e.t), 3, 3)
    np.testing.assert_allclose(e.extra["tip_cov"], np.array([x.tip_cov for x in keep.estimates]))


@pytest.fixture(scope="module")
def posterior(ncr):
    """A contact posterior of the EKF's size: force sd tens of mN, s_c sd 0.6 mm, eta sd 0.15,
    correlated; the model's input one cable pulled at 3 N."""
    from bayes_proprio.models.measurement import MeasurementModel

    model = MeasurementModel(ChainModel(ncr, tol=1e-6), side=-1.0)
    x = np.array([-0.15, 0.0, 0.05, 13.0, 0.2, -0.3])
    sd = np.array([0.04, 0.01, 0.03, 0.6, 0.15, 0.15])
    rng = np.random.default_rng(3)
    C = np.corrcoef(rng.normal(size=(6, 12)))  # a random correlation matrix, well conditioned
    return model, x, C * np.outer(sd, sd), np.array([3.0, 0.5])


def test_ekf_tip_covariance_by_unscented_transform_matches_monte_carlo(posterior):
    model, x, P, T = posterior
    ut = PosteriorTipTransform.merwe(len(x))
    C, batch = ut.tip_covariance(model, x, P, T, in_contact=True)
    assert len(batch) == 2 * len(x) + 1 and batch.converged.all()
    # the posterior through the chain: 4000 draws (inside the box: eta and s_c stay far from it)
    draws = np.random.default_rng(7).multivariate_normal(x, P, size=4000)
    mc = model.solve(draws, T, True)
    assert mc.converged.all()
    tips = mc.tip_positions()
    C_mc = np.cov(tips.T)
    assert C[0, 0] > 1e-3  # a contact this uncertain moves the tip by tenths of a mm
    np.testing.assert_allclose(C[1], 0.0, atol=1e-12)  # planar chain
    # standard deviations within 5 % and the x-z correlation within 0.01 (sampling: ~1.1 % and 1e-3)
    xz = [0, 2]
    np.testing.assert_allclose(np.sqrt(np.diag(C)[xz]), np.sqrt(np.diag(C_mc)[xz]), rtol=0.05)
    rho = C[0, 2] / np.sqrt(C[0, 0] * C[2, 2])
    rho_mc = C_mc[0, 2] / np.sqrt(C_mc[0, 0] * C_mc[2, 2])
    assert abs(rho - rho_mc) < 0.01
    # warm-started from its own last batch, the same answer
    C2, _ = ut.tip_covariance(model, x, P, T, True, warm=batch)
    np.testing.assert_allclose(C2, C, rtol=1e-4, atol=1e-9)


def test_tip_transform_skips_inert_points_without_contact(posterior):
    model, x, P, T = posterior
    ut = PosteriorTipTransform.merwe(len(x))
    P_free = P.copy()
    P_free[:4, 4:] = P_free[4:, :4] = 0.0  # without contact the force and s_c are apart from eta
    C_all, b_all = ut.tip_covariance(model, x, P_free, T, False, skip_inert=False)
    C, b = ut.tip_covariance(model, x, P_free, T, False)
    assert len(b) == 1 + 2 * 2 < len(b_all)
    np.testing.assert_allclose(C, C_all, rtol=1e-6, atol=1e-12)


def test_ekf_reports_the_unscented_tip_covariance(ncr, contact_stream):
    samples, _ = contact_stream
    samples = samples[: len(samples) * 3 // 5]  # into the contact (onset at 0.8 of 1.6 s)
    by = {}
    for method in ("unscented", "linearised"):
        est = list(OnlineEstimator(ncr, FilterOptions(kind="ekf", tip_covariance=method)).run(samples))
        assert any(e.in_contact for e in est)
        by[method] = np.array([e.tip_cov for e in est if e.in_contact])
    assert np.isfinite(by["unscented"]).all()
    # the two describe the same spread where the shape is nearly linear in the state, but differ
    sd_u, sd_l = (np.sqrt(by[k][:, 0, 0]) for k in ("unscented", "linearised"))
    assert 0.5 < np.median(sd_u / sd_l) < 2.0
    assert not np.allclose(by["unscented"], by["linearised"])


def test_bad_tip_covariance_option_is_refused():
    with pytest.raises(InputError, match="tip_covariance"):
        FilterOptions(kind="ekf", tip_covariance="jacobian")
    with pytest.raises(InputError, match="P_prior"):
        unscented_tip_covariance(np.zeros((3, 1)), np.zeros((3, 3)), np.ones(3), np.ones(3), np.eye(1))
