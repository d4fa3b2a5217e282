"""Faults and bad input: messages are refused with a reason, counted, and the loop keeps going."""

import math
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from support.plant_probes import controller_probe, plant_node  # noqa: E402

from uaman_ros.controller_node import ControllerNode  # noqa: E402
from uaman_config.config import ConfigError, resolve  # noqa: E402
from uaman_ros.messages import joint_state_row  # noqa: E402
from uaman_ros.ros_common import joint_state  # noqa: E402
from uaman_sim.loop import LOCKSTEP_RESEND  # noqa: E402
from uaman_ros.trajectory_node import MAX_JUMP, TrajectoryNode  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parents[1] / 'config'
NAMES = ('q1', 'q2')


def _msg(*, names=NAMES, k=0, position=(0.3, 2.5), velocity=(0.0, 0.0), effort=(0.0, 0.0)):
    return joint_state(names, k * 1_000_000, position, velocity, effort)


BAD = {
    'wrong_size': _msg(position=(0.3,)),
    'unknown_names': _msg(names=('a', 'b')),
    'non_finite': _msg(velocity=(math.nan, 0.0)),
}


@pytest.mark.parametrize('reason', sorted(BAD))
def test_joint_state_row_names_the_reason(reason):
    """Joint state row names the reason."""
    row, why = joint_state_row(BAD[reason], NAMES, 2)
    assert row is None and why == reason
    row, why = joint_state_row(_msg(), NAMES, 2)
    assert row == [0.3, 2.5, 0.0, 0.0, 0.0, 0.0] and why == ''


class _Sink:
    """Stands in for a publisher: keeps what would have been sent."""

    def __init__(self):
        self.sent = []

    def publish(self, msg):
        if isinstance(msg, bytes):  # the nodes publish serialized (uaman_ros.wire): torques, samples
            from rclpy.serialization import deserialize_message
            from std_msgs.msg import Float64
            msg = deserialize_message(msg, Float64 if len(msg) == 12 else JointState)
        self.sent.append(msg)


def _owners(ctx):
    """Return nodes named as the owners of state and reference, each with its publisher.

    The streams' pins (messages.StreamPin) take messages only while their
    owner's endpoint is in the graph.
    """
    from uaman_ros.ros_common import QOS_REFERENCE, QOS_STREAM
    plant, traj = rclpy.create_node('plant', context=ctx), rclpy.create_node('trajectory', context=ctx)
    pubs = [plant.create_publisher(JointState, 'state', QOS_STREAM),
            traj.create_publisher(JointState, 'reference', QOS_REFERENCE)]
    return [plant, traj], pubs


@pytest.fixture
def controller(ros):
    """Return a controller node on the Acrobot config with its owners' endpoints pinned."""
    ctx, _ = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml')])
    owners, _pubs = _owners(ctx)
    ctl = ControllerNode(context=ctx)
    ctl.pub = _Sink()
    ctl.pub_switch = _Sink()
    yield ctl
    ctl.destroy_node()
    for n in owners:
        n.destroy_node()


@pytest.mark.parametrize('reason', sorted(BAD) + ['stamp_backwards'])
def test_controller_rejects_counts_and_keeps_running(controller, reason):
    """Controller rejects counts and keeps running."""
    ctl = controller
    for k in range(4):
        ctl.on_reference(_msg(k=k, position=(0.3, math.pi - 0.6)))
    ctl.on_state(_msg(k=2))
    assert len(ctl.pub.sent) == 1
    bad = _msg(k=1) if reason == 'stamp_backwards' else BAD[reason]
    bad.header.stamp.nanosec = (1 if reason == 'stamp_backwards' else 3) * 1_000_000
    ctl.on_state(bad)
    assert len(ctl.pub.sent) == 1  # nothing sent for it
    assert ctl.rejected.counts[f'rejected_state_{reason}'] == 1
    ctl.on_state(_msg(k=3))  # the next good state is answered
    assert len(ctl.pub.sent) == 2 and math.isfinite(ctl.pub.sent[-1].data)
    status = ctl.diagnostics.status()
    assert status.level == DiagnosticStatus.WARN and status.name == 'uaman/controller'
    values = {v.key: v.value for v in status.values}
    assert values[f'rejected_state_{reason}'] == '1' and values['torques'] == '2'


