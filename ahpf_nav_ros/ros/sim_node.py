"""sim_node: a kinematic robot simulator, so the navigation loop runs without Gazebo.

Subscribes
    ``cmd_vel`` (geometry_msgs/Twist, or TwistStamped with ``enable_stamped_cmd_vel``),
    in the base frame. A holonomic robot uses
    ``linear.x``, ``linear.y`` and ``angular.z``; a unicycle ``linear.x`` and
    ``angular.z`` (a non-zero ``linear.y`` is ignored with a warning). A command older
    than ``cmd_timeout_s`` is replaced by zero, as a motor driver's watchdog would.

Publishes
    ``odom`` (nav_msgs/Odometry) at ``rate_hz``: pose in ``odom_frame``, twist (the
    velocity actually applied) in ``base_frame``, as REP 105 puts it.
    ``~/collisions`` (std_msgs/UInt32, transient local): the number of collisions so far.
    ``amcl_pose`` (geometry_msgs/PoseWithCovarianceStamped, ``map_frame``) at
    ``amcl_rate_hz`` when that is positive: an AMCL-like localiser reporting the true
    pose of ``amcl_delay_s`` ago, stamped with that time (AMCL stamps a fix with the
    time of its laser scan, which is already in the past when the fix arrives).

Odometry drift (``odom_drift: [scale_error, yaw_drift]``): the odometry integrates the
applied twist with its translation scaled by ``1 + scale_error`` and ``yaw_drift``
rad per metre travelled added to its yaw rate, so it wanders away from the true pose as
the robot moves (as wheel odometry does) while collisions are checked on the true pose.
Without drift the odometry is the true pose, and ``odom_frame`` coincides with the map.

Each step integrates the body twist exactly over the elapsed time (the SE(2)
exponential: straight lines and circular arcs). If the step would leave the free space
of ``workspace_file`` (inflated by its robot radius), checked at points no further apart
than ``collision_check_step`` along the motion, the robot moves to the last free point
checked and stops there, against the obstacle; the collision is logged and counted, and
the odometry twist is the mean velocity of the part of the step it made. Blocked steps
within :data:`CONTACT_RADIUS` of the previous blocked one belong to the same collision
and are not counted again (a robot pushing against a wall stays within one check step
of it). Stopping at the contact rather than before the refused step matters: a late
timer tick makes a long step that is refused early, and the normal steps after it used
to creep further than the contact radius and count a second collision.
"""

import bisect
import math
import sys

from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
from rclpy.node import Node
from std_msgs.msg import UInt32

from ahpf_nav_ros.ros import conversions, qos
from ahpf_nav_ros.ros.parameters import declare, finite_triple, one_of, StartupError
from ahpf_nav_ros.ros.runner import run_node

ROBOT_MODELS = ('holonomic', 'unicycle')

#: A refused step closer than this to the previous refused one is the same collision, m.
CONTACT_RADIUS = 0.05

#: Seconds of true poses kept beyond ``amcl_delay_s`` for the AMCL-like fixes.
HISTORY_MARGIN_S = 1.0


def integrate_body_twist(pose, vx, vy, omega, dt):
    """Move a planar pose by a constant body-frame twist for ``dt`` seconds, exactly.

    Parameters
    ----------
    pose : array_like, shape (3,)
        ``(x, y, yaw)``, metres and radians.
    vx, vy : float
        Body-frame velocity (forward, left), m/s.
    omega : float
        Yaw rate, rad/s.
    dt : float or ndarray, shape (M,)
        Durations, seconds; an array gives the poses at all of them.

    Returns
    -------
    numpy.ndarray, shape (3,) or (M, 3)
        Poses, yaw wrapped to ``[-pi, pi)``.
    """
    x, y, yaw = pose
    dt = np.asarray(dt, dtype=float)
    dth = omega * dt
    if abs(omega) < 1e-9:
        # Straight line; also avoids 0/0 in the arc formula below.
        bx, by = vx * dt, vy * dt
    else:
        s, c1 = np.sin(dth), 1.0 - np.cos(dth)
        bx = (s * vx - c1 * vy) / omega
        by = (c1 * vx + s * vy) / omega
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.stack([x + c * bx - s * by, y + s * bx + c * by,
                    (yaw + dth + math.pi) % (2.0 * math.pi) - math.pi], axis=-1)
    return out


