"""The QoS profiles of the package's topics, in one place (docs/ros.md lists them per topic).

A publisher and a subscriber match only if their profiles are compatible; keeping every
profile here means the three nodes, the test probes and the scripts cannot drift apart.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Sensor input (``odom``, ``amcl_pose``): best effort, latest only. A best-effort reader
#: matches both reliable and best-effort writers (simulators and drivers differ), and a
#: stale pose queued behind a fresh one is worthless to a controller.
SENSOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.BEST_EFFORT)

#: Latched state (``~/goal_reached``, ``~/predicted_path``, ``mission/waypoints``, the
#: counters): reliable and transient local, so RViz, a mission node or a test probe that
#: starts later still receives the last value.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Commands (``cmd_vel``): reliable, latest only. Only the newest command matters, and
#: reliability makes the final zero twist of a stop arrive even on a lossy link.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE)

#: Goals (``goal_pose``) and odometry written by the simulator: reliable, a short queue
#: (RViz's "2D Goal Pose" and Nav2's tools publish goals with this default profile).
DEFAULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE)
