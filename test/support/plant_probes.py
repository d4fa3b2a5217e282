"""A plant node in this process and a probe that stands in for its controller (tests of the plant)."""

from __future__ import annotations

from pathlib import Path

CONFIG = Path(__file__).resolve().parents[2] / 'config'


def plant_node(ros, *overrides: str, config: str = 'acrobot.yaml'):
    """Start rclpy (the ``ros`` fixture) with ``config``'s parameters and ``plant:KEY:=VALUE`` overrides.

    Returns (context, executor, the plant node, added to the executor).
    """
    from uaman_ros.plant_node import PlantNode
    args = ['--ros-args', '--params-file', str(CONFIG / config)]
    for o in overrides:
        args += ['-p', f'plant:{o}']
    ctx, ex = ros(args)
    plant = PlantNode(context=ctx)
    ex.add_node(plant)
    return ctx, ex, plant


def controller_probe(ctx, ex, name: str = 'controller'):
    """Return a node that publishes torque and takes state (what the plant waits for), and what it took.

    Returns (node, its torque publisher, the states taken, the /diagnostics arrays taken).
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from uaman_ros.ros_common import QOS_STREAM
    probe = rclpy.create_node(name, context=ctx)
    pub = probe.create_publisher(Float64, 'torque', QOS_STREAM)
    states: list = []
    diags: list = []
    probe.create_subscription(JointState, 'state', states.append, QOS_STREAM)
    probe.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 10)
    ex.add_node(probe)
    return probe, pub, states, diags
