"""``uaman conform``: each breach of docs/contract.md reported with its count and first step."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

pytestmark = pytest.mark.nodes
ROOT = Path(__file__).resolve().parent.parent
BROKEN = Path(__file__).resolve().parent / 'support' / 'broken_controller.py'
EXAMPLE = ROOT / 'examples' / 'pd_controller.py'
CONFIG = ROOT / 'config' / 'acrobot.yaml'
STEPS = 1000  # a run of 1 s; a repeated breach at k % 100 == 7: 10 times, first at step 7
REPEATED = (10, 7)


def _conform(tmp_path: Path, domain: int, *args: str, command: list[str], timeout: float = 300):
    out = tmp_path / 'conform'
    done = subprocess.run([sys.executable, '-m', 'uaman_tools.cli', 'conform', str(CONFIG), '--out', str(out),
                           '--domain', str(domain), *args, '--', *command],
                          capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    return done, json.loads((out / 'conform.json').read_text()) if (out / 'conform.json').exists() else None


@pytest.mark.parametrize('breach, expect, extra', [
    ('none', {}, []),
    ('type', {'torque type': (1, 0), 'no torque': (1, 0)}, []),
    ('qos', {'torque QoS': (1, 0), 'no torque': (1, 0)}, []),
    ('silent', {'no torque': (1, 0)}, []),
    ('twice', {'more than one torque per state': REPEATED}, []),
    ('nan', {'non-finite torque': (1, 500)}, []),
    ('limit', {'out-of-limit torque': REPEATED}, ['--set', 'plant.actuator_torque_limit=2.0']),
    ('early', {'torque before the first state': (5, 0)}, []),
    ('state', {"publishes the plant's or the trajectory's topics": (1, 0)}, []),
    ('dies', {'died': (1, None)}, []),
    ('restarts', {'restarted': (1, None)}, []),
    ('two', {'two nodes of its name': (1, 0)}, []),
])
def test_a_broken_controller_is_reported_with_the_right_count(tmp_path, domain, breach, expect, extra):
    """Lockstep, 1 s: the breach of each broken controller, counted from its first step, nothing else."""
    done, report = _conform(tmp_path, domain, '--mode', 'lockstep', '--duration', '1', *extra,
                            command=[sys.executable, str(BROKEN), breach])
    assert report is not None, done.stdout + done.stderr
    assert done.returncode == (0 if not expect else 1), done.stdout + done.stderr
    run = report['runs'][0]
    seen = {b['rule']: (b['count'], b['first_step']) for b in run['breaches']}
    if breach == 'two':  # and its torques are refused while both publish
        refused = ('no torque', 'torque refused while another endpoint published')
        seen = {k: v for k, v in seen.items() if k not in refused}
    if breach == 'dies':  # the step it died at, as the plant last counted
        assert 400 <= seen['died'][1] <= 501, seen
        seen['died'] = (seen['died'][0], None)
    assert seen == expect, done.stdout
    assert run['controller'] == 'broken'
    assert ('does NOT conform' in done.stdout) == bool(expect)
    # the bag of every conformance run is closed and readable
    assert (tmp_path / 'conform' / 'lockstep' / 'bag' / 'metadata.yaml').exists()


def test_the_example_conforms_in_lockstep_and_in_real_time(tmp_path, domain):
    """examples/pd_controller.py: no breach of the protocol; the real-time figures are reported."""
    done, report = _conform(tmp_path, domain, '--duration', '2', command=[sys.executable, str(EXAMPLE)])
    assert report is not None, done.stdout + done.stderr
    lockstep, realtime = report['runs']
    assert lockstep['mode'] == 'lockstep' and not lockstep['breaches'], done.stdout
    assert lockstep['figures']['steps'] == 2000
    # real time on a machine that may be busy: the timing is measured and reported, and a
    # breach there can only be one of timing, never one of the protocol
    assert {b['rule'] for b in realtime['breaches']} <= {'no torque', 'late answer'}, done.stdout
    assert realtime['figures']['torque_age_ms']['p99'] > 0
    assert 'torque age p50' in done.stdout and 'pd_controller' in done.stdout


def test_conform_without_a_command_is_refused_in_one_line(tmp_path):
    """No command after --: exit 2 and what to write."""
    done = subprocess.run([sys.executable, '-m', 'uaman_tools.cli', 'conform', str(CONFIG)],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and 'give the controller\'s command after --' in done.stderr


@pytest.mark.parametrize('type_name, reliability, expected', [
    ('std_msgs/msg/Float64', 'reliable', set()),
    ('std_msgs/msg/Float32', 'reliable', {'type'}),
    ('std_msgs/msg/Float64', 'best_effort', {'qos'}),
    ('std_msgs/msg/Float32', 'best_effort', {'type', 'qos'}),
])
def test_a_torque_writer_that_cannot_match_is_named_by_type_and_qos(type_name, reliability, expected):
    """A torque writer that cannot match the plant's (and the recorder's) reliable reader says why."""
    from types import SimpleNamespace

    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from uaman_ros.ros_common import QOS_STREAM, cannot_match
    writer = SimpleNamespace(topic_type=type_name, qos_profile=QoSProfile(
        depth=10, reliability=ReliabilityPolicy.RELIABLE if reliability == 'reliable'
        else ReliabilityPolicy.BEST_EFFORT))
    why = cannot_match(writer, type_name='std_msgs/msg/Float64', reader=QOS_STREAM)
    assert set(why) == expected
    assert why.get('type', type_name) == type_name and ('Best effort' in why['qos'] if 'qos' in why else True)
