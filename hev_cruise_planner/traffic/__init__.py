"""Car following and traffic: lead vehicles, the gap band and safety filter, the ACC baseline, the following
harness, and the SUMO co-simulation (:mod:`.sumo`, the only module that imports SUMO).

A layer beside :mod:`hev_cruise_planner.sim`: it imports the vehicle and the plant, never ROS; nothing below it
imports it.
"""
