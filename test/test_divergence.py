"""The one divergence rule: its per-sample and array forms agree, sample by sample."""

import math

import numpy as np
import pytest

from uaman_sim.metrics import DivergenceRule, percentiles


def _first_by_samples(rule: DivergenceRule, x, r, u):
    for k in range(len(x)):
        why = rule.sample(x[k], r[k])
        if why:
            return k, why
        if k < len(u):
            why = rule.torque(u[k])
            if why:
                return k, why
    return None, ''


@pytest.mark.parametrize('seed', range(40))
def test_the_array_form_is_the_per_sample_rule(seed):
    """The array form is the per sample rule."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    x = rng.normal(0.0, 0.6, (n, 4))
    r = rng.normal(0.0, 0.3, (n, 6))
    u = rng.normal(0.0, 1.0, n - int(rng.integers(0, 2)))
    for _ in range(int(rng.integers(0, 4))):  # a few bad values of every kind
        where = rng.choice(['x', 'r', 'u'])
        value = rng.choice([math.nan, math.inf, -math.inf, 5.0])
        if where == 'x':
            x[rng.integers(n), rng.integers(4)] = value
        elif where == 'r':
            r[rng.integers(n), rng.integers(2)] = value
        elif len(u):
            u[rng.integers(len(u))] = value
    rule = DivergenceRule(float(rng.choice([0.5, 1.0, 10.0])))
    assert rule.first(x, r, u) == _first_by_samples(rule, x, r, u)


def test_the_order_of_the_reasons_at_one_sample():
    """The order of the reasons at one sample."""
    rule = DivergenceRule(1.0)
    x = np.array([[0.0, 0.0, 0.0, 0.0], [2.0, 0.0, math.nan, 0.0]])
    r = np.zeros((2, 6))
    assert rule.first(x, r, np.array([0.0, math.nan])) == (1, 'non-finite state')
    x[1, 2] = 0.0
    assert rule.first(x, r, np.array([0.0, math.nan])) == (1, '|error| > 1.0 rad')
    x[1, 0] = 0.0
    assert rule.first(x, r, np.array([0.0, math.nan])) == (1, 'non-finite torque')
    assert rule.first(x, r, np.array([0.0])) == (None, '')  # the last sample has no torque
    r[0, 0] = math.nan                                      # no reference: no error to judge
    assert rule.first(x, r) == (None, '')


def test_percentiles_of_the_finite_values():
    """Percentiles of the finite values."""
    p = percentiles([1.0, 2.0, math.nan, 3.0], scale=1e3)
    assert p == {'p50': 2000.0, 'p99': pytest.approx(2980.0), 'max': 3000.0, 'mean': 2000.0}
    assert percentiles([]) is None and percentiles([math.nan]) is None
