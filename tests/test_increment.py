"""The increment test (models/increment.py) inside the two-contact detector, on measurements of the
estimator's own model: a second contact that appears while one is held is detected and located,
and kept until the resultant returns to the anchor; one contact that grows in place, slides slowly,
is moved to a new place or moves with the robot does not fire; bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio import GRAM_FORCE_N
from bayes_proprio.errors import InputError
from bayes_proprio.mechanics.chain import ChainModel
from bayes_proprio.models.increment import IncrementTest
from bayes_proprio.models.measurement import MeasurementModel
from bayes_proprio.models.multicontact import TwoContactDetector, TwoContactOptions
from bayes_proprio.models.two_contact import TwoContactModel

T_HOLD = np.array([4.3, 0.2])
ETA = np.array([0.93, -0.92])
RATE = 200.0  # updates/s
N_FT = 35  # F/T samples per update (7 kHz)
#: The detector as shipped (its thresholds calibrated on the physics twin).
OPT = TwoContactOptions()


@pytest.fixture(scope="module")
def model(ncr):
    return MeasurementModel(ChainModel(ncr, tol=1e-9, max_contacts=2), side=-1.0)


class Feed:
    """Block means at ``RATE`` with the sensors' noise, one window per call; ``ramp_mm`` moves
    every cable's displacement by that much over the window (the robot moving)."""

    def __init__(self, det, seed):
        self.det, self.rng, self.t = det, np.random.default_rng(seed), 0.0

    def window(self, z, ramp_mm=0.0):
        m, nc = self.det.model, self.det.n_cables
        sd_ft = np.asarray(m.noise_model.ft_std) / np.sqrt(N_FT)
        n = int(self.det.options.window_s * RATE)
        for k in range(4 * n):
            self.t += 1.0 / RATE
            w = z[nc:] + self.rng.normal(0.0, sd_ft)
            d = z[:nc] + self.rng.normal(0.0, m.noise_model.encoder_std, nc) + ramp_mm * k / n
            r = self.det.add(self.t, w, N_FT, d, 1, T_HOLD)
            if r is not None:
                return r
        raise AssertionError("the window did not close")


def one(model, grams, s):
    x = model.layout.pack(np.array([-grams * GRAM_FORCE_N, 0.0, 0.0]), s, ETA)
    return model.predict(x[None], T_HOLD)[0][0]


def two(model, g1, s1, g2, s2):
    p = np.concatenate([[-g1 * GRAM_FORCE_N, 0.0, s1, -g2 * GRAM_FORCE_N, 0.0, s2], ETA])
    return TwoContactModel(model).predict(p[None], T_HOLD)[0][0]


def test_a_second_contact_appearing_while_one_is_held_is_detected_and_kept(model):
    """The two_contacts scenario's loads: 20 g held at 16 mm, then 10 g more at 8 mm."""
    f = Feed(TwoContactDetector(model, OPT), 1)
    first = f.window(one(model, 20, 16))
    assert first.source == "glr" and first.increment.state == "no_anchor"  # nothing held before
    held = f.window(one(model, 20, 16))
    # no change from the anchor: no increment (d2 = 0), one contact
    assert held.source == "increment" and held.increment.state == "anchor" and held.increment.statistic == 0.0
    assert held.probability == pytest.approx(1.0 / (1.0 + np.exp(OPT.increment_threshold / 2.0)))
    for _ in range(2):  # the state lasts while the second contact does, each window re-tested
        r = f.window(two(model, 20, 16, 10, 8))
        inc = r.increment
        assert r.source == "increment" and inc.state == "tested" and inc.frozen and r.probability > 0.5
        # located as one contact beside the anchor, within its standard deviation
        assert abs(inc.s_increment - 8.0) < max(1.0, 2 * inc.sd) and abs(inc.s_anchor - 16.0) < 0.5
        assert inc.statistic > OPT.increment_threshold
        assert r.sequential
        # the pair's forces in the sequential fit (10 g is located to ~2 mm sd in one window,
        # so the pair is reported only as the resultant: r.identifiable is the 1 mm rule's)
        np.testing.assert_allclose(inc.fit.p[[0, 3]], [-20 * GRAM_FORCE_N, -10 * GRAM_FORCE_N], atol=1.0 * GRAM_FORCE_N)
    back = f.window(one(model, 20, 16))  # the second contact left: the resultant is the anchor's
    assert back.increment.state == "anchor" and not back.increment.frozen and back.probability < 0.5


