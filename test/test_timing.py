"""The plant's bounded timing samples (uaman_sim.timing): exact within the buffer, binned past it."""

import random
import tracemalloc

import numpy as np
import pytest

from uaman_sim.timing import BINS_PER_DECADE, Samples, Throttle, capacity_for


def _exact(values, scale=1.0):
    a = np.asarray(values, dtype=float) * scale
    return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
            'max': float(a.max()), 'mean': float(a.mean())}


def test_within_the_buffer_the_summary_is_numpys_of_every_sample():
    """Within the buffer the summary is numpys of every sample."""
    rng = random.Random(1)
    values = [rng.lognormvariate(-7, 1) for _ in range(5000)]
    s = Samples(5000)
    for v in values:
        s.add(v)
    assert not s.binned and len(s) == 5000
    assert s.summary(1e3) == _exact(values, 1e3)  # bit-equal to the array('d') it replaces
    assert list(s) == values and max(s[100:]) == max(values[100:])
    assert Samples(10).summary() is None


def test_past_the_buffer_the_counts_stay_exact_and_percentiles_are_binned():
    """Past the buffer the counts stay exact and percentiles are binned."""
    rng = random.Random(2)
    values = [rng.lognormvariate(-7, 1.5) for _ in range(20000)]
    s = Samples(1000)
    for v in values:
        s.add(v)
    got, want = s.summary(1e3), _exact(values, 1e3)
    assert s.binned and got['binned'] and len(s) == 20000
    assert got['max'] == want['max'] and got['mean'] == pytest.approx(want['mean'], rel=1e-12)
    width = 10 ** (1 / BINS_PER_DECADE)  # one bin: the rank's neighbours may straddle a bin edge
    for q in ('p50', 'p99'):
        assert want[q] / width <= got[q] <= want[q] * width
    with pytest.raises(ValueError):
        s.values()


def test_adding_samples_allocates_nothing_that_grows():
    """Adding samples allocates nothing that grows."""
    s = Samples(capacity_for(duration=10.0, dt=0.001))
    assert s.capacity >= 11000
    for v in range(100):  # warm up
        s.add(v * 1e-6)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for v in range(10000):
            s.add(v * 1e-6)
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert len(s) == 10100
    assert grown < 1000  # bytes for 10 000 samples (an array('d') append: 80 000)


def test_throttle_lets_one_log_through_per_period_and_key():
    """Throttle lets one log through per period and key."""
    log = Throttle(period=1.0)
    now = 100.0
    assert log.due('late', now) and not log.due('late', now) and log.due('saturated', now)
    now += 0.999
    assert not log.due('late', now)
    now += 0.002
    assert log.due('late', now) and not log.due('late', now)
