"""The markers node: the MarkerArray of a given state (frame, ids, shapes, positions) and the node."""

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from sensor_msgs.msg import JointState  # noqa: E402
from visualization_msgs.msg import Marker, MarkerArray  # noqa: E402

from uaman_sim.kinematics import forward_kinematics  # noqa: E402
from uaman_ros.markers_node import MARKER_IDS, QOS_MARKERS, MarkersNode, arm_markers  # noqa: E402
from uaman_ros.ros_common import QOS_REFERENCE, QOS_STREAM, joint_state  # noqa: E402

pytestmark = pytest.mark.nodes
ROOT = Path(__file__).resolve().parents[1]
PI = math.pi


def _xyz(marker):
    return [(p.x, p.y, p.z) for p in marker.points]


def test_acrobot_array_frame_ids_shape_and_positions():
    """Acrobot array frame IDs shape and positions."""
    # q1 = 90 deg (first link along +x), q2 = pi / 2 (second link turned back up, along +z)
    arr = arm_markers((PI / 2, PI / 2), model='acrobot', lengths=(0.8, 0.5), frame_id='world',
                      q_ref=(0.0, PI), t=1.25, u=-0.5)
    ms = arr.markers
    assert [m.id for m in ms] == [0, 1, 2, 3, 4] == sorted(MARKER_IDS.values())
    assert [m.ns for m in ms] == ['arm', 'arm', 'reference', 'reference', 'label']
    assert [m.type for m in ms] == [Marker.LINE_STRIP, Marker.SPHERE_LIST, Marker.LINE_STRIP,
                                    Marker.SPHERE_LIST, Marker.TEXT_VIEW_FACING]
    assert all(m.header.frame_id == 'world' and m.action == Marker.ADD for m in ms)
    assert all(m.pose.orientation.w == 1.0 for m in ms)
    expected = [(0.0, 0.0, 0.0), (0.8, 0.0, 0.0), (0.8, 0.0, 0.5)]
    for m in ms[:2]:
        assert np.allclose(_xyz(m), expected, atol=1e-12)
    ghost = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.8), (0.0, 0.0, 1.3)]  # upright and straight
    for m in ms[2:4]:
        assert np.allclose(_xyz(m), ghost, atol=1e-12)
    assert ms[0].color.a == 1.0
    assert ms[2].color.a == pytest.approx(0.35) and ms[3].color.a == pytest.approx(0.35)
    assert ms[0].scale.x == pytest.approx(0.039)  # line width: 3 % of the reach
    assert ms[1].scale.x == ms[1].scale.y == ms[1].scale.z == pytest.approx(2.5 * 0.039)
    assert ms[4].text == 't = 1.250 s, u = -0.500 N m'
    assert ms[4].pose.position.z == pytest.approx(1.15 * 1.3)


@pytest.mark.parametrize('q', [(0.0, 0.0), (0.4, -1.1), (-2.5, 2.0)])
def test_planar_array_in_the_horizontal_plane(q):
    """Planar array in the horizontal plane."""
    arr = arm_markers(q, model='planar', lengths=(1.0, 0.6), frame_id='base', q_ref=q)
    elbow, tip = forward_kinematics(q, model='planar', lengths=(1.0, 0.6))
    expected = [(0.0, 0.0, 0.0), (*elbow, 0.0), (*tip, 0.0)]
    for m in arr.markers[:4]:
        assert m.header.frame_id == 'base'
        assert np.allclose(_xyz(m), expected, atol=1e-12)


def test_ghost_deleted_without_a_reference_sample():
    """Ghost deleted without a reference sample."""
    arr = arm_markers((0.1, 3.0), model='acrobot', lengths=(1.0, 1.0))
    assert len(arr.markers) == 5
    assert [m.action for m in arr.markers] == [Marker.ADD, Marker.ADD, Marker.DELETE, Marker.DELETE,
                                               Marker.ADD]
    assert [m.id for m in arr.markers] == [0, 1, 2, 3, 4]


def _spin_until(ex, cond, timeout=10.0):
    t0 = time.monotonic()
    while not cond() and time.monotonic() - t0 < timeout:
        ex.spin_once(timeout_sec=0.01)
    return cond()


