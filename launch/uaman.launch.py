"""Launch the plant, trajectory and controller on a config (ros2 launch uaman uaman.launch.py).

Arguments: config (a parameter file, default share/uaman/config/acrobot.yaml)
and mode (realtime or lockstep). Like `uaman run`, set ROS_DOMAIN_ID and
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST in the shell to isolate the run.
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

    def wanted(name):
        return IfCondition(PythonExpression(["'", only, "' in ('', 'all') or '", name, "' in '",
                                             only, "'.split(',')"]))

    return LaunchDescription([
        DeclareLaunchArgument('config', default_value=default),
        DeclareLaunchArgument('mode', default_value='lockstep'),
        DeclareLaunchArgument('only', default_value='',
                              description='comma-separated subset: plant,trajectory,controller'),
        Node(package='uaman', executable='trajectory', name='trajectory', condition=wanted('trajectory'),
             parameters=[config, {'use_sim_time': sim}], output='screen'),
        Node(package='uaman', executable='controller', name='controller', condition=wanted('controller'),
             parameters=[config, {'use_sim_time': sim}], output='screen'),
        Node(package='uaman', executable='plant', name='plant', condition=wanted('plant'),
             parameters=[config, {'mode': mode}], output='screen'),
    ])
