"""How long a stray killed with SIGKILL keeps a pinned stream refused: its endpoint's DDS lease.

    python bench/bench_lease.py [--domain 89] [--runs 2]

A node named ``plant`` pins the ``torque`` endpoint of a node named ``controller``
(uaman_ros.messages.StreamPin); a stray process publishes torque at 100 Hz; once the
pin has seen it, the stray gets SIGKILL (or, for comparison, SIGINT: rclpy closes its
endpoint). Prints, per run and signal, how long after the signal the pin stays refused
(the stray's endpoint stays in the graph until its participant's lease ends).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time

STRAY = '''
import rclpy, time
from std_msgs.msg import Float64
from uaman_ros.ros_common import QOS_STREAM
rclpy.init()
n = rclpy.create_node("stray")
p = n.create_publisher(Float64, "torque", QOS_STREAM)
try:
    while True:
        p.publish(Float64(data=1.0))
        time.sleep(0.01)
except KeyboardInterrupt:  # rclpy's handler has shut the context down: the endpoint is gone
    pass
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--domain', type=int, default=89)
    ap.add_argument('--runs', type=int, default=2)
    args = ap.parse_args()
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from std_msgs.msg import Float64
    from uaman_ros.messages import StreamPin
    from uaman_ros.ros_common import QOS_STREAM

    rclpy.init()
    node = rclpy.create_node('plant')
    sub = node.create_subscription(Float64, 'torque', lambda m: None, QOS_STREAM)
    owner = rclpy.create_node('controller')
    owner.create_publisher(Float64, 'torque', QOS_STREAM)
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(node)
    ex.add_node(owner)

    def spin(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)

    def until(cond, timeout: float) -> float:
        t0 = time.monotonic()
        while not cond() and time.monotonic() - t0 < timeout:
            spin(0.1)
            pin.check()
        return time.monotonic() - t0

    spin(2.0)
    pin = StreamPin(node, sub, owner='controller')
    pin.check()
    for run in range(args.runs):
        for sig in (signal.SIGKILL, signal.SIGINT):
            stray = subprocess.Popen([sys.executable, '-c', STRAY], env=os.environ)
            until(lambda: bool(pin.strays), 30.0)
            spin(1.0)
            stray.send_signal(sig)
            stray.wait()
            refused = until(lambda: pin.ok, 60.0)
            print(f'run {run + 1}, {signal.Signals(sig).name}: refused {refused:.1f} s after the signal')
    node.destroy_node()
    owner.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
