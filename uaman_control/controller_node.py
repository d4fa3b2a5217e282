"""The controller node: closes the loop with a control law at the plant's rate.

Subscribes ``state`` and ``reference`` (sensor_msgs/JointState), looks the
reference up by the state's stamp and publishes ``torque`` (std_msgs/Float64,
N m), one per state. Gains are ROS parameters, changeable at run time.
"""

from __future__ import annotations

import math
import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from uaman_control import LAW_KEYS
from uaman_tools.config import law_from
from uaman_tools.params import NODES
from uaman_tools.ros_common import QOS_REFERENCE, QOS_STREAM, run_nodes, stamp_ns
from uaman_tools.ros_params import ParameterSet

__all__ = ['ControllerNode', 'main']

NODE_LAWS = ('paper',)
"""Laws the node runs; the others precompute gains along the whole reference."""


class ControllerNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__('controller', **kwargs)
        self.params = ParameterSet(self, NODES['controller'], on_change=self._on_change,
                                   check=self._check)
        p = self.params.values
        self.dt_ns = int(round(p['dt'] * 1e9))
        self.law = self._make_law(p)
        self.refs: dict[int, list[float]] = {}
        self.pending: tuple[int, list[float]] | None = None
        self.last_k = -1
        self._low = 0
        self.counts = {'torques': 0, 'repeated_states': 0, 'rejected_states': 0,
                       'rejected_references': 0, 'waited_for_reference': 0}
        self.pub = self.create_publisher(Float64, 'torque', QOS_STREAM)
        self.create_subscription(JointState, 'reference', self.on_reference, QOS_REFERENCE)
        # subscribed once the first reference sample is in: the plant starts the
        # run when it sees a node that publishes torque and subscribes to state
        self._state_sub = None
        self.get_logger().info(f"law {p['law']}: " + ', '.join(
            f'{k} = {p[k]}' for k in LAW_KEYS[p['law']]))

    # -- parameters ---------------------------------------------------------------
    def _make_law(self, p: dict):
        if p['law'] not in NODE_LAWS:
            raise ValueError(f"law {p['law']!r} is not available in the controller node yet (its gains "
                             'are precomputed along the whole reference); run it offline with '
                             f'`uaman simulate`; the node offers {list(NODE_LAWS)}')
        return law_from(p)

    def _check(self, values: dict) -> None:
        self._make_law(values)  # raises ValueError with the reason

    def _on_change(self, name: str, value) -> None:
        self.law = self._make_law(self.params.values)
        self.get_logger().info(f'{name} = {value}: applies from the next control step')

    # -- messages -------------------------------------------------------------------
    @staticmethod
    def _row(msg: JointState, n_eff: int) -> list[float] | None:
        if len(msg.position) != 2 or len(msg.velocity) != 2 or len(msg.effort) != n_eff:
            return None
        row = [*msg.position, *msg.velocity, *msg.effort]
        return row if all(math.isfinite(v) for v in row) else None

    def on_reference(self, msg: JointState) -> None:
        row = self._row(msg, 2)
        if row is None:
            self.counts['rejected_references'] += 1
            self.get_logger().warn('rejected a malformed reference', throttle_duration_sec=1.0)
            return
        k = stamp_ns(msg) // self.dt_ns
        if k <= self.last_k:
            return
        row.append(0.0)  # u_ff: laws that need it precompute their own
        self.refs[k] = row
        if self._state_sub is None:
            self._state_sub = self.create_subscription(JointState, 'state', self.on_state, QOS_STREAM)
        if self.pending is not None and self.pending[0] == k:
            self._control(*self.pending)

    def on_state(self, msg: JointState) -> None:
        k = stamp_ns(msg) // self.dt_ns
        if k <= self.last_k:
            self.counts['repeated_states'] += 1
            return
        row = self._row(msg, 2)
        if row is None:
            self.counts['rejected_states'] += 1
            self.get_logger().warn('rejected a malformed state', throttle_duration_sec=1.0)
            return
        x = row[:4]
        if k in self.refs:
            self._control(k, x)
        else:
            self.counts['waited_for_reference'] += 1
            self.pending = (k, x)

    def _control(self, k: int, x: list[float]) -> None:
        self.pending = None
        u = self.law.torque(k, x, self.refs[k])
        self.last_k = k
        while self._low < k:
            self.refs.pop(self._low, None)
            self._low += 1
        msg = Float64()
        msg.data = u
        self.pub.publish(msg)
        self.counts['torques'] += 1

    def close(self) -> None:
        self.get_logger().info(', '.join(f'{k} {v}' for k, v in self.counts.items()))


def main(args: list[str] | None = None) -> int:
    return run_nodes([ControllerNode], args)


if __name__ == '__main__':
    sys.exit(main())
