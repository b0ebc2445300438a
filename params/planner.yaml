# planner_node defaults. Use: --ros-args --params-file params/planner.yaml -p policy_dir:=DIR
# Every parameter is described by `ros2 param describe /planner_node <name>`.
planner_node:
  ros__parameters:
    policy_dir: ""               # directory written by train_policies (required)
    control_rate_hz: 20.0        # Hz; watchdog / control timer (0.1 .. 1000)
    publish_on_odom: true        # also command on every odometry message (lowest latency)
    max_linear_speed: 0.5        # m/s; the field is scaled down to this, direction kept
    max_angular_speed: 1.5       # rad/s; diff_drive only
    goal_tolerance: 0.05         # m; robot position to goal distance that counts as reached
    odom_timeout_s: 0.5          # s; older odometry stops the robot
    drive_mode: holonomic        # holonomic | diff_drive
    lookahead_offset: 0.02       # m; diff_drive controlled point ahead of the axle (< goal_tolerance)
    global_frame: map            # frame of goals and of the policy's workspace
    odom_frame: odom             # the only odometry frame accepted
    localisation: odom           # odom | amcl_pose (odometry corrected by AMCL's amcl_pose)
    odom_to_global: [0.0, 0.0, 0.0]   # localisation odom: [x m, y m, yaw rad] of odom_frame in global_frame
    amcl_max_travel_m: 1.0       # amcl_pose: odometry travel after the last fix that makes it stale
    amcl_timeout_s: 0.0          # amcl_pose: age that makes the last fix stale; 0 = no limit
    enable_stamped_cmd_vel: false   # true: cmd_vel is TwistStamped, as Nav2 Jazzy
    base_frame: base_link        # frame_id of a stamped cmd_vel
