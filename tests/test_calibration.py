"""Calibration from recorded sessions (issue 7): recovery of the twin's hidden parameters, clear
errors for data that cannot identify a quantity, and a better estimator with the result.

The twin runs the nominal ``ncr_3p5mm`` perturbed by ``[truth_design]`` factors and refined to 6
BCM elements per flexure, while the calibrated design keeps the preset's 2: the fit must find
the hidden factors through that structural difference and the sensor noise.

Tolerances.  They come from runs of the same calibration cycle (seeds 7 and 8; factors all 1,
the TRUTH factors below, and their mirror 0.96 / 1.1 / 1.05 / 0.99), which gave these largest
errors: ``k_E`` 0.0007, ``mu`` 0.0005, offsets 0.0006 mm, the equivalent cable-modulus factor
0.0045 (with the twin unperturbed the fit found k_E = 0.9998-1.0003, mu = 0.3298-0.3306: the
structural bias of 2 vs 6 elements is below 0.1 %).  Each tolerance is about five times the
largest error seen, so noise cannot fail it but a wrong model (mu off by the factor 2 of the
total-wrap capstan formula, a sign error in the offsets, a lost compliance) does.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib

import numpy as np
import pytest

from bayes_proprio.calibration import (
    CalibrationDataError,
    CalibrationRun,
    Params,
    base_params,
    calibrated_toml,
    capstan_estimate,
    fit_ft,
    prepare_session,
)
from bayes_proprio.calibration import calibrate as _calibrate
from bayes_proprio.calibration import cli_calibrate as _cli_calibrate
from bayes_proprio.calibration.data import StaticPose
from bayes_proprio.design import load_preset, loads_design, preset_names
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.decoupling import cable_wrench, weight_wrench
from bayes_proprio.samples import SampleFlag, Stream
from bayes_proprio.twin import loads_scenario, simulate


def calibrate(*args, **kw):
    """:func:`bayes_proprio.calibration.calibrate` told the BCM twin's friction rule: its friction
    flips after a slip of ``[friction] slip_length_mm`` (the stick-slip rule, ``"sign"``)."""
    kw.setdefault("friction_rule", "sign")
    return _calibrate(*args, **kw)


def cli_calibrate(argv):
    """``bayes-proprio calibrate`` with ``--friction-rule sign`` (see :func:`calibrate`)."""
    return _cli_calibrate([*argv, "--friction-rule", "sign"])


#: The twin's hidden perturbation (the issue's example plus an offset, which the F/T moment sees).
TRUTH = {"stiffness": 1.04, "friction": 0.9, "cable_modulus": 0.95, "offset": 1.01}
#: F/T sensor bias of the calibration session [N, N*mm].
BIAS = [0.05, -0.03, 0.2, 1.5, -0.8, 0.3]
MU_NOMINAL = 0.33
OFFSET_NOMINAL = 1.3

#: Both cables in turn: pull 0 -> 2.5 mm (about 94 deg) in 3 s, hold, release, hold (the antagonist
#: paid out 1:1, slack), so every cable is loaded over 0.5-8 N on both strokes.
CYCLE = [[0, 0], [0.5, 0], [3.5, 2.5], [4.0, 2.5], [7.0, 0], [8, 0], [11, -2.5], [11.5, -2.5], [14.5, 0], [16, 0]]


def scenario(knots0, duration, truth=TRUTH, tracker=True, bias=True, seed=7, name="calibration_cycle") -> str:
    """A contact-free scenario: cable 0 follows ``knots0``, cable 1 the mirror image."""
    knots1 = [[t, -d] for t, d in knots0]
    td = "\n".join(f"{k} = {v}" for k, v in truth.items())
    text = f"""
