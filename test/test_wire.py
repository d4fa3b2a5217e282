"""The loop's messages serialized directly (uaman_ros.wire) read back as rclpy's own."""

import math
import random

import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from uaman_ros.ros_common import JOINT_NAMES, joint_state  # noqa: E402
from uaman_ros.wire import JointStateWire, float64, read_float64, read_joint_state  # noqa: E402


@pytest.mark.parametrize('model', sorted(JOINT_NAMES))
def test_a_packed_joint_state_is_the_message_rclpy_reads(model):
    """A packed joint state is the message rclpy reads."""
    names = JOINT_NAMES[model]
    wire = JointStateWire(names)
    rng = random.Random(7)
    for t_ns in (0, 1_000_000, 999_999_999, 1_000_000_000, 12_345_678_901_234):
        values = [rng.uniform(-1e3, 1e3) for _ in range(6)]
        values[rng.randrange(6)] = rng.choice([math.inf, -0.0, 1e-310, 1e300])
        raw = wire.pack(t_ns, values[0:2], values[2:4], values[4:6])
        got = deserialize_message(raw, JointState)
        want = joint_state(names, t_ns, values[0:2], values[2:4], values[4:6])
        assert got == want
        assert len(raw) == len(serialize_message(want))  # same layout, padding aside


def test_a_packed_float64():
    """A Float64 packed from the template deserialises to the same value, inf and nan included."""
    for v in (0.0, -1.5, 3.25e-7, math.inf):
        assert deserialize_message(float64(v), Float64).data == v
    assert math.isnan(deserialize_message(float64(math.nan), Float64).data)


def _fields(m):
    s = m.header.stamp
    return (s.sec, s.nanosec, m.header.frame_id, tuple(m.name), tuple(m.position), tuple(m.velocity),
            tuple(m.effort))


@pytest.mark.parametrize('model', sorted(JOINT_NAMES))
def test_a_raw_joint_state_reads_as_rclpy_reads_it(model):
    """A raw joint state reads as rclpy reads it."""
    # the nodes subscribe raw: what they read from the bytes is what rclpy would have built, for
    # the loop's own messages (one unpack) and for any other publisher's (rclpy's serializer)
    names = JOINT_NAMES[model]
    wire = JointStateWire(names)
    rng = random.Random(3)
    msgs = []
    for t_ns in (0, 999_999_999, 12_345_678_901_234):
        values = [rng.uniform(-1e3, 1e3) for _ in range(6)]
        msgs.append(wire.pack(t_ns, values[0:2], values[2:4], values[4:6]))
        msgs.append(serialize_message(joint_state(names, t_ns, values[0:2], values[2:4], values[4:6])))
    odd = JointState(name=['a', 'bb', 'ccc'], position=[1.0], velocity=[], effort=[2.0, 3.0, 4.0])
    odd.header.frame_id = 'base'
    odd.header.stamp.sec, odd.header.stamp.nanosec = -3, 7
    msgs += [serialize_message(odd), serialize_message(JointState())]
    for raw in msgs:
        want = _fields(deserialize_message(raw, JointState))
        assert _fields(wire.read(raw)) == want
        assert _fields(read_joint_state(raw)) == want
    js = joint_state(names, 5, (1.0, 2.0), (3.0, 4.0), (5.0, 6.0))
    assert wire.read(js) is js  # an rclpy message passes through


def test_a_raw_float64():
    """read_float64 reads the template's bytes, rclpy's bytes and a Float64 message alike."""
    for v in (0.0, -1.5, 3.25e-7, -math.inf):
        assert read_float64(float64(v)) == v
        assert read_float64(serialize_message(Float64(data=v))) == v
    assert read_float64(Float64(data=2.5)) == 2.5
    assert math.isnan(read_float64(float64(math.nan)))
