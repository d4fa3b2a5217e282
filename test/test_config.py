import math
from pathlib import Path

import pytest
import yaml

from uaman_config.config import ConfigError, load_config, resolve

CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.mark.parametrize('path', sorted(p for p in CONFIG.glob('*.yaml')
                                        if not p.name.startswith('study_')),  # study files: test_study
                         ids=lambda p: p.name)
def test_shipped_configs_load(path):
    """Every shipped config loads, with one model for plant, controller and trajectory."""
    cfg = load_config(path)
    assert cfg.plant['model'] == cfg.controller['model'] == cfg.trajectory['model']


def test_paper_studies_as_the_paper_gives_them():
    """Paper studies as the paper gives them."""
    a = load_config(CONFIG / 'acrobot.yaml')
    assert (a.controller['gamma'], a.controller['alpha'], a.controller['eta']) == (30.0, 15.0, 1.0)
    ref0 = (0.3, math.pi - 0.6)
    drift = [a.plant['initial_position'][i] - ref0[i] for i in range(2)]
    assert drift == pytest.approx([0.2, 0.4])
    p = load_config(CONFIG / 'planar.yaml')
    assert (p.controller['gamma'], p.controller['alpha']) == (7.0, 25.0)
    assert p.plant['friction'] == [0.005, 0.005]
    assert p.run['duration'] == 10.0
    assert p.trajectory['alphas'] == []  # solved
    t = load_config(CONFIG / 'planar_table1.yaml')
    assert t.trajectory['alphas'] == [-0.3189, -0.3775, -0.6204, 0.9552]  # Table 1 as printed
    assert t.as_dict() == {**p.as_dict(), 'trajectory': {**p.trajectory, 'alphas': t.trajectory['alphas']}}


def _write(tmp_path, data):
    f = tmp_path / 'c.yaml'
    f.write_text(yaml.safe_dump(data))
    return f


@pytest.mark.parametrize('data,match', [
    ({'controler': {'ros__parameters': {}}}, "unknown section 'controler'"),
    ({'controller': {'ros__parameters': {'gama': 3.0}}}, "controller: unknown parameter 'gama'"),
    ({'controller': {'ros__parameters': {'gamma': -3.0}}}, 'gamma = -3.0 is outside'),
    ({'controller': {'ros__parameters': {'gamma': 'big'}}}, 'gamma must be a floating-point'),
    ({'plant': {'ros__parameters': {'integrator': 'leapfrog'}}}, "integrator = 'leapfrog'"),
    ({'plant': {'ros__parameters': {'friction': [0.1]}}}, 'friction must hold 2'),
    ({'/**': {'ros__parameters': {'model_parameters': [0.0043, 0.00506, 0.0338, 0.0493, 0.0379]}}},
     'Property 1'),
    ({'plant': {'gamma': 1.0}}, 'ros__parameters'),
    ({'/**': {'ros__parameters': {'gama': 3.0}}}, "/\\*\\*: unknown parameter 'gama'"),
    # a gain law's own copy of the reference must be the streamed one
    ({'trajectory': {'ros__parameters': {'q1_0': 0.25}}, 'controller': {'ros__parameters': {
        'law': 'tvlqr'}}}, "its q1_0 = 0.3 differs from the trajectory's 0.25: give q1_0 under /"),
    ({'plant': {'ros__parameters': {'integrator': 'rk4'}}, 'controller': {'ros__parameters': {
        'law': 'tvlqr_smc'}}}, "integrator = 'euler' differs from the plant's 'rk4'"),
])
def test_invalid_config_refused_with_file_and_key(tmp_path, data, match):
    """Invalid config refused with file and key."""
    f = _write(tmp_path, data)
    with pytest.raises(ConfigError, match=match) as info:
        load_config(f)
    assert str(f) in str(info.value)


def test_unphysical_allowed_when_asked(tmp_path):
    """Unphysical allowed when asked."""
    f = _write(tmp_path, {'/**': {'ros__parameters': {
        'model_parameters': [0.0043, 0.00506, 0.0338, 0.0493, 0.0379], 'allow_unphysical': True}}})
    assert load_config(f).model().a3 == 0.0338