@pytest.mark.parametrize('named,taken', [('trajectory', True), ('stray', False)])
def test_a_reference_window_of_a_node_identified_late(ros, named, taken):
    """A reference window of a node identified late."""
    # a CI run beside a busy loop: the trajectory's endpoint was still nameless after NAME_WAIT, its
    # one TRANSIENT_LOCAL window refused as a stray's, and the lockstep run never started; now the
    # window is held until the graph names the endpoint: taken if the owner's, refused if not
    from uaman_ros.ros_common import QOS_REFERENCE
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml')])
    traj = rclpy.create_node('trajectory', context=ctx)
    pub = traj.create_publisher(JointState, 'reference', QOS_REFERENCE)
    ctl = ControllerNode(context=ctx)
    ex.add_node(ctl)
    pin = ctl.pins['reference']
    graph, late = pin._endpoints, [True]
    pin._endpoints = lambda: {g: '_NODE_NAME_UNKNOWN_' if late[0] else named for g in graph()}
    assert _spin(ex, lambda: graph() and ctl._ref_sub.get_publisher_count() == 1)
    for k in range(4):
        ctl.on_reference(_msg(k=k, position=(0.3, math.pi - 0.6)))
    assert len(ctl._unidentified) == 4 and not ctl.refs and not ctl.rejected.counts
    for _ in range(5):
        ex.spin_once(timeout_sec=0.06)
    assert len(ctl._unidentified) == 4  # still nameless: still held
    late[0] = False
    assert _spin(ex, lambda: ctl._identify is None)
    assert not ctl._unidentified
    if taken:
        assert sorted(ctl.refs) == [0, 1, 2, 3] and ctl.counts['references_identified_late'] == 4
        assert not ctl.rejected.counts and ctl._state_sub is not None  # the run can start
        ctl.on_reference(_msg(k=4, position=(0.3, math.pi - 0.6)))
        assert 4 in ctl.refs  # no quarantine: the stray that left was the owner
    else:
        assert not ctl.refs and ctl.rejected.counts['rejected_reference_unpinned'] == 4
        assert ctl._state_sub is None
    traj.destroy_publisher(pub)
    ctl.destroy_node()
    traj.destroy_node()


def test_controller_rejects_a_malformed_reference(controller):
    """Controller rejects a malformed reference."""
    ctl = controller
    ctl.on_reference(_msg(k=0, names=('q_a', 'q_u')))  # the planar arm's names on the Acrobot
    ctl.on_reference(_msg(k=1, effort=(math.inf, 0.0)))
    ctl.on_reference(_msg(k=5))
    ctl.on_reference(_msg(k=4))  # after the last controlled step: taken in any order (a window sent again)
    ctl.on_reference(_msg(k=5))  # held: a repeat
    assert ctl.rejected.counts == {'rejected_reference_unknown_names': 1,
                                   'rejected_reference_non_finite': 1}
    assert sorted(ctl.refs) == [4, 5] and ctl.counts['repeated_references'] == 1


