"""Across hosts: plant, trajectory and controller on three emulated hosts over DDS.

Each host is a network namespace with its own veth link on a private bridge
(uaman_tools.hosts); the nodes find each other with
ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET and talk over real UDP
(FASTDDS_BUILTIN_TRANSPORTS=UDPv4: no shared memory between the hosts), one
``uaman run --only ...`` per host, as on three machines.
"""

from pathlib import Path

import numpy as np
import pytest
import yaml

from support.hosts import hosts_unavailable, run_on_hosts
from support.pace import assert_keeps_pace

_why = hosts_unavailable()
if _why:
    pytest.skip(f'emulated hosts unavailable: {_why}', allow_module_level=True)
pytest.importorskip('rclpy')

from uaman_bags.analyze import config_of, trace_of  # noqa: E402
from uaman_bags import read_bag  # noqa: E402
from uaman_config.config import load_config  # noqa: E402
from uaman_studies.simulate import simulate  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parents[1] / 'config'
LOOKAHEAD = 500  # the trajectory node's default window


def _with_plant(config: Path, path: Path, **values) -> Path:
    """Write a copy of a config file with some plant parameters set (the same file goes to every host)."""
    raw = yaml.safe_load(config.read_text())
    raw.setdefault('plant', {}).setdefault('ros__parameters', {}).update(values)
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _assert_clean(result):
    for host, r in result.items():
        assert r.code == 0 and r.run is not None and r.run['ok'], f'{host}: exit code {r.code}\n{r.output}'


@pytest.mark.parametrize('recorder_on', ['plant', 'controller'])
def test_lockstep_across_three_hosts_equals_the_offline_run(tmp_path, recorder_on):
    """Lockstep across three hosts equals the offline run."""
    config = CONFIG / 'acrobot_tvlqr.yaml'
    if recorder_on == 'controller':
        # the plant host does not start the recorder: its plant waits for it by name
        config = _with_plant(config, tmp_path / 'acrobot_tvlqr.yaml', wait_for='recorder')
    layout = {'sim': 'plant', 'ref': 'trajectory', 'target': 'controller'}
    if recorder_on == 'controller':
        layout['target'] = 'controller,recorder'
    duration = 1.2
    result = run_on_hosts(layout, config, tmp_path, mode='lockstep', duration=duration)
    _assert_clean(result)
    bag_host = 'sim' if recorder_on == 'plant' else 'target'
    plant = result['sim'].run['plant']
    n = int(round(duration / 1e-3))
    assert plant['steps'] == n and plant['torque_source'] == 'controller'
    # every message reached the recorder on the other side of the link
    counts = result[bag_host].run['recorder']['counts']
    expect = {'/state': plant['states_published'], '/clock': n + 1, '/torque': n + 1,
              '/reference': n + 1 + LOOKAHEAD}
    assert {t: counts.get(t) for t in expect} == expect
    # the same samples as one host (and as offline) to 1e-12
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    rec = read_bag(tmp_path / bag_host / 'bag')
    tr, timing, _ = trace_of(rec, config_of(rec))
    offline = simulate(cfg, duration=duration)
    assert len(tr.t) == n + 1 and timing['missing_samples'] == 0
    np.testing.assert_array_equal(tr.t, offline.t)
    assert np.abs(tr.x - offline.x).max() <= 1e-12
    assert np.abs(tr.u[:n] - offline.u[:n]).max() <= 1e-12
    assert 'reference_mismatches 0' in (tmp_path / 'target' / 'controller.log').read_text()


def test_realtime_across_three_hosts_keeps_pace(tmp_path):
    """Realtime across three hosts keeps pace."""
    duration = 3.0
    layout = {'sim': 'plant', 'ref': 'trajectory', 'target': 'controller'}
    result = run_on_hosts(layout, CONFIG / 'acrobot_tvlqr.yaml', tmp_path, mode='realtime', duration=duration)
    _assert_clean({h: r for h, r in result.items() if h != 'sim'})
    sim = result['sim']
    assert sim.run is not None, sim.output
    s = sim.run['plant']
    assert s['torque_source'] == 'controller'
    # simulated time locked to wall time, the loop closed; a watchdog trip only if it recovered
    # (the sim host's runner then exits 1: the run failed its control check)
    assert_keeps_pace(ok=sim.run['ok'], failed=sim.run['failed'], stats=s, steps=3000,
                      messages=sim.run['messages'], plant_log=(tmp_path / 'sim' / 'plant.log').read_text())
    assert sim.code == (0 if sim.run['ok'] else 1), sim.output
    assert result['sim'].run['recorder']['counts']['/state'] == s['states_published']
