"""The nodes: in-process message handling and parameters, and runs of the three processes."""

import math
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from uaman_ros.controller_node import ControllerNode  # noqa: E402
from uaman_config.config import load_config, sensor_from  # noqa: E402
from uaman_ros.ros_common import QOS_REFERENCE, QOS_STREAM, joint_state  # noqa: E402
from uaman_tools.runner import run  # noqa: E402
from uaman_studies.simulate import simulate  # noqa: E402
from support.pace import assert_keeps_pace  # noqa: E402
from support.waiting import run_in_thread, spin_until  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parents[1] / 'config'


def test_controller_answers_a_state_with_the_laws_torque(ros):
    """Controller answers a state with the laws torque."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml')])
    ctl = ControllerNode(context=ctx)
    # the streams' owners: the controller takes each stream from its owner's endpoint only
    probe = rclpy.create_node('plant', context=ctx)
    trajectory = rclpy.create_node('trajectory', context=ctx)
    got = []
    probe.create_subscription(Float64, 'torque', lambda m: got.append(m.data), QOS_STREAM)
    ref_pub = trajectory.create_publisher(JointState, 'reference', QOS_REFERENCE)
    state_pub = probe.create_publisher(JointState, 'state', QOS_STREAM)
    ex.add_node(ctl)
    ex.add_node(probe)
    ex.add_node(trajectory)
    assert spin_until(ex, lambda: ref_pub.get_subscription_count() and probe.count_publishers('torque'))
    q, dq, e = np.array([0.3, math.pi - 0.6]), np.array([0.5, -0.7]), np.array([0.2, 0.4])
    ddq_r = [-4.4328, 8.8656]
    names = ('q1', 'q2')
    # the controller subscribes to the state once it holds a reference
    assert state_pub.get_subscription_count() == 0
    ref_pub.publish(joint_state(names, 6_000_000, q - e, dq, ddq_r))
    assert spin_until(ex, lambda: state_pub.get_subscription_count())
    # state before its reference sample: the controller waits for the sample with the same stamp
    state_pub.publish(joint_state(names, 7_000_000, q, dq, [0.0, 0.0]))
    spin_until(ex, lambda: ctl.pending is not None, 2.0)
    assert not got
    ref_pub.publish(joint_state(names, 7_000_000, q - e, dq, ddq_r))
    assert spin_until(ex, lambda: got)
    assert got[0] == pytest.approx(-1.6058191085, abs=1e-10)  # spec section 3 reference value
    # a repeated stamp (the plant resends a state whose torque it did not take) gets the same
    # torque again, and the law is not stepped twice
    state_pub.publish(joint_state(names, 7_000_000, [9.0, 9.0], dq, [0.0, 0.0]))
    spin_until(ex, lambda: len(got) == 2, 2.0)
    assert ctl.counts['repeated_states'] == 1 and got == [got[0], got[0]] and ctl.counts['torques'] == 1
    ctl.destroy_node()
    probe.destroy_node()
    trajectory.destroy_node()


def test_plant_steps_once_per_torque_in_lockstep(ros):
    """Plant steps once per torque in lockstep."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', 'plant:mode:=lockstep'])
    from uaman_ros.plant_node import PlantNode
    plant = PlantNode(context=ctx)
    probe = rclpy.create_node('controller', context=ctx)  # stands in for the controller
    states = []
    probe.create_subscription(JointState, 'state', states.append, QOS_STREAM)
    pub = probe.create_publisher(Float64, 'torque', QOS_STREAM)
    ex.add_node(plant)
    ex.add_node(probe)
    assert spin_until(ex, lambda: states)
    x0 = [*states[0].position, *states[0].velocity]
    assert x0 == [0.5, math.pi - 0.2, 0.0, 0.0]
    pub.publish(Float64(data=0.25))
    assert spin_until(ex, lambda: len(states) == 2)
    # one explicit Euler step of eq. 1 with u = 0.25
    m = plant.loop.rig.plant.model
    x0 = np.array(x0)
    expect = x0 + 1e-3 * np.concatenate([x0[2:], m.accel_matrix(x0[:2], x0[2:], m.B * 0.25)])
    np.testing.assert_allclose([*states[1].position, *states[1].velocity], expect, rtol=1e-13)
    assert states[1].header.stamp.nanosec == 1_000_000 and list(states[1].effort) == [0.0, 0.25]
    pub.publish(Float64(data=math.nan))
    spin_until(ex, lambda: plant.rejected_torques, 2.0)
    assert plant.rejected_torques == 1 and plant.k == 1 and len(states) == 2
    plant.destroy_node()
    probe.destroy_node()