def test_controller_never_sends_a_non_finite_torque(controller):
    """Controller never sends a non finite torque."""
    ctl = controller
    ctl.on_reference(_msg(k=0))
    ctl.on_state(_msg(k=0, velocity=(1e200, -1e200)))  # finite, but the law overflows
    assert ctl.pub.sent == [] and ctl.counts['non_finite_torques'] == 1
    # after a good step, an overflowing one and the plant's resend of it: nothing for either
    ctl.on_reference(_msg(k=1))
    ctl.on_state(_msg(k=1))
    assert len(ctl.pub.sent) == 1 and math.isfinite(ctl.pub.sent[0].data)
    ctl.on_reference(_msg(k=2))
    ctl.on_state(_msg(k=2, velocity=(1e200, -1e200)))
    ctl.on_state(_msg(k=2, velocity=(1e200, -1e200)))
    assert len(ctl.pub.sent) == 1 and ctl.counts['non_finite_torques'] == 2
    assert ctl.counts['repeated_states'] == 1


def test_a_resend_that_crossed_a_late_answer_is_not_answered_again(ros, monkeypatch):
    """A resend that crossed a late answer is not answered again."""
    # lockstep: a state held for its reference, the plant's resend of it (2 s without a torque)
    # taken after the answer: a second torque for it was applied to the next step (the torque
    # has no step) and a stray-reference run left the offline run by 7e-4 rad
    import types
    from uaman_ros import controller_node
    ctx, _ = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                  '-p', 'controller:use_sim_time:=true'])
    owners = _owners(ctx)  # noqa: F841 (kept alive)
    ctl = ControllerNode(context=ctx)
    ctl.pub, ctl.pub_switch = _Sink(), _Sink()
    assert ctl.lockstep
    later = [0.0]  # wall s added to the controller's clock
    monkeypatch.setattr(controller_node, 'time',
                        types.SimpleNamespace(monotonic=lambda: time.monotonic() + later[0]))
    ctl.on_reference(_msg(k=0))
    ctl.on_state(_msg(k=0))
    ctl.on_state(_msg(k=1))  # held: no reference for it yet
    assert len(ctl.pub.sent) == 1 and ctl.counts['waited_for_reference'] == 1
    ctl.on_reference(_msg(k=1))  # the held state answered
    assert len(ctl.pub.sent) == 2
    ctl.on_state(_msg(k=1))  # the resend that crossed the answer
    assert len(ctl.pub.sent) == 2 and ctl.counts['held_copies'] == 1
    later[0] = LOCKSTEP_RESEND  # a resend of a state whose answer the plant did not take: answered again
    ctl.on_state(_msg(k=1))
    assert len(ctl.pub.sent) == 3 and ctl.pub.sent[2].data == ctl.pub.sent[1].data
    assert ctl.counts['repeated_states'] == 1
    ctl.destroy_node()


