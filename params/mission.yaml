# mission_node defaults. Use: --ros-args --params-file params/mission.yaml -p policy_dir:=DIR
mission_node:
  ros__parameters:
    policy_dir: ""               # directory written by train_policies (required)
    # waypoints: [1, 2, 3, 4]    # ids to visit; leave unset for all
    start: nearest               # 'nearest' to the first odometry pose, or a waypoint id
    loop: false                  # repeat the cycle forever
    return_to_start: true        # close the round at the start (ATSP cycle); false: open path
    goal_tolerance: 0.1          # m; not below the planner's goal_tolerance
    transition_costs: final      # final (trained) | initial
    global_frame: map
    odom_frame: odom
    localisation: odom           # odom | amcl_pose, as for the planner
    odom_to_global: [0.0, 0.0, 0.0]
    amcl_max_travel_m: 1.0
    amcl_timeout_s: 0.0
