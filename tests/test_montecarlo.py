"""Batch and Monte Carlo runs (bayes_proprio.montecarlo): reproducibility on every executor,
the seeding rules, the metrics and their aggregates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from bayes_proprio.errors import InputError
from bayes_proprio.metrics import Truth
from bayes_proprio.models.measurement import NoiseModel
from bayes_proprio.montecarlo import (
    DesignJitter,
    MonteCarloResult,
    RunRecord,
    SerialExecutor,
    binomial_ci,
    make_specs,
    matched_noise_model,
    run_monte_carlo,
    score,
    with_sensor_noise,
)
from bayes_proprio.twin import load_scenario

# tiny: 3 runs of 1 s of the tip-load experiment (the weight is on from t = 0, ramped over 0.5 s)
KW = dict(duration_s=1.0, perturb=DesignJitter(stiffness=0.03, offset=0.02))


@pytest.fixture(scope="module")
def serial():
    return run_monte_carlo("tip_load", 3, ("ukf",), workers=1, keep_series=True, **KW)


@pytest.fixture(scope="module")
def pooled():
    return run_monte_carlo("tip_load", 3, ("ukf",), workers=2, **KW)


@pytest.mark.slow
def test_serial_equals_process_pool_equals_dask(serial, pooled):
    distributed = pytest.importorskip("distributed")
    from distributed.core import Status

    assert serial.same_metrics(pooled)
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = distributed.Client(cluster)
    try:
        assert len(client.scheduler_info()["workers"]) == 2
        on_dask = run_monte_carlo("tip_load", 3, ("ukf",), executor=client.get_executor(), **KW)
    finally:
        client.close()
        cluster.close()
    assert client.status == "closed"
    assert cluster.status == Status.closed
    assert serial.same_metrics(on_dask)
    assert on_dask.settings["executor"] == "ClientExecutor"
    # and the comparison can fail: the same runs with other sensor seeds differ
    other = run_monte_carlo("tip_load", 1, ("ukf",), workers=1, seeds=[serial.runs[0].seed + 1], **KW)
    first = MonteCarloResult(runs=serial.runs[:1], estimators=serial.estimators)
    assert not first.same_metrics(other)


@pytest.mark.slow
def test_runs_are_distinct_and_scored(serial):
    assert [r.index for r in serial.runs] == [0, 1, 2]
    assert len({r.seed for r in serial.runs}) == 3
    assert len({r.factors["stiffness"] for r in serial.runs}) == 3
    tab = serial.table("ukf")
    for k in ("force_err_g", "coverage95", "nees", "nis_mean", "force_rmse_g", "tip_err_all_mm"):
        assert np.all(np.isfinite(tab[k])), k
    # tip load of 20 g: errors are a fraction of the load, the location is the tip
    assert np.all(tab["force_err_g"] < 5.0)
    assert np.all(tab["s_c_err_mm"] < 1.0)
    # the counts behind coverage and NEES reproduce accuracy()'s fractions
    np.testing.assert_allclose(tab["coverage95"], tab["cov_inside"] / tab["cov_total"], rtol=1e-12)
    np.testing.assert_allclose(tab["nees"], tab["nees_sum"] / tab["nees_count"] / 4, rtol=1e-9)
    assert np.all(tab["force_rmse_g"] >= tab["force_err_g"])  # RMS >= mean of the norms
    ag = serial.aggregate("ukf")
    assert ag["force_err_g"]["n"] == 3
    assert ag["force_err_g"]["mean"] == pytest.approx(tab["force_err_g"].mean())
    assert ag["force_err_g"]["std"] == pytest.approx(tab["force_err_g"].std(ddof=1))
    cp = ag["coverage95_pooled"]
    assert cp["ci"][0] <= cp["value"] <= cp["ci"][1]
    assert cp["n"] == int(tab["cov_total"].sum())
    lo, hi = ag["nees_pooled"]["bounds"]
    assert lo < 1.0 < hi
    s = serial.summary()
    assert s["n_runs"] == 3 and "ukf" in s and s["settings"]["scenario"] == "tip_load"


@pytest.mark.slow
def test_keep_series_and_over_runs(serial):
    ser = serial.series("ukf")
    assert len(ser) == 3
    for s in ser:
        n = len(s["t"])
        assert s["mean"].shape == (n, 6) and s["cov"].shape == (n, 6, 6) and s["truth_force"].shape == (n, 3)
    ov = serial.over_runs("ukf", np.array([0.0, 0.6, 0.9]))
    assert ov["nees_n"][0] == 0 and np.isnan(ov["nees"][0])  # before the first estimate / not in contact
    assert ov["nees_n"][2] == 3 and np.isfinite(ov["nees"][2])
    assert ov["nees_lo"][2] < 1.0 < ov["nees_hi"][2]
    assert np.all(ov["nis_dof"][1:] > 0)
    with pytest.raises(InputError, match="keep_series"):
        MonteCarloResult(runs=[dataclass_copy(serial.runs[0], series=None)], estimators=("ukf",)).series("ukf")
    with pytest.raises(InputError, match="was not run"):
        serial.table("ekf")


def dataclass_copy(rec: RunRecord, **changes) -> RunRecord:
    import dataclasses

    return dataclasses.replace(rec, **changes)


def test_specs_are_seeded_from_the_run_index():
    jit = DesignJitter(stiffness=0.05, friction=0.04, offset=0.02, cable_modulus=0.03)
    a = make_specs("tip_load", 3, perturb=jit)
    b = make_specs("tip_load", 5, perturb=jit)
    assert [s.seed for s in a] == [s.seed for s in b[:3]]  # run i does not depend on the batch size
    assert [s.factors for s in a] == [s.factors for s in b[:3]]
    c = make_specs("tip_load", 3, perturb=jit, root_seed=7)
    assert [s.seed for s in c] != [s.seed for s in a]
    for s in a:
        for k, v in s.factors.items():
            assert abs(v - 1.0) <= getattr(jit, k) + 1e-12
    # explicit seeds; a partial perturbation keeps the scenario's other factors
    sc = load_scenario("tip_load")
    d = make_specs(sc, 2, seeds=[11, 12], perturb=DesignJitter(offset=0.01))
    assert [s.seed for s in d] == [11, 12]
    assert d[0].factors["stiffness"] == sc.truth_factors["stiffness"]
    assert d[0].factors["offset"] != sc.truth_factors["offset"]
    # global random state plays no part
    np.random.seed(0)
    e1 = make_specs("tip_load", 2, perturb=jit)
    np.random.seed(1)
    e2 = make_specs("tip_load", 2, perturb=jit)
    assert [s.factors for s in e1] == [s.factors for s in e2]


def test_bad_arguments_raise():
    with pytest.raises(InputError, match="n_runs"):
        make_specs("tip_load", 0)
    with pytest.raises(InputError, match="seeds has 1 entries"):
        make_specs("tip_load", 2, seeds=[1])
    with pytest.raises(InputError, match="unknown design factor"):
        make_specs("tip_load", 1, perturb=lambda rng: {"youngs": 1.0})
    with pytest.raises(InputError, match=r"stiffness = 2.0"):
        make_specs("tip_load", 1, perturb=lambda rng: {"stiffness": 2.0})
    with pytest.raises(InputError, match="unknown estimator"):
        run_monte_carlo("tip_load", 1, ("kalman",), workers=1, duration_s=0.5)
    with pytest.raises(InputError, match="relative spread"):
        DesignJitter(stiffness=-0.1)
    with pytest.raises(InputError, match="not a concurrent.futures.Executor"):
        run_monte_carlo("tip_load", 1, executor=object(), duration_s=0.5)


def test_serial_executor_passes_exceptions():
    f = SerialExecutor().submit(math.sqrt, -1.0)
    with pytest.raises(ValueError):
        f.result()
    assert SerialExecutor().submit(math.sqrt, 4.0).result() == 2.0


def test_sensor_noise_helpers():
    sc = load_scenario("passive_contact")
    sc2 = with_sensor_noise(sc, wrench=2.0, tension=0.5)
    np.testing.assert_allclose(sc2.sensors.wrench.noise_std, 2 * np.asarray(sc.sensors.wrench.noise_std))
    np.testing.assert_allclose(sc2.sensors.tension.noise_std, 0.5 * np.asarray(sc.sensors.tension.noise_std))
    np.testing.assert_array_equal(sc2.sensors.wrench.resolution, sc.sensors.wrench.resolution)
    # with the default sensors the matched model is the default one
    nm = matched_noise_model(sc)
    np.testing.assert_allclose(nm.ft_std, NoiseModel().ft_std)
    assert nm.tension_std == pytest.approx(NoiseModel().tension_std)
    nm2 = matched_noise_model(sc2)
    assert np.all(nm2.ft_std > nm.ft_std) and nm2.tension_std < nm.tension_std
    with pytest.raises(InputError, match="noise factor"):
        with_sensor_noise(sc, wrench=-1.0)


def _synthetic(n: int, rng: np.random.Generator, scale: float = 1.0):
    """A constant contact with estimates drawn from the reported covariance (times ``scale``)."""
    t = np.linspace(0.0, 1.0, n)
    F = np.array([0.1, 0.0, -0.05])
    truth = Truth(t, np.repeat(F[None], n, 0), np.full(n, 10.0), np.ones(n, bool), np.zeros((n, 3)))
    C = np.diag([1e-4, 4e-4, 1e-4, 0.25, 0.1, 0.1])
    mean = np.concatenate([F, [10.0], [0.0, 0.0]]) + scale * rng.multivariate_normal(np.zeros(6), C, n)
    ser = {
        "t": t,
        "mean": mean,
        "cov": np.repeat(C[None], n, 0),
        "in_contact": np.ones(n, bool),
        "tip": np.zeros((n, 3)),
        "nis": rng.chisquare(8, n) * scale**2,
        "nis_dof": np.full(n, 8),
        "mismatch": np.zeros(n, bool),
        "failed": np.zeros(n, bool),
    }
    return ser, truth


def test_score_on_known_statistics():
    rng = np.random.default_rng(5)
    ser, truth = _synthetic(4000, rng)
    m = score(ser, truth)
    assert m["coverage95"] == pytest.approx(0.95, abs=0.01)
    assert m["nees"] == pytest.approx(1.0, abs=0.05)
    assert m["nees_s_c"] == pytest.approx(1.0, abs=0.08)
    assert m["nis_mean"] == pytest.approx(1.0, abs=0.03)
    assert m["nis_in95"] == pytest.approx(0.95, abs=0.015)
    assert m["s_c_rmse_mm"] == pytest.approx(0.5, rel=0.05)
    # an overconfident estimator (errors 2x the reported std) fails all of them
    bad = score(*_synthetic(4000, rng, scale=2.0))
    assert bad["coverage95"] < 0.75 and bad["nees"] > 3.0 and bad["nis_mean"] > 3.0


def test_over_runs_bounds_hold_for_a_consistent_estimator():
    rng = np.random.default_rng(9)
    runs = []
    for i in range(40):
        ser, truth = _synthetic(50, rng)
        ser.update(
            truth_force=truth.force, truth_s_c=truth.s_c, truth_in_contact=truth.in_contact, scored=np.ones(50, bool)
        )
        runs.append(RunRecord(i, "synthetic", i, {}, 1.0, {"ukf": score(ser, truth)}, {"ukf": ser}))
    mc = MonteCarloResult(runs, ("ukf",))
    ov = mc.over_runs("ukf", np.linspace(0.0, 1.0, 50))
    assert np.all(ov["nees_n"] == 40)
    inside = (ov["nees"] >= ov["nees_lo"]) & (ov["nees"] <= ov["nees_hi"])
    assert inside.mean() >= 0.85  # 95% bounds: about 47 of 50 inside
    lo, hi = stats.chi2.ppf([0.025, 0.975], 160) / 160
    np.testing.assert_allclose(ov["nees_lo"], lo)
    np.testing.assert_allclose(ov["nees_hi"], hi)


def test_binomial_ci():
    lo, hi = binomial_ci(95, 100)
    assert lo < 0.95 < hi
    assert lo == pytest.approx(0.8872, abs=1e-3) and hi == pytest.approx(0.9836, abs=1e-3)
    assert all(math.isnan(v) for v in binomial_ci(0, 0))
