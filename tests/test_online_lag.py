"""A live estimator that lags behind its stream aggregates tension updates, counts them and catches up."""

from __future__ import annotations

import numpy as np
import pytest

from bayes_proprio.errors import InputError
from bayes_proprio.filters.online import FilterOptions, OnlineEstimator
from bayes_proprio.samples import Stream
from benchmarks.bench_filter import synthetic_stream


class _Clock:
    """Arrival times: the sample's sensor time plus a delay the test sets."""

    def __init__(self):
        self.t = 0.0
        self.delay = 0.0

    def __call__(self) -> float:
        return self.t + self.delay


@pytest.fixture(scope="module")
def stream(ncr):
    samples, _ = synthetic_stream(ncr, 1.0)
    return samples


def _run(ncr, ncr_model, samples, max_lag_s, delay_of):
    est = OnlineEstimator(ncr, FilterOptions(side=-1.0, max_lag_s=max_lag_s), chain=ncr_model)
    clock = est.clock = _Clock()
    out = []
    for s in samples:
        clock.t, clock.delay = s.t, delay_of(s.t)
        e = est.process(s)
        if e is not None:
            out.append(e)
    return est, out


def test_on_time_samples_are_never_aggregated(ncr, ncr_model, stream):
    """A constant transport delay (2 ms) is no lag: every tension sample is updated."""
    est, out = _run(ncr, ncr_model, stream, 1e-3, lambda t: 0.002)
    n_tension = sum(s.stream is Stream.TENSION for s in stream)
    assert est.counters.aggregated == 0 and est.counters.fell_behind == 0
    assert len(out) == n_tension - 1  # the first tension sample opens the first block
    assert est.counters.max_lag_s == pytest.approx(0.0, abs=1e-12)


@pytest.mark.slow
def test_late_samples_are_aggregated_counted_and_the_estimate_goes_on(ncr, ncr_model, stream):
    """From 0.6 s to 0.7 s the samples arrive 5 ms late (> max_lag 1 ms): those tension
    samples' updates merge into later ones (counted once as a fall-behind), every F/T sample
    still enters an update, and the estimate in contact stays where the on-time run puts it
    (force within 1 mN, ``s_c`` within 0.1 mm)."""
    ref, ref_out = _run(ncr, ncr_model, stream, 1e-3, lambda t: 0.0)
    est, out = _run(ncr, ncr_model, stream, 1e-3, lambda t: 0.005 if 0.6 <= t < 0.7 else 0.0)
    late = [s for s in stream if s.stream is Stream.TENSION and 0.6 <= s.t < 0.7]
    c = est.counters
    assert c.aggregated == len(late) and c.fell_behind == 1
    assert c.max_lag_s == pytest.approx(0.005, abs=1e-9)
    assert len(out) == len(ref_out) - len(late)
    # nothing was dropped: the F/T samples of the merged updates are in the next block
    assert c.samples == ref.counters.samples and c.skipped == ref.counters.skipped
    assert ref_out[-1].in_contact and out[-1].in_contact
    d = np.abs(out[-1].mean - ref_out[-1].mean)
    lay = est.layout
    assert d[:3].max() < 1e-3  # N: a tenth of a gram-force
    assert d[lay.s_c] < 0.1  # mm: a quarter of the s_c standard deviation's floor (0.4 mm)


def test_max_lag_must_be_a_positive_time():
    with pytest.raises(InputError, match="max_lag_s"):
        FilterOptions(max_lag_s=0.0)
