"""Launch the nodes of ``uaman run`` on a config (ros2 launch uaman uaman.launch.py config:=FILE).

Arguments: config (a parameter file, default share/uaman/config/acrobot.yaml),
mode (lockstep or realtime), only (a comma-separated subset of plant,
trajectory, controller, recorder: the others run on other hosts), record
(true: the recorder writes the bag `bag`, default out/bag; the plant waits for
it), storage (mcap or sqlite3), out (the run directory: params.yaml, stats;
default runs/<config>-<time>-launch), markers (true: the markers node for
RViz/Foxglove) and priority (realtime: SCHED_FIFO priority of the nodes, 0 off;
default '': the config's, 50), controller (the node name of your own
controller, which you start: uaman's controller is then not launched; docs/contract.md)
and view (a port: the view node serves the run on a Foxglove WebSocket server there,
docs/seeing.md; default '': none). The parameters are those `uaman run` writes
(uaman_tools.launch_plan); when the plant has run the config's duration
(or any node exits) the others are stopped in uaman run's order, the
recorder last, and the launch ends. Like `uaman run`, set ROS_DOMAIN_ID and
ROS_AUTOMATIC_DISCOVERY_RANGE (LOCALHOST on one machine, SUBNET across hosts)
in the shell to isolate the run.
"""

import os
import signal

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown, matches_action
from launch.events.process import SignalProcess
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from uaman_config.params import BAG_STORAGES, MODES
from uaman_tools.launch_plan import launch_plan, stop_chain


def _nodes(context):
    def arg(name):
        return LaunchConfiguration(name).perform(context)

    specs, out = launch_plan(config=arg('config'), mode=arg('mode'), only=arg('only'),
                             record=arg('record').lower() == 'true', bag=arg('bag'),
                             storage=arg('storage'), out=arg('out'),
                             markers=arg('markers').lower() == 'true',
                             priority=int(arg('priority')) if arg('priority') else None,
                             controller=arg('controller'),
                             view=int(arg('view')) if arg('view') else None)
    nodes = {}
    for spec in specs:
        # the recorder drains and closes the bag: give it uaman run's 30 s before SIGTERM
        timeout = {'sigterm_timeout': '30'} if spec.name == 'recorder' else {}
        nodes[spec.name] = Node(package='uaman', executable=spec.executable, name=spec.name,
                                parameters=list(spec.parameters), output='screen', **timeout)
    actions = list(nodes.values())
    # as uaman run: once a node exits (the plant after its duration), the others stop in order
    for name, following in stop_chain(list(nodes)):
        then = (EmitEvent(event=SignalProcess(signal_number=signal.SIGINT,
                                              process_matcher=matches_action(nodes[following])))
                if following else EmitEvent(event=Shutdown(reason=f'the run has ended; files in {out}')))
        actions.append(RegisterEventHandler(OnProcessExit(target_action=nodes[name], on_exit=[then])))
    return actions


def generate_launch_description():
    default = os.path.join(get_package_share_directory('uaman'), 'config', 'acrobot.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default, description='the config file of the run'),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=list(MODES),
                              description='lockstep: one step per torque, on /clock; realtime: 1 kHz'),
        DeclareLaunchArgument('only', default_value='',
                              description='comma-separated subset: plant,trajectory,controller,recorder'),
        DeclareLaunchArgument('record', default_value='true',
                              description='true: the recorder writes the bag'),
        DeclareLaunchArgument('bag', default_value='', description="the bag directory; '': out/bag"),
        DeclareLaunchArgument('storage', default_value='mcap', choices=list(BAG_STORAGES),
                              description="the bag's storage"),
        DeclareLaunchArgument('out', default_value='',
                              description="the run directory; '': runs/<config>-<time>-launch"),
        DeclareLaunchArgument('markers', default_value='false',
                              description='true: the RViz markers node too'),
        DeclareLaunchArgument('priority', default_value='',
                              description="realtime: SCHED_FIFO priority 1..99, 0 off; '': the config's"),
        DeclareLaunchArgument('controller', default_value='',
                              description="the node name of your own controller (docs/contract.md), "
                              "started by you; '': uaman's controller"),
        DeclareLaunchArgument('view', default_value='',
                              description="a port: serve the run on a Foxglove WebSocket server (8765 is "
                              "the app's default); '': no view"),
        OpaqueFunction(function=_nodes),
    ])
