"""A run with one parameter changed through the controller's service once its state passes a time."""

from __future__ import annotations

from pathlib import Path

from support.waiting import run_in_thread

__all__ = ['run_with_a_change']


def run_with_a_change(*, cfg, out: Path, mode: str, duration: float, domain: int, name: str,
                      value, at: float | None):
    """Run ``cfg`` and set the controller's ``name`` to ``value`` once a state stamped ``at`` s is out.

    A node 'tuner' on the run's domain does what ``ros2 param set`` does
    (set_parameters on /controller); ``at`` None changes nothing. Returns
    the run's report; asserts that the change was answered as successful.
    """
    import rclpy
    import rclpy.executors
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from sensor_msgs.msg import JointState

    from uaman_ros.ros_common import QOS_STREAM

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('tuner', context=ctx)
    latest = [0]

    def on_state(m: JointState) -> None:
        latest[0] = m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
    node.create_subscription(JointState, 'state', on_state, QOS_STREAM)
    client = AsyncParameterClient(node, 'controller')
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    th, box = run_in_thread(cfg=cfg, out=out, mode=mode, duration=duration, domain=domain,
                            log=lambda *a: None)
    future = None
    try:
        while th.is_alive():
            ex.spin_once(timeout_sec=0.005)
            if (at is not None and future is None and latest[0] >= at * 1e9
                    and client.services_are_ready()):
                future = client.set_parameters([Parameter(name, value=value)])
        if at is not None:
            assert future is not None, f'no state stamped {at} s seen, or no parameter service'
            assert future.done(), 'the controller did not answer the parameter change before the run ended'
            assert future.result().results[0].successful, future.result().results[0].reason
    finally:
        th.join()
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    return box['report']