def test_one_contact_growing_in_place_does_not_fire(model):
    """weight_steps on the model: 10 g steps at 11 mm; every increment sits at the anchor."""
    f = Feed(TwoContactDetector(model, OPT), 2)
    f.window(one(model, 10, 11))
    tested = 0
    for g in (10, 20, 30, 40, 50, 60):
        r = f.window(one(model, g, 11))
        assert r.probability < 0.5 and not r.increment.frozen
        if r.increment.state == "tested":
            tested += 1
            assert r.increment.statistic < OPT.in_place_d2  # in place: the anchor follows
            assert abs(r.increment.s_anchor - 11.0) < 1.0
    assert tested == 5  # every step was an increment, tested against the anchor


def test_a_slow_slide_does_not_fire(model):
    """A contact sliding 0.2 mm per window as its force grows 5 g per window, the robot held
    (the increments are tested) and then moving with it (no test while the robot moves)."""
    f = Feed(TwoContactDetector(model, OPT), 3)
    f.window(one(model, 20, 15))
    for k in range(1, 6):
        r = f.window(one(model, 20 + 5 * k, 15 + 0.2 * k))
        assert r.increment.state == "tested" and r.probability < 0.5 and not r.increment.frozen
    for k in range(1, 4):
        r = f.window(one(model, 45 + 5 * k, 16 + 0.4 * k), ramp_mm=0.1)
        assert r.increment.state == "motion" and r.probability < 0.5


def test_a_weight_moved_to_a_new_place_is_no_increment(model):
    """The same weight at 10 mm, then at 14 mm (a gap shorter than the contact test): the
    in-plane resultant did not change, so the anchor follows and nothing fires."""
    f = Feed(TwoContactDetector(model, OPT), 4)
    f.window(one(model, 20, 10))
    f.window(one(model, 20, 10))
    r = f.window(one(model, 20, 14))
    assert r.increment.state == "anchor" and r.probability < 0.5
    assert abs(r.equivalent_s_c - 14.0) < 1.0


def test_contact_end_forgets_the_anchor(model):
    det = TwoContactDetector(model, OPT)
    f = Feed(det, 5)
    f.window(one(model, 20, 16))
    f.window(one(model, 20, 16))
    assert det.increment.anchor is not None
    det.reset()
    assert det.increment.anchor is None
    r = f.window(two(model, 20, 16, 10, 8))
    assert r.source == "glr" and r.increment.state == "no_anchor"


def test_bad_input_is_refused(model):
    tm = TwoContactModel(model)
    for kw in ({"change_n": 0.0}, {"in_place_d2": -1.0}, {"change_n": np.nan}):
        args = {"change_n": 0.03, "in_place_d2": 3.84, **kw}
        with pytest.raises(InputError, match=next(iter(kw))):
            IncrementTest(tm, args["change_n"], args["in_place_d2"], 0.5, 12)
    with pytest.raises(InputError, match="moment_bias_nmm"):
        IncrementTest(tm, 0.03, 3.84, -0.1, 12)
    for bad in (
        {"increment_threshold": np.nan},
        {"in_place_d2": 0.0},
        {"motion_mm": -0.1},
        {"moment_bias_nmm": np.inf},
    ):
        with pytest.raises(InputError, match=next(iter(bad))):
            TwoContactOptions(**bad)
