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

__all__ = ['FLOAT64', 'JointStateWire', 'float64']

_HEADER = b'\x00\x01\x00\x00'  # CDR_LE, no options
_FLOAT64 = struct.Struct('<d')
FLOAT64 = 'std_msgs/msg/Float64'


def float64(value: float) -> bytes:
    """A std_msgs/Float64 (data = value) as published bytes."""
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
            body.extend(struct.pack('<I', len(raw)) + raw)

        body.extend(b'\x00' * 8)  # stamp
        string(frame_id)
        align(4)
        body.extend(struct.pack('<I', len(names)))
        for n in names:
            string(n)
        offsets = []
        for _ in range(3):  # position, velocity, effort: 2 doubles each
            align(4)
            body.extend(struct.pack('<I', 2))
            align(8)
            offsets.append(len(body))
            body.extend(b'\x00' * 16)
        if offsets != [offsets[0], offsets[0] + 24, offsets[0] + 48]:
            raise AssertionError('unexpected JointState layout')  # all three are 8-aligned
        self._template = bytes(_HEADER + body)
        self._stamp = struct.Struct('<iI')
        self._values = struct.Struct('<ddI4xddI4xdd')
        self._at = 4 + offsets[0]

    def pack(self, t_ns: int, position: Sequence[float], velocity: Sequence[float],
             effort: Sequence[float]) -> bytes:
        """The message with stamp ``t_ns`` (ns) and the given two values each (rad, rad/s, N m)."""
        buf = bytearray(self._template)
        self._stamp.pack_into(buf, 4, *divmod(t_ns, 1_000_000_000))
        self._values.pack_into(buf, self._at, float(position[0]), float(position[1]),
                               2, float(velocity[0]), float(velocity[1]), 2,
                               float(effort[0]), float(effort[1]))
        return bytes(buf)
