"""The ROS 2 layer: the nodes (plant, trajectory, controller, markers) and their plumbing.

Imports rclpy and the layers below it (uaman_config, uaman_sim, uaman_traj, uaman_control);
nothing below imports it.
"""
