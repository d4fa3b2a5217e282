"""``uaman basin``: maps of initial errors per law, consistent with single runs and the study."""

import json
from pathlib import Path

import numpy as np
import pytest

from support.studies import PAPER, study_file
from uaman_studies.basin import basin_map, load_target
from uaman_tools.cli import main
from uaman_sim.metrics import metrics
from uaman_studies.simulate import simulate
from uaman_studies.cases import case_config
from uaman_studies.study import basin_search, load_study

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def _study(tmp_path, **extra):
    sections = {'laws': {'paper': PAPER, 'tvlqr': {'law': 'tvlqr'}}, 'scenarios': {'nominal': {}},
                'basin': {'direction': [1.0, 2.0], 'max': 0.6, 'tolerance': 0.02, 'duration': 3.0}}
    return study_file(tmp_path, duration=3.0, after=2.0, threshold=0.01, **{**sections, **extra})


def test_basin_command_writes_map_and_figure(tmp_path, capsys):
    """Basin command writes map and figure."""
    out = tmp_path / 'out'
    assert main(['basin', str(_study(tmp_path)), '--out', str(out), '--grid', '5', '--span', '0.4',
                 '0.8', '--chunk', '10', '--scheduler', 'processes', '--workers', '2']) == 0
    report = json.loads((out / 'basin.json').read_text())
    assert report['e1'] == pytest.approx(np.linspace(-0.4, 0.4, 5).tolist())
    assert report['e2'] == pytest.approx(np.linspace(-0.8, 0.8, 5).tolist())
    for law in ('paper', 'tvlqr'):
        m = report['maps'][law]
        assert np.array(m['outcome']).shape == (5, 5)
        assert sum(m['counts'].values()) == 25
    assert report['maps']['tvlqr']['outcome'][2][2] == 'settles'   # from the reference itself
    assert (out / 'basin.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'tvlqr:' in capsys.readouterr().out


@pytest.mark.parametrize('law', ['paper', 'tvlqr'])
def test_each_cell_is_the_single_run_from_that_error(tmp_path, law):
    """Each cell is the single run from that error."""
    study = load_study(_study(tmp_path))
    report = basin_map(study, grid=(3, 3), span=(0.3, 0.6), laws=[law], scheduler='processes',
                       workers=1, progress=False)
    m = report['maps'][law]
    for i, e2 in enumerate(report['e2']):
        for j, e1 in enumerate(report['e1']):
            cfg = case_config(study.case(law, 'nominal', drift=[e1, e2], duration=3.0))
            tr = simulate(cfg, duration=3.0)
            mm = metrics(tr)
            want = ('diverges' if tr.diverged else
                    'settles' if mm['settling_time_0_01'] is not None else 'bounded')
            assert m['outcome'][i][j] == want
            if want == 'settles':
                assert m['settle_s'][i][j] == pytest.approx(mm['settling_time_0_01'], abs=1e-12)


def test_study_bisection_basin_agrees_with_the_map_along_the_drift_direction(tmp_path):
    """Study bisection basin agrees with the map along the drift direction."""
    study = load_study(_study(tmp_path, laws={'tvlqr': {'law': 'tvlqr'}}))
    bis = basin_search(study, 'tvlqr')
    # cells (i, i) of a grid with span (s, 2 s) lie on the direction (1, 2): e = c (1, 2)
    report = basin_map(study, grid=(25, 25), span=(0.6, 1.2), scheduler='processes', workers=2,
                       progress=False, chunk=200)
    m = report['maps']['tvlqr']
    on_line = [(report['e1'][i], m['converged'][i][i]) for i in range(25) if report['e1'][i] >= 0]
    assert not bis['at_least']
    for c, converged in on_line:
        if c <= bis['c']:
            assert converged, c
        elif c >= bis['c_fails']:
            assert not converged, c
    assert any(c >= bis['c_fails'] for c, _ in on_line) and any(c <= bis['c'] for c, _ in on_line)


def test_a_config_file_maps_its_own_law(tmp_path):
    """A config file maps its own law."""
    study = load_target(CONFIG / 'acrobot.yaml')
    assert list(study.laws) == ['paper']
    report = basin_map(study, grid=(2, 2), span=(0.2, 0.4), duration=0.3, scheduler='processes',
                       workers=1, progress=False)
    m = report['maps']['paper']
    assert sum(m['counts'].values()) == 4
    # cell (0.2, 0.4) is the config's own start, which diverges within 0.25 s
    assert m['outcome'][1][1] == 'diverges' and m['divergence_time'][1][1] < 0.25


@pytest.mark.parametrize('kwargs, match', [({'grid': (1, 5)}, 'grid'), ({'span': (0.0, 1.0)}, 'span'),
                                           ({'laws': ['nope']}, 'no law'), ({'chunk': 0}, 'chunk')])
def test_bad_maps_refused(tmp_path, kwargs, match):
    """A bad grid, span, law or chunk size is refused with its name."""
    study = load_study(_study(tmp_path))
    with pytest.raises(ValueError, match=match):
        basin_map(study, progress=False, **kwargs)
