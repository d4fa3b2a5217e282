"""The three nodes in one process on one executor, still talking over topics."""

from __future__ import annotations

import sys

from uaman_ros.controller_node import ControllerNode
from uaman_ros.plant_node import PlantNode
from uaman_ros.ros_common import run_nodes
from uaman_ros.trajectory_node import TrajectoryNode


def main(args: list[str] | None = None) -> int:
    """Run trajectory, controller and plant in one process on one executor; the exit code."""
    return run_nodes([TrajectoryNode, ControllerNode, PlantNode], args)


if __name__ == '__main__':
    sys.exit(main())
