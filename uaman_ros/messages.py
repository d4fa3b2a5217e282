"""Checks of incoming messages and the diagnostics that report them (every node).

A message is taken only if it is well formed: a JointState with exactly the
model's two joint names, two positions, two velocities and the expected
efforts, all finite, and a stamp that does not go backwards; a torque that is
finite. Anything else is rejected with a reason, counted and logged
(throttled), and the node keeps running on the last good data. The counts go
out as diagnostic_msgs/DiagnosticArray on /diagnostics once a second.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Sequence

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import JointState

from uaman_ros.ros_common import stamp_ns

__all__ = ['DIAGNOSTICS_TOPIC', 'REASONS', 'Diagnostics', 'Rejections', 'Throttle', 'joint_state_row']

REASONS = ('wrong_size', 'unknown_names', 'non_finite', 'stamp_backwards', 'stamp_jump')
"""Why a message is rejected (keys of the counts)."""

DIAGNOSTICS_TOPIC = '/diagnostics'


def joint_state_row(msg: JointState, names: Sequence[str], n_effort: int
                    ) -> tuple[list[float] | None, str]:
    """(position + velocity + effort, '') of a well-formed message, else (None, reason).

    ``names``: the two joint names the model expects; ``n_effort``: the
    number of effort entries (2 for state and reference).
    """
    if len(msg.position) != 2 or len(msg.velocity) != 2 or len(msg.effort) != n_effort:
        return None, 'wrong_size'
    if tuple(msg.name) != tuple(names):
        return None, 'unknown_names'
    row = [*msg.position, *msg.velocity, *msg.effort]
    if not all(math.isfinite(v) for v in row):
        return None, 'non_finite'
    return row, ''


class Throttle:
    """``due(key)``: log now? At most once per ``period`` s per key, decided before the
    message is built. rclpy's own ``throttle_duration_sec`` costs about 0.2 ms a call here,
    a fifth of a 1 kHz step, on every call it suppresses."""

    def __init__(self, period: float = 1.0) -> None:
        self.period = period
        self._next: dict[str, float] = {}

    def due(self, key: str) -> bool:
        now = time.monotonic()
        if now < self._next.get(key, 0.0):
            return False
        self._next[key] = now + self.period
        return True


class Rejections:
    """Counts of rejected messages per (stream, reason), logged at most once a second."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self.counts: Counter[str] = Counter()
        self._log = Throttle()

    def __call__(self, stream: str, reason: str, detail: str = '') -> None:
        key = f'rejected_{stream}_{reason}'
        self.counts[key] += 1
        if self._log.due('rejected'):
            self._node.get_logger().warn(
                f'rejected a {stream} message ({reason.replace("_", " ")}{": " + detail if detail else ""}); '
                f'{self.counts[key]} so far, keeping the last good data')

    def total(self, stream: str | None = None) -> int:
        """All rejections, or those of one stream."""
        if stream is None:
            return sum(self.counts.values())
        return sum(v for k, v in self.counts.items() if k.startswith(f'rejected_{stream}_'))

    def take(self, stream: str, msg: JointState, *, names: Sequence[str], dt_ns: int, last: int,
             max_jump: int | None = None) -> tuple[int, list[float]] | None:
        """(k, row) of a well-formed JointState whose step k = stamp / dt is not before ``last``
        (nor more than ``max_jump`` steps after it, when given and last >= 0); else count and None."""
        row, reason = joint_state_row(msg, names, 2)
        if row is None:
            self(stream, reason)
            return None
        k = stamp_ns(msg) // dt_ns
        if k < last:
            self(stream, 'stamp_backwards', f'step {k} after {last}')
            return None
        if max_jump is not None and last >= 0 and k - last > max_jump:
            self(stream, 'stamp_jump', f'step {k} after {last}')
            return None
        return k, row


class Diagnostics:
    """Publishes one DiagnosticStatus ``uaman/<node>`` with the node's counts, once a second.

    ``values`` returns the key/value pairs to report; the level is ERROR when
    ``error`` returns a message, else WARN while any rejection has been
    counted or ``warn`` returns a message, else OK. Each is called once per
    status.
    """

    def __init__(self, node: Node, *, values: Callable[[], dict], rejections: Rejections,
                 error: Callable[[], str] | None = None, warn: Callable[[], str] | None = None,
                 period: float = 1.0) -> None:
        self._node = node
        self._values = values
        self._rejections = rejections
        self._error = error
        self._warn = warn
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self.timer = node.create_timer(period, self.publish)

    def status(self) -> DiagnosticStatus:
        st = DiagnosticStatus()
        st.name = f'uaman/{self._node.get_name()}'
        st.hardware_id = 'uaman'
        err = self._error() if self._error is not None else ''
        warn = self._warn() if self._warn is not None else ''
        if self._rejections.total():
            warn = '; '.join(w for w in (warn, f'{self._rejections.total()} messages rejected') if w)
        values = {**self._values(), **self._rejections.counts}
        if err:
            st.level, st.message = DiagnosticStatus.ERROR, err
        elif warn:
            st.level, st.message = DiagnosticStatus.WARN, warn
        else:
            st.level, st.message = DiagnosticStatus.OK, 'ok'
        st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        return st

    def publish(self) -> None:
        """Send the status now (quietly nothing once the context is shut down, as on Ctrl-C)."""
        if not self._node.context.ok():
            return
        msg = DiagnosticArray()
        msg.header.stamp = self._node.get_clock().now().to_msg()
        msg.status = [self.status()]
        self.pub.publish(msg)
