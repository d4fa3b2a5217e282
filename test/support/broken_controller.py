"""Controllers that break one rule of docs/contract.md each, for test_conform (no uaman import).

``python broken_controller.py BREACH``: a zero-torque controller (one torque per state, from
the state's stamp) that breaks the rule BREACH as its docstring in BREACHES says. Every
breach that repeats does so at states k with k % EVERY == OFFSET, so a run of n steps
shows it (n - OFFSET - 1) // EVERY + 1 times.
"""

from __future__ import annotations

import math
import os
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float32, Float64

EVERY, OFFSET = 100, 7

BREACHES = {
    'none': 'keeps the contract',
    'type': 'publishes torque as std_msgs/Float32',
    'qos': 'publishes torque BEST_EFFORT',
    'silent': 'never publishes a torque',
    'twice': 'answers every EVERY-th state twice',
    'nan': 'answers the state at step 500 with NaN once (its resend properly)',
    'limit': 'answers every EVERY-th state with 50 N m',
    'early': 'publishes 5 torques before the first state',
    'state': 'also publishes on state',
    'dies': 'exits at step 500',
    'restarts': 'replaces its node by a new one of the same name at step 500',
    'two': 'runs two nodes of the same name',
}


def stamp_ns(msg: JointState) -> int:
    """Return the state's stamp in ns."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class Broken(Node):
    """A zero-torque controller that breaks ``breach``; ``on_step(k)`` may replace it at step k."""

    def __init__(self, breach: str, *, name: str = 'broken', on_step=None) -> None:
        """Create the node: state subscription, torque publisher, and what the breach needs."""
        super().__init__(name)
        self.breach, self.on_step, self.answered = breach, on_step, set()
        qos = QoSProfile(depth=10, reliability=(ReliabilityPolicy.BEST_EFFORT if breach == 'qos'
                                                else ReliabilityPolicy.RELIABLE))
        self.kind = Float32 if breach == 'type' else Float64
        self.pub = self.create_publisher(self.kind, 'torque', qos)
        self.early = 5 if breach == 'early' else 0
        if not self.early:
            self.create_subscription(JointState, 'state', self.on_state, 10)
        if breach == 'state':
            self.create_publisher(JointState, 'state', 10)
        self._early_timer = self.create_timer(0.01, self.before_start) if self.early else None

    def before_start(self) -> None:
        """'early': once the plant and the recorder listen, publish torques, then take states.

        The plant starts only once a node takes state (and 0.3 s later): the torques come before
        its first state however late their reader matches.
        """
        if self.early and self.pub.get_subscription_count() >= 2:
            for _ in range(self.early):
                self.pub.publish(Float64(data=0.0))
            self.early = 0
            self.destroy_timer(self._early_timer)
            self.create_subscription(JointState, 'state', self.on_state, 10)

    def on_state(self, msg: JointState) -> None:
        """Answer the state (zero torque), the breach's way."""
        t = stamp_ns(msg)
        k = t // 1_000_000
        if self.breach == 'silent':
            return
        if self.on_step is not None and k == 500:
            self.on_step(self)
            return
        u = 0.0
        if self.breach == 'nan' and k == 500 and t not in self.answered:
            u = math.nan
        elif self.breach == 'limit' and k % EVERY == OFFSET:
            u = 50.0
        self.answered.add(t)
        self.pub.publish(self.kind(data=u))
        if self.breach == 'twice' and k % EVERY == OFFSET:
            self.pub.publish(self.kind(data=u))


def main() -> None:
    """Run the controller of ``sys.argv[1]`` until SIGINT."""
    breach = sys.argv[1]
    rclpy.init()
    from rclpy.executors import SingleThreadedExecutor
    executor = SingleThreadedExecutor()

    def restart(node: Broken) -> None:
        executor.remove_node(node)
        node.destroy_node()
        executor.add_node(Broken('none'))

    hooks = {'dies': lambda node: os._exit(3), 'restarts': restart}
    executor.add_node(Broken(breach, on_step=hooks.get(breach)))
    if breach == 'two':
        executor.add_node(Broken('none'))
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


if __name__ == '__main__':
    main()
