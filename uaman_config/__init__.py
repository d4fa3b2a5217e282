"""Configuration: the parameter table (params) and config files with their builders (config).

ROS-free; imports only the mathematics below it (uaman_sim, uaman_traj, uaman_control).
"""
