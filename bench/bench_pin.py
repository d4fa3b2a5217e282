"""What pinning a stream costs per message (uaman_ros.messages.StreamPin), and what rclpy offers.

    python bench/bench_pin.py [--domain 88] [--n 20000]

Prints: the cost of StreamPin.admit per message (the check every node makes on
every state, reference and torque), of its parts (a matched-publisher count;
the graph query it makes every 0.2 s and when the count changes), and what a
two-argument subscription callback receives with the standard executor and
with the EventsExecutor (rclpy here: no publisher GID in MessageInfo; the
EventsExecutor fails on such a callback).
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--domain', type=int, default=88)
    ap.add_argument('--n', type=int, default=20000)
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from std_msgs.msg import Float64

    from uaman_ros.messages import StreamPin
    from uaman_ros.ros_common import QOS_STREAM

    rclpy.init(domain_id=args.domain)
    node = rclpy.create_node('bench_pin')
    owner = rclpy.create_node('owner')
    sub = node.create_subscription(Float64, 'torque', lambda m: None, QOS_STREAM)
    pub = owner.create_publisher(Float64, 'torque', QOS_STREAM)
    t0 = time.monotonic()
    while sub.get_publisher_count() < 1 and time.monotonic() - t0 < 5.0:
        time.sleep(0.01)
    pin = StreamPin(node, sub, owner='owner')
    n = args.n

    def per_call(f, count):
        t = time.perf_counter()
        for _ in range(count):
            f()
        return (time.perf_counter() - t) / count * 1e6

    admit = per_call(pin.admit, n)
    count = per_call(sub.get_publisher_count, n)
    graph = per_call(lambda: node.get_publishers_info_by_topic('/torque'), max(1, n // 20))
    print(f'StreamPin.admit {admit:.1f} us per message (at 1 kHz: {admit / 10:.2f} % of a core); '
          f'matched-publisher count {count:.1f} us; graph query {graph:.0f} us (every 0.2 s)')
    print(f'admitted: {pin.ok}, pinned endpoints {pin.live}')

    execs = (('SingleThreadedExecutor', SingleThreadedExecutor), ('EventsExecutor', EventsExecutor))
    for name, make in execs:
        got = []
        n2 = rclpy.create_node(f'info_{name.lower()}')
        n2.create_subscription(Float64, 'torque', lambda msg, info: got.append(info), QOS_STREAM)
        ex = make()
        ex.add_node(n2)
        t0 = time.monotonic()
        try:
            while not got and time.monotonic() - t0 < 3.0:
                pub.publish(Float64(data=1.0))
                ex.spin_once(timeout_sec=0.05)
            what = sorted(got[0]) if got else 'nothing'
        except Exception as exc:  # the EventsExecutor here
            what = f'{type(exc).__name__}: {exc}'
        print(f'{name}, callback(msg, info): {what}')
        ex.remove_node(n2)
        ex.shutdown()
        n2.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
