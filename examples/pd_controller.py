"""An Acrobot controller for uaman, written from docs/contract.md alone (no uaman import).

Collocated PD + feed-forward on the actuated joint q2 (u_r: the actuated row of the model at the
reference sample with the state's stamp); q1 is not controlled and falls off the inverted orbit.
"""
import math
import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

A2, A3, A5 = 0.00506, 0.00338, 0.0379  # the Acrobot's a2, a3 (kg m^2), a5 (N m)


def stamp(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


class PDController(Node):
    def __init__(self):
        super().__init__('pd_controller')
        self.kp = self.declare_parameter('kp', 4.0).value  # N m/rad
        self.kd = self.declare_parameter('kd', 0.3).value  # N m s/rad
        self.add_post_set_parameters_callback(  # set at run time (ros2 param set, the view): taken
            lambda params: [setattr(self, p.name, p.value) for p in params if p.name in ('kp', 'kd')])
        self.reference, self.waiting, self.answered = {}, None, (None, 0.0)
        window = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL)  # and RELIABLE
        self.create_subscription(JointState, 'reference', self.on_reference, window)
        self.create_subscription(JointState, 'state', self.on_state, 1)  # the latest only
        self.torque = self.create_publisher(Float64, 'torque', 100)

    def on_reference(self, msg):
        self.reference[stamp(msg)] = msg  # samples by stamp (ns), in stamp order
        if self.waiting is not None and stamp(self.waiting) in self.reference:
            self.on_state(self.waiting)

    def on_state(self, msg):
        k, r = stamp(msg), self.reference.get(stamp(msg))
        self.waiting = msg if r is None else None  # its sample has not come yet: answer it then
        if r is None or (k == self.answered[0] and time.monotonic() - self.answered[1] < 1.0):
            return  # (a copy of the state just answered is not answered again)
        q2, dq2 = msg.position[1], msg.velocity[1]
        (p1, p2), (v1, v2), (a1, a2) = r.position, r.velocity, r.effort  # q_r, q_r', q_r''
        u_r = (A2 - A3 * math.cos(p2)) * a1 + A2 * a2 - A3 * math.sin(p2) * v1 ** 2 + A5 * math.sin(p1 + p2)
        self.torque.publish(Float64(data=u_r + self.kp * (p2 - q2) + self.kd * (v2 - dq2)))
        self.answered = (k, time.monotonic())
        while next(iter(self.reference)) < k - 1_000_000_000:  # drop samples 1 s behind
            del self.reference[next(iter(self.reference))]


if __name__ == '__main__':
    rclpy.init()
    try:
        rclpy.spin(PDController())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # SIGINT: uaman run stops its controller so when the run is over