name = "{name}"
robot = "ncr_3p5mm"
duration_s = {duration}
seed = {seed}
[truth_design]
{td}
[friction]
slip_length_mm = 0.02
[[cables]]
knots = {knots0}
[[cables]]
knots = {knots1}
"""
    if tracker:
        text += "[sensors.tip_pose]\nrate_hz = 30.0\nposition_noise_mm = 0.05\n"
    if bias:
        text += f"[sensors.wrench]\nbias = {BIAS}\n"
    return text


def write(res, path, streams=None):
    """Write a SimResult, optionally with replaced streams."""
    if streams is not None:
        res = dataclasses.replace(res, streams=streams)
    return res.write(path, overwrite=True)


@pytest.fixture(scope="module")
def cal_sim():
    return simulate(loads_scenario(scenario(CYCLE, 16.0)))


@pytest.fixture(scope="module")
def cal_path(cal_sim, tmp_path_factory):
    return write(cal_sim, tmp_path_factory.mktemp("cal") / "cycle.h5")


@pytest.fixture(scope="module")
def calibrated(cal_path, tmp_path_factory):
    out = tmp_path_factory.mktemp("calout")
    return calibrate([cal_path], "ncr_3p5mm", out / "calibrated.toml", out / "report")


# ------------------------------------------------------------------------------ recovery
@pytest.mark.slow
def test_recovers_the_twins_hidden_parameters(calibrated):
    r = calibrated
    assert not r.unidentified, r.unidentified
    q = r.quantity
    assert q("stiffness").value == pytest.approx(TRUTH["stiffness"], abs=0.005)
    for a in (0, 1):
        assert q(f"mu:{a}").value == pytest.approx(MU_NOMINAL * TRUTH["friction"], abs=0.003)
        # the capstan closed form with the mean wrap angle is within 10 % (it ignores the shape change)
        assert r.bending.capstan[a] == pytest.approx(MU_NOMINAL * TRUTH["friction"], rel=0.1)
        assert abs(q(f"offset:{a}").value) == pytest.approx(OFFSET_NOMINAL * TRUTH["offset"], abs=0.003)
        assert np.sign(q(f"offset:{a}").value) == (1 if a == 0 else -1)
        assert r.compliance.modulus_factor[a] == pytest.approx(TRUTH["cable_modulus"], abs=0.02)
        # the table holds the softer cable's extra stretch: 8 N over ~270 mm of 0.27 mm rope at 90 GPa,
        # (1/0.95 - 1) of 0.42 mm = 0.022 mm at 8 N, proportional to the tension (the fit part's
        # top tension is where the value is reported)
        t_top = r.compliance.tension_range[a, 1]
        assert 5.0 < t_top <= 8.5
        assert q(f"compliance:{a}").value == pytest.approx(0.022 * t_top / 8.0, abs=0.004)
    # the constant truth xi = 1 comes back as a flat law
    assert np.all(np.abs(r.params.xi[:, 1] - 1.0) < 0.02)
    np.testing.assert_allclose(r.bias[str(r.runs[0].source)], BIAS, atol=2e-3)
    # calibration removes most of the error on its own data (noise floor: 0.05 mm tracker noise)
    assert r.metrics["tip_err_mm"]["calibrated"] < 0.25 * r.metrics["tip_err_mm"]["base"]
    assert r.metrics["tip_err_mm"]["calibrated"] < 0.08
    # the paper's check of the displacement compensation: tensions from displacements, 0.046 N on hardware
    assert r.metrics["tension_err_N"]["calibrated"] < 0.2 * r.metrics["tension_err_N"]["base"]


@pytest.mark.slow
def test_recovers_a_bend_dependent_austenite_law(tmp_path):
    # the twin's NiTi softens with bending: xi 1 -> 0.9 -> 0.8 at 0, 0.15, 0.3 rad of flexure bend
    base = load_preset("ncr_3p5mm")
    law = '[material.austenite]\nkind = "table"\nbend = [0.0, 0.15, 0.3]\nxi = [1.0, 0.9, 0.8]'
    text = base.toml_text.replace('[material.austenite]\nkind = "constant"\nvalue = 1.0', law)
    assert text != base.toml_text
    sc = dataclasses.replace(loads_scenario(scenario(CYCLE, 16.0, bias=False)), design=loads_design(text, "xi"))
    path = write(simulate(sc), tmp_path / "xi.h5")
    r = calibrate([path], base)
    assert r.quantity("xi").identified
    xi = r.params.xi
    truth = np.interp(xi[:, 0], [0.0, 0.15, 0.3], [1.0, 0.9, 0.8])
    # measured: within 0.005 at every knot (standard error 0.005); the stiffness at zero bend 1.0377
    np.testing.assert_allclose(xi[:, 1], truth, atol=0.02)
    assert xi[-1, 0] > 0.25  # the knots span the bends the data reach
    assert r.quantity("stiffness").value == pytest.approx(TRUTH["stiffness"], abs=0.01)


def test_friction_labels_are_never_wrong(cal_sim, cal_path):
    run = prepare_session(cal_path, load_preset("ncr_3p5mm"))
    tr = cal_sim.truth
    h = 0.005
    known = np.isfinite(run.eta)
    assert known.mean() > 0.8  # most of the cycle is sliding or holding after a slide
    for i in np.flatnonzero(known.any(axis=1))[::7]:
        sl = (tr.t >= run.t[i] - h) & (tr.t <= run.t[i] + h)
        for a in np.flatnonzero(known[i]):
            np.testing.assert_array_equal(tr.eta[sl, a], run.eta[i, a])
    # the reversals (eta swinging through the band) are left unlabelled
    swing = np.flatnonzero(np.any(np.abs(tr.eta) < 1, axis=1) & (tr.t > 1.0))
    assert len(swing)
    idx = np.searchsorted(run.t, tr.t[swing])
    assert np.all(~known[np.clip(idx, 0, len(run.t) - 1)].all(axis=1))


def test_calibrated_toml_is_the_calibrated_design(calibrated):
    r = calibrated
    text = r.out_toml.read_text()
    assert text == r.toml
    d = loads_design(text, "calibrated")
    base = load_preset("ncr_3p5mm")
    k = r.quantity("stiffness").value
    assert d.material.E_A == pytest.approx(base.material.E_A * k)
    assert d.material.E_M == pytest.approx(base.material.E_M * k)
    np.testing.assert_allclose(d.material.austenite.table(), r.params.xi)
    for a, c in enumerate(d.cables):
        assert c.friction == pytest.approx(r.quantity(f"mu:{a}").value)
        assert c.offset == pytest.approx(r.quantity(f"offset:{a}").value)
        np.testing.assert_allclose(c.compliance, r.params.compliance[a])
        assert c.modulus == base.cables[a].modulus  # the compliance table holds the softer cable
    assert [(j.channel_length, j.beam_length, j.elements) for j in d.joints] == [
        (j.channel_length, j.beam_length, j.elements) for j in base.joints
    ]
    assert d.name == "ncr_3p5mm_calibrated" and "Calibration (1 session(s))" in d.notes
    # the in-memory design agrees with the file: same predictions
    sol_a = ChainModel(r.design).solve_force([5.0, 0.0], eta=[1.0, -1.0])
    sol_b = ChainModel(d).solve_force([5.0, 0.0], eta=[1.0, -1.0])
    np.testing.assert_allclose(sol_a.displacements, sol_b.displacements, atol=1e-12)


@pytest.mark.parametrize("name", preset_names())
def test_unchanged_toml_reproduces_every_preset(name):
    base = load_preset(name)
    d = loads_design(calibrated_toml(base, base_params(base), {}, "nothing calibrated"), name)
    assert d.material.E_A == base.material.E_A and d.material.E_M == base.material.E_M
    np.testing.assert_array_equal(d.material.austenite.table(), base.material.austenite.table())
    for c, b in zip(d.cables, base.cables):
        assert (c.offset, c.friction, c.guide_friction, c.modulus, c.end_joint, dict(c.site_friction)) == (
            b.offset,
            b.friction,
            b.guide_friction,
            b.modulus,
            b.end_joint,
            dict(b.site_friction),
        )
    assert d.joints == base.joints


def test_a_design_perturbed_in_memory_is_written_as_it_is():
    base = load_preset("ncr_3p5mm").scaled(stiffness=1.1, friction=0.5)
    d = loads_design(calibrated_toml(base, base_params(base), {}, "x"), "scaled")
    assert d.material.E_A == pytest.approx(base.material.E_A)
    assert d.cables[0].friction == pytest.approx(0.165)
    with pytest.raises(Exception, match="with_elements"):
        calibrated_toml(base.with_elements(4), base_params(base), {}, "x")


def test_report_says_what_was_identified(calibrated):
    files = calibrated.report
    for key in ("summary", "json", "html", "tip_residuals", "hysteresis", "compliance", "ft_residuals", "austenite"):
        assert files[key].is_file() and files[key].stat().st_size > 0, key
    text = files["summary"].read_text()
    assert "Every requested quantity was identified" in text and "k_E" in text
    doc = json.loads(files["json"].read_text())
    assert {q["key"] for q in doc["quantities"]} >= {"stiffness", "xi", "mu:0", "mu:1", "offset:0", "compliance:1"}
    assert "tip_residuals.png" in files["html"].read_text()


# ------------------------------------------------------------------------------ an estimator improves
@pytest.mark.slow
def test_online_filter_is_more_accurate_with_the_calibrated_design(calibrated, tmp_path):
    from bayes_proprio.drivers.replay import ReplayDriver
    from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
    from bayes_proprio.metrics import Truth, accuracy

    # passive body contact (paper III.D.2), shortened, on a twin with the same hidden perturbation
    sc = scenario([[0, 0]], 4.4, bias=False, tracker=False, seed=11, name="eval")
    sc = sc.replace(
        "knots = [[0, 0]]\n[[cables]]\nknots = [[0, 0]]",
        "profile = [ { hold_s = 0.3 }, { to_mm = 1.5, duration_s = 1.2 } ]\n[[cables]]\nantagonist_of = 0",
    )
    sc += """
