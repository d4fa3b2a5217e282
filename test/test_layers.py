"""The packages import downward only: mathematics <- configuration <- bags, studies, ROS <- tools."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# each package and the packages it may import (besides itself)
LAYERS = {
    'uaman_sim': set(),
    'uaman_traj': {'uaman_sim'},
    'uaman_control': {'uaman_sim', 'uaman_traj'},
    'uaman_config': {'uaman_sim', 'uaman_traj', 'uaman_control'},
    'uaman_bags': {'uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config'},
    'uaman_studies': {'uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config', 'uaman_bags'},
    'uaman_ros': {'uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config', 'uaman_bags'},
    'uaman_tools': {'uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config', 'uaman_bags', 'uaman_studies',
                    'uaman_ros'},
}
ROS_FREE = ('uaman_sim', 'uaman_traj', 'uaman_control', 'uaman_config', 'uaman_bags', 'uaman_studies')
ROS_MODULES = {'rclpy', 'rosidl_runtime_py', 'rosidl_parser', 'rosbag2_py', 'launch', 'launch_ros',
               'ament_index_python', 'builtin_interfaces', 'rcl_interfaces'}
"""Top-level ROS 2 modules; any ``*_msgs``, ``*_srvs`` or ``*_interfaces`` package is one too."""


def _ros(names: set[str]) -> set[str]:
    return {n for n in names if n in ROS_MODULES or n.endswith(('_msgs', '_srvs', '_interfaces'))}


def _imports(path: Path) -> set[str]:
    """Top-level names of every module that ``path`` imports, at any depth of the code."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name.split('.')[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split('.')[0])
    return names


def test_every_package_has_a_layer():
    """Every package has a layer."""
    packages = {p.parent.name for p in ROOT.glob('uaman_*/__init__.py')}
    assert packages == set(LAYERS)


@pytest.mark.parametrize('package', sorted(LAYERS))
def test_a_package_imports_only_the_layers_below_it(package):
    """A package imports only the layers below it."""
    uaman = set(LAYERS) | {'uaman'}
    for path in sorted((ROOT / package).glob('*.py')):
        wrong = (_imports(path) & uaman) - LAYERS[package] - {package}
        assert not wrong, f'{path.relative_to(ROOT)} imports {sorted(wrong)} (above {package})'


@pytest.mark.parametrize('package', ROS_FREE)
def test_the_lower_layers_are_free_of_ros(package):
    """The lower layers are free of ROS."""
    for path in sorted((ROOT / package).glob('*.py')):
        ros = _ros(_imports(path))
        assert not ros, f'{path.relative_to(ROOT)} imports {sorted(ros)}'
