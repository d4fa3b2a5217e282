"""uaman: an ament_python package that also installs with pip."""

from glob import glob

from setuptools import setup

package_name = 'uaman'

setup(
    name=package_name,
    version='0.1.0',
    packages=['uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config', 'uaman_bags', 'uaman_studies',
              'uaman_ros', 'uaman_tools'],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
    ],
    # ROS 2 packages (rclpy, sensor_msgs, ...) come from the ROS installation or
    # from the ros-jazzy-* wheels (requirements.txt); see package.xml.
    install_requires=['setuptools', 'numpy', 'scipy', 'matplotlib', 'pyyaml', 'rosbags>=0.11.9,<0.12',
                      'dask[distributed]', 'foxglove-sdk'],
    zip_safe=True,
    maintainer='uaman developers',
    maintainer_email='dev@uaman.invalid',
    description='Simulated hardware-in-the-loop control of two-link underactuated manipulators',
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'uaman = uaman_tools.cli:main',
            'plant = uaman_ros.plant_node:main',
            'trajectory = uaman_ros.trajectory_node:main',
            'controller = uaman_ros.controller_node:main',
            'recorder = uaman_ros.recorder_node:main',
            'markers = uaman_ros.markers_node:main',
            'view = uaman_ros.view_node:main',
        ],
    },
)
