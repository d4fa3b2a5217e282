import json
from pathlib import Path

import pytest
import yaml

from uaman_config.config import load_config
from uaman_tools.launch_plan import launch_plan, stop_chain

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config' / 'acrobot_tvlqr.yaml'


def _params(spec) -> dict:
    (path,) = spec.parameters
    return {name: s['ros__parameters'] for name, s in yaml.safe_load(Path(path).read_text()).items()}


def test_the_launch_starts_what_uaman_run_starts(tmp_path):
    """The launch starts what uaman run starts."""
    specs, out = launch_plan(config=CONFIG, mode='lockstep', out=str(tmp_path / 'run'))
    assert [s.name for s in specs] == ['recorder', 'trajectory', 'controller', 'plant']
    assert [s.executable for s in specs] == [s.name for s in specs]
    assert len({s.parameters for s in specs}) == 1
    p = _params(specs[0])
    cfg = load_config(CONFIG)
    # the plant runs the config's duration and waits for the recorder
    assert p['plant']['duration'] == cfg.run['duration'] and p['plant']['mode'] == 'lockstep'
    assert 'recorder' in p['plant']['wait_for'].split(',')
    # the recorder knows the run section (divergence bound) and the config
    assert json.loads(p['recorder']['run']) == cfg.run
    assert p['recorder']['source'] == str(CONFIG)
    assert p['recorder']['bag'] == str(out / 'bag') and p['recorder']['storage'] == 'mcap'
    assert p['trajectory']['use_sim_time'] and p['controller']['use_sim_time']
    assert not p['plant']['use_sim_time']


@pytest.mark.parametrize(('only', 'record', 'names'), [
    ('controller,trajectory', True, ['trajectory', 'controller']),
    ('plant', True, ['recorder', 'plant']),
    ('plant', False, ['plant']),
    ('controller,recorder', True, ['recorder', 'controller']),
    ('all', False, ['trajectory', 'controller', 'plant']),
])
def test_a_subset_for_another_host(tmp_path, only, record, names):
    """A subset for another host."""
    specs, _ = launch_plan(config=CONFIG, mode='realtime', only=only, record=record, out=str(tmp_path))
    assert [s.name for s in specs] == names
    p = _params(specs[0])
    assert p['plant']['mode'] == 'realtime'
    assert ('recorder' in p['plant']['wait_for'].split(',')) == ('recorder' in names)


def test_markers_on_the_config_and_refusals(tmp_path):
    """Markers on the config and refusals."""
    specs, _ = launch_plan(config=CONFIG, markers=True, record=False, out=str(tmp_path / 'a'))
    assert specs[-1].name == 'markers' and specs[-1].parameters == (str(CONFIG),)
    with pytest.raises(ValueError, match='mode must be'):
        launch_plan(config=CONFIG, mode='fast', out=str(tmp_path / 'b'))
    with pytest.raises(ValueError, match='unknown nodes'):
        launch_plan(config=CONFIG, only='plant,simulator', out=str(tmp_path / 'c'))
    with pytest.raises(ValueError, match='storage'):
        launch_plan(config=CONFIG, storage='csv', out=str(tmp_path / 'd'))


@pytest.mark.parametrize('domain', [-1, 233, 1000])
def test_run_refuses_a_domain_out_of_range(tmp_path, domain):
    """Run refuses a domain out of range."""
    from uaman_tools.runner import run
    with pytest.raises(ValueError, match='ROS_DOMAIN_ID in 0..232'):
        run(load_config(CONFIG), out=tmp_path / 'run', domain=domain, log=lambda *a: None)
    assert not (tmp_path / 'run').exists()  # refused before anything is written


@pytest.mark.parametrize(('names', 'chain'), [
    (['recorder', 'trajectory', 'controller', 'plant'],
     [('plant', 'controller'), ('controller', 'trajectory'), ('trajectory', 'recorder'), ('recorder', None)]),
    (['trajectory', 'controller', 'plant', 'markers'],
     [('plant', 'controller'), ('controller', 'trajectory'), ('trajectory', 'markers'), ('markers', None)]),
    (['controller'], [('controller', None)]),
])
def test_the_launch_stops_its_nodes_as_uaman_run_does(names, chain):
    """The launch stops its nodes as uaman run does."""
    assert stop_chain(names) == chain
