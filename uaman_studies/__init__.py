"""Offline studies: single and batch runs, studies of laws x scenarios, basins, the paper's claims.

ROS-free: the same mathematics the nodes run (uaman_sim, uaman_control), driven offline.
"""
