"""planner_node: velocity commands from a learned harmonic potential field.

Subscribes
    ``goal_pose`` (geometry_msgs/PoseStamped): a goal in ``global_frame`` inside one of the
    policy's waypoint regions. A new goal replaces the current one.
    ``odom`` (nav_msgs/Odometry) and, with ``localisation: amcl_pose``, ``amcl_pose``
    (geometry_msgs/PoseWithCovarianceStamped): the robot pose (see
    :mod:`ahpf_nav_ros.ros.localisation` for the frames without tf2).

Publishes
    ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``enable_stamped_cmd_vel`` as
    Nav2 Jazzy does): the command in the robot's base frame, while a goal is active. A
    single zero twist is sent when the node stops driving (goal reached, goal rejected,
    node shut down); while no goal is active nothing is published, so that another
    source (teleoperation) can drive the robot. While a goal is active but the pose is
    unusable (stale or non-finite odometry, a stale or missing AMCL fix, a pose outside
    the free space) a zero twist answers every odometry message and watchdog tick.
    ``~/goal_reached`` (std_msgs/Bool, transient local, depth 1): ``False`` when a goal is
    accepted or rejected, ``True`` once the robot is within ``goal_tolerance`` of it.
    ``~/predicted_path`` (nav_msgs/Path, transient local, depth 1): the streamline of the
    field from the robot to the goal, for RViz: computed on a thread of its own when a
    goal is accepted, from the latest pose (or the first one after the goal, if none
    has arrived yet); the first command never waits for it.

Control
    The field is evaluated at the controlled point — the robot position (holonomic) or a
    point ``lookahead_offset`` ahead of it (diff drive) — and scaled down to
    ``max_linear_speed`` keeping its direction. Holonomic: the velocity is rotated into
    the base frame. Diff drive: point-offset feedback linearisation gives ``(v, omega)``,
    scaled together to the speed limits. The field's guarantees (inward at the boundary,
    convergence) hold inside the workspace's free space only, and it grows without bound
    near its sources outside: a robot position or controlled point outside the free
    space stops the robot. With ``publish_on_odom`` (default) every odometry message
    produces its command at once, which removes up to one timer period of latency; the
    timer at ``control_rate_hz`` then only acts when no odometry arrived in the last
    period. A separate watchdog ticks every ``odom_timeout_s / 2`` while a goal is active,
    whatever the control rate, so a robot whose odometry stops is stopped at most
    ``1.5 odom_timeout_s`` after the last pose. ``benchmarks/bench_ros_latency.py``
    measures odometry -> cmd_vel through DDS between processes: well under a millisecond
    in the median with ``publish_on_odom``, against about half a timer period (25 ms at
    20 Hz) with the timer alone.

Waypoints that failed training (``PolicySet.failed``) are listed at start-up; a goal in
one of their regions is rejected with the waypoint and the reason.
"""

import math
import sys
import threading
import time

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped
from nav_msgs.msg import Path
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Bool

from ahpf_nav_ros.ros import conversions, localisation, qos
from ahpf_nav_ros.ros.parameters import declare, one_of, StartupError
from ahpf_nav_ros.ros.runner import load_policy_set, run_node

DRIVE_MODES = ('holonomic', 'diff_drive')

#: Points of the predicted path between two deliberate releases of the GIL, so that the
#: control callbacks wait at most about a millisecond for the path thread.
PATH_YIELD_EVERY = 20


def predict_path(velocity, start, goal, tolerance, step=0.05, max_points=2000):
    """Trace the field's streamline from ``start`` towards ``goal``.

    Midpoint (RK2) steps of fixed arc length along the normalised field: the path shape
    does not depend on the speed limits (scaling keeps the direction), and equal spacing
    draws well in RViz.

    Parameters
    ----------
    velocity : callable
        ``velocity(p) -> (2,)`` world-frame field at ``p``, m/s.
    start, goal : array_like, shape (2,)
        Metres.
    tolerance : float
        Stop within this distance of the goal, metres.
    step : float
        Arc length per step, metres; shortened near the goal so it is not overshot.
    max_points : int
        Upper bound on the number of points (a field that stalls at a saddle point).

    Returns
    -------
    numpy.ndarray, shape (N, 2)
        From ``start``, ending within ``tolerance`` of ``goal`` unless the field stalled
        or the point budget ran out.
    """
    goal = np.asarray(goal, dtype=float)
    p = np.asarray(start, dtype=float).copy()
    points = [p.copy()]

    def direction(q):
        u = np.asarray(velocity(q), dtype=float)
        speed = math.hypot(u[0], u[1])
        if not math.isfinite(speed) or speed < 1e-9:
            return None
        return u / speed

    while len(points) < max_points:
        if len(points) % PATH_YIELD_EVERY == 0:
            time.sleep(0)
        r = math.hypot(*(p - goal))
        if r <= tolerance:
            break
        h = min(step, 0.5 * r)
        d1 = direction(p)
        if d1 is None:
            break
        d2 = direction(p + 0.5 * h * d1)
        if d2 is None:
            break
        p = p + h * d2
        points.append(p.copy())
    return np.array(points)


