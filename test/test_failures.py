"""Runs that meet dead nodes, a restarted controller, a diverging arm and a stray publisher."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')

from std_msgs.msg import Float64  # noqa: E402

from uaman_bags.analyze import analyze  # noqa: E402
from uaman_bags import read_bag  # noqa: E402
from uaman_config.config import load_config  # noqa: E402
from uaman_ros.ros_common import QOS_STREAM  # noqa: E402
from uaman_tools.domains import node_env  # noqa: E402
from uaman_tools.runner import NODE_MODULES, run, write_params  # noqa: E402
from support.waiting import pid_of, run_in_thread, started, wait_for  # noqa: E402

pytestmark = pytest.mark.nodes
STRAY = 0.7654321  # N m, what a stray node publishes
CONFIG = Path(__file__).resolve().parents[1] / 'config'


@pytest.mark.parametrize('victim', ['controller', 'trajectory', 'recorder'])
def test_a_node_killed_mid_run_ends_the_run_cleanly(domain, tmp_path, victim):
    """A node killed mid run ends the run cleanly."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    th, box = run_in_thread(cfg=cfg, out=tmp_path, mode='realtime', duration=20.0, domain=domain,
                            log=lambda *a: None)
    assert wait_for(lambda: started(tmp_path / 'plant.log'), 60.0)
    time.sleep(1.0)
    pid = pid_of(NODE_MODULES[victim], tmp_path)
    assert pid is not None
    t_kill = time.monotonic()
    os.kill(pid, signal.SIGKILL)
    th.join(60.0)
    assert not th.is_alive()
    rep = box['report']
    assert not rep.ok and victim in rep.failed
    assert any(f'{victim} died during the run' in m for m in rep.messages)
    assert time.monotonic() - t_kill < 30.0  # detected and stopped, not run to its end
    stopped = {n for n in ('plant', 'controller', 'trajectory', 'recorder') if n != victim}
    assert all(rep.exit_codes[n] in (0, -signal.SIGINT) for n in stopped), rep.exit_codes
    if victim == 'recorder':
        with pytest.raises(Exception, match='uaman repair'):
            read_bag(rep.bag)  # unclosed, as the README says of a killed recorder
    else:
        rec = read_bag(rep.bag)  # closed cleanly, analysable (about 1 s of real time ran)
        assert rec.closed and rec.counts['/state'] >= 100
        assert analyze([rep.bag], out=tmp_path / 'analysis')[0].metrics['samples'] >= 100


def _start(module: str, params: Path, env: dict, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', module, '--ros-args', '--params-file', str(params)],
                            env=env, stdout=open(log, 'a'), stderr=subprocess.STDOUT)


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_a_restarted_controller_is_picked_up(domain, tmp_path, mode):
    """A restarted controller is picked up."""
    # in real time the arm falls while no controller runs (seconds): no bounds, so the run goes on
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    cfg = cfg.with_overrides('plant', position_bound=0.0, velocity_bound=0.0)
    duration = 6.0
    stats = tmp_path / 'plant_stats.json'
    params = write_params(cfg, tmp_path / 'params.yaml', mode=mode, duration=duration, stats_file=stats)
    if mode == 'realtime':
        # the plant runs until stopped once the new controller's torque is in, however long a loaded
        # machine takes to start it (its gains took more than the 5 s left of a 6 s run)
        doc = yaml.safe_load(params.read_text())
        doc['plant']['ros__parameters']['duration'] = 0.0
        params.write_text(yaml.safe_dump(doc))
    env = node_env(domain)
    plant_log = tmp_path / 'plant.log'
    procs = {n: _start(NODE_MODULES[n], params, env, tmp_path / f'{n}.log')
             for n in ('trajectory', 'controller', 'plant')}
    try:
        assert wait_for(lambda: started(plant_log), 60.0)
        time.sleep(0.5 if mode == 'lockstep' else 1.0)
        procs['controller'].kill()
        procs['controller'].wait()
        procs['controller'] = _start(NODE_MODULES['controller'], params, env, tmp_path / 'controller2.log')
        if mode == 'realtime':
            # safe torque while no controller was there, then its torque again
            assert wait_for(lambda: 'torque resumed' in plant_log.read_text(), 120.0), plant_log.read_text()
            time.sleep(0.5)
            procs['plant'].send_signal(signal.SIGINT)
        assert procs['plant'].wait(120.0) == 0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(20.0)
    s = json.loads(stats.read_text())
    assert s['diverged'] is None
    assert 'torques' in (tmp_path / 'controller2.log').read_text()  # the new one ran the loop
    if mode == 'lockstep':
        assert s['steps'] == int(duration * 1000)
        assert s['resent_states'] >= 1  # the state left unanswered was sent again
    else:
        assert s['watchdog']['trips'] >= 1 and not s['stalled']
        assert s['torques_received'] > 0 and s['steps'] > 1000


