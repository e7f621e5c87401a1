"""Step 1: the decoupled wrench is the contact wrench; tare recovers the bias."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio.errors import InputError, ShapeError
from bayes_proprio.mechanics.chain import Contact
from bayes_proprio.models.decoupling import cable_wrench, decouple, tare, weight_wrench


def test_decoupled_wrench_is_the_contact_wrench(ncr, ncr_model):
    F = np.array([0.12, -0.04, 0.07])
    sol = ncr_model.solve_force([4.0, 0.6], Contact(F, 14.2, -1.0), eta=[0.3, -0.2])
    wc = decouple(ncr, sol.wrench, sol.tensions)
    np.testing.assert_allclose(wc[:3], F, atol=1e-12)
    r = sol.contact_point + ncr.ft_sensor.offset
    np.testing.assert_allclose(wc[3:], np.cross(r, F), atol=1e-10)


def test_cable_wrench_is_linear_and_unbiased_for_slack_cables(ncr):
    a, b = cable_wrench(ncr, [2.0, 0.0]), cable_wrench(ncr, [0.0, 3.0])
    np.testing.assert_allclose(cable_wrench(ncr, [2.0, 3.0]), a + b)
    # a slack cable's reading is zero plus symmetric noise: no clipping, so no bias on average
    noise = np.random.default_rng(0).normal(0.0, 0.02, (20000, 1))
    W = cable_wrench(ncr, np.column_stack([np.full(20000, 2.0), noise[:, 0]]))
    assert abs(W[:, 2].mean() - a[2]) < 4 * 0.02 / np.sqrt(20000)
    # one cable at +1.3 mm pulling down: Fz = -T, My = -(x) Fz... moment of (0,0,-T) at (1.3, 0, 15)
    np.testing.assert_allclose(a, [0, 0, -2.0, 0.0, 1.3 * 2.0, 0.0], atol=1e-12)


def test_tare_recovers_bias(ncr, ncr_model):
    rng = np.random.default_rng(3)
    sol = ncr_model.solve_force([1.0, 1.0])
    bias = np.array([0.05, -0.02, 0.3, 1.0, -0.5, 0.2])
    W = sol.wrench + bias + rng.normal(0, 0.006, (2000, 6))
    b, se = tare(ncr, W, np.tile([1.0, 1.0], (2000, 1)))
    assert np.all(np.abs(b - bias) < 5 * se)
    np.testing.assert_allclose(decouple(ncr, W, np.tile([1.0, 1.0], (2000, 1)), b).mean(axis=0), 0, atol=1e-3)


def test_weight_wrench_of_a_bent_robot(ncr, ncr_model):
    sol = ncr_model.solve_force([5.0, 0.0])
    w = weight_wrench(ncr, sol.backbone(), mass_g=0.5, gravity_dir=(0, 0, -1))
    # no change of force, and a moment from the centre of mass moving towards +x
    np.testing.assert_allclose(w[:3], 0.0, atol=1e-15)
    assert w[4] > 0


def test_bad_inputs(ncr):
    with pytest.raises(ShapeError, match="6 columns"):
        decouple(ncr, np.zeros(5), [1.0, 1.0])
    with pytest.raises(ShapeError, match="one per cable"):
        decouple(ncr, np.zeros(6), [1.0])
    with pytest.raises(InputError, match="NaN"):
        decouple(ncr, np.full(6, np.nan), [1.0, 1.0])


def _ramp_streams(rate_n_s=4.0, noise=0.0, seed=0):
    """A 1.6 kHz tension stream ramping cable 0 at ``rate_n_s`` [N/s] with jittered times, and
    7 kHz F/T times between its samples."""
    rng = np.random.default_rng(seed)
    tt = np.cumsum(np.full(800, 1 / 1600.0) + rng.uniform(-2e-5, 2e-5, 800))
    T = np.column_stack([1.0 + rate_n_s * tt, np.full(800, 0.3)])
    T_meas = T + rng.normal(0.0, noise, T.shape) if noise else T
    tf = np.arange(tt[0] + 1e-5, tt[-1], 1 / 7000.0)
    T_true_f = np.column_stack([1.0 + rate_n_s * tf, np.full(len(tf), 0.3)])
    return tt, T_meas, tf, T_true_f


def test_paired_tensions_follow_a_ramp_where_holding_lags(ncr):
    """On a linear ramp the pairing rule gives the tension at each F/T sample's own time; the
    last sample held lags by half a tension period on average, which decouples as a force of
    ``rate * 0.31 ms`` (1.25 mN at 4 N/s)."""
    from bayes_proprio.models.decoupling import paired_tensions

    tt, T, tf, T_true = _ramp_streams()
    paired = paired_tensions(tf, tt, T)
    late = tf > tt[1]  # the rate needs two samples: the first period is held
    np.testing.assert_allclose(paired[late], T_true[late], atol=1e-9)
    paired, tf, T_true = paired[late], tf[late], T_true[late]
    held = T[np.searchsorted(tt, tf, side="right") - 1]
    lag_force = (decouple(ncr, cable_wrench(ncr, T_true), held))[:, 2].mean()
    assert lag_force == pytest.approx(-4.0 * 0.5 / 1600.0, rel=0.1)
    np.testing.assert_allclose(decouple(ncr, cable_wrench(ncr, T_true), paired), 0.0, atol=1e-9)
    # before the first tension sample there is nothing to pair with
    assert np.isnan(paired_tensions(np.array([tt[0] - 1e-3]), tt, T)).all()


def test_streaming_tension_rate_equals_the_vectorised_one_and_keeps_one_samples_noise():
    """The online filter's :class:`TensionRate` and the smoother's :func:`tension_rates` are the
    one rule; on a noisy hold the rate's contribution to the paired tension stays a small part of
    the tension noise (a 16-sample slope carried over at most one period)."""
    from bayes_proprio.models.decoupling import TensionRate, paired_tensions, tension_rates

    tt, T, tf, _ = _ramp_streams(rate_n_s=0.0, noise=0.02, seed=4)
    rates = tension_rates(tt, T)
    tr = TensionRate(2)
    for j in range(len(tt)):
        tr.add(tt[j], T[j])
        np.testing.assert_allclose(tr.rate, rates[j], rtol=1e-9, atol=1e-9)
    paired = paired_tensions(tf, tt, T, rates)
    held = T[np.searchsorted(tt, tf, side="right") - 1]
    extra = (paired - held)[:, 0].std()
    assert extra < 0.2 * 0.02


def test_tension_rate_rejects_bad_input():
    from bayes_proprio.models.decoupling import TensionRate, tension_rates

    with pytest.raises(InputError, match="window"):
        TensionRate(2, window=1)
    with pytest.raises(ShapeError, match="tension"):
        tension_rates(np.arange(5.0), np.zeros((4, 2)))
