"""Conversions between ROS messages and numpy, and the planar kinematics the nodes share.

Everything here is a pure function: the nodes keep their state, this module only maps
numbers. Planar poses are ``(x, y, yaw)`` in metres and radians; velocities in metres
per second and radians per second.
"""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Quaternion, Twist
from nav_msgs.msg import Path
import numpy as np


def yaw_from_quaternion(q):
    """Return the rotation about z of a quaternion, in radians.

    Parameters
    ----------
    q : geometry_msgs.msg.Quaternion
        Need not be normalised; the result is the yaw of the normalised quaternion.
        A planar robot's quaternion has only ``z`` and ``w`` non-zero, but the formula
        below is the full z-y-x Euler yaw, so a small roll or pitch does not bias it.

    Returns
    -------
    float
        Yaw in ``(-pi, pi]``, or NaN when the quaternion is zero or not finite.
    """
    x, y, z, w = q.x, q.y, q.z, q.w
    norm2 = x * x + y * y + z * z + w * w
    if not math.isfinite(norm2) or norm2 < 1e-12:
        return math.nan
    # atan2 of two terms that both scale with norm2: normalising is unnecessary.
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_from_yaw(yaw):
    """Return the unit quaternion of a rotation by ``yaw`` radians about z."""
    q = Quaternion()
    q.z = math.sin(0.5 * yaw)
    q.w = math.cos(0.5 * yaw)
    return q


def wrap_angle(angle):
    """Wrap an angle in radians to ``[-pi, pi)``."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def pose_from_odometry(msg):
    """Return the planar pose of a ``nav_msgs/Odometry`` (or ``PoseWithCovarianceStamped``).

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``(x, y, yaw)`` in the message's ``header.frame_id``, metres and radians. Any
        entry may be non-finite: callers check with :func:`numpy.isfinite`.
    """
    pose = msg.pose.pose
    return np.array([pose.position.x, pose.position.y,
                     yaw_from_quaternion(pose.orientation)])


def point_from_pose_stamped(msg):
    """Return the ``(x, y)`` position of a ``geometry_msgs/PoseStamped``, shape (2,), metres.

    The orientation is ignored: a waypoint region accepts any heading. A non-finite
    ``z`` or orientation still makes the goal invalid, so :func:`pose_stamped_is_finite`
    checks those separately.
    """
    return np.array([msg.pose.position.x, msg.pose.position.y])


def pose_stamped_is_finite(msg):
    """Return True if every number of a ``PoseStamped``'s pose is finite."""
    p, q = msg.pose.position, msg.pose.orientation
    return all(math.isfinite(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w))


def compose_se2(a, b):
    """Compose two planar transforms, ``a * b``.

    Parameters
    ----------
    a : array_like, shape (3,)
        ``(x, y, yaw)`` of frame B in frame A (metres, radians).
    b : array_like, shape (3,)
        A pose in frame B.

    Returns
    -------
    numpy.ndarray, shape (3,)
        The same pose expressed in frame A, yaw wrapped to ``[-pi, pi)``.
    """
    ax, ay, ath = a
    bx, by, bth = b
    c, s = math.cos(ath), math.sin(ath)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle(ath + bth)])


def invert_se2(a):
    """Invert a planar transform: the pose of frame A in frame B, given B in A.

    Parameters
    ----------
    a : array_like, shape (3,)
        ``(x, y, yaw)``, metres and radians.

    Returns
    -------
    numpy.ndarray, shape (3,)
        ``b`` with ``compose_se2(a, b) == (0, 0, 0)``.
    """
    x, y, th = a
    c, s = math.cos(th), math.sin(th)
    return np.array([-c * x - s * y, s * x - c * y, wrap_angle(-th)])


def rotate(vector, angle):
    """Rotate a planar vector by ``angle`` radians (counter-clockwise).

    Parameters
    ----------
    vector : array_like, shape (2,)
    angle : float

    Returns
    -------
    numpy.ndarray, shape (2,)
    """
    c, s = math.cos(angle), math.sin(angle)
    return np.array([c * vector[0] - s * vector[1], s * vector[0] + c * vector[1]])


def world_to_base(velocity, yaw):
    """Express a world-frame velocity in the base frame of a robot with heading ``yaw``.

    Parameters
    ----------
    velocity : array_like, shape (2,)
        World-frame velocity, m/s.
    yaw : float
        Robot heading in the world frame, radians.

    Returns
    -------
    numpy.ndarray, shape (2,)
        ``(forward, left)`` components, m/s.
    """
    return rotate(velocity, -yaw)


