"""``uaman study``: laws x scenarios in a process pool, tables, figure, basin."""

import json
from pathlib import Path

import pytest

from support.studies import PAPER, study_file
from uaman_tools.cli import main
from uaman_studies.study import StudyError, load_study, run_case

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def _study(tmp_path, **extra):
    sections = {'laws': {'paper': PAPER, 'tvlqr': {'law': 'tvlqr'}},
                'scenarios': {'nominal': {}, 'delay': {'plant': {'delay_steps': 1}}},
                'basin': {'direction': [1.0, 2.0], 'max': 0.4, 'tolerance': 0.1, 'duration': 2.5}}
    return study_file(tmp_path, duration=2.5, after=2.0, threshold=0.01, **{**sections, **extra})


def test_study_command_writes_tables_figure_and_basin(tmp_path, capsys):
    """Study command writes tables figure and basin."""
    out = tmp_path / 'out'
    assert main(['study', str(_study(tmp_path)), '--out', str(out), '--workers', '2']) == 0
    report = json.loads((out / 'study.json').read_text())
    cases = {(c['law'], c['scenario']): c for c in report['cases']}
    assert set(cases) == {(law, s) for law in ('paper', 'tvlqr') for s in ('nominal', 'delay')}
    assert cases['paper', 'nominal']['diverged'] and not cases['paper', 'nominal']['converged']
    assert cases['tvlqr', 'nominal']['converged'] and cases['tvlqr', 'delay']['converged']
    basin = {b['law']: b for b in report['basin']}
    assert basin['paper']['c'] < 0.1 and basin['tvlqr']['c'] >= 0.2
    assert (out / 'study.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    md = (out / 'study.md').read_text()
    assert '| tvlqr | delay | converged |' in md and 'Basin' in md
    captured = capsys.readouterr()
    assert 'uaman study: 6/6 done' in captured.err
    assert '| paper | nominal | diverged at' in captured.out


def test_a_case_is_a_pure_function_of_its_description(tmp_path):
    """A case is a pure function of its description."""
    study = load_study(_study(tmp_path))
    case = study.case('tvlqr', 'nominal', drift=[0.05, 0.1], duration=1.0)
    a, b = run_case(case), run_case(case)
    a.pop('wall_s'), b.pop('wall_s')
    assert a == b and a['drift'] == [0.05, 0.1]


def test_model_error_vertices_become_scenarios(tmp_path):
    """Model error vertices become scenarios."""
    study = load_study(_study(tmp_path, model_error_vertices=[
        {'parameters': [1, 2], 'size': 0.02, 'n_params': 5}]))
    assert 'model a1+2% a2-2%' in study.scenarios
    assert study.scenarios['model a1-2% a2+2%'] == {'controller': {'model_error': [-0.02, 0.02, 0, 0, 0]}}


@pytest.mark.parametrize('extra,match', [
    ({'lawz': {}}, 'unknown keys'),
    ({'scenarios': {'x': {'plnt': {}}}}, "scenario 'x': unknown keys"),
    ({'scenarios': {'x': {'plant': {'delay_steps': -1}}}}, "scenario 'x'.*delay_steps"),
    ({'laws': {'bad': {'law': 'tvlqr', 'r_weight': 0.0}}}, "law 'bad'.*r_weight"),
    ({'base': 'nowhere.yaml'}, 'cannot read the base config'),
])
def test_invalid_study_refused(tmp_path, extra, match):
    """A study file with unknown keys or bad values is refused with the key."""
    with pytest.raises(StudyError, match=match):
        load_study(_study(tmp_path, **extra))


@pytest.mark.parametrize('path', sorted(CONFIG.glob('study_*.yaml')), ids=lambda p: p.name)
def test_shipped_studies_load(path):
    """Every shipped study file loads, with laws, scenarios and a basin section."""
    study = load_study(path)
    assert study.laws and study.scenarios and study.basin
