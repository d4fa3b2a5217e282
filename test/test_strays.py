"""Strays on the run's domain: a stream is taken from its owner's endpoint only (issue 17, items 1-4, 6).

Lockstep where the cause must be exact (the plant's states equal the offline
run's although a stray talked), real time where the watchdog matters.
"""

import contextlib
import json
import math
import os
import re
import signal
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from uaman_config.config import load_config  # noqa: E402
from uaman_ros.messages import MAX_JUMP  # noqa: E402
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, QOS_STREAM, joint_state, stamp_ns  # noqa: E402
from uaman_bags.analyze import analyze  # noqa: E402
from uaman_bags import read_bag  # noqa: E402
from uaman_tools.runner import NODE_MODULES  # noqa: E402
from uaman_tools.verdict import RunReport, check_recording  # noqa: E402
from uaman_studies.simulate import simulate  # noqa: E402
from support.waiting import pid_of, run_in_thread, started, wait_for  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parents[1] / 'config'
NAMES = JOINT_NAMES['acrobot']


STRAY_RUN = 8.0
"""Simulated s of a stray run: a lockstep run ends in less wall time, and the stray, started once the
run has, must be discovered before then (4 s ended within one participant announcement, ~3 s)."""


@contextlib.contextmanager
def _beside_a_run(domain, tmp_path, cfg, *, name: str, mode: str = 'lockstep', duration: float = STRAY_RUN,
                  start_wait: float = 60.0):
    """Start cfg's run in a thread; once its plant has started, yield (stray, the run's thread, its box).

    stray is a node named ``name`` on the run's domain, destroyed on leaving;
    the run is then joined (up to 120 s) and its report is box['report'].
    """
    th, box = run_in_thread(cfg=cfg, out=tmp_path, mode=mode, duration=duration, domain=domain,
                            log=lambda *a: None)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        assert wait_for(lambda: started(tmp_path / 'plant.log'), start_wait)
        stray = rclpy.create_node(name, context=ctx)
        yield stray, th, box
        stray.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    th.join(120.0)


def _stray_run(domain, tmp_path, *, name: str, topic: str, make, subscribers: int,
               duration: float = STRAY_RUN):
    """Run acrobot_tvlqr in lockstep with a stray; return the run's report and the stray's count.

    Node ``name`` publishes ``make(latest state)`` on ``topic`` for 1 s at
    about 1 kHz during the run.
    """
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    sent = 0
    with _beside_a_run(domain, tmp_path, cfg, name=name, duration=duration) as (stray, th, box):
        latest = []
        stray.create_subscription(JointState, 'state', lambda m: latest.append(m), QOS_STREAM)
        msg_type = Float64 if topic == 'torque' else JointState
        pub = stray.create_publisher(msg_type, topic, QOS_REFERENCE if topic == 'reference' else QOS_STREAM)
        ex = rclpy.executors.SingleThreadedExecutor(context=stray.context)
        ex.add_node(stray)
        t0 = time.monotonic()
        while (pub.get_subscription_count() < subscribers or not latest) and time.monotonic() - t0 < 20.0:
            ex.spin_once(timeout_sec=0.01)
        assert pub.get_subscription_count() >= subscribers
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0 and th.is_alive():
            ex.spin_once(timeout_sec=0.0)
            pub.publish(make(latest[-1]))
            sent += 1
            time.sleep(0.001)
    return cfg, box['report'], sent


def _assert_as_offline(cfg, rep, tmp_path, duration: float = STRAY_RUN):
    """Assert the run and the analysis of its bag equal the offline closed loop.

    The stray drove nothing, and its messages are not the run's numbers:
    every sample the bag holds equals the offline run's; a sample it cannot
    attribute is left out and said missing.
    """
    offline = simulate(cfg, duration=duration)
    n = int(round(duration / cfg.plant['dt']))
    assert rep.stats['steps'] == n and rep.stats['diverged'] is None
    assert np.abs(np.array(rep.stats['final_state']) - offline.x[n]).max() <= 1e-12
    a = analyze([rep.bag], out=tmp_path / 'analysis')[0]
    left_out = sum(a.metrics['stray_messages'].values())
    assert not a.metrics['diverged'] and left_out > 0
    ks = np.rint(a.trace.t / cfg.plant['dt']).astype(int)
    assert ks[0] == 0 and ks[-1] == n
    missing = n + 1 - ks.size
    assert a.metrics['timing']['missing_samples'] == missing <= left_out
    assert np.abs(a.trace.x - offline.x[ks]).max() <= 1e-12
    assert np.nanmax(np.abs(a.trace.u - offline.u[ks])) <= 1e-12
    return missing