def test_shared_keys_reach_the_nodes_that_declare_them(tmp_path):
    """Shared keys reach the nodes that declare them."""
    f = _write(tmp_path, {'/**': {'ros__parameters': {'integrator': 'rk4', 'q1_0': 0.25}},
                          'controller': {'ros__parameters': {'law': 'tvlqr'}}})
    cfg = load_config(f)
    assert cfg.plant['integrator'] == cfg.controller['integrator'] == 'rk4'
    assert cfg.trajectory['q1_0'] == cfg.controller['q1_0'] == 0.25
    assert 'q1_0' not in cfg.plant and 'integrator' not in cfg.trajectory


def test_not_yaml(tmp_path):
    """A file that is not valid YAML is refused as such."""
    f = tmp_path / 'bad.yaml'
    f.write_text('plant: [unclosed\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_config(f)


def test_overrides_are_validated():
    """An override is validated as the file is: a valid eta is taken, a negative one refused."""
    cfg = resolve({})
    assert cfg.with_overrides('controller', eta=2.0).controller['eta'] == 2.0
    with pytest.raises(ValueError, match='eta'):
        cfg.with_overrides('controller', eta=-1.0)


def test_a_markers_section_is_checked_not_kept():
    """A markers section is checked not kept."""
    from uaman_config.config import ConfigError, resolve
    cfg = resolve({'markers': {'ros__parameters': {'display_rate': 10.0, 'frame_id': 'map'}}}, 'm.yaml')
    assert 'display_rate' not in cfg.plant and 'markers' not in cfg.as_dict()
    with pytest.raises(ConfigError, match="m.yaml: markers: unknown parameter 'rate'"):
        resolve({'markers': {'ros__parameters': {'rate': 10.0}}}, 'm.yaml')
    with pytest.raises(ConfigError, match='m.yaml: markers: .*ghost_alpha'):
        resolve({'markers': {'ros__parameters': {'ghost_alpha': 2.0}}}, 'm.yaml')


def test_overrides_are_validated_as_the_file_is(tmp_path):
    """Overrides are validated as the file is."""
    from uaman_config.config import ConfigError, load_config
    f = CONFIG / 'acrobot.yaml'
    cfg = load_config(f, ['controller.eta=2.5', 'run.divergence_bound=10.0', '/**.dt=0.0005'])
    assert cfg.controller['eta'] == 2.5 and cfg.run['divergence_bound'] == 10.0
    assert cfg.plant['dt'] == cfg.controller['dt'] == 0.0005
    assert load_config(f).controller['eta'] != 2.5
    with pytest.raises(ConfigError, match="controller: unknown parameter 'gama'"):
        load_config(f, ['controller.gama=2.0'])
    with pytest.raises(ConfigError, match='eta'):
        load_config(f, ['controller.eta=-1.0'])
    with pytest.raises(ConfigError, match='expected SECTION.KEY=VALUE'):
        load_config(f, ['eta=2.0'])
    # a gain law's reference keys must still agree with the trajectory's
    with pytest.raises(ConfigError, match='q1_0'):
        load_config(CONFIG / 'acrobot_tvlqr.yaml', ['trajectory.q1_0=0.2'])


def test_the_parameter_table_derives_from_the_one_list_of_laws():
    """The parameter table derives from the one list of laws."""
    from uaman_config.params import NODES
    from uaman_control import GAIN_LAWS, LAW_KEYS, LAWS

    law = next(p for p in NODES['controller'] if p.name == 'law')
    assert law.choices == tuple(LAWS) == tuple(LAW_KEYS)
    assert GAIN_LAWS == ('tvlqr', 'tvlqr_smc')
    declared = {p.name for p in NODES['controller']}
    for name, spec in LAWS.items():
        assert set(spec.keys) <= declared, name  # every key a law takes is a controller parameter
        assert set(spec.options) <= set(spec.keys), name
