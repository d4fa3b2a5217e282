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
