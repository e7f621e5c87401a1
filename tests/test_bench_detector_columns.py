"""``bench accuracy --physics exact``: the filters' multi-contact rates come from the two-contact
detector (named in the JSON), the other estimators' from their own flag."""

from __future__ import annotations

import math

import pytest

pytestmark = pytest.mark.slow  # simulates a short exact-twin member


def test_the_filters_multi_contact_rates_come_from_the_detector():
    pytest.importorskip("bayes_proprio.physics")
    from benchmarks import bench_accuracy_exact as bench

    res = bench.run(["tip_load"], 1, 0, 2.0, ("ukf", "smoother"), workers=1, with_bcm=False, detector=("tip_load",))
    assert res["multi_source"]["ukf"].startswith("two-contact detector") and "tip_load" in res["multi_source"]["ukf"]
    assert res["multi_source"]["smoother"] == "none"
    fa = res["tip_load"]["ukf"]["multi_false_alarm"]
    # a single tip weight: the detector's rate is a fraction of its in-contact rows
    assert math.isfinite(fa) and 0.0 <= fa <= 1.0
    assert bench.detector_scenarios("all")[-1] == "two_contacts" and bench.detector_scenarios("off") == ()
    off = bench.run(["tip_load"], 1, 0, 2.0, ("ukf",), workers=1, with_bcm=False, detector=())
    assert off["multi_source"]["ukf"] == "nis-mismatch"