def test_trajectory_streams_samples_ahead_of_the_state(ros):
    """Trajectory streams samples ahead of the state."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', 'trajectory:duration:=2.0', '-p', 'trajectory:lookahead:=50'])
    from uaman_ros.trajectory_node import TrajectoryNode
    traj = TrajectoryNode(context=ctx)
    probe = rclpy.create_node('plant', context=ctx)  # the state's owner
    refs = []
    probe.create_subscription(JointState, 'reference', refs.append, QOS_REFERENCE)
    pub = probe.create_publisher(JointState, 'state', QOS_STREAM)
    ex.add_node(traj)
    ex.add_node(probe)
    assert spin_until(ex, lambda: len(refs) == 50)  # transient local: the first window
    assert spin_until(ex, lambda: pub.get_subscription_count())
    pub.publish(joint_state(('q1', 'q2'), 10_000_000, [0, 0], [0, 0], [0, 0]))
    assert spin_until(ex, lambda: len(refs) == 61)
    stamps = [r.header.stamp.nanosec for r in refs]
    assert stamps == [k * 1_000_000 for k in range(61)]
    for r, k in ((refs[0], 0), (refs[60], 60)):
        row = traj.reference.sample(k)
        assert [*r.position, *r.velocity, *r.effort] == row[:6]  # effort carries q_r''
    traj.destroy_node()
    probe.destroy_node()


def test_parameters_from_yaml_override_and_run_time(ros, tmp_path):
    """Parameters from YAML override and run time."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', 'controller:alpha:=12.5'])
    ctl = ControllerNode(context=ctx)
    ex.add_node(ctl)
    assert ctl.get_parameter('gamma').value == 30.0  # from the YAML file
    assert ctl.get_parameter('alpha').value == 12.5  # -p node:name:=value wins over the file's node section
    from rclpy.parameter_client import AsyncParameterClient
    client_node = rclpy.create_node('client', context=ctx)
    ex.add_node(client_node)
    client = AsyncParameterClient(client_node, 'controller')
    assert spin_until(ex, lambda: client.services_are_ready())

    def call(params):
        fut = client.set_parameters(params)
        assert spin_until(ex, fut.done)
        return fut.result().results

    res = call([Parameter('eta', value=2.5)])
    assert res[0].successful and ctl.law.eta == 2.5  # the law in use changed
    res = call([Parameter('eta', value=-1.0)])
    assert not res[0].successful and 'eta' in res[0].reason
    res = call([Parameter('gamma', value='fast')])
    assert not res[0].successful
    res = call([Parameter('alpha', value=7)])
    assert res[0].successful and ctl.law.alpha == 7.0  # an integer for a double: that double
    res = call([Parameter('alpha', value=12.5)])
    assert res[0].successful
    res = call([Parameter('model', value='planar')])
    assert not res[0].successful  # read-only
    assert ctl.get_parameter('eta').value == 2.5 and ctl.law.eta == 2.5
    assert ctl.get_parameter('gamma').value == 30.0 and ctl.law.gamma == 30.0
    # a law with precomputed gains: built along the node's own copy of the reference
    res = call([Parameter('law', value='tvlqr')])
    assert res[0].successful  # its gains are computed off the loop, then it takes over
    assert spin_until(ex, lambda: ctl.law.name == 'tvlqr' and not ctl.computing, 120.0)
    assert ctl.law.reference.info['kind'] == 'acrobot_orbit' and ctl.law.gains.shape[1] == 4
    res = call([Parameter('q_weights', value=[0.0, 0.0, 0.0, 0.0])])
    assert not res[0].successful and 'positive entry' in res[0].reason
    res = call([Parameter('law', value='paper')])
    assert res[0].successful and ctl.law.eta == 2.5
    client_node.destroy_node()
    ctl.destroy_node()


def test_invalid_parameter_file_is_refused_at_start(ros, tmp_path):
    """Invalid parameter file is refused at start."""
    f = tmp_path / 'bad.yaml'
    f.write_text('controller:\n  ros__parameters:\n    gamma: -4.0\n')
    ctx, ex = ros(['--ros-args', '--params-file', str(f)])
    with pytest.raises(Exception, match='gamma'):
        ControllerNode(context=ctx)


class Collector:
    """Records every state and torque message of a run, in this process."""

    def __init__(self, domain):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('collector', context=self.ctx)
        self.states, self.torques = [], []
        self.torque_sub = self.node.create_subscription(
            Float64, 'torque', lambda m: self.torques.append(m.data), QOS_STREAM)
        # subscribed to state (the plant waits for that: wait_for) only 1 s after the
        # controller's torque has matched this reader, so that no torque is missed either
        # (the writer matches the reader on its own side later: a CI run missed 101 of 1500)
        self.state_sub = None
        self._matched_at: float | None = None
        from rclpy.experimental import EventsExecutor
        self.ex = EventsExecutor(context=self.ctx)  # keeps up with a 4 kHz composed lockstep run
        self.ex.add_node(self.node)

    def _state(self, m):
        self.states.append((m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec,
                            [*m.position, *m.velocity], list(m.effort)))

    def spin_while(self, thread):
        """Spin the probe's executor while ``thread`` runs, then 50 times more."""
        while thread.is_alive():
            if self.state_sub is None and self.torque_sub.get_publisher_count():
                self._matched_at = self._matched_at or time.monotonic()
                if time.monotonic() - self._matched_at >= 1.0:
                    self.state_sub = self.node.create_subscription(JointState, 'state', self._state,
                                                                   QOS_STREAM)
            self.ex.spin_once(timeout_sec=0.01)
        for _ in range(50):
            self.ex.spin_once(timeout_sec=0.01)

    def close(self):
        """Destroy the probe node and shut its context down."""
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


