# ROS 2 parameters of the hev_cruise_planner node, with their defaults (docs/node.md describes them).
# Generated from hev_cruise_planner/ros/parameters.py (python -m hev_cruise_planner.ros.parameters); edit there.
#   planner --ros-args --params-file config/planner.yaml
#   ros2 run hev_cruise_planner planner --ros-args --params-file \
#       $(ros2 pkg prefix hev_cruise_planner)/share/hev_cruise_planner/config/planner.yaml
# Floating-point parameters must be written with a decimal point (20.0, not 20): their type is double.
hev_cruise_planner:
  ros__parameters:
    # Cruise mode: 'free' (mean speed = target, speed may pulse: Speed-PnG) or 'fixed' (speed held at the
    # target, the battery pulses: SOC-PnG). One of: free, fixed.
    mode: free
    # Plan length t_f, s. 0 = the mode default (20 s free, 100 s fixed). Range [0, 3600]; 0 or 5..3600 s.
    horizon_s: 0.0
    # LGL collocation points per phase (two phases, pulse and glide). Range [3, 60].
    nodes_per_phase: 15
    # Sample period of the published setpoint sequences, s (also in each array's dimension label). Range
    # [0.001, 10]; horizon / period + 1 <= 200000 samples.
    setpoint_period_s: 0.1
    # Path of the vehicle parameter file (YAML, see config/vehicle.yaml). Empty = the bundled file. A file
    # that hev_cruise_planner.vehicle.loader.load_params accepts.
    vehicle_config: ""
    # IPOPT iteration limit per start. Range [1, 100000].
    max_iter: 3000
    # Wall-clock budget of one solve, s; a solve that exceeds it fails (success=false). Range [0.001, 3600].
    max_wall_time_s: 30.0
    # Inputs older than this (s, steady clock) are refused as stale_input, and /diagnostics reports ERROR when
    # no valid input arrived for this long. 0 = off. Range [0, 3600].
    max_input_age_s: 5.0
    # Closed loop: re-plan every this many seconds of node time (ROS time, use_sim_time honoured) from the
    # latest vehicle_speed and soc with the receding-horizon planner and publish each plan; ~/solve then makes
    # a closed-loop plan at once. 0 = off: plan only on ~/solve, the periodic problem. Range [0, 3600].
    replan_period_s: 0.0
    # Closed loop: nominal plan horizon, s (the plan holds round(horizon / period) pulse-glide cycles of the
    # periodic orbit after the current phase; free mode lets it run 0.5..2 x this). Range [5, 600].
    replan_horizon_s: 60.0
    # Closed loop: LGL collocation points per phase. Range [3, 60].
    replan_nodes_per_phase: 8
    # In traffic (closed loop with a lead or a speed limit): the follower plans pulse and glide only where the
    # periodic orbit at its target saves at least this much fuel on holding that speed, per cent; elsewhere it
    # follows with the ACC law. Range [0, 100].
    follow_min_cycle_saving_percent: 5.0
    # Closed loop: constant road grade, per cent (positive uphill), used while no fresh road_grade preview is
    # at hand (a preview wins while it is younger than max_input_age_s). Range [-30, 30].
    road_grade_percent: 0.0