def field_for_goal(policy_set, wid, goal):
    """The field of one goal as a function of position, with its weights precomputed.

    ``w(p_d) = W^T s(p_d)`` depends on the goal only, so it is computed once per goal
    rather than on every command (the same numbers as ``PolicySet.velocity``).

    Parameters
    ----------
    policy_set : PolicySet
    wid : int
        Waypoint whose region holds ``goal``.
    goal : ndarray, shape (2,)
        Metres.

    Returns
    -------
    callable
        ``field(p)`` for ``p`` of shape (2,): world-frame velocity, shape (2,), m/s.
    """
    policy = policy_set.policy(wid)
    goals = np.asarray(goal, dtype=float).reshape(1, 2)
    weights = policy.weights(goals)
    index = np.zeros(1, dtype=np.int64)

    def field(p):
        return policy.velocity_for(np.asarray(p, dtype=float).reshape(1, 2), index, goals,
                                   weights)[0]
    return field


class PathWorker:
    """Computes predicted paths on a thread of its own; only the newest request counts.

    A streamline of up to 2,000 points takes tens of milliseconds: inside a callback it
    would hold back the first command of every goal.

    Parameters
    ----------
    publish : callable
        ``publish(points)`` with the finished path, shape (N, 2), called on the worker
        thread (rclpy publishers may be used from any thread).
    """

    def __init__(self, publish):
        self._publish = publish
        self._lock = threading.Condition()
        self._request = None
        self._generation = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name='predicted_path', daemon=True)
        self._thread.start()

    def request(self, field, start, goal, tolerance):
        """Ask for the path from ``start`` to ``goal``; replaces any request not started."""
        with self._lock:
            self._generation += 1
            self._request = (self._generation, field, np.array(start, dtype=float),
                             np.array(goal, dtype=float), tolerance)
            self._lock.notify()

    def cancel(self):
        """Drop the pending request, and the result of one being computed."""
        with self._lock:
            self._generation += 1
            self._request = None

    def close(self):
        """Stop the thread (waits for a path being computed)."""
        with self._lock:
            self._closed = True
            self._request = None
            self._lock.notify()
        self._thread.join()

    def _run(self):
        while True:
            with self._lock:
                while self._request is None and not self._closed:
                    self._lock.wait()
                if self._closed:
                    return
                generation, field, start, goal, tolerance = self._request
                self._request = None
            points = predict_path(field, start, goal, tolerance)
            with self._lock:
                current = generation == self._generation and not self._closed
            if current:
                self._publish(points)