def test_a_diverging_arm_ends_the_run_as_diverged(domain, tmp_path):
    """A diverging arm ends the run as diverged."""
    cfg = load_config(CONFIG / 'acrobot.yaml')  # the paper's law on the Acrobot
    rep = run(cfg, out=tmp_path, mode='lockstep', duration=10.0, domain=domain, log=lambda *a: None)
    assert rep.ok and rep.diverged is not None  # a result, not a failure
    assert 'rad' in rep.diverged['reason'] and rep.diverged['t'] < 10.0
    assert any(m.startswith(f"diverged at t = {rep.diverged['t']:.3f} s") for m in rep.messages)
    assert json.loads((tmp_path / 'run.json').read_text())['diverged'] == rep.diverged
    rec = read_bag(rep.bag)
    assert rec.diagnostics['uaman/plant']['level'] == 'ERROR'  # the plant's final word is in the bag
    m = analyze([rep.bag], out=tmp_path / 'analysis')[0].metrics
    assert m['diverged'] and m['divergence_time'] == pytest.approx(0.066)  # the offline rule, 1 rad


def test_a_stray_torque_publisher_cannot_drive_the_arm(domain, tmp_path):
    """A stray torque publisher cannot drive the arm."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    # the stray's endpoint exists before the run (matched while the nodes start), so that its
    # torques come while the plant runs also on a loaded machine
    stray = rclpy.create_node('stray', context=ctx)
    pub = stray.create_publisher(Float64, 'torque', QOS_STREAM)
    th, box = run_in_thread(cfg=cfg, out=tmp_path, mode='realtime', duration=6.0, domain=domain,
                            log=lambda *a: None)
    try:
        assert wait_for(lambda: started(tmp_path / 'plant.log'), 120.0)
        time.sleep(1.0)
        assert wait_for(lambda: pub.get_subscription_count() >= 2, 20.0)  # plant and recorder matched
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:
            pub.publish(Float64(data=STRAY))
            time.sleep(0.002)
        flood_while_running = th.is_alive()
        stray.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    th.join(60.0)
    rep = box['report']
    assert flood_while_running, 'the run ended before the stray published: nothing was tested'
    # the watchdog held the safe torque while every torque was refused: the arm was not
    # controlled, and the run says so (fails, "control"), naming the stray
    # ("pace" too where a loaded machine also stopped the loop before the arm fell)
    assert not rep.ok and 'control' in rep.failed and set(rep.failed) <= {'control', 'pace'}, rep.messages
    assert any('not controlled for' in m and 'stray' in m for m in rep.messages), rep.messages
    assert rep.stats['rejected'].get('rejected_torque_unpinned', 0) > 0
    assert rep.stats['torque_source'] == 'controller'
    rec = read_bag(rep.bag)
    applied = rec.streams['state'].values[:, 4 + 1]  # effort of the actuated joint (Acrobot: q2)
    assert not np.any(np.abs(applied - STRAY) < 1e-9)  # never the stray's torque
    m = analyze([rep.bag], out=tmp_path / 'analysis')[0].metrics
    assert m['rejected_messages'].get('plant/torque_unpinned', 0) > 0
    assert m['diagnostics']['uaman/plant']['values']['watchdog_trips'] != '0'
