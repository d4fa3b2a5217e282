"""``uaman score``: entrants over the suite's cases, through the nodes, and the weighted score."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from uaman_tools.score import CRITERIA, NORMS, WEIGHTS, case_config, scorecard

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / 'config' / 'acrobot_tvlqr.yaml'
EXAMPLE = ROOT / 'examples' / 'pd_controller.py'


def _row(entrant: str, *, bounded: bool = True, settle: float | None = 1.0, **values: float) -> dict:
    row = {'entrant': entrant, 'bounded': bounded, 'settle_time': settle}
    return row | {c: values.get(c, 0.0) for c in CRITERIA if c != 'settle_time'}


def test_the_weights_make_a_score_of_one_for_a_perfect_entrant():
    """Bounded everywhere, settled at once, no error, no torque: every weight earned, 1 in all."""
    assert sum(WEIGHTS.values()) == pytest.approx(1.0)
    card = scorecard([_row('ideal', settle=0.0), _row('ideal', settle=0.0)], duration=5.0)
    assert card['ideal']['score'] == pytest.approx(1.0) and card['ideal']['robustness'] == 1.0


def test_an_entrant_that_never_settles_earns_only_its_robustness():
    """A small torque that does not track is worth nothing; half the cases bounded: half the weight."""
    card = scorecard([_row('lazy', settle=None), _row('lazy', bounded=False, settle=None)], duration=5.0)
    assert card['lazy']['score'] == pytest.approx(0.5 * WEIGHTS['bounded'])


def test_each_criterion_earns_in_proportion_to_its_norm():
    """One settled case at half of every norm: half of every weight but the bounded one."""
    half = {c: 0.5 * (NORMS[c] or 4.0) for c in CRITERIA}
    card = scorecard([_row('half', **{k: v for k, v in half.items() if k != 'settle_time'},
                           settle=half['settle_time'])], duration=4.0)
    expect = WEIGHTS['bounded'] + sum(0.5 * WEIGHTS[c] for c in CRITERIA)
    assert card['half']['score'] == pytest.approx(expect)


def test_the_model_error_case_changes_the_plant_only():
    """a1, a2 of the plant 5 % larger; the controller keeps the model it assumes."""
    nominal = case_config(CONFIG, law='tvlqr', changes={})
    cfg = case_config(CONFIG, law='tvlqr', changes={'model_error': 0.05})
    a, a0 = cfg.plant['model_parameters'], nominal.model().params
    assert a[0] == pytest.approx(1.05 * a0[0]) and a[1] == pytest.approx(1.05 * a0[1])
    assert a[2:] == list(a0[2:])
    assert cfg.controller == nominal.controller and cfg.controller['law'] == 'tvlqr'


@pytest.mark.nodes
def test_a_scorecard_of_tvlqr_and_the_example_through_the_nodes(tmp_path):
    """Two entrants, two cases of 1 s: every run analysed from its bag, the external one by its name."""
    out = tmp_path / 'score'
    done = subprocess.run([sys.executable, '-m', 'uaman_tools.cli', 'score', str(CONFIG), '--laws', 'tvlqr',
                           '--cases', 'nominal,torque limit 2 N m', '--duration', '1', '--out', str(out),
                           '--controller-cmd', f'{sys.executable} {EXAMPLE}'],
                          capture_output=True, text=True, timeout=600, stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stdout + done.stderr
    doc = json.loads((out / 'scorecard.json').read_text())
    runs = {(r['entrant'], r['case']): r for r in doc['rows']}
    assert set(runs) == {(e, c) for e in ('tvlqr', 'external (pd_controller)')
                         for c in ('nominal', 'torque limit 2 N m')}
    assert all(r['run_ok'] for r in runs.values()), runs
    # the actuator saturates: no applied torque above the limit, which tvlqr's nominal peak passes
    assert runs['tvlqr', 'nominal']['peak_torque'] > 2.0
    assert runs['tvlqr', 'torque limit 2 N m']['peak_torque'] == pytest.approx(2.0, abs=1e-12)
    assert set(doc['scorecard']) == {'tvlqr', 'external (pd_controller)'}
    assert 'weights: bounded 0.4' in done.stdout and 'external (pd_controller)' in done.stdout


def test_an_unknown_law_or_case_is_refused_in_one_line(tmp_path):
    """Exit 2 before any run."""
    for args, says in ((['--laws', 'pid'], "unknown law 'pid'"),
                       (['--cases', 'windy'], "unknown case 'windy'")):
        done = subprocess.run([sys.executable, '-m', 'uaman_tools.cli', 'score', str(CONFIG), *args,
                               '--out', str(tmp_path / 'x')], capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and says in done.stderr, done.stderr
