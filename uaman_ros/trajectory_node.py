"""The trajectory node: streams a feasible reference ahead of the plant.

Publishes ``reference`` (sensor_msgs/JointState: position q_r, velocity q_r',
effort q_r'' in rad/s^2, stamp = the sample's time k dt), one message per
sample, ``lookahead`` samples ahead of the latest ``state`` it has seen.
A malformed state is rejected and counted (uaman_ros.messages).
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState

from uaman_config.config import reference_from
from uaman_ros.messages import Diagnostics, Rejections
from uaman_config.params import NODES
from uaman_ros.ros_common import JOINT_NAMES, QOS_REFERENCE, QOS_STREAM, run_nodes
from uaman_ros.ros_params import ParameterSet
from uaman_ros.wire import JointStateWire

__all__ = ['MAX_JUMP', 'TrajectoryNode', 'main']

MAX_JUMP = 1000
"""A state more than this many steps ahead of the last one is rejected (a stray stamp)."""


class TrajectoryNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('trajectory', **kwargs)
        self.params = ParameterSet(self, NODES['trajectory'])
        p = self.params.values
        self.reference = reference_from(p, duration=p['duration'])
        self.names = JOINT_NAMES[self.reference.model.name]
        self._wire = JointStateWire(self.names)  # messages serialized directly
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.lookahead = p['lookahead']
        self.next_k = 0
        self.last_state_k = -1
        self.rejected = Rejections(self)
        self.diagnostics = Diagnostics(self, values=lambda: {'published': self.next_k,
                                                             'latest_state': self.last_state_k},
                                       rejections=self.rejected)
        self.pub = self.create_publisher(JointState, 'reference', QOS_REFERENCE)
        self.create_subscription(JointState, 'state', self.on_state, QOS_STREAM)
        self.get_logger().info(f'{self.reference.description}, {len(self.reference)} samples; '
                               f'max feasibility residual {abs(self.reference.residual()).max():.1e} N m')
        self.publish_until(self.lookahead)

    def publish_until(self, k_end: int) -> None:
        """Publish samples next_k..k_end - 1 (held after the reference's end)."""
        while self.next_k < k_end:
            r = self.reference.sample(self.next_k)
            self.pub.publish(self._wire.pack(self.next_k * self.dt_ns, r[0:2], r[2:4], r[4:6]))
            self.next_k += 1

    def on_state(self, msg: JointState) -> None:
        got = self.rejected.take('state', msg, names=self.names, dt_ns=self.dt_ns, last=self.last_state_k,
                                 max_jump=MAX_JUMP)
        if got is None:
            return
        k, _ = got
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