[[contacts]]
type = "push"
s_c_mm = 13.0
window_s = [1.8, 4.4]
force_n = [[1.8, 0.0, 0.0, 0.0], [2.5, -0.25, 0.0, 0.1], [4.0, -0.25, 0.0, 0.1], [4.4, 0.0, 0.0, 0.0]]
"""
    res = simulate(loads_scenario(sc))
    path = write(res, tmp_path / "eval.h5")
    tr = res.truth
    truth = Truth(
        tr.t, tr.contact_force @ res.design.ft_sensor.rotation, np.nan_to_num(tr.s_c), tr.in_contact, tr.tip_pose[:, :3]
    )
    m = {}
    # the offline calibration's effect alone (the online offset calibration off), then the online
    # one on the nominal design
    for name, design, selfcal in (
        ("nominal", load_preset("ncr_3p5mm"), False),
        ("calibrated", calibrated.design, False),
        ("nominal_selfcal", load_preset("ncr_3p5mm"), True),
    ):
        options = FilterOptions(kind="ekf", self_calibrate_offsets=selfcal)
        est = list(OnlineEstimator(design, options).run(ReplayDriver(path, speed=None)))
        m[name] = accuracy(
            np.array([e.t for e in est]),
            np.array([e.mean for e in est]),
            np.array([e.cov for e in est]),
            np.array([e.in_contact for e in est]),
            np.array([e.tip_position for e in est]),
            truth,
        )
    # measured on this run: s_c 0.538 -> 0.212 mm, tip (whole run) 0.215 -> 0.059 mm, force 0.712 g with
    # both (the force is F/T minus the cables' pull, which no calibrated quantity changes); on a 5 s
    # version the true design at 2 elements per flexure gave 0.259 mm, the calibrated 0.257 mm
    assert m["calibrated"]["s_c_err_mm"] < 0.7 * m["nominal"]["s_c_err_mm"], m
    assert m["calibrated"]["tip_err_all_mm"] < 0.7 * m["nominal"]["tip_err_all_mm"], m
    assert m["calibrated"]["force_err_g"] <= m["nominal"]["force_err_g"] + 0.05, m
    # the offsets learnt from the free bend before the contact do most of what the offline
    # calibration does for s_c (measured: 0.076 mm, against 0.107 calibrated offline)
    assert m["nominal_selfcal"]["s_c_err_mm"] < 0.7 * m["nominal"]["s_c_err_mm"], m


# ------------------------------------------------------------------------------ data that cannot identify
CASES = {
    # pulled and held: no release while tensioned; the antagonist is never loaded
    "no_reversal": (
        [[0, 0], [0.5, 0], [3.5, 2.5], [5, 2.5]],
        5.0,
        {"mu:0": "no reversal", "mu:1": "never loaded", "compliance:1": "never carried", "offset:1": "varies by only"},
    ),
    # 0.35 mm strokes: below 1 N and 2 deg per flexure
    "small_strokes": (
        [[0, 0], [0.5, 0], [1.5, 0.35], [2, 0.35], [3, 0], [3.5, 0], [4.5, 0.35], [5, 0.35], [6, 0]],
        6.0,
        {
            "compliance:0": "needs a range of tensions",
            "offset:0": "varies by only",
            "xi": "flexures bend at most",
            "mu:0": "share only",
        },
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.slow
def test_data_that_cannot_identify_say_what_is_missing(case, tmp_path):
    knots, duration, expect = CASES[case]
    path = write(simulate(loads_scenario(scenario(knots, duration, seed=3))), tmp_path / f"{case}.h5")
    r = calibrate([path], "ncr_3p5mm", tmp_path / "out.toml", tmp_path / "report")
    for key, phrase in expect.items():
        assert key in r.unidentified, (key, r.unidentified)
        assert phrase in r.unidentified[key], (key, r.unidentified[key])
        q = r.quantity(key)
        assert not q.identified and (q.value == q.base or not np.isfinite(q.base))
    if r.refused:  # a fit from poorly exciting data that predicts the held-out part worse is not written
        assert not (tmp_path / "out.toml").exists() and "worse than the base design" in r.refused
    else:
        loads_design((tmp_path / "out.toml").read_text())  # still a valid design, with the base values kept
    text = (tmp_path / "report" / "summary.txt").read_text()
    assert "NOT identified" in text and all(p in text for p in expect.values())
    with pytest.raises(CalibrationDataError, match="could not identify") as exc:
        calibrate([path], "ncr_3p5mm", strict=True)
    assert all(f"[{k}]" in str(exc.value) for k in expect)
    # the CLI: exit 1 with the list on stderr; --strict: exit 2
    assert cli_calibrate([str(path), "--out", str(tmp_path / "cli.toml")]) == 1
    assert cli_calibrate([str(path), "--out", str(tmp_path / "cli.toml"), "--strict"]) == 2


@pytest.mark.slow
def test_without_a_tracker_the_data_fix_d2_over_ei_and_mu_does_not_absorb_its_error(cal_sim, tmp_path):
    """The twin's robot is 4 % stiffer than the base and its cable 5 % softer: the encoder reads less
    than the base model, which no (non-negative) compliance explains.  The loop's slope then fixes
    d^2/EI (k_E, offsets from the F/T), the compliance keeps its base value, and mu comes out right
    (with mu fitted relative to the base EI it came out about 7 % low)."""
    streams = {s: r for s, r in cal_sim.streams.items() if s is not Stream.TIP_POSE}
    path = write(cal_sim, tmp_path / "notip.h5", streams)
    r = calibrate([path], "ncr_3p5mm", keep_without_tracker="compliance")
    assert "xi" in r.unidentified and "tip_pose" in r.unidentified["xi"]
    assert r.quantity("offset:0").identified  # the F/T moment still gives the offsets
    k = r.quantity("stiffness")
    assert k.identified and "d^2/EI" in k.source and "compliance" in k.source
    # k_E absorbs the softer cable's stretch (the two cannot be separated): between 1 and the true 1.04
    assert 1.0 < k.value <= TRUTH["stiffness"] + 0.005
    for a in (0, 1):
        assert f"compliance:{a}" in r.unidentified
        assert "cannot be separated from EI" in r.unidentified[f"compliance:{a}"]
        assert "tracker" in r.unidentified[f"compliance:{a}"]  # the motion that would identify it
        assert r.quantity(f"mu:{a}").value == pytest.approx(MU_NOMINAL * TRUTH["friction"], rel=0.03)
    assert not r.refused
    for e in r.check.values():
        assert e.calibrated < 0.5 * e.base, e.describe()


# ------------------------------------------------------------------------------ bad data
def _with_flags(rec, fraction, flag, rng, nan=False):
    f = rec.flags.copy()
    v = rec.values.copy()
    hit = rng.random(len(f)) < fraction
    f[hit] |= int(flag)
    if nan:
        v[hit, 0] = np.nan
    return dataclasses.replace(rec, flags=f, values=v)


def test_mostly_flagged_stream_is_an_error(cal_sim, tmp_path):
    rng = np.random.default_rng(0)
    streams = dict(cal_sim.streams)
    streams[Stream.TENSION] = _with_flags(streams[Stream.TENSION], 0.4, SampleFlag.NAN, rng, nan=True)
    path = write(cal_sim, tmp_path / "bad.h5", streams)
    with pytest.raises(CalibrationDataError, match=r"tension: \d+ samples, \d+ dropped \(NAN \d+") as exc:
        calibrate([path], "ncr_3p5mm")
    assert "bad.h5" in str(exc.value) and "25%" in str(exc.value)


def test_a_few_flagged_samples_are_dropped_and_counted(cal_sim, tmp_path):
    rng = np.random.default_rng(1)
    streams = dict(cal_sim.streams)
    streams[Stream.TENSION] = _with_flags(streams[Stream.TENSION], 0.03, SampleFlag.NAN, rng, nan=True)
    # saturated samples carry a wrong value: left in, they would bias the fit
    sat = _with_flags(streams[Stream.WRENCH], 0.02, SampleFlag.SATURATED, rng)
    sat.values[(sat.flags & int(SampleFlag.SATURATED)) != 0] = 12.0
    streams[Stream.WRENCH] = sat
    path = write(cal_sim, tmp_path / "some_bad.h5", streams)
    r = calibrate([path], "ncr_3p5mm")
    np.testing.assert_allclose(r.bias[str(path)], BIAS, atol=2e-3)
    assert r.quantity("stiffness").value == pytest.approx(TRUTH["stiffness"], abs=0.005)
    assert abs(r.quantity("offset:0").value) == pytest.approx(OFFSET_NOMINAL * TRUTH["offset"], abs=0.003)
    assert any("tension" in w and "NAN" in w for w in r.warnings)
    assert any("wrench" in w and "SATURATED" in w for w in r.warnings)
    assert r.runs[0].quality["tension"].bad == int(
        np.count_nonzero(streams[Stream.TENSION].flags & int(SampleFlag.NAN))
    )


def test_wrong_number_of_cables_is_an_error(cal_path):
    with pytest.raises(CalibrationDataError, match=r"2 cables but the base design 'multivertebra_6mm' has 4"):
        calibrate([cal_path], "multivertebra_6mm")


def test_no_sessions_and_missing_files_are_errors(tmp_path, capsys):
    with pytest.raises(CalibrationDataError, match="no session files"):
        calibrate([], "ncr_3p5mm")
    assert cli_calibrate([str(tmp_path / "missing.h5"), "--out", str(tmp_path / "x.toml")]) == 2
    assert "missing.h5" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_writes_the_design_and_the_report(cal_path, tmp_path, capsys):
    code = cli_calibrate(
        [str(cal_path), "--base", "ncr_3p5mm", "--out", str(tmp_path / "c.toml"), "--report", str(tmp_path / "rep")]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "Every requested quantity was identified" in out and "c.toml" in out
    assert tomllib.loads((tmp_path / "c.toml").read_text())["name"] == "ncr_3p5mm_calibrated"
    assert (tmp_path / "rep" / "report.html").is_file()


# ------------------------------------------------------------------------------ the steps alone
def _run_with_poses(poses, source="synthetic"):
    n = 2
    return CalibrationRun(
        source=source,
        t=np.zeros(0),
        tensions=np.zeros((0, n)),
        displacements=np.zeros((0, n)),
        wrench=np.zeros((0, 6)),
        eta=np.zeros((0, n)),
        static=np.zeros(0, bool),
        tip=None,
        poses=poses,
        quality={},
    )


def test_ft_fit_recovers_bias_offsets_and_mass():
    base = load_preset("ncr_3p5mm")
    true = dataclasses.replace(base, cables=tuple(dataclasses.replace(c, offset=c.offset * 1.02) for c in base.cables))
    model = ChainModel(true)
    g = np.array([-1.0, 0.0, 0.0])
    rng = np.random.default_rng(4)
    runs = []
    # two sessions (two biases); co-contracted poses (both cables pulled, robot straight) separate
    # the offsets' moment from the moving centre of mass
    for k, bias in enumerate(([0.05, 0.0, 0.2, 1.0, -0.5, 0.1], [-0.02, 0.01, 0.1, -0.3, 0.4, 0.0])):
        poses = []
        for T in ([0, 0], [4, 0], [8, 0], [0, 5], [3, 3], [6, 6], [6, 2]):
            sol = model.solve_force(T, eta=[1.0, 1.0])
            W = cable_wrench(true, np.array(T, float)) + bias + weight_wrench(true, sol.backbone(), 2.0, g)
            W = W + rng.normal(0, [1e-4] * 3 + [5e-4] * 3)
            poses.append(
                StaticPose(0.0, 1.0, np.array(T, float), np.zeros(2), W, np.full(6, 1e-4), np.array([1.0, 1.0]), 1000)
            )
        runs.append(_run_with_poses(poses, f"s{k}"))
    p = base_params(base)
    fit = fit_ft(runs, base, p, gravity=g)
    np.testing.assert_allclose(fit.offsets, [1.326, -1.326], atol=2e-3)
    assert fit.mass_g == pytest.approx(2.0, abs=0.2)
    np.testing.assert_allclose(fit.bias["s0"], [0.05, 0.0, 0.2, 1.0, -0.5, 0.1], atol=2e-3)
    np.testing.assert_allclose(fit.bias["s1"], [-0.02, 0.01, 0.1, -0.3, 0.4, 0.0], atol=2e-3)
    # poses at one tension only: the offset cannot be seen, and says so
    one = [_run_with_poses([pp for pp in runs[0].poses if pp.tensions[0] == 0 and pp.tensions[1] == 0])]
    fit1 = fit_ft(one, base, p)
    assert not fit1.offsets_fitted.any() and any("varies by only 0 N" in n for n in fit1.notes)
    with pytest.raises(CalibrationDataError, match="at least one static pose"):
        fit_ft([_run_with_poses([])], base, p)


def test_capstan_closed_form():
    mu, phi = 0.3, np.linspace(0.4, 1.2, 30)
    t_rel = np.linspace(1.0, 4.0, 30)
    t_pull = t_rel * np.exp(2 * mu * phi)
    assert capstan_estimate(t_pull[1:-1], phi[1:-1], t_rel, phi, phi[1:-1]) == pytest.approx(mu, rel=1e-6)
    # no common range: NaN, not a number made up
    assert np.isnan(capstan_estimate(t_pull, phi + 5.0, t_rel, phi, phi))


def test_params_copy_is_independent():
    p = base_params(load_preset("ncr_3p5mm"))
    q = p.copy()
    q.mu[0] = 0.0
    q.offsets[1] = 0.0
    assert isinstance(q, Params) and p.mu[0] == MU_NOMINAL and p.offsets[1] == -OFFSET_NOMINAL


@pytest.mark.slow
def test_a_session_with_a_contact_is_flagged(tmp_path):
    # the shipped tip_load scenario hangs 20 g on the tip: not calibration data, and the result says so
    path = write(simulate("tip_load"), tmp_path / "tip_load.h5")
    r = calibrate([path])
    assert any("contact" in w and "F/T force residual" in w for w in r.warnings), r.warnings
    assert any("still misses the tracked tip" in w for w in r.warnings), r.warnings
    assert "contact-free" in r.summary()


def test_mass_collinear_with_the_offsets_is_not_identified(cal_path):
    # the twin's robot is weightless, and in a pull-only cycle the centre of mass moves with the
    # pulled cable's tension, like the offset's moment: the mass must be refused, the offsets kept
    r = calibrate([cal_path], "ncr_3p5mm", gravity=[-1.0, 0.0, 0.0], fit_xi=False)
    assert "mass" in r.unidentified and "collinear with the cable offsets" in r.unidentified["mass"]
    assert abs(r.quantity("offset:0").value) == pytest.approx(OFFSET_NOMINAL * TRUTH["offset"], abs=0.003)


# ------------------------------------------------------------------------------ held-out validation
def test_split_run_partitions_every_session_in_time(cal_path):
    from bayes_proprio.calibration.validation import split_run
    from bayes_proprio.session import read_session

    run = prepare_session(read_session(cal_path), load_preset("ncr_3p5mm"), source=str(cal_path))
    fit, check = split_run(run, check_fraction=0.3, n_segments=4)
    assert len(fit) + len(check) == len(run)
    assert np.intersect1d(fit.t, check.t).size == 0
    assert len(check) == pytest.approx(0.3 * len(run), rel=0.05)

    def quarter(t):
        return np.floor(4 * (t - run.t[0]) / (run.t[-1] - run.t[0] + 1e-9)).astype(int)

    # every quarter of the session contributes to both parts (the check part spans the whole motion)
    assert set(quarter(fit.t)) == set(quarter(check.t)) == {0, 1, 2, 3}
    assert len(fit.poses) == len(run.poses) and not check.poses  # the holds stay with the F/T fit
    assert fit.tip is not None and check.tip is not None
    assert len(fit.tip.t) + len(check.tip.t) == len(run.tip.t)
    with pytest.raises(ValueError, match="check_fraction"):
        split_run(run, check_fraction=1.0)


def test_a_good_calibration_is_better_on_its_check_data(calibrated):
    from bayes_proprio.calibration.validation import worse_predictions

    assert not calibrated.refused and calibrated.out_toml is not None
    chk = calibrated.check
    assert set(chk) == {"tension_from_displacement", "displacement_from_tension", "ft_moment"}
    assert all(e.n > 50 for e in chk.values())
    assert chk["tension_from_displacement"].calibrated < 0.5 * chk["tension_from_displacement"].base
    assert chk["displacement_from_tension"].calibrated < 0.5 * chk["displacement_from_tension"].base
    assert chk["ft_moment"].calibrated <= chk["ft_moment"].base
    assert worse_predictions(chk) == []
    text = (calibrated.report["summary"]).read_text()
    assert "Held-out check data" in text
    js = json.loads(calibrated.report["json"].read_text())
    assert js["check"]["tension_from_displacement"]["n"] > 50 and js["refused"] == ""


@pytest.mark.slow
def test_a_design_worse_on_its_check_data_is_never_written_silently(cal_sim, tmp_path, monkeypatch, capsys):
    """A compliance fit gone wrong (a table that reaches -0.4 mm, as the issue saw) must not reach the file."""
    from bayes_proprio.calibration import run as run_mod

    real = run_mod.fit_compliance

    def bad_fit(*args, **kw):
        c = real(*args, **kw)
        c.tables = [None if t is None else np.column_stack([t[:, 0], -0.05 * t[:, 0]]) for t in c.tables]
        c.notes = []  # and nothing said about it: the table goes into the design
        return c

    monkeypatch.setattr(run_mod, "fit_compliance", bad_fit)
    streams = {s: r for s, r in cal_sim.streams.items() if s is not Stream.TIP_POSE}
    path = write(cal_sim, tmp_path / "notip.h5", streams)
    out = tmp_path / "c.toml"
    code = cli_calibrate([str(path), "--base", "ncr_3p5mm", "--out", str(out), "--no-xi"])
    err = capsys.readouterr().err
    assert code == 1 and not out.exists()
    assert "worse than the base design" in err and "tension from displacement" in err and " -> " in err
    assert "--force" in err
    code = cli_calibrate([str(path), "--base", "ncr_3p5mm", "--out", str(out), "--no-xi", "--force"])
    assert code == 1 and out.exists()
    notes = tomllib.loads(out.read_text())["notes"]
    assert "WARNING: written with --force" in notes and "tension from displacement" in notes


def test_worse_predictions_uses_the_tolerances():
    from bayes_proprio.calibration.validation import CheckError, worse_predictions

    def chk(base, cal):
        return {"tension_from_displacement": CheckError("tension_from_displacement", base, cal, 10, "N")}

    assert worse_predictions(chk(0.088, 4.737))[0].calibrated == 4.737
    assert worse_predictions(chk(0.5, 0.5)) == []
    assert worse_predictions(chk(0.5, 0.502)) == []  # within 1 %
    assert worse_predictions(chk(0.5, 0.52))
    assert worse_predictions(chk(0.5, float("nan")))  # the calibrated model failed on the check rows
    assert worse_predictions(chk(float("nan"), 1.0)) == []  # nothing to compare with


# ------------------------------------------------------------------------------ compliance law
def test_compliance_table_is_monotone_and_non_negative():
    from bayes_proprio.calibration.compliance import monotone_table

    rng = np.random.default_rng(0)
    T = rng.uniform(0.5, 9.0, 800)
    knots = np.linspace(0.0, 9.0, 6)
    # a softer cable: 3 um/N plus noise -> recovered within the noise, monotone
    c = monotone_table(T, 0.003 * T + rng.normal(0, 0.002, T.size), knots)
    assert np.all(np.diff(c) >= 0) and np.all(c >= 0)
    np.testing.assert_allclose(c[1:], 0.003 * knots[1:], atol=0.0015)
    # the residual: falling with the tension to -0.4 mm (a stiffness/offset error, not compliance)
    c = monotone_table(T, -0.045 * T + 0.02 * np.sin(T) + rng.normal(0, 0.002, T.size), knots)
    assert np.all(c >= 0) and np.all(np.diff(c) >= 0) and c.max() < 0.02


def test_no_tracker_calibration_writes_a_monotone_non_negative_compliance(cal_sim, tmp_path):
    streams = {s: r for s, r in cal_sim.streams.items() if s is not Stream.TIP_POSE}
    path = write(cal_sim, tmp_path / "notip.h5", streams)
    r = calibrate([path], "ncr_3p5mm", tmp_path / "c.toml", fit_xi=False, force=True)
    for a in (0, 1):
        fitted = r.compliance.tables[a]  # the fit itself, before the d^2/EI step decides what is written
        assert fitted is not None and np.all(fitted[:, 1] >= 0) and np.all(np.diff(fitted[:, 1]) >= 0), fitted
        tab = np.asarray(r.design.cables[a].compliance, float).reshape(-1, 2)
        assert np.all(tab[:, 1] >= 0) and np.all(np.diff(tab[:, 1]) >= 0), tab


@pytest.mark.slow
def test_without_a_tracker_the_base_ei_can_be_kept_instead(cal_sim, tmp_path):
    streams = {s: r for s, r in cal_sim.streams.items() if s is not Stream.TIP_POSE}
    path = write(cal_sim, tmp_path / "notip.h5", streams)
    r = calibrate([path], "ncr_3p5mm", fit_xi=False)  # the default
    k = r.quantity("stiffness")
    assert not k.identified and "base EI is kept" in k.reason and "tip_pose" in k.reason
    assert r.design.material.E_A == load_preset("ncr_3p5mm").material.E_A
    # mu relative to the base EI (off by the twin's 4 %): low, as docs/calibration.md says
    assert r.quantity("mu:0").value < MU_NOMINAL * TRUTH["friction"] - 0.01
    with pytest.raises(CalibrationDataError, match="keep_without_tracker"):
        calibrate([path], "ncr_3p5mm", keep_without_tracker="EI")
