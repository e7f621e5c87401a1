"""Calibration under the rig's conditions: quantised load cells, the robot's weight under the
session's gravity, and a compliance law bounded by the cable's nominal stretch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bayes_proprio.calibration import CalibrationRun, base_params
from bayes_proprio.calibration.compliance import fit_compliance, monotone_table, stretch_bounded_table
from bayes_proprio.calibration.data import CalibrationDataError, StaticPose, run_gravity
from bayes_proprio.calibration.ft import known_weight
from bayes_proprio.calibration.quantisation import MIN_SIGMA_COUNTS, dequantised_holds, quantised_mean
from bayes_proprio.design import load_preset, loads_design
from bayes_proprio.mechanics.chain import ChainModel

#: The MLP 10 lb load cell's count, 0.01 lb [N].
Q = 0.01 * 4.4482216152605


def _quantised(T: float, sigma: float, n: int, rng: np.random.Generator) -> np.ndarray:
    return np.round((T + rng.standard_normal(n) * sigma) / Q) * Q


def test_quantised_mean_is_the_monte_carlo_mean_and_the_first_harmonic_bias():
    rng = np.random.default_rng(0)
    sigma = 0.3 * Q
    for T in (0.2, 0.2 + Q / 4, 1.0 + 0.37 * Q):
        mc = _quantised(T, sigma, 2_000_000, rng).mean()
        sem = math.sqrt(sigma**2 + Q**2 / 12) / math.sqrt(2_000_000)
        assert abs(float(quantised_mean(T, sigma, Q)[0]) - mc) < 4 * sem
    # at a quarter count the bias is the first harmonic's amplitude -(q/pi) exp(-2 pi^2 s^2/q^2)
    T = 3 * Q + Q / 4
    amp = Q / math.pi * math.exp(-2 * math.pi**2 * sigma**2 / Q**2)
    assert float(quantised_mean(T, sigma, Q)[0]) - T == pytest.approx(-amp, rel=0.01)


def test_dequantised_holds_remove_the_quantisation_bias_of_a_hold_mean():
    """At 0.3 counts of noise a hold mean is biased by ~2 mN; the counts' likelihood gives the
    tension within its sampling error."""
    rng = np.random.default_rng(1)
    sigma = 0.3 * Q
    truth = np.array([0.2 + Q / 4, 4.0 + Q / 4, 0.2 - Q / 4])  # where the bias is largest
    err_mle, err_mean = [], []
    for _ in range(20):
        holds = [_quantised(T, sigma, 800, rng) for T in truth]
        d = dequantised_holds(holds, Q)
        assert d.corrected, d.note
        assert d.sigma == pytest.approx(sigma, rel=0.1)
        err_mle.append(d.tensions - truth)
        err_mean.append(d.means - truth)
    sem = math.sqrt(sigma**2 + Q**2 / 12) / math.sqrt(800)
    rms_mle = float(np.sqrt(np.mean(np.square(err_mle))))
    rms_mean = float(np.sqrt(np.mean(np.square(err_mean))))
    assert rms_mean > 2.5 * sem  # the plain mean is biased, not noisy
    assert rms_mle < 1.5 * sem  # the correction leaves the sampling error


def test_a_cell_far_below_half_a_count_keeps_its_hold_means_and_says_why():
    rng = np.random.default_rng(2)
    holds = [_quantised(T, 0.1 * Q, 800, rng) for T in (0.2, 4.0)]
    d = dequantised_holds(holds, Q, name="cable 'left'")
    assert not d.corrected
    np.testing.assert_array_equal(d.tensions, d.means)
    assert "within a count" in d.note and "cable 'left'" in d.note
    assert d.sigma < MIN_SIGMA_COUNTS * Q


def test_stretch_bounded_table_describes_a_cable_stiffer_than_nominal():
    """A cable 20 % stiffer than nominal stretches 1/1.2 of the nominal: the residual is
    -(1 - 1/1.2) k_s T.  A non-negative table cannot take it; the stretch-bounded one does, and
    the total stretch stays non-negative and non-decreasing."""
    k_s = 250.0 / (90000.0 * math.pi / 4 * 0.27**2)  # mm/N, the preset's cable
    T = np.linspace(0.5, 8.0, 200)
    r = -(1 - 1 / 1.2) * k_s * T
    knots = np.linspace(0.0, 8.0, 6)
    c = stretch_bounded_table(T, r, knots, k_s)
    np.testing.assert_allclose(c, -(1 - 1 / 1.2) * k_s * knots, atol=1e-9)
    assert np.allclose(monotone_table(T, r, knots), 0.0)
    # a residual that falls faster than the nominal stretch rises: the total is held flat, not negative
    c2 = stretch_bounded_table(T, -2.0 * k_s * T, knots, k_s)
    total = k_s * knots + c2
    assert np.all(total >= -1e-12) and np.all(np.diff(total) >= -1e-12)
    assert np.all(c2 >= -k_s * knots - 1e-12)


def test_fit_compliance_refuses_an_unknown_law():
    base = load_preset("ncr_3p5mm")
    with pytest.raises(CalibrationDataError, match="compliance law = 'spline'"):
        fit_compliance([], base, base_params(base), law="spline")


def _run(gravity=None, tare=None, poses=(), source="s"):
    z = np.zeros((3, 2))
    return CalibrationRun(
        source=source,
        t=np.arange(3.0),
        tensions=z,
        displacements=z,
        wrench=np.zeros((3, 6)),
        eta=z,
        static=np.ones(3, bool),
        tip=None,
        poses=list(poses),
        quality={},
        gravity=None if gravity is None else np.asarray(gravity, float),
        tare_tensions=None if tare is None else np.asarray(tare, float),
    )


def test_sessions_with_different_gravities_are_refused():
    assert run_gravity([_run(), _run()]) is None
    g = run_gravity([_run([-9.8, 0, 0]), _run([-9.8, 0, 0])])
    np.testing.assert_allclose(g, [-9.8, 0, 0])
    with pytest.raises(CalibrationDataError, match="different gravities"):
        run_gravity([_run([-9.8, 0, 0], source="a.h5"), _run([0, 0, -9.8], source="b.h5")])


def _massive(base):
    text = base.toml_text.replace("[material]\n", "[material]\ndensity = 6450.0\n", 1)
    text += "\n[disks]\nmass = 0.00916\ntip_mass = 0.00916\n"
    return loads_design(text, "ncr_3p5mm with mass")


def test_known_weight_is_the_weight_moment_change_from_the_tare_state():
    """Gravity along -x (the twin's robot lies on its side): bending the robot lowers its centre
    of mass along z, so the weight's moment T_y changes while its force does not; the tare state
    itself carries none; a massless design or a session without gravity carries none."""
    base = _massive(load_preset("ncr_3p5mm"))
    g = np.array([-9.80665, 0.0, 0.0])

    def pose(T):
        T = np.asarray(T, float)
        return StaticPose(0.0, 0.5, T, np.zeros(2), np.zeros(6), np.zeros(6), np.array([1.0, -1.0]), 100)

    poses = [pose([0.2, 0.2]), pose([6.0, 0.2])]
    run = _run(g, [0.2, 0.2], poses)
    w = known_weight([run], base, base_params(base), [(0, p) for p in poses])
    # the tare state (straight, the pretension) is the zero, up to the friction state's effect on the shape
    assert np.all(np.abs(w[0]) < 1e-6)
    assert np.all(np.abs(w[1, :3]) < 1e-9)  # the same weight
    # its moment: the mass times g times the centre of mass's move in z (sensor frame = base frame here)
    sol_g = ChainModel(base, gravity=g).solve_force([6.0, 0.2], eta=[1.0, -1.0])
    sol_0 = ChainModel(base).solve_force([6.0, 0.2], eta=[1.0, -1.0])
    ref_g = ChainModel(base, gravity=g).solve_force([0.2, 0.2], eta=[0.0, 0.0])
    ref_0 = ChainModel(base).solve_force([0.2, 0.2], eta=[0.0, 0.0])
    expected = (np.asarray(sol_g.wrench) - np.asarray(sol_0.wrench)) - (
        np.asarray(ref_g.wrench) - np.asarray(ref_0.wrench)
    )
    np.testing.assert_allclose(w[1], expected, atol=1e-12)
    mass_n = (base.disk_masses().sum() + 6450e-9 * sum(j.section.A * j.beam_length for j in base.joints)) * 9.80665e-3
    assert 0.1 * mass_n < abs(w[1, 4]) < 20.0 * mass_n  # N*mm: a centre of mass moved by 0.1-20 mm
    assert np.all(known_weight([_run(None, None, poses)], base, base_params(base), [(0, p) for p in poses]) == 0.0)
    massless = load_preset("ncr_3p5mm")
    assert np.all(known_weight([run], massless, base_params(massless), [(0, p) for p in poses]) == 0.0)


def _session(calibration: dict, sigma: float, seed: int = 4):
    """Two holds (cable 0 at 0.2 N, then 4 N; cable 1 at 0.2 N), quantised load cells at 1.6 kHz."""
    from pathlib import Path

    from bayes_proprio.samples import Stream
    from bayes_proprio.session.records import Session, StreamData

    rng = np.random.default_rng(seed)
    tT = np.arange(0.0, 3.0, 1 / 1600)
    true_T = np.column_stack([np.where(tT < 1.5, 0.2 + Q / 4, 4.0 + Q / 4), np.full_like(tT, 0.2 - Q / 4)])
    vT = np.round((true_T + rng.standard_normal(true_T.shape) * sigma) / Q) * Q
    tD = np.arange(0.0, 3.0, 1e-3)
    D = np.column_stack([np.where(tD < 1.5, 0.0, 1.2), np.zeros_like(tD)])
    D[(tD > 1.4) & (tD < 1.6), 0] = np.linspace(0.0, 1.2, int(np.sum((tD > 1.4) & (tD < 1.6))))
    tW = np.arange(0.0, 3.0, 1 / 7000)
    W = np.zeros((len(tW), 6))

    def sd(stream, t, v, meta):
        n = len(t)
        return StreamData(stream, t, v, np.zeros(n, np.uint16), np.full(n, -1, np.int64), "", meta)

    streams = {
        Stream.TENSION: sd(Stream.TENSION, tT, vT, {"resolution": Q}),
        Stream.DISPLACEMENT: sd(Stream.DISPLACEMENT, tD, D, {}),
        Stream.WRENCH: sd(Stream.WRENCH, tW, W, {}),
    }
    ses = Session(Path("mem.h5"), streams, None, "", "ncr_3p5mm", calibration, 2, 1, [])
    return ses, true_T


def test_prepare_session_reads_the_gravity_and_tare_and_dequantises_the_holds():
    from bayes_proprio.calibration.data import prepare_session

    base = load_preset("ncr_3p5mm")
    cal = {
        "gravity_dir": [-1.0, 0.0, 0.0],
        "ft_tare": {"reference_state": {"pose": "straight", "contact": "none", "tensions_N": [0.2, 0.2]}},
    }
    ses, true_T = _session(cal, 0.3 * Q)
    run = prepare_session(ses, base)
    np.testing.assert_allclose(run.gravity, [-9.80665, 0.0, 0.0])
    np.testing.assert_allclose(run.tare_tensions, [0.2, 0.2])
    assert len(run.poses) == 2 and run.notes == []
    plain = prepare_session(ses, base, dequantise=False)
    truth = np.array([[0.2 + Q / 4, 0.2 - Q / 4], [4.0 + Q / 4, 0.2 - Q / 4]])
    err = np.array([p.tensions for p in run.poses]) - truth
    err_plain = np.array([p.tensions for p in plain.poses]) - truth
    # the plain hold means are biased by ~2 mN at a quarter count; the corrected ones only carry
    # their sampling error (a hold of n readings: sem = sqrt(sigma^2 + q^2/12) / sqrt(n))
    n = np.array([(p.t1 - p.t0) * 1600.0 for p in run.poses])[:, None]
    sem = math.sqrt((0.3 * Q) ** 2 + Q**2 / 12) / np.sqrt(n)
    assert np.mean(np.abs(err_plain) / sem) > 3.0
    assert np.all(np.abs(err) < 3.0 * sem), err / sem
    # without the session's gravity the chain has none; without a tare the weight's zero is the slack robot
    off = prepare_session(ses, base, use_gravity=False)
    assert off.gravity is None and off.tare_tensions is None
    # a cell far below half a count keeps its plain means, and the run says why
    low, _ = _session({}, 0.1 * Q)
    run_low = prepare_session(low, base)
    assert run_low.gravity is None and any("within a count" in n for n in run_low.notes)


def test_bad_rig_metadata_is_refused_with_its_value():
    from bayes_proprio.calibration.data import prepare_session
    from bayes_proprio.samples import Stream

    base = load_preset("ncr_3p5mm")
    ses, _ = _session({"ft_tare": {"reference_state": {"tensions_N": [0.2]}}}, 0.3 * Q)
    with pytest.raises(CalibrationDataError, match=r"tensions_N = \[0.2\] needs 2 finite"):
        prepare_session(ses, base)
    bad, _ = _session({}, 0.3 * Q)
    bad.streams[Stream.TENSION].meta["resolution"] = "one count"
    with pytest.raises(CalibrationDataError, match="resolution = 'one count'"):
        prepare_session(bad, base)
