"""An external controller in the loop (docs/contract.md): any node, by name or by command."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')

from uaman_bags import read_bag  # noqa: E402

pytestmark = pytest.mark.nodes
ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / 'examples' / 'pd_controller.py'
CONFIG = ROOT / 'config' / 'acrobot.yaml'


def _uaman(*args: str, timeout: float = 400) -> subprocess.CompletedProcess:
    """``uaman ARGS`` as a user runs it; its exit code and output."""
    return subprocess.run([sys.executable, '-m', 'uaman_tools.cli', *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


def _errors(bag: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return times (s), errors q_r - q (N, 2) of every state in the bag, and applied - sent torque (N m).

    The torque applied over step k is the effort of state k + 1 (docs/nodes.md); the i-th torque
    answers the i-th state in lockstep.
    """
    rec = read_bag(bag)
    st, ref, torque = rec.streams['state'], rec.streams['reference'], rec.streams['torque']
    index = {int(s): i for i, s in enumerate(ref.stamp_ns)}
    rows = [index[int(s)] for s in st.stamp_ns]
    n = min(len(st) - 1, len(torque))
    applied_minus_sent = st.values[1:n + 1, 5] - torque.values[:n]
    return st.stamp_ns / 1e9, ref.values[rows, :2] - st.values[:, :2], applied_minus_sent


def _no_process_with(text: str) -> list[str]:
    """Command lines of live processes that hold ``text`` (none: nothing was left behind)."""
    found = []
    for d in Path('/proc').iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
                state = (d / 'stat').read_text().rsplit(')', 1)[1].split()[0]
            except OSError:
                continue
            if text in cmd and state != 'Z':
                found.append(cmd)
    return found


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_the_example_controller_closes_the_loop_through_its_command(tmp_path, domain, mode):
    """Run examples/pd_controller.py by --controller-cmd: its torques are the run's, analysed as its own."""
    out = tmp_path / 'run'
    done = _uaman('run', str(CONFIG), '--mode', mode, '--duration', '3', '--domain', str(domain),
                  '--out', str(out), '--controller-cmd', f'{sys.executable} {EXAMPLE}')
    assert done.returncode == 0, done.stdout + done.stderr
    assert "the controller command's node is 'pd_controller'" in done.stdout
    run = json.loads((out / 'run.json').read_text())
    assert run['controller'] == 'external pd_controller' and run['ok']
    assert not run['recorder']['stray_messages'] and not run['recorder']['missing_nodes']
    assert (out / 'external_controller.log').exists()
    config = read_bag(out / 'bag').config
    assert config['controller'] == 'external pd_controller'
    assert config['run']['duration'] == 3.0  # the run's --duration, not the config's 10 s
    assert config['external_controller']['command'].endswith('pd_controller.py')
    assert 'controller' not in config['nodes']  # uaman's controller did not run
    t, e, applied_minus_sent = _errors(out / 'bag')
    # the example's claim: q2 follows its reference, q1 is not controlled and falls off the orbit
    assert np.abs(e[t > 0.5, 1]).max() < 0.05
    assert np.abs(e[:, 0]).max() > 0.5
    if mode == 'lockstep':
        assert len(applied_minus_sent) == 3000 and np.all(applied_minus_sent == 0.0)
    analysed = _uaman('analyze', str(out / 'bag'), '--quiet')
    assert analysed.returncode == 0, analysed.stderr
    metrics = json.loads((out / 'analysis' / 'metrics.json').read_text())
    assert metrics['controller'] == 'external (pd_controller)'
    assert metrics['label'] == 'run (external pd_controller)'  # a bag called bag: its run's name
    assert metrics['parameters']['controller']['node'] == 'pd_controller'
    assert metrics['parameters']['controller']['parameters']['kp'] == 4.0
    assert 'paper' not in analysed.stdout  # the config's law never ran


def test_the_example_takes_its_gains_set_at_run_time(domain):
    """The example (no uaman import, at most 60 lines) takes kp and kd set at run time."""
    import importlib.util

    import rclpy
    from rclpy.parameter import Parameter
    text = EXAMPLE.read_text()
    assert not [line for line in text.splitlines() if line.startswith(('import', 'from')) and 'uaman' in line]
    assert len(text.splitlines()) <= 60
    spec = importlib.util.spec_from_file_location('pd_controller', EXAMPLE)
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)  # (its main runs under __name__ == '__main__' only)
    rclpy.init(domain_id=domain)  # the example's node is on the default context
    try:
        node = example.PDController()
        results = node.set_parameters([Parameter('kp', value=1.5), Parameter('kd', value=0.1)])
        assert all(r.successful for r in results)
        assert (node.kp, node.kd) == (1.5, 0.1)  # the values its on_state uses
        node.destroy_node()
    finally:
        rclpy.shutdown()