class PlannerNode(Node):
    """Follow the learned field of the waypoint region that holds the current goal.

    Parameters
    ----------
    node_name : str
    **kwargs
        Passed to :class:`rclpy.node.Node` (``parameter_overrides``, ``context``, ...).

    Raises
    ------
    StartupError
        Bad parameters, or a missing / corrupt / mismatched ``policy_dir``, or one in
        which no waypoint was trained.
    """

    DEFAULT_NAME = 'planner_node'

    def __init__(self, node_name=DEFAULT_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._declare_parameters()
            self._pose = localisation.PoseInput(
                self, self._on_odom, "Frame of goals and of the policy's workspace; goals "
                'in any other frame are rejected.')
            self._policy = load_policy_set(self._policy_dir)
            if not self._policy.waypoint_ids:
                raise StartupError(f'policy_dir {self._policy_dir}: no waypoint was trained ('
                                   + '; '.join(self._policy.unavailable_reason(w)
                                               for w in self._policy.failed) + ')')
            # The first field evaluation loads the compiled kernel (~0.3 s here): pay it
            # at start-up rather than on the first command.
            first = self._policy.waypoint_ids[0]
            centre = np.asarray(self._policy.workspace.waypoint(first).center, dtype=float)
            field_for_goal(self._policy, first, centre)(centre + 0.1)
        except BaseException:
            self.destroy_node()
            raise
        self._goal = None            # (2,) global frame, metres
        self._goal_id = None         # waypoint id whose field is followed
        self._field = None           # velocity(p) -> (2,) of the current goal
        self._state = 'idle'         # 'idle' | 'active' | 'reached'
        self._path_pending = False   # goal accepted, its path not yet requested
        self._commanded_since_tick = False

        cmd_type = TwistStamped if self._stamped else Twist
        self._cmd_pub = self.create_publisher(cmd_type, 'cmd_vel', qos.COMMAND_QOS)
        self._reached_pub = self.create_publisher(Bool, '~/goal_reached', qos.LATCHED_QOS)
        self._path_pub = self.create_publisher(Path, '~/predicted_path', qos.LATCHED_QOS)
        self._paths = PathWorker(self._publish_path)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal, qos.DEFAULT_QOS)
        self._timer = self.create_timer(1.0 / self._rate, self._on_timer)
        self._watchdog = self.create_timer(self._odom_timeout / 2.0, self._on_watchdog)
        # Both timers have work only while a goal is active: idle, they would cost CPU
        # for nothing (measured ~9 % of a core at 200 Hz).
        self._timer.cancel()
        self._watchdog.cancel()
        self.add_on_set_parameters_callback(self._validate_parameter_update)
        self.add_post_set_parameters_callback(self._apply_parameter_update)
        self.get_logger().info(
            f'loaded {self._policy_dir}: workspace {self._policy.workspace.name!r}, '
            f'waypoints {list(self._policy.waypoint_ids)}; {self._drive_mode} at '
            f'{self._rate:g} Hz, |v| <= {self._max_linear:g} m/s, localisation '
            f'{self._pose.mode}, cmd_vel {cmd_type.__name__}')
        for wid in self._policy.failed:
            self.get_logger().warning(f'{self._policy.unavailable_reason(wid)}: goals in '
                                      'its region will be rejected')

    # ------------------------------------------------------------------ parameters

    def _declare_parameters(self):
        self._policy_dir = declare(
            self, 'policy_dir', '', 'Policy directory written by train_policies '
            '(manifest.json + waypoint_<id>.npz).', read_only=True)
        self._rate = declare(
            self, 'control_rate_hz', 20.0, 'Control timer rate, Hz. With publish_on_odom '
            'the timer only acts when no odometry arrived within one period.',
            low=0.1, high=1000.0, read_only=True)
        self._max_linear = declare(
            self, 'max_linear_speed', 0.5, 'Speed limit of the commanded (holonomic) or '
            'forward (diff drive) velocity, m/s; the field is scaled down to it, keeping '
            'its direction.', low=1e-3, high=100.0)
        self._max_angular = declare(
            self, 'max_angular_speed', 1.5, 'Yaw-rate limit in diff_drive mode, rad/s; '
            'v and omega are scaled by one factor.', low=1e-3, high=100.0)
        self._tolerance = declare(
            self, 'goal_tolerance', 0.05, 'Distance of the robot position from the goal '
            'at which the goal counts as reached and the robot stops, m.',
            low=1e-4, high=10.0)
        self._odom_timeout = declare(
            self, 'odom_timeout_s', 0.5, 'Odometry older than this (by header stamp or '
            'receipt, whichever is older) stops the robot, s; the watchdog checks every '
            'half of it.', low=1e-3, high=60.0)
        self._drive_mode = one_of(declare(
            self, 'drive_mode', 'holonomic', 'holonomic: cmd_vel.linear.x/y in the base '
            'frame; diff_drive: linear.x and angular.z by point-offset feedback '
            'linearisation.', read_only=True, constraints='holonomic or diff_drive'),
            'drive_mode', DRIVE_MODES)
        self._lookahead = declare(
            self, 'lookahead_offset', 0.02, 'diff_drive: distance of the controlled point '
            'ahead of the axle centre, m. Must be below goal_tolerance (the axle centre '
            'ends this far from where the point converges).', low=1e-3, high=1.0)
        self._publish_on_odom = declare(
            self, 'publish_on_odom', True, 'Compute and publish a command on every '
            'odometry message (lowest latency); the timer then only covers gaps.')
        self._stamped = declare(
            self, 'enable_stamped_cmd_vel', False, 'Publish cmd_vel as '
            'geometry_msgs/TwistStamped (header: now, base_frame), as Nav2 Jazzy does; '
            'false: geometry_msgs/Twist.', read_only=True)
        self._base_frame = declare(
            self, 'base_frame', 'base_link', 'header.frame_id of a stamped cmd_vel.',
            read_only=True)
        self._check_lookahead(self._lookahead, self._tolerance)

    def _check_lookahead(self, lookahead, tolerance):
        if self._drive_mode == 'diff_drive' and lookahead >= tolerance:
            raise StartupError(
                f'lookahead_offset ({lookahead:g} m) must be below goal_tolerance '
                f'({tolerance:g} m) in diff_drive mode: the axle centre converges to '
                f'lookahead_offset from the goal and would never count as arrived')

    def _validate_parameter_update(self, params):
        values = {p.name: p.value for p in params}
        try:
            self._check_lookahead(values.get('lookahead_offset', self._lookahead),
                                  values.get('goal_tolerance', self._tolerance))
        except StartupError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply_parameter_update(self, params):
        fields = {'max_linear_speed': '_max_linear', 'max_angular_speed': '_max_angular',
                  'goal_tolerance': '_tolerance', 'odom_timeout_s': '_odom_timeout',
                  'lookahead_offset': '_lookahead', 'publish_on_odom': '_publish_on_odom'}
        for p in params:
            if p.name in fields:
                setattr(self, fields[p.name], p.value)
            if p.name == 'odom_timeout_s':
                active = not self._watchdog.is_canceled()
                self.destroy_timer(self._watchdog)
                self._watchdog = self.create_timer(p.value / 2.0, self._on_watchdog)
                if not active:
                    self._watchdog.cancel()

    # ------------------------------------------------------------------ callbacks

    def _on_goal(self, msg):
        goal = conversions.point_from_pose_stamped(msg)
        reason = None
        wid = None
        if msg.header.frame_id != self._pose.global_frame:
            reason = (f'frame {msg.header.frame_id!r} is not global_frame '
                      f'{self._pose.global_frame!r}')
        elif not conversions.pose_stamped_is_finite(msg):
            reason = 'it contains NaN or infinite numbers'
        else:
            wid = self._policy.waypoint_for(goal)
            if wid is None:
                reason = (f'({goal[0]:.3f}, {goal[1]:.3f}) lies in no waypoint region of '
                          f'{list(self._policy.workspace.waypoint_ids)}')
            elif not self._policy.available(wid):
                reason = (f'({goal[0]:.3f}, {goal[1]:.3f}) is in the region of '
                          f'{self._policy.unavailable_reason(wid)}')
        if reason is not None:
            self.get_logger().error(f'goal rejected: {reason}; stopping')
            had_goal = self._state == 'active'
            self._set_idle()
            self._reached_pub.publish(Bool(data=False))
            # Stop even if idle: the rejected goal may have been meant to replace a
            # motion commanded by someone else, and a zero twist is always safe.
            self._publish_cmd(Twist())
            if had_goal:
                self.get_logger().info('previous goal cancelled')
            return
        self._goal = goal
        self._goal_id = wid
        self._field = field_for_goal(self._policy, wid, goal)
        self._state = 'active'
        if self._timer.is_canceled():
            self._commanded_since_tick = False
            self._timer.reset()
        if self._watchdog.is_canceled():
            self._watchdog.reset()
        self._reached_pub.publish(Bool(data=False))
        self.get_logger().info(
            f'goal ({goal[0]:.3f}, {goal[1]:.3f}) accepted: waypoint {wid}')
        self._paths.cancel()
        self._path_pending = True
        self._request_path()
        # No command here: the next odometry message (or the timer) drives, so that
        # every command answers exactly one pose.

    def _on_odom(self, status):
        if self._publish_on_odom:
            self._control()
            self._commanded_since_tick = True
        # After the command: the path is for RViz and must never delay the robot.
        if self._path_pending:
            self._request_path()

    def _on_timer(self):
        if self._commanded_since_tick:
            # Odometry drove the loop during the last period; nothing to add.
            self._commanded_since_tick = False
            return
        self._control()

    def _on_watchdog(self):
        if self._state == 'active' and self._pose.fresh_pose(self._odom_timeout)[0] is None:
            self._control()

    def on_shutdown(self):
        """Stop a robot being driven before the node goes (called by ``run_node``)."""
        if self._state != 'active':
            return
        self.get_logger().info('shutting down: stopping the robot')
        self._set_idle()
        self._publish_cmd(Twist())
        # cmd_vel is reliable: wait until the stop is acknowledged before the participant
        # (and with it any unsent sample) goes away.
        self._cmd_pub.wait_for_all_acked(Duration(seconds=1.0))

    def destroy_node(self):
        paths = getattr(self, '_paths', None)
        if paths is not None:
            paths.close()
        return super().destroy_node()

    # ------------------------------------------------------------------ control

    def _set_idle(self):
        self._goal = None
        self._goal_id = None
        self._field = None
        self._state = 'idle'
        self._path_pending = False
        self._paths.cancel()
        self._timer.cancel()
        self._watchdog.cancel()

    def _request_path(self):
        pose = self._pose.pose
        if self._goal is None or pose is None:
            return
        self._path_pending = False
        if self._policy.workspace.contains(pose[:2]):
            self._paths.request(self._field, pose[:2], self._goal, self._tolerance)

    def _publish_path(self, points):
        self._path_pub.publish(conversions.path_from_points(
            points, self._pose.global_frame, self.get_clock().now().to_msg()))

    def _publish_cmd(self, twist):
        if not self._stamped:
            self._cmd_pub.publish(twist)
            return
        msg = TwistStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self._base_frame
        msg.twist = twist
        self._cmd_pub.publish(msg)

    def controlled_point(self, pose):
        """Where the field is evaluated: the robot position, or the diff-drive look-ahead.

        Parameters
        ----------
        pose : array_like, shape (3,)
            ``(x, y, yaw)`` in the global frame, metres and radians.

        Returns
        -------
        numpy.ndarray, shape (2,)
        """
        x, y, yaw = pose
        if self._drive_mode == 'holonomic':
            return np.array([x, y])
        return np.array([x + self._lookahead * math.cos(yaw),
                         y + self._lookahead * math.sin(yaw)])

    def compute_command(self, pose, field):
        """Return the base-frame command for a robot pose.

        Parameters
        ----------
        pose : array_like, shape (3,)
            ``(x, y, yaw)`` in the global frame, metres and radians.
        field : callable
            World-frame field of the goal, ``field(p) -> (2,)`` m/s (see
            :func:`field_for_goal`).

        Returns
        -------
        geometry_msgs.msg.Twist or None
            None if the field is not finite there (a singular point).
        """
        yaw = pose[2]
        u = field(self.controlled_point(pose))
        if not np.all(np.isfinite(u)):
            return None
        u = conversions.saturate(u, self._max_linear)
        if self._drive_mode == 'holonomic':
            forward, left = conversions.world_to_base(u, yaw)
            return conversions.twist(forward, left, 0.0)
        v, omega = conversions.diff_drive_from_world(u, yaw, self._lookahead)
        v, omega = conversions.limit_unicycle(v, omega, self._max_linear,
                                              self._max_angular)
        return conversions.twist(v, 0.0, omega)

    def _unusable(self, pose):
        """Why the field must not be followed from ``pose`` (None if it may)."""
        points = [('robot position', pose[:2])]
        if self._drive_mode == 'diff_drive':
            points.append(('controlled point', self.controlled_point(pose)))
        for name, p in points:
            if not self._policy.workspace.contains(p):
                return (f'{name} ({p[0]:.3f}, {p[1]:.3f}) is outside the free space, where '
                        'the field has no guarantee')
        return None

    def _control(self):
        if self._state != 'active':
            return
        pose, reason = self._pose.fresh_pose(self._odom_timeout)
        if pose is not None:
            reason = self._unusable(pose)
        if reason is not None:
            self.get_logger().warning(f'no usable pose: {reason}; stopping',
                                      throttle_duration_sec=2.0)
            self._publish_cmd(Twist())
            return
        goal = self._goal
        distance = math.hypot(pose[0] - goal[0], pose[1] - goal[1])
        if distance <= self._tolerance:
            self._state = 'reached'
            self._timer.cancel()
            self._watchdog.cancel()
            self._publish_cmd(Twist())
            self._reached_pub.publish(Bool(data=True))
            self.get_logger().info(
                f'goal ({goal[0]:.3f}, {goal[1]:.3f}) reached: {distance:.3f} m away')
            return
        cmd = self.compute_command(pose, self._field)
        if cmd is None:
            self.get_logger().error(
                f'field not finite at ({pose[0]:.3f}, {pose[1]:.3f}); stopping',
                throttle_duration_sec=2.0)
            cmd = Twist()
        self._publish_cmd(cmd)


def main(args=None):
    """Run the planner node; returns the exit status (1 if it cannot start)."""
    return run_node(PlannerNode, args)


if __name__ == '__main__':
    sys.exit(main())