def test_a_stray_state_publisher_cannot_drive_the_arm(domain, tmp_path):
    """A stray state publisher cannot drive the arm."""
    # well-formed states one step ahead of the plant's, 0.3 rad off: on main the controller took
    # them as the newest and the plant's own k + 1 as a repeat (the arm left the offline run)
    def make(last):
        k = stamp_ns(last) // 1_000_000 + 1
        return joint_state(NAMES, k * 1_000_000, [last.position[0] + 0.3, last.position[1]],
                           list(last.velocity), list(last.effort))
    # subscribers: controller, trajectory, recorder and the stray's own
    cfg, rep, sent = _stray_run(domain, tmp_path, name='stray', topic='state', make=make, subscribers=4)
    assert sent > 50
    _assert_as_offline(cfg, rep, tmp_path)
    assert rep.ok, rep.messages  # lockstep: the plant sent the unanswered state again, no watchdog
    assert any('more messages than the plant published' in m for m in rep.messages)
    assert not any('misses -' in m for m in rep.messages)  # item 6: never a negative count
    for node in ('controller', 'trajectory'):
        assert 'publishes on /state too' in (tmp_path / f'{node}.log').read_text()


@pytest.mark.parametrize('name,value', [('controller', 2.0), ('stray', math.nan)])
def test_a_stray_named_controller_cannot_drive_the_arm(domain, tmp_path, name, value):
    """A stray named controller cannot drive the arm."""
    # on main the torque pin compared node names: a stray called `controller` drove the arm; a
    # stray's NaN torques (refused by the plant) made `uaman analyze` say "diverged (non-finite torque)"
    cfg, rep, sent = _stray_run(domain, tmp_path, name=name, topic='torque',
                                make=lambda last: Float64(data=value), subscribers=2)
    assert sent > 50
    _assert_as_offline(cfg, rep, tmp_path)
    assert rep.stats['rejected'].get('rejected_torque_unpinned', 0) > 0
    assert rep.stats['torque_source'] == 'controller'
    applied = read_bag(rep.bag).streams['state'].values[:, 4 + 1]  # effort of q2, the actuated joint
    assert not np.any(applied == value)


