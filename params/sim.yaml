# sim_node defaults. Use: --ros-args --params-file params/sim.yaml
sim_node:
  ros__parameters:
    workspace_file: ""           # workspace YAML; empty disables collision checking
    robot_model: holonomic       # holonomic | unicycle
    rate_hz: 50.0                # Hz; integration and odometry rate
    initial_pose: [4.0, 1.0, 0.0]   # [x m, y m, yaw rad] in odom_frame (waypoint 1 of the paper map)
    odom_frame: odom
    base_frame: base_link
    cmd_timeout_s: 0.5           # s; an older cmd_vel is replaced by zero
    collision_check_step: 0.01   # m; spacing of the collision checks along a step
    enable_stamped_cmd_vel: false   # true: subscribe TwistStamped
    odom_drift: [0.0, 0.0]       # [scale_error, yaw_drift rad/m]; [0, 0]: odometry is the truth
    amcl_rate_hz: 0.0            # Hz of AMCL-like fixes on amcl_pose; 0: none
    amcl_delay_s: 0.1            # s; age and stamp of each fix
    map_frame: map               # frame_id of amcl_pose
