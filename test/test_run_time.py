"""What may not change or hang while the nodes run: fixed parameters, bounded waits, the stop."""

from pathlib import Path

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402

from support.waiting import spin_until  # noqa: E402

pytestmark = pytest.mark.nodes
CONFIG = Path(__file__).resolve().parents[1] / 'config'


def _node(name: str, ctx, tmp_path: Path):
    """One uaman node of ``name``, as uaman run starts it (real time: use_sim_time false)."""
    if name == 'plant':
        from uaman_ros.plant_node import PlantNode
        return PlantNode(context=ctx)
    if name == 'trajectory':
        from uaman_ros.trajectory_node import TrajectoryNode
        return TrajectoryNode(context=ctx)
    if name == 'controller':
        from uaman_ros.controller_node import ControllerNode
        return ControllerNode(context=ctx)
    if name == 'markers':
        from uaman_ros.markers_node import MarkersNode
        return MarkersNode(context=ctx)
    from uaman_tools.recorder_node import RecorderNode
    return RecorderNode(context=ctx)


@pytest.mark.parametrize('name', ['plant', 'trajectory', 'controller', 'markers', 'recorder'])
def test_use_sim_time_is_refused_at_run_time(ros, tmp_path, name):
    # ["plant", "use_sim_time", true] in real time: the plant stopped stepping without a word and
    # the run failed 80 s later; now every node refuses it with the reason, as `ros2 param set` asks
    ctx, ex = ros(['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml'),
                   '-p', f'recorder:bag:={tmp_path / "bag"}'])
    node = _node(name, ctx, tmp_path)
    client_node = rclpy.create_node('param_client', context=ctx)
    ex.add_node(node)
    ex.add_node(client_node)
    client = AsyncParameterClient(client_node, name)
    assert spin_until(ex, client.services_are_ready)

    def call(params):
        fut = client.set_parameters(params)
        assert spin_until(ex, fut.done)
        return fut.result().results

    res = call([Parameter('use_sim_time', value=True)])
    assert not res[0].successful
    assert 'use_sim_time cannot change at run time' in res[0].reason and '--mode' in res[0].reason
    assert node.get_parameter('use_sim_time').value is False
    assert not node.get_clock().ros_time_is_active  # the clock the loop runs on is unchanged
    assert call([Parameter('use_sim_time', value=False)])[0].successful  # the same value: no change
    if name == 'controller':  # one by one (as `ros2 param set` sends them): the gain is still taken
        res = call([Parameter('use_sim_time', value=True), Parameter('eta', value=2.5)])
        assert [r.successful for r in res] == [False, True] and node.law.eta == 2.5
    assert node.get_parameter('use_sim_time').value is False
    client_node.destroy_node()
    node.close()
    node.destroy_node()


# -- start-up: every wait has a bound --------------------------------------------------

def _plant(ros, *overrides):
    from uaman_ros.plant_node import PlantNode
    args = ['--ros-args', '--params-file', str(CONFIG / 'acrobot.yaml')]
    for o in overrides:
        args += ['-p', f'plant:{o}']
    ctx, ex = ros(args)
    plant = PlantNode(context=ctx)
    ex.add_node(plant)
    return ctx, ex, plant


def _controller(ctx, ex, name='controller'):
    """A node that publishes torque and takes state: what the plant waits for."""
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from uaman_ros.ros_common import QOS_STREAM
    node = rclpy.create_node(name, context=ctx)
    node.create_publisher(Float64, 'torque', QOS_STREAM)
    node.create_subscription(JointState, 'state', lambda m: None, QOS_STREAM)
    ex.add_node(node)
    return node


@pytest.mark.parametrize('override, controller, missing', [
    ('torque_source:=nobody', 'controller', "missing 'nobody' (torque_source) publishing /torque and taking "
                                            '/state'),
    ('wait_for:=nobody', 'controller', "missing 'nobody' (wait_for) taking /state"),
    ('wait_for:=recorder', None, 'missing a controller publishing /torque and taking /state, '
                                 "'recorder' (wait_for) taking /state"),
])
def test_a_plant_waiting_for_a_node_that_never_comes_gives_up_naming_it(ros, override, controller, missing):
    # `plant.torque_source: nobody` or `wait_for: nobody` waited for ever
    import time
    t0 = time.monotonic()
    ctx, ex, plant = _plant(ros, override, 'startup_timeout:=1.5')
    other = _controller(ctx, ex, controller) if controller else None
    assert spin_until(ex, lambda: plant.done, 10.0)
    assert 1.5 <= time.monotonic() - t0 < 10.0 and not plant.started and plant.exit_code == 1
    assert missing in plant.not_started and 'startup_timeout' in plant.not_started
    assert plant.stats()['not_started'] == plant.not_started
    if other is not None:
        other.destroy_node()
    plant.destroy_node()


def test_a_run_naming_a_controller_that_never_comes_fails_in_bounded_time(domain, tmp_path):
    import time
    from uaman_config.config import load_config
    from uaman_tools.runner import run
    cfg = load_config(CONFIG / 'acrobot.yaml')
    cfg = cfg.with_overrides('plant', torque_source='nobody', startup_timeout=3.0)
    t0 = time.monotonic()
    rep = run(cfg, out=tmp_path, mode='lockstep', duration=1.0, domain=domain, log=lambda *a: None)
    assert time.monotonic() - t0 < 40.0  # the plant's bound, the ordered stop, not the runner's limit
    assert not rep.ok and 'plant' in rep.failed
    line = [m for m in rep.messages if m.startswith('plant exited with code 1')]
    assert line and "not started after 3 s (startup_timeout): missing 'nobody' (torque_source)" in line[0]