def test_a_stray_trajectory_with_a_far_future_stamp_cannot_end_control(domain, tmp_path):
    """A stray trajectory with a far future stamp cannot end control."""
    # one far-future sample (1e6 s) from a node named as the trajectory node: on main every later
    # real sample was `stamp_backwards`, the arm uncontrolled
    far = joint_state(NAMES, 10**15, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
    cfg, rep, sent = _stray_run(domain, tmp_path, name='trajectory', topic='reference',
                                make=lambda last: far, subscribers=2)
    assert sent > 50
    _assert_as_offline(cfg, rep, tmp_path)
    assert rep.ok, rep.messages


@pytest.fixture
def owners(ros):
    """Return a context with nodes named as the owners of state and reference (their endpoints pinned)."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', 'trajectory:duration:=5.0', '-p', 'trajectory:lookahead:=10'])
    plant, traj = rclpy.create_node('plant', context=ctx), rclpy.create_node('trajectory', context=ctx)
    pubs = [plant.create_publisher(JointState, 'state', QOS_STREAM),
            traj.create_publisher(JointState, 'reference', QOS_REFERENCE)]
    yield ctx, ex
    del pubs
    plant.destroy_node()
    traj.destroy_node()


def _msg(k: int):
    return joint_state(NAMES, k * 1_000_000, [0.3, 2.5], [0.0, 0.0], [0.0, 0.0])


class _Sink:
    def __init__(self):
        self.sent = []

    def publish(self, msg):
        self.sent.append(msg)


def test_a_far_future_reference_does_not_move_the_latest(owners):
    """A far future reference does not move the latest."""
    from uaman_ros.controller_node import ControllerNode
    ctx, _ = owners
    ctl = ControllerNode(context=ctx)
    ctl.pub, ctl.pub_switch = _Sink(), _Sink()
    for k in range(3):
        ctl.on_reference(_msg(k))
    ctl.on_state(_msg(0))  # control has begun (before it, a restarted controller's window: no jump check)
    ctl.on_reference(_msg(10**9))  # 1e6 s ahead
    assert ctl.last_ref_k == 2 and ctl.rejected.counts['rejected_reference_stamp_jump'] == 1
    ctl.on_reference(_msg(3))  # the real next sample is taken
    ctl.on_state(_msg(3))
    assert ctl.last_ref_k == 3 and len(ctl.pub.sent) == 2
    ctl.destroy_node()


def test_after_a_gap_the_controller_resumes_though_its_latest_step_waits_for_a_reference(owners):
    """After a real gap, states held for their reference are not refused again as jumps.

    A CI run of the SIGSTOP test never gave torque again: the controller's latest step stays
    until it controls a state, every state after the gap was compared with it again and every
    other one refused (and every other reference sample), so no state met its sample.
    """
    from uaman_ros.controller_node import ControllerNode
    ctx, _ = owners
    ctl = ControllerNode(context=ctx)
    ctl.pub, ctl.pub_switch = _Sink(), _Sink()
    for k in range(3):
        ctl.on_reference(_msg(k))
    ctl.on_state(_msg(0))
    gap = MAX_JUMP + 500
    for k in range(gap, gap + 4):  # the plant's states after the gap, before their reference samples
        ctl.on_state(_msg(k))
    for k in range(gap, gap + 6):  # then the trajectory's samples, resynchronised too
        ctl.on_reference(_msg(k))
    ctl.on_state(_msg(gap + 4))
    ctl.on_state(_msg(gap + 5))
    assert ctl.last_k == gap + 5 and len(ctl.pub.sent) >= 3
    assert ctl.rejected.counts['rejected_state_stamp_jump'] == 1
    assert ctl.rejected.counts['rejected_reference_stamp_jump'] == 1
    ctl.destroy_node()


def test_a_real_gap_in_the_plants_clock_is_resynchronised(owners):
    """A real gap in the plants clock is resynchronised."""
    from uaman_ros.trajectory_node import TrajectoryNode
    ctx, _ = owners
    traj = TrajectoryNode(context=ctx)
    traj.pub = _Sink()
    traj.on_state(_msg(5))
    k = 5 + MAX_JUMP + 500  # the plant stopped for 1.5 s and went on
    traj.on_state(_msg(k))
    assert traj.last_state_k == 5 and traj.rejected.counts['rejected_state_stamp_jump'] == 1
    traj.on_state(_msg(k + 1))  # continues from the jump: the plant's clock, resynchronised
    assert traj.last_state_k == k + 1 and traj.rejected.resynced['state'] == 1
    assert traj.next_k == k + 2 + traj.lookahead
    values = {v.key: v.value for v in traj.diagnostics.status().values}
    assert values['resynced_state'] == '1'
    traj.destroy_node()


def test_a_stopped_plant_is_resynchronised_and_the_run_does_not_say_ok(domain, tmp_path):
    """A stopped plant is resynchronised and the run does not say ok."""
    # real time: the plant SIGSTOPped for 1.5 s. On main the trajectory node refused every later
    # state (stamp jump), the arm ran uncontrolled to the end, and the run said "run ok"
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    cfg = cfg.with_overrides('plant', position_bound=0.0, velocity_bound=0.0)
    th, box = run_in_thread(cfg=cfg, out=tmp_path, mode='realtime', duration=6.0, domain=domain,
                            log=lambda *a: None)
    assert wait_for(lambda: started(tmp_path / 'plant.log'), 60.0)
    time.sleep(1.0)
    pid = pid_of(NODE_MODULES['plant'], tmp_path)
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)
    time.sleep(1.5)
    os.kill(pid, signal.SIGCONT)
    th.join(120.0)
    rep = box['report']
    assert not rep.ok and 'control' in rep.failed
    assert any('not controlled for' in m and 'loop stopped' in m for m in rep.messages), rep.messages
    assert rep.stats['gaps']['count'] >= 1 and rep.stats['gaps']['longest_s'] >= 1.0
    plant_log = (tmp_path / 'plant.log').read_text()
    # controlled again after the SIGSTOP's gap (the first of 1 s or more; a loaded machine may add
    # short gaps of its own after it, as one of 0.103 s did at the end of a run)
    long_gap = re.search(r'the loop stopped for (?:[1-9]\d*)\.\d+ s', plant_log)
    assert long_gap is not None, plant_log
    assert 'torque resumed' in plant_log[long_gap.end():]
    traj = read_bag(rep.bag).diagnostics['uaman/trajectory']['values']
    assert int(traj['resynced_state']) >= 1
    assert int(traj['latest_state']) >= 5000  # it followed the plant to the end


def test_extra_state_messages_never_give_a_negative_miss_count(tmp_path):
    """Extra state messages never give a negative miss count."""
    stats = tmp_path / 'recorder.json'
    stats.write_text(json.dumps({'counts': {'/state': 6541, '/clock': 5189}}))
    rep = RunReport(ok=True, out=tmp_path, mode='lockstep',
                    stats={'states_published': 5189, 'resent_states': 0})
    check_recording(rep, stats, lockstep=True)
    assert 'recorder' not in rep.failed
    assert not any('-' in m.split('misses')[-1] for m in rep.messages if 'misses' in m)
    assert any('1352 more than 5189 on /state' in m for m in rep.messages)
    stats.write_text(json.dumps({'counts': {'/state': 5000, '/clock': 5000}}))  # a real loss still fails
    rep = RunReport(ok=True, out=tmp_path, mode='lockstep',
                    stats={'states_published': 5189, 'resent_states': 0})
    check_recording(rep, stats, lockstep=True)
    assert 'recorder' in rep.failed and any('misses 189 of 5189 /state' in m for m in rep.messages)


FLOOD = 1.234567  # N m: no torque the controller sends is exactly this


def test_a_stray_torque_flood_neither_drives_the_arm_nor_ends_ok(domain, tmp_path):
    """A stray torque flood neither drives the arm nor ends ok."""
    # item 4: a stray flooding torque (paced for 9 kHz; what the machine gives it) in real time. The
    # guarantees, not timings: the flood's torque is never applied, its torques are refused, and since
    # the arm was not controlled meanwhile (the watchdog's safe torque) the run fails ("control") and says why
    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    cfg = cfg.with_overrides('plant', position_bound=0.0, velocity_bound=0.0)
    # 20 s: the flood must come while the plant runs, however long a loaded machine takes to match it
    sent, flood_s, during = 0, 0.0, False
    # start_wait 120 s: the gains, on a loaded machine
    with _beside_a_run(domain, tmp_path, cfg, name='stray', mode='realtime', duration=20.0,
                       start_wait=120.0) as (stray, th, box):
        time.sleep(1.0)
        pub = stray.create_publisher(Float64, 'torque', QOS_STREAM)
        assert wait_for(lambda: pub.get_subscription_count() >= 2, 20.0)  # plant and recorder matched
        raw = serialize_message(Float64(data=FLOOD))  # no conversion per message: the fastest rclpy sends
        t0 = time.monotonic()
        # 1 s, and at least 500 torques (at most 5 s): a starved stray may be stalled for seconds
        while (time.monotonic() - t0 < 1.0 or sent < 500) and time.monotonic() - t0 < 5.0 and th.is_alive():
            target = t0 + sent / 9000.0  # at most 9 kHz, as fast as this process can up to that
            while time.monotonic() < target:
                pass
            pub.publish(raw)
            sent += 1
        flood_s = time.monotonic() - t0
        during = 'run complete' not in (tmp_path / 'plant.log').read_text()
    rep = box['report']
    print(f'flood: {sent} torques in {flood_s:.3f} s ({sent / max(flood_s, 1e-9):.0f} Hz)')
    assert sent > 50  # the rate is what this (busy) machine gives the stray: printed, not asserted
    assert during, 'the flood ended after the plant had finished: it tested nothing'
    assert not rep.ok and 'control' in rep.failed, rep.messages
    assert any('not controlled for' in m for m in rep.messages), rep.messages
    assert rep.stats['rejected'].get('rejected_torque_unpinned', 0) > 0
    assert rep.stats['torque_source'] == 'controller'
    rec = read_bag(rep.bag)
    applied = rec.streams['state'].values[:, 4 + 1]  # effort of the actuated joint (Acrobot: q2)
    assert not np.any(applied == FLOOD)  # never the stray's torque
    assert rec.counts.get('/torque', 0) > sent // 2  # the recorder took the flood (and marked it)
    a = analyze([rep.bag], out=tmp_path / 'analysis')[0]
    assert a.metrics['stray_messages'].get('torque', 0) > 0
    assert a.metrics['rejected_messages'].get('plant/torque_unpinned', 0) > 0


def test_a_strays_diagnostics_never_become_the_runs(domain, tmp_path):
    """A stray's DiagnosticArray (uaman/controller: 999999 rejected, a law change) is left out, said.

    Issue 24, item 2: analyze took /diagnostics from any node.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    cfg = load_config(CONFIG / 'acrobot_tvlqr.yaml')
    sent = 0
    with _beside_a_run(domain, tmp_path, cfg, name='diagnostician') as (stray, th, box):
        pub = stray.create_publisher(DiagnosticArray, '/diagnostics', 10)
        forged = [KeyValue(key='rejected_state_malformed', value='999999'),
                  KeyValue(key='law_changes', value='1500:law=paper')]
        fake = DiagnosticArray(status=[DiagnosticStatus(name='uaman/controller', level=DiagnosticStatus.WARN,
                                                        message='forged', values=forged)])
        t0 = time.monotonic()
        while pub.get_subscription_count() < 1 and time.monotonic() - t0 < 20.0:
            time.sleep(0.01)
        while th.is_alive() and time.monotonic() - t0 < 60.0:
            pub.publish(fake)
            sent += 1
            time.sleep(0.05)
    report = box['report']
    assert report.ok, report.messages
    assert sent > 10
    [a] = analyze([report.bag], out=tmp_path / 'analysis')
    m = a.metrics
    assert 'uaman/controller/state_malformed' not in m['rejected_messages']
    assert m['law_changes'] == [] and m['stray_messages'].get('/diagnostics', 0) > 0
    assert m['controller'] == 'tvlqr'