IMPERFECT = {'position_noise_std': 1e-3, 'noise_seed': 7, 'velocity_filter': 50.0, 'delay_steps': 2,
             'actuator_torque_limit': 0.5}


@pytest.mark.parametrize('config,composed,plant,controller', [
    ('planar', False, {}, {}), ('planar', True, {}, {}), ('planar', False, IMPERFECT, {}),
    ('acrobot_tvlqr', False, {}, {}),
    ('acrobot_tvlqr', True, {'delay_steps': 1}, {'law': 'tvlqr_smc', 'smc_boundary_layer': 0.01}),
], ids=['processes', 'composed', 'imperfect-plant', 'tvlqr', 'tvlqr_smc-composed-delay'])
def test_lockstep_run_matches_the_offline_simulation(domain, tmp_path, config, composed, plant,
                                                     controller):
    """Lockstep run matches the offline simulation."""
    cfg = load_config(CONFIG / f'{config}.yaml').with_overrides('plant', wait_for='collector', **plant)
    cfg = cfg.with_overrides('controller', **controller)
    duration = 1.5
    col = Collector(domain)
    try:
        th, box = run_in_thread(cfg=cfg, out=tmp_path, mode='lockstep', duration=duration,
                                composed=composed, domain=domain, log=lambda *a: None)
        col.spin_while(th)
    finally:
        col.close()
    rep = box['report']
    assert rep.ok, rep.messages
    offline = simulate(cfg, duration=duration)
    n = int(round(duration / 1e-3))
    assert len(col.states) == n + 1
    stamps = np.array([s[0] for s in col.states])
    np.testing.assert_array_equal(stamps, np.arange(n + 1) * 1_000_000)
    # the state topic carries what the sensor reads; replay the same sensor offline
    sensor = sensor_from(cfg.plant)
    measured = offline.x if sensor is None else np.array([sensor.measure(x) for x in offline.x])
    x = np.array([s[1] for s in col.states])
    assert np.abs(x - measured).max() <= 1e-12
    # effort of state k + 1 is the torque applied over step k (after the actuator)
    j = cfg.model().actuated
    applied = np.array([s[2][j] for s in col.states[1:]])
    assert np.abs(applied - offline.u[:n]).max() <= 1e-12
    if not plant:
        assert np.abs(np.array(col.torques[:n]) - offline.u[:n]).max() <= 1e-12
    log = (tmp_path / f"{'composed' if composed else 'controller'}.log").read_text()
    assert 'reference_mismatches 0' in log  # a gain law's own reference equals the streamed one


def test_realtime_run_keeps_pace_with_wall_time(domain, tmp_path):
    """Realtime run keeps pace with wall time."""
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')  # a law that tracks: the run lasts
    rep = run(cfg, out=tmp_path, mode='realtime', duration=3.0, domain=domain, log=lambda *a: None)
    s = rep.stats
    # simulated time locked to wall time, the loop closed; a watchdog trip only if it recovered
    assert_keeps_pace(ok=rep.ok, failed=rep.failed, stats=s, steps=3000, messages=rep.messages,
                      plant_log=(tmp_path / 'plant.log').read_text())
    # every node's CPU over the plant's loop; for the plant, the runner's /proc readings and the
    # plant's own process_time over the same window agree (10 ms ticks, 50 ms between readings)
    assert set(rep.cpu_loop_percent) == {'plant', 'controller', 'trajectory', 'recorder'}
    assert all(c > 0 for c in rep.cpu_loop_percent.values())
    assert rep.cpu_loop_percent['plant'] == pytest.approx(s['cpu_percent'], abs=5.0)


def test_run_reports_the_node_that_failed(domain, tmp_path):
    """Run reports the node that failed."""
    # a controller that cannot start: the runner says which node failed
    bad = load_config(CONFIG / 'acrobot.yaml')
    bad.controller['gamma'] = -1.0  # bypass validation, as a broken file would
    rep = run(bad, out=tmp_path, mode='lockstep', duration=1.0, domain=domain, startup_timeout=20,
              log=lambda *a: None)
    assert not rep.ok and 'controller' in rep.failed
    log = (tmp_path / 'controller.log').read_text()
    assert 'gamma' in log and f"parameters from {tmp_path / 'params.yaml'}" in log  # key and file named
