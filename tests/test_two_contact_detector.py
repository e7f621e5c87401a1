"""The two-contact detector (models/multicontact.py): on measurements of the estimator's own model
it tells two well-separated contacts from one (and reports the resultant, not an invented pair,
where the window cannot identify both), the filter carries its probability on every estimate and
the session stores it, and bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio import GRAM_FORCE_N
from bayes_proprio.errors import InputError, ShapeError
from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.measurement import MeasurementModel
from bayes_proprio.models.multicontact import TwoContactDetector, TwoContactOptions
from bayes_proprio.models.two_contact import TwoContactModel

from .synthetic import stream

T_HOLD = np.array([4.3, 0.2])
ETA = np.array([0.93, -0.92])
N_FT = 4  # F/T samples per update (7 kHz over 1.6 kHz)


@pytest.fixture(scope="module")
def model(ncr):
    return MeasurementModel(ChainModel(ncr, tol=1e-9, max_contacts=2), side=-1.0)


def feed(det, z, rng, seconds=0.5, rate=200.0):
    """Block means of one window at ``rate`` updates/s: ``z`` (the model's prediction) plus the
    sensors' noise of each block; returns the test at the window's end."""
    m = det.model
    nc = det.n_cables
    n_ft = int(round(7000.0 / rate))
    sd_ft = np.asarray(m.noise_model.ft_std) / np.sqrt(n_ft)
    out = None
    for k in range(int(seconds * rate) + 1):
        w = z[nc:] + rng.normal(0.0, sd_ft)
        d = z[:nc] + rng.normal(0.0, m.noise_model.encoder_std, nc)
        r = det.add(k / rate, w, n_ft, d, 1, T_HOLD)
        out = r if r is not None else out
    return out


def two_params(f1_g, s1, f2_g, s2):
    return np.concatenate([[-f1_g * GRAM_FORCE_N, 0.0, s1, -f2_g * GRAM_FORCE_N, 0.0, s2], ETA])


def test_two_separated_contacts_are_detected_and_one_is_not(model):
    rng = np.random.default_rng(5)
    opt = TwoContactOptions(threshold=10.0)
    z2 = TwoContactModel(model).predict(two_params(20.0, 21.9, 20.0, 4.0), T_HOLD)[0][0]
    two = feed(TwoContactDetector(model, opt), z2, rng)
    # the equivalent single point of the same resultant and moment: one contact, 40 g at 12.95 mm
    x1 = model.layout.pack(np.array([-40 * GRAM_FORCE_N, 0.0, 0.0]), 12.95, ETA)
    z1 = model.predict(x1[None], T_HOLD)[0][0]
    one = feed(TwoContactDetector(model, opt), z1, rng)
    assert two is not None and one is not None
    assert two.statistic > 20.0 and two.probability > 0.99
    assert one.statistic < 5.0 and one.probability < 0.05
    # the resultant is measured directly: 40 g along -x in both cases
    for r in (two, one):
        np.testing.assert_allclose(r.resultant, [-40 * GRAM_FORCE_N, 0.0, 0.0], atol=0.5 * GRAM_FORCE_N)


def test_an_unidentifiable_window_reports_the_resultant_and_the_whole_backbone(model):
    """Two contacts 4 mm apart at a hold: not identifiable (docs/two-contacts.md), so no pair."""
    rng = np.random.default_rng(6)
    z2 = TwoContactModel(model).predict(two_params(20.0, 16.0, 20.0, 12.0), T_HOLD)[0][0]
    r = feed(TwoContactDetector(model), z2, rng)
    assert r is not None and not r.identifiable
    assert np.isnan(r.s).all() and np.isnan(r.forces).all() and np.isinf(r.cov).all()
    np.testing.assert_allclose(r.s_interval, [[0.0, model.chain.length]] * 2)
    np.testing.assert_allclose(r.resultant, [-40 * GRAM_FORCE_N, 0.0, 0.0], atol=0.5 * GRAM_FORCE_N)
    assert 12.0 < r.equivalent_s_c < 16.0


def test_reset_forgets_the_contact(model):
    rng = np.random.default_rng(7)
    det = TwoContactDetector(model, TwoContactOptions(threshold=10.0))
    z2 = TwoContactModel(model).predict(two_params(20.0, 21.9, 20.0, 4.0), T_HOLD)[0][0]
    feed(det, z2, rng)
    assert det.probability > 0.5
    det.reset()
    assert det.probability == 0.0 and det.last is None


def test_bad_input_is_refused(model):
    det = TwoContactDetector(model, TwoContactOptions(window_s=0.01))
    with pytest.raises(ShapeError, match="tensions"):
        det.add(0.0, np.zeros(6), 4, None, 0, np.ones(3))
    with pytest.raises(ShapeError, match="displacement"):
        det.add(0.0, np.zeros(6), 4, np.zeros(5), 1, T_HOLD)
    det.add(0.0, np.full(6, np.nan), 4, None, 0, T_HOLD)
    with pytest.raises(InputError, match="wrench"):
        det.add(0.02, np.zeros(6), 4, None, 0, T_HOLD)
    for bad in (
        {"window_s": 0.0},
        {"threshold": np.nan},
        {"s2_starts": (1.5,)},
        {"max_iterations": 0},
        {"min_force_n": -1.0},
    ):
        with pytest.raises(InputError):
            TwoContactOptions(**bad)
    with pytest.raises(InputError, match="max_contacts"):
        TwoContactDetector(MeasurementModel(ChainModel(model.design, max_contacts=1)))


@pytest.mark.slow
def test_the_filter_carries_the_probability_and_the_session_stores_it(ncr, tmp_path):
    from bayes_proprio.pipeline import SessionSink
    from bayes_proprio.session import read_estimates

    from .synthetic import write_session

    F = np.array([-20 * GRAM_FORCE_N, 0.0, 0.0])
    # 20 g at 16 mm from 1 s, 20 g more at 8 mm from 2 s: the second appears while the first is held
    contacts = [(F, 16.0, -1.0, 1.0), (F, 8.0, -1.0, 2.0)]
    samples, _ = stream(ncr, duration=3.4, contacts=contacts, onset=1.0, ramp=0.5, seed=3)
    est = OnlineEstimator(ncr, FilterOptions(two_contact=TwoContactOptions()))
    rows = list(est.run(samples))
    p = np.array([e.p_two_contacts for e in rows])
    on = np.array([e.in_contact for e in rows])
    assert np.isfinite(p).all() and (p[~on] == 0.0).all()
    t = np.array([e.t for e in rows])
    one, late = on & (t > 1.6) & (t < 2.0), on & (t > 2.8)
    assert one.any() and (p[one] < 0.5).all()
    assert late.any() and (p[late] > 0.5).mean() > 0.9
    # without a detector the field says so
    plain = next(iter(OnlineEstimator(ncr, FilterOptions()).run(samples[:2000])), None)
    assert plain is None or np.isnan(plain.p_two_contacts)
    path = tmp_path / "s.h5"
    write_session(path, ncr, samples[:10])
    sink = SessionSink(path, "ukf")
    for e in rows:
        sink.write(e)
    sink.close()
    stored = read_estimates(path, "ukf")
    np.testing.assert_allclose(stored.extra["p_two_contacts"], p)
    # the window's estimate rides on every estimate in contact, and its pair is stored
    assert all(e.two_contacts is not None for e in np.array(rows)[late])
    assert all(e.two_contacts is None for e in np.array(rows)[~on])
    assert stored.extra["two_contact_s_interval"].shape == (len(rows), 2, 2)
    assert stored.extra["two_contact_forces"].shape == (len(rows), 2, 3)


def test_a_second_contact_appearing_beside_a_known_one_is_located(model):
    """Sequential onset: 20 g held at 16 mm, then 20 g more at 8 mm; the increment is one contact."""
    rng = np.random.default_rng(8)
    det = TwoContactDetector(model, TwoContactOptions(threshold=10.0))
    x1 = model.layout.pack(np.array([-20 * GRAM_FORCE_N, 0.0, 0.0]), 16.0, ETA)
    first = feed(det, model.predict(x1[None], T_HOLD)[0][0], rng)
    assert first is not None and not first.sequential
    z2 = TwoContactModel(model).predict(two_params(20.0, 16.0, 20.0, 8.0), T_HOLD)[0][0]
    r = feed(det, z2, rng)
    assert r is not None and r.sequential and r.identifiable
    np.testing.assert_allclose(r.s, [16.0, 8.0], atol=1.0)
    np.testing.assert_allclose(r.forces[:, 0], [-20 * GRAM_FORCE_N] * 2, atol=1.0 * GRAM_FORCE_N)
    sd = np.sqrt(np.diag(r.cov))
    assert np.all(np.abs(r.s - [16.0, 8.0]) < 3 * sd[[2, 5]] + 0.05)
    assert np.all((r.s_interval[:, 0] <= r.s) & (r.s <= r.s_interval[:, 1]))
