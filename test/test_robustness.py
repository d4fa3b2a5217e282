"""Robustness as a probability: drawn scenarios, success rates and Wilson intervals."""

import json

import numpy as np
import pytest

from support.studies import PAPER, study_file
from uaman_studies.robustness import check_draw, draw_samples, robustness_chunk, wilson
from uaman_studies.cases import case_config
from uaman_studies.study import StudyError, load_study, run_case, run_study

DRAW = {'model_error': {'uniform': 0.05}, 'noise_seed': {'integers': [0, 1000]},
        'delay_steps': {'choice': [0, 1, 2]}}


def _study(tmp_path, scenarios):
    return study_file(tmp_path, duration=1.5, after=1.0, threshold=0.05, laws={'paper': PAPER},
                      scenarios=scenarios)


def test_wilson_interval_is_scipys_and_brackets_the_rate():
    """Wilson interval is scipys and brackets the rate."""
    lo, hi = wilson(45, 50)
    assert lo < 0.9 < hi and 0.0 < lo and hi < 1.0
    # the Wilson score interval in closed form
    p, n, z = 0.9, 50, 1.959963984540054
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert (lo, hi) == pytest.approx((c - h, c + h), rel=1e-9)
    assert wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == pytest.approx(1.0)


def test_draws_are_reproducible_and_within_their_distributions():
    """Draws are reproducible and within their distributions."""
    a = draw_samples(DRAW, samples=200, seed=4, n_params=5)
    assert a == draw_samples(DRAW, samples=200, seed=4, n_params=5)
    err = np.array(a['model_error'])
    assert err.shape == (200, 5) and np.abs(err).max() <= 0.05 and np.abs(err).max() > 0.04
    assert set(a['delay_steps']) == {0, 1, 2}
    assert 0 <= min(a['noise_seed']) and max(a['noise_seed']) <= 1000
    one = draw_samples({'model_error': {'uniform': 0.1, 'parameters': [2]}}, samples=5, seed=0,
                       n_params=5)
    assert np.count_nonzero(np.array(one['model_error'])[:, [0, 2, 3, 4]]) == 0


def test_each_sample_is_the_single_run_with_its_draw(tmp_path):
    """Each sample is the single run with its draw."""
    study = load_study(_study(tmp_path, {'drawn': {'samples': 6, 'draw': DRAW, 'drift': [0.01, 0.02],
                                                   'plant': {'position_noise_std': 0.001}}}))
    case = study.case('paper', 'drawn')
    draws = draw_samples(DRAW, samples=6, seed=0, n_params=5)
    got = robustness_chunk(case, draws)
    for i in range(6):
        s = {'drift': [0.01, 0.02],
             'plant': {'position_noise_std': 0.001, 'noise_seed': draws['noise_seed'][i],
                       'delay_steps': draws['delay_steps'][i]},
             'controller': {'model_error': draws['model_error'][i]}}
        one = run_case(case | {'settings': s})
        assert got['converged'][i] == one['converged']
        assert got['diverged'][i] == one['diverged']
        if one['final_max_error'] is not None:
            assert got['final_max_error'][i] == pytest.approx(max(one['final_max_error']), rel=1e-12)
    assert case_config(case).plant['position_noise_std'] == 0.001


def test_study_reports_success_rate_with_interval(tmp_path):
    """Study reports success rate with interval."""
    f = _study(tmp_path, {'nominal': {}, 'drawn': {'samples': 30, 'seed': 2, 'draw': DRAW,
                                                   'drift': [0.01, 0.02]}})
    report = run_study(load_study(f), tmp_path / 'out', scheduler='processes', workers=1,
                       progress=False)
    assert [c['scenario'] for c in report['cases']] == ['nominal']
    (r,) = report['robustness']
    assert r['samples'] == 30 and 0 <= r['successes'] <= 30
    assert r['ci95'] == pytest.approx(list(wilson(r['successes'], 30)))
    assert r['ci95'][0] <= r['rate'] <= r['ci95'][1]
    assert 'Robustness over drawn parameters' in (tmp_path / 'out' / 'study.md').read_text()
    assert json.loads((tmp_path / 'out' / 'study.json').read_text())['robustness'][0]['samples'] == 30


@pytest.mark.parametrize('scenario, match', [
    ({'samples': 0, 'draw': DRAW}, 'samples'),
    ({'samples': 5}, 'draw must map'),
    ({'samples': 5, 'draw': {'friction': 1}}, 'unknown keys'),
    ({'samples': 5, 'draw': {'model_error': {'uniform': 2.0}}}, 'uniform'),
    ({'samples': 5, 'draw': {'delay_steps': {'integers': [3, 1]}}}, 'integers'),
])
def test_bad_draws_refused(tmp_path, scenario, match):
    """A scenario with bad samples or draw settings is refused with the reason."""
    with pytest.raises(StudyError, match=match):
        load_study(_study(tmp_path, {'drawn': scenario}))


def test_check_draw_accepts_the_documented_forms():
    """Check draw accepts the documented forms."""
    check_draw(DRAW, samples=3, where='x')
    check_draw({'noise_seed': {'integers': [0, 0]}}, samples=1, where='x')
