"""Launch the plant, trajectory and controller on a config (ros2 launch uaman uaman.launch.py).

Arguments: config (a parameter file, default share/uaman/config/acrobot.yaml),
mode (realtime or lockstep), only (a comma-separated subset of plant,
trajectory, controller, recorder: the others run on other hosts), record
(true: the recorder writes the bag `bag`, default bag_<time>; the plant
waits for it) and markers (true: the markers node for RViz/Foxglove). Like
`uaman run`, set ROS_DOMAIN_ID and ROS_AUTOMATIC_DISCOVERY_RANGE (LOCALHOST
on one machine, SUBNET across hosts) in the shell to isolate the run.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    default = os.path.join(get_package_share_directory('uaman'), 'config', 'acrobot.yaml')
    config = LaunchConfiguration('config')
    mode = LaunchConfiguration('mode')
    sim = PythonExpression(["'", mode, "' == 'lockstep'"])
    only = LaunchConfiguration('only')
    record = LaunchConfiguration('record')
    recording = PythonExpression(["'", record, "' == 'true' and ('", only, "' in ('', 'all') or "
                                  "'recorder' in '", only, "'.split(','))"])

    def wanted(name):
        return IfCondition(PythonExpression(["'", only, "' in ('', 'all') or '", name, "' in '",
                                             only, "'.split(',')"]))

    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default),
        DeclareLaunchArgument('mode', default_value='lockstep'),
        DeclareLaunchArgument('only', default_value='',
                              description='comma-separated subset: plant,trajectory,controller,recorder'),
        DeclareLaunchArgument('record', default_value='true'),
        DeclareLaunchArgument('bag', default_value=''),
        DeclareLaunchArgument('markers', default_value='false'),
        Node(package='uaman', executable='recorder', name='recorder', condition=IfCondition(recording),
             parameters=[{'bag': LaunchConfiguration('bag')}], output='screen'),
        Node(package='uaman', executable='markers', name='markers',
             condition=IfCondition(LaunchConfiguration('markers')), parameters=[config], output='screen'),
        Node(package='uaman', executable='trajectory', name='trajectory', condition=wanted('trajectory'),
             parameters=[config, {'use_sim_time': sim}], output='screen'),
        Node(package='uaman', executable='controller', name='controller', condition=wanted('controller'),
             parameters=[config, {'use_sim_time': sim}], output='screen'),
        Node(package='uaman', executable='plant', name='plant', condition=wanted('plant'),
             parameters=[config, {'mode': mode,
                                  'wait_for': PythonExpression(["'recorder' if ", recording, " else ''"])}],
             output='screen'),
    ])