def test_diagnostics_are_published(ros):
    """The controller publishes its status on /diagnostics."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml')])
    owners = _owners(ctx)  # noqa: F841 (kept alive)
    ctl = ControllerNode(context=ctx)
    probe = rclpy.create_node('probe', context=ctx)
    got = []
    probe.create_subscription(DiagnosticArray, '/diagnostics', got.append, 10)
    ex.add_node(ctl)
    ex.add_node(probe)
    ctl.on_reference(BAD['non_finite'])
    t0 = time.monotonic()
    while not got and time.monotonic() - t0 < 5.0:
        ex.spin_once(timeout_sec=0.05)
    assert got, 'no DiagnosticArray within 5 s'
    status = got[-1].status[0]
    assert status.name == 'uaman/controller' and status.level == DiagnosticStatus.WARN
    assert {v.key: v.value for v in status.values}['rejected_reference_non_finite'] == '1'
    ctl.destroy_node()
    probe.destroy_node()


@pytest.mark.parametrize('section,values,match', [
    ('controller', {'law': 'tvlqr', 'boundary_layer': 0.1}, 'boundary_layer = 0.1 applies only to paper,'),
    ('controller', {'law': 'paper', 'smc_boundary_layer': 0.1}, 'applies only to tvlqr_smc'),
    ('controller', {'law': 'paper', 'integral_weight': 1.0}, 'applies only to tvlqr or tvlqr_smc,'),
])
def test_parameter_combinations_are_refused(section, values, match):
    """Parameter combinations are refused."""
    with pytest.raises(ConfigError, match=match):
        resolve({section: {'ros__parameters': values}}, 'c.yaml')


def test_parameter_combination_refused_at_run_time(ros):
    """Parameter combination refused at run time."""
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml')])
    ctl = ControllerNode(context=ctx)
    res = ctl.set_parameters_atomically([Parameter('law', value='tvlqr'),
                                         Parameter('boundary_layer', value=0.2)])
    assert not res.successful and 'applies only to paper,' in res.reason
    assert ctl.get_parameter('law').value == 'paper' and ctl.law.boundary_layer == 0.0
    res = ctl.set_parameters_atomically([Parameter('boundary_layer', value=0.2)])
    assert res.successful and ctl.law.boundary_layer == 0.2  # valid with the paper's law
    ctl.destroy_node()


def test_trajectory_rejects_bad_states_and_stray_stamps(ros):
    """Trajectory rejects bad states and stray stamps."""
    ctx, _ = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                  '-p', 'trajectory:duration:=2.0', '-p', 'trajectory:lookahead:=10'])
    owners = _owners(ctx)  # noqa: F841 (kept alive)
    traj = TrajectoryNode(context=ctx)
    traj.pub = _Sink()
    traj.on_state(_msg(k=5))
    assert traj.next_k == 16
    for bad in BAD.values():
        traj.on_state(bad)
    traj.on_state(_msg(k=5 + MAX_JUMP + 1))  # a stray stamp far ahead: would flood the stream
    traj.on_state(_msg(k=3))
    assert traj.next_k == 16 and traj.rejected.total() == 5
    assert traj.rejected.counts['rejected_state_stamp_jump'] == 1
    traj.destroy_node()


# -- property: nothing raises, nothing non-finite leaves a handler --------------------

_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
_vectors = st.lists(_floats, min_size=0, max_size=3)
_names = st.sampled_from([NAMES, ('q_a', 'q_u'), ('q1',), (), ('q1', 'q2', 'q3'), ('q2', 'q1')])


@st.composite
def joint_states(draw):
    """Draw a JointState with any names, vectors and stamp (hypothesis)."""
    msg = JointState()
    msg.name = list(draw(_names))
    msg.position = draw(_vectors)
    msg.velocity = draw(_vectors)
    msg.effort = draw(_vectors)
    msg.header.stamp.sec = draw(st.integers(0, 3))
    msg.header.stamp.nanosec = draw(st.one_of(st.integers(0, 999).map(lambda k: k * 1_000_000),
                                              st.integers(0, 999_999_999)))
    return msg


def test_handlers_survive_random_messages(ros):
    """Handlers survive random messages."""
    ctx, _ = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                  '-p', 'trajectory:duration:=5.0', '-p', 'trajectory:lookahead:=20'])
    owners = _owners(ctx)  # noqa: F841 (kept alive)
    ctl = ControllerNode(context=ctx)
    traj = TrajectoryNode(context=ctx)
    ctl.pub, ctl.pub_switch, traj.pub = _Sink(), _Sink(), _Sink()

    @settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.lists(st.tuples(st.sampled_from(['state', 'reference']), joint_states()), max_size=30))
    def feed(stream):
        for kind, msg in stream:
            if kind == 'state':
                ctl.on_state(msg)
                before = len(traj.pub.sent)
                traj.on_state(msg)
                # one state publishes at most the window around it (lookahead behind and ahead),
                # never the gap up to a stray future stamp
                assert len(traj.pub.sent) - before <= 2 * traj.lookahead + 1
            else:
                ctl.on_reference(msg)
        torques = [m.data for m in ctl.pub.sent] + [m.data for m in ctl.pub_switch.sent]
        assert all(math.isfinite(u) for u in torques)
        assert all(math.isfinite(v) for m in traj.pub.sent for v in (*m.position, *m.velocity, *m.effort))
    feed()
    assert ctl.rejected.total() > 0 and traj.rejected.total() > 0
    ctl.destroy_node()
    traj.destroy_node()


# -- the plant: watchdog, bounds, pinning ---------------------------------------------

def _spin(ex, cond, timeout=10.0):
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        ex.spin_once(timeout_sec=0.005)
    return cond()


def _answer(ex, pub, value, cond, timeout=10.0):
    """Publish torque ``value`` every ~2 ms, spinning, until ``cond()`` (a controller that answers)."""
    from std_msgs.msg import Float64
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        pub.publish(Float64(data=value))
        ex.spin_once(timeout_sec=0.002)
    return cond()


def test_watchdog_applies_the_safe_torque_and_recovers(ros):
    """Watchdog applies the safe torque and recovers."""
    from std_msgs.msg import Float64
    from uaman_ros.ros_common import QOS_STREAM
    # the light Acrobot spins up fast under these torques: no bounds, this is about the torque
    ctx, ex, plant = plant_node(ros, 'mode:=realtime', 'torque_timeout:=0.05', 'safe_torque:=0.125',
                                'position_bound:=0.0', 'velocity_bound:=0.0')
    probe = rclpy.create_node('controller', context=ctx)
    pub = probe.create_publisher(Float64, 'torque', QOS_STREAM)
    applied = []
    probe.create_subscription(JointState, 'state', lambda m: applied.append(m.effort[1]), QOS_STREAM)
    ex.add_node(probe)
    assert _spin(ex, lambda: plant.started)
    # while the controller answers, its torque is applied (a stall of this busy test process
    # longer than the timeout may trip the watchdog meanwhile: it recovers with the next torque)
    assert _answer(ex, pub, -0.5, lambda: applied and applied[-1] == -0.5 and not plant.loop.watchdog.tripped)
    trips = plant.loop.watchdog.trips
    assert _spin(ex, lambda: plant.loop.watchdog.tripped, 2.0)  # ... then falls silent: tripped
    assert _spin(ex, lambda: applied[-1] == 0.125, 2.0)  # safe torque
    assert plant.loop.watchdog.trips == trips + 1  # one trip for one silence
    # and comes back: its torque again
    assert _answer(ex, pub, -0.25, lambda: applied[-1] == -0.25 and not plant.loop.watchdog.tripped)
    values = {v.key: v.value for v in plant.diagnostics.status().values}
    assert values['watchdog_trips'] == str(plant.loop.watchdog.trips)
    probe.destroy_node()
    plant.destroy_node()


def test_late_torques_are_counted_and_reported(ros):
    """Late torques are counted and reported."""
    from std_msgs.msg import Float64
    ctx, ex, plant = plant_node(ros, 'mode:=realtime', 'torque_timeout:=0.05',
                                'position_bound:=0.0', 'velocity_bound:=0.0')
    probe, pub, states, diags = controller_probe(ctx, ex)
    assert _spin(ex, lambda: states)
    first = time.monotonic()
    _spin(ex, lambda: time.monotonic() - first > 0.12)  # a slow loop: 120 ms from the first state
    for _ in range(3):
        pub.publish(Float64(data=0.0))
    assert _spin(ex, lambda: plant.loop.torque_count == 3, 3.0)
    assert plant.loop.late_torques >= 1 and max(plant.loop.latencies) > 0.1
    assert _spin(ex, lambda: any('after their state' in d.status[0].message for d in diags), 3.0)
    assert plant.stats()['late_torques'] == plant.loop.late_torques
    probe.destroy_node()
    plant.destroy_node()


def test_torques_resumed_after_an_outage_are_not_late(ros):
    """Torques resumed after an outage are not late."""
    from std_msgs.msg import Float64
    from uaman_ros.ros_common import QOS_STREAM
    ctx, ex, plant = plant_node(ros, 'mode:=realtime', 'torque_timeout:=0.05',
                                'position_bound:=0.0', 'velocity_bound:=0.0')
    probe = rclpy.create_node('controller', context=ctx)
    pub = probe.create_publisher(Float64, 'torque', QOS_STREAM)
    answering = [True]
    # a controller that answers every state at once, then falls silent, then answers again
    probe.create_subscription(JointState, 'state',
                              lambda m: answering[0] and pub.publish(Float64(data=0.0)), QOS_STREAM)
    ex.add_node(probe)
    assert _spin(ex, lambda: plant.loop.torque_count > 100)
    answering[0] = False
    assert _spin(ex, lambda: plant.loop.watchdog.tripped, 2.0)
    outage = 0.5  # s without torque after the trip
    _spin(ex, lambda: False, outage)
    answering[0] = True
    n, seen = plant.loop.torque_count, len(plant.loop.latencies)
    assert _spin(ex, lambda: plant.loop.torque_count > n + 100 and not plant.loop.watchdog.tripped)
    assert plant.loop.watchdog.trips >= 1
    # the states sent during the outage stay unanswered: each torque after it is matched to a state
    # sent after the outage, so its latency is a round trip, never the outage's 0.5 s (a stall of
    # this test process may make a round trip late, that is counted as it should be)
    assert max(plant.loop.latencies[seen:]) < outage
    probe.destroy_node()
    plant.destroy_node()


def test_state_out_of_bounds_stops_the_run_as_diverged(ros):
    """State out of bounds stops the run as diverged."""
    from std_msgs.msg import Float64
    ctx, ex, plant = plant_node(ros, 'mode:=lockstep', 'velocity_bound:=0.2')
    probe, pub, states, diags = controller_probe(ctx, ex)
    while not plant.done and len(states) < 100:
        n = len(states)
        if not _spin(ex, lambda: len(states) > n or plant.done, 5.0):
            break
        pub.publish(Float64(data=0.0))  # free fall from q = (0.5, pi - 0.2)
    assert plant.done and plant.loop.diverged is not None
    assert "|q'| > 0.2 rad/s" in plant.loop.diverged['reason'] and 0 < plant.loop.diverged['t'] < 0.1
    steps = plant.k
    pub.publish(Float64(data=0.0))
    _spin(ex, lambda: any(d.status[0].level == DiagnosticStatus.ERROR for d in diags), 3.0)
    assert plant.k == steps  # integration stopped
    assert any(d.status[0].level == DiagnosticStatus.ERROR and 'rad/s' in d.status[0].message
               for d in diags)
    assert plant.stats()['diverged']['step'] == steps
    probe.destroy_node()
    plant.destroy_node()


def test_the_plant_saturates_and_reports_it(ros):
    """The plant saturates and reports it."""
    from std_msgs.msg import Float64
    ctx, ex, plant = plant_node(ros, 'mode:=lockstep', 'actuator_torque_limit:=0.25')
    plant.diagnostics.timer.cancel()  # one report, after the four steps
    probe, pub, states, diags = controller_probe(ctx, ex)
    for k, u in enumerate((0.1, 1.0, -3.0, 0.2)):
        assert _spin(ex, lambda: len(states) > k)
        pub.publish(Float64(data=u))
    assert _spin(ex, lambda: len(states) == 5)
    # effort of state k + 1: the torque applied over step k, on the actuated joint (q2)
    assert [s.effort[1] for s in states[1:]] == [0.1, 0.25, -0.25, 0.2]
    assert plant.loop.saturated_steps == 2
    plant.diagnostics.publish()
    assert _spin(ex, lambda: any(d.status[0].level == DiagnosticStatus.WARN for d in diags), 3.0)
    warn = next(d.status[0] for d in diags if d.status[0].level == DiagnosticStatus.WARN)
    assert 'torque saturated at +-0.25 N m in 2 steps' in warn.message
    assert {v.key: v.value for v in warn.values}['saturated_steps'] == '2'
    probe.destroy_node()
    plant.destroy_node()


def test_a_lockstep_run_without_torque_ends_as_stalled(ros):
    """A lockstep run without torque ends as stalled."""
    from std_msgs.msg import Float64
    ctx, ex, plant = plant_node(ros, 'mode:=lockstep', 'stall_timeout:=3.0')
    probe, pub, states, diags = controller_probe(ctx, ex)
    assert _spin(ex, lambda: states)
    pub.publish(Float64(data=0.0))
    assert _spin(ex, lambda: plant.k == 1)
    t0, resent = time.monotonic(), plant.loop.resent_states  # from here on the controller is silent
    assert _spin(ex, lambda: plant.done, 10.0)
    waited = time.monotonic() - t0
    assert plant.loop.stalled is not None and plant.loop.stalled['step'] == 1
    assert 'stall_timeout' in plant.loop.stalled['reason'] and waited >= 3.0 - 0.05
    assert plant.loop.resent_states - resent == 1  # at 2 s
    assert [s.header.stamp.nanosec for s in states[-2:]] == [1_000_000, 1_000_000]
    assert _spin(ex, lambda: any(d.status[0].level == DiagnosticStatus.ERROR for d in diags), 3.0)
    assert plant.stats()['stalled']['step'] == 1 and plant.k == 1
    probe.destroy_node()
    plant.destroy_node()


def test_a_waiting_plant_says_what_the_graph_lacks(ros, monkeypatch):
    """A waiting plant says what the graph lacks."""
    # a run that never starts (a node's name never discovered, a controller that does not take
    # state) said nothing for minutes: the plant says now, every WAIT_REPORT s, what it sees
    from std_msgs.msg import Float64
    from uaman_ros.ros_common import QOS_STREAM
    monkeypatch.setattr('uaman_ros.plant_node.WAIT_REPORT', 0.3)
    ctx, ex, plant = plant_node(ros, 'wait_for:=recorder')
    said = []
    plant.get_logger = lambda: type('Log', (), {'warn': said.append, 'info': lambda m: None})()
    half = rclpy.create_node('controller', context=ctx)  # publishes torque, takes no state
    pub = half.create_publisher(Float64, 'torque', QOS_STREAM)
    ex.add_node(half)
    assert _spin(ex, lambda: any("published by ['controller']" in m for m in said), 10.0), said
    line = [m for m in said if "published by ['controller']" in m][-1]
    assert 'still waiting after' in line and '/state taken by nobody' in line
    assert "['recorder'] taking /state" in line and not plant.started
    del pub
    half.destroy_node()
    plant.destroy_node()


def test_a_configured_torque_source_is_the_only_one_that_drives_the_arm(ros):
    """A configured torque source is the only one that drives the arm."""
    from std_msgs.msg import Float64
    from uaman_ros.plant_node import QUARANTINE
    from uaman_ros.ros_common import QOS_STREAM
    ctx, ex, plant = plant_node(ros, 'mode:=lockstep', 'torque_source:=pilot')
    other = rclpy.create_node('controller', context=ctx)  # the usual name, not the configured one
    other.create_subscription(JointState, 'state', lambda m: None, QOS_STREAM)
    other_pub = other.create_publisher(Float64, 'torque', QOS_STREAM)
    ex.add_node(other)
    _spin(ex, lambda: plant.started, 1.5)
    assert not plant.started  # it waits for the pilot
    other.destroy_node()
    pilot, pub, states, _ = controller_probe(ctx, ex, 'pilot')
    assert _spin(ex, lambda: states)
    _spin(ex, lambda: False, QUARANTINE + 0.2)  # the other node left only just now
    pub.publish(Float64(data=0.1))
    assert _spin(ex, lambda: plant.k == 1)
    assert plant.source == 'pilot' and plant.stats()['torque_source'] == 'pilot'
    del other_pub
    pilot.destroy_node()
    plant.destroy_node()


def test_torque_from_a_stray_node_is_refused(ros):
    """Torque from a stray node is refused."""
    from std_msgs.msg import Float64
    from uaman_ros.plant_node import QUARANTINE
    from uaman_ros.ros_common import QOS_STREAM
    ctx, ex, plant = plant_node(ros, 'mode:=lockstep')
    probe, pub, states, _ = controller_probe(ctx, ex)
    assert _spin(ex, lambda: states)
    pub.publish(Float64(data=0.1))
    assert _spin(ex, lambda: plant.k == 1)
    assert plant.source == 'controller'
    stray = rclpy.create_node('stray', context=ctx)
    stray_pub = stray.create_publisher(Float64, 'torque', QOS_STREAM)
    ex.add_node(stray)
    assert _spin(ex, lambda: plant.torque_sub.get_publisher_count() == 2)
    stray_pub.publish(Float64(data=5.0))
    pub.publish(Float64(data=0.1))
    assert _spin(ex, lambda: plant.rejected.counts['rejected_torque_unpinned'] == 2, 3.0)
    assert plant.k == 1 and plant.strays == {'stray'}  # neither drove the arm
    ex.remove_node(stray)
    stray.destroy_node()
    assert _spin(ex, lambda: plant.torque_sub.get_publisher_count() == 1, 5.0)
    pub.publish(Float64(data=0.1))  # refused: the stray's last messages may still be queued
    assert _spin(ex, lambda: plant.rejected.counts['rejected_torque_unpinned'] == 3, 3.0)
    _spin(ex, lambda: False, QUARANTINE + 0.3)
    pub.publish(Float64(data=0.1))
    assert _spin(ex, lambda: plant.k == 2, 3.0)  # the pinned controller drives it again
    probe.destroy_node()
    plant.destroy_node()


def _start(module: str, params: Path, domain: int, *extra: str):
    import os
    import subprocess
    import sys
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    return subprocess.run([sys.executable, '-m', module, '--ros-args', '--params-file', str(params), *extra],
                          env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize('module', ['uaman_ros.plant_node', 'uaman_ros.controller_node',
                                    'uaman_ros.recorder_node'])
def test_a_parameter_file_that_is_not_yaml_is_refused(tmp_path, domain, module):
    """A parameter file that is not YAML is refused."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('plant:\n  ros__parameters:\n    dt: [0.001\n')
    res = _start(module, bad, domain)
    assert res.returncode == 2
    assert f'the parameter file {bad} is not valid YAML' in res.stderr and 'line 3' in res.stderr
    assert 'Traceback' not in res.stderr


@pytest.mark.parametrize(('module', 'section', 'key', 'hint'), [
    ('uaman_ros.controller_node', 'controller', 'gama', "did you mean 'gamma'?"),
    ('uaman_ros.plant_node', 'plant', 'torque_timout', "did you mean 'torque_timeout'?"),
    ('uaman_ros.recorder_node', 'recorder', 'storag', "did you mean 'storage'?"),
])
def test_a_misspelt_key_in_a_nodes_section_is_refused(tmp_path, domain, module, section, key, hint):
    """A misspelt key in a nodes section is refused."""
    f = tmp_path / 'typo.yaml'
    # a /** key the node does not declare is fine: it is meant for other nodes
    f.write_text(f'/**:\n  ros__parameters:\n    kind: acrobot_orbit\n'
                 f'{section}:\n  ros__parameters:\n    {key}: 3.0\n')
    res = _start(module, f, domain, '-p', f'recorder:bag:={tmp_path / "bag"}')
    assert res.returncode == 2, res.stderr
    assert f'{f}: section {section}: {section} has no parameter {key!r} ({hint})' in res.stderr
    assert not (tmp_path / 'bag').exists()  # nothing written by a node refused at start
