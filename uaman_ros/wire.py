"""The loop's outgoing messages serialized directly (CDR), not built as rclpy messages.

A 1 kHz publisher spent about 9 us building a sensor_msgs/JointState and
rclpy another 4 us converting it before serializing; here the bytes are a
template (fixed joint names, empty frame_id) with the stamp and the six
numbers packed in, published with ``Publisher.publish(bytes)``
(rmw_publish_serialized_message). Readers see the same messages: the tests
compare each with rclpy's own deserialization.

Layout (XCDR1, little endian; alignment counted after the 4-byte encapsulation header):
int32 sec, uint32 nanosec, string frame_id, sequence<string> name, then
sequence<float64> position, velocity, effort.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

__all__ = ['FLOAT64', 'JointStateView', 'JointStateWire', 'float64', 'read_float64', 'read_joint_state']

_HEADER = b'\x00\x01\x00\x00'  # CDR_LE, no options
_FLOAT64 = struct.Struct('<d')
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
FLOAT64 = 'std_msgs/msg/Float64'


def float64(value: float) -> bytes:
    """Return a std_msgs/Float64 (data = value) as published bytes."""
    return _HEADER + _FLOAT64.pack(value)


class JointStateWire:
    """sensor_msgs/JointState bytes for fixed joint ``names`` and 2 positions, velocities, efforts."""

    def __init__(self, names: Sequence[str], frame_id: str = '') -> None:
        body = bytearray()

        def align(n: int) -> None:
            body.extend(b'\x00' * (-len(body) % n))

        def string(s: str) -> None:
            align(4)
            raw = s.encode() + b'\x00'
            body.extend(_U32.pack(len(raw)) + raw)

        body.extend(b'\x00' * 8)  # stamp
        string(frame_id)
        align(4)
        body.extend(_U32.pack(len(names)))
        for n in names:
            string(n)
        offsets = []
        for _ in range(3):  # position, velocity, effort: 2 doubles each
            align(4)
            body.extend(_U32.pack(2))
            align(8)
            offsets.append(len(body))
            body.extend(b'\x00' * 16)
        if offsets != [offsets[0], offsets[0] + 24, offsets[0] + 48]:
            raise AssertionError('unexpected JointState layout')  # all three are 8-aligned
        self._template = bytes(_HEADER + body)
        self._values = struct.Struct('<ddI4xddI4xdd')
        self._at = 4 + offsets[0]
        self._names = tuple(names)
        self._frame_id = frame_id

    def pack(self, t_ns: int, position: Sequence[float], velocity: Sequence[float],
             effort: Sequence[float]) -> bytes:
        """Return the message with stamp ``t_ns`` (ns) and the given two values each (rad, rad/s, N m)."""
        buf = bytearray(self._template)
        _STAMP.pack_into(buf, 4, *divmod(t_ns, 1_000_000_000))
        self._values.pack_into(buf, self._at, float(position[0]), float(position[1]),
                               2, float(velocity[0]), float(velocity[1]), 2,
                               float(effort[0]), float(effort[1]))
        return bytes(buf)

    def read(self, msg):
        """Read a received JointState as the node reads it (``read_joint_state``).

        Bytes laid out as this template's (these names, empty frame_id) are
        read with one unpack.
        """
        if type(msg) is bytes and len(msg) == len(self._template) and (
                msg[12:self._at] == self._template[12:self._at] and msg[:4] == _HEADER):
            sec, nanosec = _STAMP.unpack_from(msg, 4)
            p0, p1, n1, v0, v1, n2, e0, e1 = self._values.unpack_from(msg, self._at)
            if n1 == 2 and n2 == 2:
                return JointStateView(_Header(_Stamp(sec, nanosec), self._frame_id), self._names,
                                      (p0, p1), (v0, v1), (e0, e1))
        return read_joint_state(msg)


class _Stamp:
    __slots__ = ('sec', 'nanosec')

    def __init__(self, sec: int, nanosec: int) -> None:
        self.sec = sec
        self.nanosec = nanosec


class _Header:
    __slots__ = ('stamp', 'frame_id')

    def __init__(self, stamp: _Stamp, frame_id: str) -> None:
        self.stamp = stamp
        self.frame_id = frame_id


class JointStateView:
    """The fields of a sensor_msgs/JointState read from its CDR bytes (``read_joint_state``).

    ``header.stamp.sec``/``nanosec``, ``header.frame_id``, ``name`` (tuple of
    str) and ``position``, ``velocity``, ``effort`` (tuples of float), as the
    rclpy message has them.
    """

    # __slots__ classes, not NamedTuples: built for every state at 1 kHz (1.35 us a read, 1.80 as NamedTuples)
    __slots__ = ('header', 'name', 'position', 'velocity', 'effort')

    def __init__(self, header: _Header, name: tuple[str, ...], position: tuple[float, ...],
                 velocity: tuple[float, ...], effort: tuple[float, ...]) -> None:
        self.header = header
        self.name = name
        self.position = position
        self.velocity = velocity
        self.effort = effort


def _parse_joint_state(data: bytes) -> JointStateView:
    """Parse XCDR1 little-endian JointState bytes into a view.

    Raises ValueError (struct.error) or IndexError where the bytes are not
    such a message.
    """
    if data[:2] != b'\x00\x01':
        raise ValueError('not CDR little endian')
    body = memoryview(data)[4:]
    sec, nanosec = _STAMP.unpack_from(body, 0)

    def length(at: int) -> tuple[int, int]:
        """Read the uint32 length of a string or sequence at ``at`` (4-aligned): (length, offset after)."""
        at += -at % 4
        return _U32.unpack_from(body, at)[0], at + 4

    def string(at: int) -> tuple[str, int]:
        n, at = length(at)
        if n == 0 or at + n > len(body) or body[at + n - 1] != 0:
            raise ValueError('bad string')
        return bytes(body[at:at + n - 1]).decode(), at + n

    frame_id, at = string(8)
    count, at = length(at)
    if count > len(body):
        raise ValueError('bad sequence length')
    names = []
    for _ in range(count):
        s, at = string(at)
        names.append(s)
    arrays = []
    for _ in range(3):
        n, at = length(at)
        at += -at % 8 if n else 0  # no padding before an empty sequence
        if at + 8 * n > len(body):
            raise ValueError('bad sequence length')
        arrays.append(struct.unpack_from(f'<{n}d', body, at))
        at += 8 * n
    return JointStateView(_Header(_Stamp(sec, nanosec), frame_id), tuple(names), *arrays)


def read_joint_state(msg):
    """Read a received state or reference as the node reads it.

    rclpy's JointState passes through; bytes (a raw subscription: rclpy
    builds no message, about 50-100 us a message less here) are read as a
    JointStateView, or by rclpy's deserializer where they are not
    little-endian XCDR1 this parser reads (then as rclpy would).
    """
    if not isinstance(msg, (bytes, bytearray, memoryview)):
        return msg
    try:
        return _parse_joint_state(bytes(msg))
    except (ValueError, IndexError, struct.error, UnicodeDecodeError):
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        return deserialize_message(bytes(msg), JointState)


def read_float64(msg) -> float:
    """Return ``data`` of a std_msgs/Float64, received as an rclpy message or as bytes (raw)."""
    if not isinstance(msg, (bytes, bytearray, memoryview)):
        return msg.data
    if len(msg) >= 12 and msg[:2] == b'\x00\x01':
        return _FLOAT64.unpack_from(msg, 4)[0]
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64
    return deserialize_message(bytes(msg), Float64).data
