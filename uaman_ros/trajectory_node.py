"""The trajectory node: streams a feasible reference ahead of the plant.

Publishes ``reference`` (sensor_msgs/JointState: position q_r, velocity q_r',
effort q_r'' in rad/s^2, stamp = the sample's time k dt), one message per
sample, ``lookahead`` samples ahead of the latest ``state`` it has seen.
A malformed state is rejected and counted (uaman_ros.messages); states are
taken from the plant's endpoint only (messages.StreamPin).
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState

from uaman_config.config import reference_from
from uaman_ros.messages import MAX_JUMP, Diagnostics, Rejections, StreamPin
from uaman_config.params import NODES
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, QOS_STREAM, joint_state, run_nodes
from uaman_ros.ros_params import ParameterSet

__all__ = ['MAX_JUMP', 'TrajectoryNode', 'main']


class TrajectoryNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory', **kwargs)
        self.params = ParameterSet(self, NODES['trajectory'])
        p = self.params.values
        self.reference = reference_from(p, duration=p['duration'])
        self.names = JOINT_NAMES[self.reference.model.name]
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.lookahead = p['lookahead']
        self.next_k = 0
        self.last_state_k = -1
        self.republished = 0  # windows sent again for a resent state
        self.rejected = Rejections(self)
        self.diagnostics = Diagnostics(self, values=lambda: {'published': self.next_k,
                                                             'latest_state': self.last_state_k,
                                                             'republished': self.republished},
                                       rejections=self.rejected)
        self.pub = self.create_publisher(JointState, 'reference', QOS_REFERENCE)
        self.pin = StreamPin(self, self.create_subscription(JointState, 'state', self.on_state, QOS_STREAM),
                             owner='plant')
        self.get_logger().info(f'{self.reference.description}, {len(self.reference)} samples; '
                               f'max feasibility residual {abs(self.reference.residual()).max():.1e} N m')
        self.publish_until(self.lookahead)

    def publish_until(self, k_end: int) -> None:
        """Publish samples next_k..k_end - 1 (held after the reference's end)."""
        while self.next_k < k_end:
            self._publish(self.next_k)
            self.next_k += 1

    def _publish(self, k: int) -> None:
        r = self.reference.sample(k)
        self.pub.publish(joint_state(self.names, k * self.dt_ns, r[0:2], r[2:4], r[4:6]))

    def on_state(self, msg: JointState) -> None:
        if not self.pin.admit():
            self.rejected('state', 'unpinned', f'publishers {self.pin.describe()}')
            return
        got = self.rejected.take('state', msg, names=self.names, dt_ns=self.dt_ns, last=self.last_state_k,
                                 max_jump=MAX_JUMP)
        if got is None:
            return
        k, _ = got
        if k == self.last_state_k and self.next_k > k:
            # the plant sent this state again (nothing answered it): a reader may have refused
            # samples (a stray on the stream): send the window ahead again
            self.republished += 1
            for j in range(k, self.next_k):
                self._publish(j)
        self.last_state_k = k
        # a first state far ahead (a restarted trajectory node): stream from there
        self.next_k = max(self.next_k, k - self.lookahead)
        self.publish_until(k + 1 + self.lookahead)

    def close(self) -> None:
        self.diagnostics.publish()
        if self.rejected.total():
            self.get_logger().info(', '.join(f'{k} {v}' for k, v in self.rejected.counts.items()))


def main(args: list[str] | None = None) -> int:
    return run_nodes([TrajectoryNode], args)


if __name__ == '__main__':
    sys.exit(main())