def test_a_controller_the_user_started_is_taken_by_name_without_a_wait(tmp_path, domain):
    """A node named my_controller, already running, is the run's controller with --controller."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    user = subprocess.Popen([sys.executable, str(EXAMPLE), '--ros-args', '-r', '__node:=my_controller'],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = tmp_path / 'run'
        with socket.socket() as free:
            free.bind(('127.0.0.1', 0))
            port = free.getsockname()[1]
        done = _uaman('run', str(CONFIG), '--duration', '2', '--domain', str(domain), '--out', str(out),
                      '--controller', 'my_controller', '--view', str(port))
    finally:
        user.terminate()
        user.wait(10)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "controller 'my_controller' found" in (out / 'plant.log').read_text()
    recorder = (out / 'recorder.log').read_text()
    assert 'no parameters from' not in recorder  # it waited for no node called controller
    run = json.loads((out / 'run.json').read_text())
    assert run['plant']['torque_source'] == 'my_controller' and not run['plant']['stray_torque_publishers']
    assert run['plant']['torques_received'] >= 2000 and run['plant']['rejected_torques'] == 0
    assert read_bag(out / 'bag').config['controller'] == 'external my_controller'
    # the view serves the external controller's parameters: its own two, none of uaman's
    assert 'parameters of /my_controller: 2 served; of the run-time ones not declared there: ' \
        in (out / 'view.log').read_text()


@pytest.mark.parametrize('args, says', [
    (['--controller', 'plant'], "the name of one of uaman's nodes"),
    (['--controller', '9lives'], 'is not a ROS 2 node name'),
    (['--controller', 'mine', '--composed'], 'not with --controller'),
    (['--controller', 'mine', '--only', 'plant,controller'], 'leave controller out of only'),
    (['--controller-cmd', '/nonexistent/controller'], "cannot start '/nonexistent/controller'"),
    (['--controller-cmd', ''], 'the command is empty'),
])
def test_a_controller_option_that_cannot_work_is_refused_in_one_line(tmp_path, args, says):
    """Refused before any node starts: exit 2, one line that says why."""
    done = _uaman('run', str(CONFIG), '--duration', '1', '--out', str(tmp_path / 'run'), *args, timeout=60)
    assert done.returncode == 2, done.stdout + done.stderr
    assert says in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr


def test_a_controller_command_that_exits_at_once_fails_the_run_in_one_line(tmp_path, domain):
    """The command's exit code and last words; no process left behind, run.json written."""
    out = tmp_path / 'run'
    marker = f'uaman-test-exits-{domain}-{time.monotonic_ns()}'
    cmd = f"{sys.executable} -c \"import sys; print('no gains for {marker}'); sys.exit(3)\""
    done = _uaman('run', str(CONFIG), '--duration', '1', '--domain', str(domain), '--out', str(out),
                  '--controller-cmd', cmd, timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    run = json.loads((out / 'run.json').read_text())
    assert run['failed'] == ['controller']
    assert 'exited with code 3 before any node of it published /torque' in run['messages'][0]
    assert f'no gains for {marker}' in run['messages'][0]
    assert not _no_process_with(marker)


def test_a_named_controller_whose_command_dies_fails_the_run_and_the_bag_is_closed(tmp_path, domain):
    """With --controller NAME the nodes start at once; the command's death ends the run cleanly."""
    out = tmp_path / 'run'
    cmd = f'{sys.executable} -c "import time; time.sleep(10); raise SystemExit(4)"'  # the nodes are up
    done = _uaman('run', str(CONFIG), '--duration', '1', '--domain', str(domain), '--out', str(out),
                  '--controller', 'never_there', '--controller-cmd', cmd, timeout=120)
    assert done.returncode == 1, done.stdout + done.stderr
    run = json.loads((out / 'run.json').read_text())
    assert 'controller' in run['failed']
    assert any("the external controller 'never_there' (its command) died during the run (exit code 4)" in m
               for m in run['messages'])
    assert json.loads((out / 'recorder_stats.json').read_text())['bag'] == str(out / 'bag')
    assert (out / 'bag' / 'metadata.yaml').exists()  # closed