class SimNode(Node):
    """Kinematic holonomic or unicycle robot with obstacle collision checking.

    Parameters
    ----------
    node_name : str
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    StartupError
        Bad parameters, an unreadable workspace file, or an initial pose outside its free
        space.
    """

    DEFAULT_NAME = 'sim_node'

    def __init__(self, node_name=DEFAULT_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._declare_parameters()
            self._workspace = self._load_workspace(self._workspace_file)
            if self._workspace is not None and not self._workspace.contains(
                    np.asarray(self._initial_pose[:2])):
                raise StartupError(
                    f'initial_pose {list(self._initial_pose)} is not inside the free space '
                    f'of {self._workspace_file}')
        except BaseException:
            self.destroy_node()
            raise
        self._pose = np.array(self._initial_pose, dtype=float)
        self._odom_pose = self._pose.copy()
        self._history_t = []         # stamps of the true poses below, seconds
        self._history = []           # true poses, for the AMCL-like fixes
        self._cmd = (0.0, 0.0, 0.0)
        self._cmd_time = None
        self._last_step = None
        self._collisions = 0
        self._contact = None         # (2,) where the last step was refused

        self._odom_pub = self.create_publisher(Odometry, 'odom', qos.DEFAULT_QOS)
        self._collision_pub = self.create_publisher(UInt32, '~/collisions', qos.LATCHED_QOS)
        if self._stamped:
            self.create_subscription(TwistStamped, 'cmd_vel',
                                     lambda msg: self._on_cmd(msg.twist), qos.DEFAULT_QOS)
        else:
            self.create_subscription(Twist, 'cmd_vel', self._on_cmd, qos.DEFAULT_QOS)
        self._collision_pub.publish(UInt32(data=0))
        self._timer = self.create_timer(1.0 / self._rate, self._on_timer)
        self._amcl_pub = None
        if self._amcl_rate > 0.0:
            self._amcl_pub = self.create_publisher(PoseWithCovarianceStamped, 'amcl_pose',
                                                   qos.DEFAULT_QOS)
            self._amcl_timer = self.create_timer(1.0 / self._amcl_rate, self._on_amcl_timer)
        self.get_logger().info(
            f'{self._model} robot at {list(self._initial_pose)}, {self._rate:g} Hz, '
            f'workspace {self._workspace_file or "(none: no collision checking)"}')

    def _declare_parameters(self):
        self._workspace_file = declare(
            self, 'workspace_file', '', 'Workspace YAML whose free space the robot may '
            'not leave; empty disables collision checking.', read_only=True)
        self._model = one_of(declare(
            self, 'robot_model', 'holonomic', 'holonomic (uses linear.x, linear.y, '
            'angular.z) or unicycle (linear.x, angular.z).', read_only=True,
            constraints='holonomic or unicycle'), 'robot_model', ROBOT_MODELS)
        self._rate = declare(
            self, 'rate_hz', 50.0, 'Integration and odometry publishing rate, Hz.',
            low=1.0, high=1000.0, read_only=True)
        self._initial_pose = finite_triple(declare(
            self, 'initial_pose', [0.0, 0.0, 0.0], 'Initial pose [x m, y m, yaw rad] in '
            'odom_frame.', read_only=True), 'initial_pose')
        self._odom_frame = declare(
            self, 'odom_frame', 'odom', 'header.frame_id of the odometry.', read_only=True)
        self._base_frame = declare(
            self, 'base_frame', 'base_link', 'child_frame_id of the odometry.',
            read_only=True)
        self._cmd_timeout = declare(
            self, 'cmd_timeout_s', 0.5, 'A velocity command older than this is replaced '
            'by zero, s.', low=1e-3, high=60.0)
        self._check_step = declare(
            self, 'collision_check_step', 0.01, 'Largest spacing of the points checked '
            'along one integration step, m.', low=1e-4, high=1.0)
        self._stamped = declare(
            self, 'enable_stamped_cmd_vel', False, 'Subscribe cmd_vel as '
            'geometry_msgs/TwistStamped (Nav2 Jazzy) instead of Twist.', read_only=True)
        drift = declare(
            self, 'odom_drift', [0.0, 0.0], 'Odometry error [scale_error, yaw_drift]: '
            'translation scaled by 1 + scale_error, yaw_drift rad per metre travelled '
            'added to the yaw rate; [0, 0]: odometry is the true pose.', read_only=True)
        if len(drift) != 2 or not all(math.isfinite(v) for v in drift):
            raise StartupError(f'parameter odom_drift: expected [scale_error, yaw_drift] '
                               f'with two finite numbers, got {list(drift)}')
        self._drift = (float(drift[0]), float(drift[1]))
        self._amcl_rate = declare(
            self, 'amcl_rate_hz', 0.0, 'Rate of the AMCL-like fixes on amcl_pose (true '
            'pose, map_frame), Hz; 0 publishes none.', low=0.0, high=100.0, read_only=True)
        self._amcl_delay = declare(
            self, 'amcl_delay_s', 0.1, 'Age of each AMCL-like fix: the true pose of this '
            'long ago, stamped with that time, s.', low=0.0, high=5.0, read_only=True)
        self._map_frame = declare(
            self, 'map_frame', 'map', 'header.frame_id of amcl_pose.', read_only=True)

    @staticmethod
    def _load_workspace(path):
        if not path:
            return None
        # Imported only when needed: without a workspace the simulator is core-free.
        from ahpf_nav_ros.core.errors import WorkspaceError
        from ahpf_nav_ros.core.workspace import Workspace
        try:
            return Workspace.from_yaml(path)
        except WorkspaceError as exc:
            raise StartupError(f'workspace_file {path}: {exc}') from exc
        except OSError as exc:
            raise StartupError(f'workspace_file {path}: cannot read ({exc})') from exc

    @property
    def collisions(self):
        """Number of collisions so far."""
        return self._collisions

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_cmd(self, msg):
        vx, vy, wz = msg.linear.x, msg.linear.y, msg.angular.z
        if not all(math.isfinite(v) for v in (vx, vy, wz)):
            self.get_logger().error('cmd_vel is not finite; stopping',
                                    throttle_duration_sec=2.0)
            vx = vy = wz = 0.0
        if self._model == 'unicycle' and vy != 0.0:
            self.get_logger().warning('unicycle robot: ignoring cmd_vel.linear.y',
                                      throttle_duration_sec=5.0)
            vy = 0.0
        self._cmd = (vx, vy, wz)
        self._cmd_time = self._now()

    def _on_timer(self):
        now = self._now()
        # Integrate over the time actually elapsed, so that odometry stamps and motion
        # agree even when the timer is late; cap it so a long stall (a suspended process)
        # does not teleport the robot through an obstacle check of a huge step.
        dt = 0.0 if self._last_step is None else min(now - self._last_step,
                                                     5.0 / self._rate)
        self._last_step = now
        cmd = self._cmd
        if self._cmd_time is None or now - self._cmd_time > self._cmd_timeout:
            cmd = (0.0, 0.0, 0.0)
        applied = cmd
        if dt > 0.0 and any(cmd):
            poses, free = self._checked_step(cmd, dt)
            if free == len(poses):
                self._pose = poses[-1]
            else:
                blocked = poses[free].copy()
                if free:
                    self._pose = poses[free - 1]
                applied = tuple(c * free / len(poses) for c in cmd)
                here = self._pose[:2].copy()
                new_contact = self._contact is None or math.hypot(
                    *(here - self._contact)) > CONTACT_RADIUS
                self._contact = here
                if new_contact:
                    self._collisions += 1
                    self._collision_pub.publish(UInt32(data=self._collisions))
                    self.get_logger().error(
                        f'collision #{self._collisions}: stopped at '
                        f'({self._pose[0]:.3f}, {self._pose[1]:.3f}); '
                        f'({blocked[0]:.3f}, {blocked[1]:.3f}) is outside the free space')
        if dt > 0.0:
            self._integrate_odometry(applied, dt)
        self._remember(now)
        self._publish_odometry(now, applied)

    def _odometry_twist(self, applied):
        """The twist the drifting odometry believes in (the applied one without drift)."""
        scale, yaw_drift = self._drift
        vx, vy, wz = applied
        return vx * (1.0 + scale), vy * (1.0 + scale), wz + yaw_drift * math.hypot(vx, vy)

    def _integrate_odometry(self, applied, dt):
        if not any(self._drift):
            self._odom_pose = self._pose.copy()
            return
        if not any(applied):
            return
        # Odometry moves by what the wheels report for the part of the step the robot
        # made (a blocked step's applied twist is already scaled to it).
        self._odom_pose = integrate_body_twist(self._odom_pose,
                                               *self._odometry_twist(applied), dt)

    def _remember(self, now):
        if self._amcl_pub is None:
            return
        self._history_t.append(now)
        self._history.append(self._pose.copy())
        cut = bisect.bisect_left(self._history_t, now - self._amcl_delay - HISTORY_MARGIN_S)
        if cut > 64:
            del self._history_t[:cut], self._history[:cut]

    def _on_amcl_timer(self):
        if not self._history_t:
            return
        # The newest step at least amcl_delay_s old (the oldest kept one if none is).
        k = bisect.bisect_right(self._history_t, self._history_t[-1] - self._amcl_delay)
        k = max(k - 1, 0)
        x, y, yaw = self._history[k]
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = conversions.seconds_to_time(self._history_t[k])
        msg.header.frame_id = self._map_frame
        msg.pose.pose.position.x = float(x)
        msg.pose.pose.position.y = float(y)
        msg.pose.pose.orientation = conversions.quaternion_from_yaw(yaw)
        # A confident fix: 1 cm and 0.01 rad standard deviations.
        msg.pose.covariance[0] = msg.pose.covariance[7] = 1e-4
        msg.pose.covariance[35] = 1e-4
        self._amcl_pub.publish(msg)

    def _checked_step(self, cmd, dt):
        """Poses along one step and how many of them, from the start, are free.

        Returns
        -------
        poses : ndarray, shape (n, 3)
            Evenly spaced in time over ``dt``, the last one at ``dt``.
        free : int
            Length of the free prefix of ``poses`` (``n`` when the whole step is free).
        """
        vx, vy, wz = cmd
        if self._workspace is None:
            return integrate_body_twist(self._pose, vx, vy, wz, np.array([dt])), 1
        # Arc length bounds the distance between consecutive check points.
        length = math.hypot(vx, vy) * dt
        n = max(1, math.ceil(length / self._check_step))
        poses = integrate_body_twist(self._pose, vx, vy, wz, dt * np.arange(1, n + 1) / n)
        inside = self._workspace.contains(poses[:, :2])
        return poses, int(np.argmin(inside)) if not inside.all() else n

    def _publish_odometry(self, now, applied):
        msg = Odometry()
        msg.header.stamp = conversions.seconds_to_time(now)
        msg.header.frame_id = self._odom_frame
        msg.child_frame_id = self._base_frame
        msg.pose.pose.position.x = float(self._odom_pose[0])
        msg.pose.pose.position.y = float(self._odom_pose[1])
        msg.pose.pose.orientation = conversions.quaternion_from_yaw(self._odom_pose[2])
        msg.twist.twist = conversions.twist(*self._odometry_twist(applied))
        self._odom_pub.publish(msg)


def main(args=None):
    """Run the simulator node; returns the exit status (1 if it cannot start)."""
    return run_node(SimNode, args)


if __name__ == '__main__':
    sys.exit(main())