def saturate(velocity, max_speed):
    """Scale a velocity down to at most ``max_speed``, keeping its direction.

    Scaling (rather than clipping each component) keeps the command on the field's
    streamline, which is what the safety guarantee of the field is about.

    Parameters
    ----------
    velocity : array_like, shape (2,)
        m/s.
    max_speed : float
        m/s, positive.

    Returns
    -------
    numpy.ndarray, shape (2,)
    """
    velocity = np.asarray(velocity, dtype=float)
    speed = math.hypot(velocity[0], velocity[1])
    if speed > max_speed:
        return velocity * (max_speed / speed)
    return velocity


def diff_drive_from_world(velocity, yaw, offset):
    """Point-offset feedback linearisation for a unicycle (differential-drive) robot.

    The point ``P = p + offset * (cos yaw, sin yaw)`` ahead of the axle centre moves with

        dP/dt = [[cos yaw, -offset sin yaw], [sin yaw, offset cos yaw]] @ (v, omega),

    an invertible map for ``offset > 0``, so ``P`` can follow any planar velocity exactly.

    Parameters
    ----------
    velocity : array_like, shape (2,)
        Desired world-frame velocity of the offset point, m/s.
    yaw : float
        Robot heading, radians.
    offset : float
        Distance of the controlled point ahead of the axle centre, metres, positive.

    Returns
    -------
    tuple of float
        ``(v, omega)``: forward speed (m/s) and yaw rate (rad/s).
    """
    forward, left = world_to_base(velocity, yaw)
    return float(forward), float(left / offset)


def limit_unicycle(v, omega, max_linear, max_angular):
    """Scale ``(v, omega)`` by one common factor so both respect their limits.

    A common factor keeps the ratio ``v / omega``, i.e. the turning radius, so the
    offset point keeps moving in the commanded direction, only slower.

    Returns
    -------
    tuple of float
        ``(v, omega)``, m/s and rad/s.
    """
    scale = 1.0
    if abs(v) > max_linear:
        scale = max_linear / abs(v)
    if abs(omega) * scale > max_angular:
        scale = max_angular / abs(omega)
    return v * scale, omega * scale


def twist(linear_x=0.0, linear_y=0.0, angular_z=0.0):
    """Return a ``geometry_msgs/Twist`` with the given planar components."""
    msg = Twist()
    msg.linear.x = float(linear_x)
    msg.linear.y = float(linear_y)
    msg.angular.z = float(angular_z)
    return msg


def time_to_seconds(stamp):
    """Return a ``builtin_interfaces/Time`` as float seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def time_is_zero(stamp):
    """Return True for an unset stamp (both fields zero)."""
    return stamp.sec == 0 and stamp.nanosec == 0


def seconds_to_time(seconds):
    """Return float seconds as a ``builtin_interfaces/Time``."""
    msg = Time()
    sec = math.floor(seconds)
    msg.sec = int(sec)
    msg.nanosec = min(int(round((seconds - sec) * 1e9)), 999_999_999)
    return msg


def pose_stamped(x, y, yaw, frame_id, stamp):
    """Return a ``geometry_msgs/PoseStamped`` of a planar pose.

    Parameters
    ----------
    x, y : float
        Metres.
    yaw : float
        Radians.
    frame_id : str
    stamp : builtin_interfaces.msg.Time
    """
    msg = PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    msg.pose.orientation = quaternion_from_yaw(yaw)
    return msg


def path_from_points(points, frame_id, stamp):
    """Return a ``nav_msgs/Path`` through planar points.

    Each pose's heading points to the next point (the last repeats the previous one),
    so RViz draws arrows along the path.

    Parameters
    ----------
    points : array_like, shape (N, 2)
        Metres.
    frame_id : str
    stamp : builtin_interfaces.msg.Time
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    msg = Path()
    msg.header.frame_id = frame_id
    msg.header.stamp = stamp
    yaw = 0.0
    for k, (x, y) in enumerate(points):
        if k + 1 < len(points):
            dx, dy = points[k + 1] - points[k]
            if dx != 0.0 or dy != 0.0:
                yaw = math.atan2(dy, dx)
        msg.poses.append(pose_stamped(x, y, yaw, frame_id, stamp))
    return msg


def points_from_path(msg):
    """Return the positions of a ``nav_msgs/Path``, shape (N, 2), metres."""
    return np.array([[p.pose.position.x, p.pose.position.y] for p in msg.poses],
                    dtype=float).reshape(-1, 2)