@pytest.mark.parametrize('executor', ['single', 'events'])
def test_node_draws_the_latest_state_and_the_reference_of_its_stamp(ros, executor):
    """Node draws the latest state and the reference of its stamp."""
    ctx, ex = ros(['--ros-args', '-p', 'link_lengths:=[0.6, 0.4]', '-p', 'display_rate:=50.0'], executor)
    node = MarkersNode(context=ctx)
    probe = rclpy.create_node('probe', context=ctx)
    got: list[MarkerArray] = []
    probe.create_subscription(MarkerArray, 'markers', got.append, QOS_MARKERS)
    state_pub = probe.create_publisher(JointState, 'state', QOS_STREAM)
    ref_pub = probe.create_publisher(JointState, 'reference', QOS_REFERENCE)
    ex.add_node(node)
    ex.add_node(probe)
    assert _spin_until(ex, lambda: state_pub.get_subscription_count() and ref_pub.get_subscription_count()
                       and probe.count_publishers('markers'))
    _spin_until(ex, lambda: False, 0.2)
    assert not got  # nothing before the first state
    names = ('q1', 'q2')
    refs = {k: (0.3 - 0.01 * k, PI - 0.6 + 0.02 * k) for k in range(20)}
    for k, qr in refs.items():  # streamed ahead of the state, as the trajectory node does
        ref_pub.publish(joint_state(names, k * 1_000_000, qr, (0.0, 0.0), (0.0, 0.0)))
    assert _spin_until(ex, lambda: node.counts['references'] == 20)
    q = (0.5, PI - 0.2)
    state_pub.publish(joint_state(names, 7_000_000, q, (0.0, 0.0), (0.0, 0.25)))
    assert _spin_until(ex, lambda: got)
    ms = got[-1].markers
    elbow, tip = forward_kinematics(q, model='acrobot', lengths=(0.6, 0.4))
    assert np.allclose(_xyz(ms[0]), [(0, 0, 0), (elbow[0], 0, elbow[1]), (tip[0], 0, tip[1])], atol=1e-12)
    elbow, tip = forward_kinematics(refs[7], model='acrobot', lengths=(0.6, 0.4))
    assert np.allclose(_xyz(ms[2]), [(0, 0, 0), (elbow[0], 0, elbow[1]), (tip[0], 0, tip[1])], atol=1e-12)
    assert ms[4].text == 't = 0.007 s, u = +0.250 N m'
    assert min(node.references) == 7_000_000  # older samples are dropped, newer ones kept
    # no new state: no new array; a state whose sample is missing: the ghost is deleted
    n = len(got)
    _spin_until(ex, lambda: False, 0.2)
    assert len(got) == n
    state_pub.publish(joint_state(names, 30_000_000, q, (0.0, 0.0), (0.0, 0.0)))
    assert _spin_until(ex, lambda: len(got) > n)
    assert [m.action for m in got[-1].markers[2:4]] == [Marker.DELETE, Marker.DELETE]
    # a burst of states is drawn at the display rate, not per state
    n = len(got)
    t0 = time.monotonic()
    for k in range(31, 331):
        state_pub.publish(joint_state(names, k * 1_000_000, q, (0.0, 0.0), (0.0, 0.0)))
        ex.spin_once(timeout_sec=0.0)
    # best effort (a display wants the latest state, never to hold up the plant): the last one arrives
    assert _spin_until(ex, lambda: node.latest is not None and node.latest[0] == 330_000_000)
    _spin_until(ex, lambda: False, 0.1)
    assert 1 <= len(got) - n <= 50 * (time.monotonic() - t0) + 2
    # malformed messages are counted and ignored
    state_pub.publish(joint_state(('qa', 'qb'), 400_000_000, q, (0.0, 0.0), (0.0, 0.0)))
    state_pub.publish(joint_state(names, 401_000_000, (math.nan, 0.0), (0.0, 0.0), (0.0, 0.0)))
    assert _spin_until(ex, lambda: node.rejected.total('state') == 2)
    assert node.rejected.counts == {'rejected_state_unknown_names': 1, 'rejected_state_non_finite': 1}
    assert node.latest[0] == 330_000_000
    # a display outlives runs: stamps that start again are the next run, not refused
    state_pub.publish(joint_state(names, 0, q, (0.0, 0.0), (0.0, 0.0)))
    assert _spin_until(ex, lambda: node.latest[0] == 0)
    assert node.counts['state_restarts'] == 1 and node.rejected.total('state') == 2
    node.destroy_node()
    probe.destroy_node()


def test_late_viewer_gets_the_last_picture(ros):
    """Late viewer gets the last picture."""
    ctx, ex = ros()
    node = MarkersNode(context=ctx)
    pub_node = rclpy.create_node('probe', context=ctx)
    state_pub = pub_node.create_publisher(JointState, 'state', QOS_STREAM)
    ex.add_node(node)
    ex.add_node(pub_node)
    assert _spin_until(ex, lambda: state_pub.get_subscription_count())
    state_pub.publish(joint_state(('q1', 'q2'), 0, (0.0, PI), (0.0, 0.0), (0.0, 0.0)))
    assert _spin_until(ex, lambda: node.counts['published'] == 1)
    viewer = rclpy.create_node('viewer', context=ctx)
    got = []
    viewer.create_subscription(MarkerArray, 'markers', got.append, QOS_MARKERS)
    ex.add_node(viewer)
    assert _spin_until(ex, lambda: got)
    assert np.allclose(_xyz(got[0].markers[0]), [(0, 0, 0), (0, 0, 1), (0, 0, 2)], atol=1e-12)  # default 1 m
    for n in (node, pub_node, viewer):
        n.destroy_node()


@pytest.mark.parametrize('override, match', [
    ('link_lengths:=[1.0]', 'two positive'),
    ('link_lengths:=[1.0, 0.0]', 'outside'),
    ("frame_id:=''", 'frame_id'),
])
def test_bad_parameters_refused(ros, override, match):
    """The markers node refuses bad link lengths and an empty frame_id."""
    ctx, _ = ros(['--ros-args', '-p', override])
    with pytest.raises(Exception, match=match):  # ValueError or rclpy's InvalidParameterValueException
        MarkersNode(context=ctx)


def test_main_exits_2_on_a_bad_parameter(domain):
    """Main exits 2 on a bad parameter."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    res = subprocess.run([sys.executable, '-m', 'uaman_ros.markers_node', '--ros-args', '-p',
                          'display_rate:=0.0'], env=env, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0
    assert 'display_rate' in res.stderr + res.stdout
