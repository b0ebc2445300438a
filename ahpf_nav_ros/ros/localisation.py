"""Robot pose in the global (map) frame without tf2: odometry alone, or corrected by AMCL.

tf2 is not on this package index, so the nodes compose the transforms themselves
(docs/ros.md, "Frames"). Two modes, chosen by the ``localisation`` parameter:

``odom``
    The odometry frame (``odom_frame``) is the global frame moved by the static pose
    ``odom_to_global`` (identity by default): right for the kinematic simulator and for
    odometry started at the map origin that does not drift.
``amcl_pose``
    AMCL (Nav2's localiser) publishes ``amcl_pose`` (``PoseWithCovarianceStamped``, in
    ``global_frame``), stamped with the time of the laser scan it used, which is
    already in the past when it arrives. The map pose is::

        map_pose(now) = amcl_pose (+) odom(t_amcl)^-1 (+) odom(now)

    with ``odom(t_amcl)`` interpolated in a buffer of recent odometry: the correction
    ``amcl_pose (+) odom(t_amcl)^-1`` is AMCL's ``map -> odom`` transform, and odometry
    carries the pose forward from the scan time to now at the odometry rate.

Nav2's AMCL publishes ``amcl_pose`` only after the robot has moved (``update_min_d``
0.25 m, ``update_min_a`` 0.2 rad by default), never while it stands still, so the age of
a fix in seconds says nothing about its quality at rest. A fix is therefore stale when the
odometry has travelled more than ``amcl_max_travel_m`` since its stamp (odometry error
grows with distance, not time); ``amcl_timeout_s`` adds an age limit for localisers that
publish at a steady rate (0 disables it). Without any fix the robot does not move.
"""

import bisect
import math

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
import numpy as np

from ahpf_nav_ros.ros import conversions, qos
from ahpf_nav_ros.ros.parameters import declare, finite_triple, one_of

#: Values of the ``localisation`` parameter.
ODOM = 'odom'
AMCL = 'amcl_pose'
MODES = (ODOM, AMCL)

#: ``update_odometry`` / ``update_fix`` results.
OK = 'ok'
WRONG_FRAME = 'wrong_frame'
NON_FINITE = 'non_finite'
#: A fix stamped before the oldest buffered odometry: it cannot be placed, and is ignored.
TOO_OLD = 'too_old'
#: A fix stamped after the newest odometry: kept, applied once odometry catches up.
PENDING = 'pending'

#: Seconds of odometry kept for looking up the pose at a fix's stamp. AMCL's fixes are
#: tens of milliseconds old; ten seconds also cover a localiser on a loaded machine.
BUFFER_S = 10.0
#: Hard cap on the buffer (a 1 kHz odometry fills ten seconds with 10,000 samples).
BUFFER_MAX = 20_000


class OdometryBuffer:
    """Recent odometry poses by stamp, with the distance travelled up to each.

    Parameters
    ----------
    span : float
        Seconds kept behind the newest sample.
    max_samples : int
    """

    def __init__(self, span=BUFFER_S, max_samples=BUFFER_MAX):
        self.span = span
        self.max_samples = max_samples
        self.times = []       # seconds, strictly increasing
        self.poses = []       # (x, y, yaw)
        self.travel = []      # metres travelled since the first sample ever

    def __len__(self):
        return len(self.times)

    def add(self, t, pose):
        """Append a pose at ``t`` seconds; an out-of-order stamp is ignored (False)."""
        if self.times and t <= self.times[-1]:
            return False
        travel = 0.0
        if self.poses:
            last = self.poses[-1]
            travel = self.travel[-1] + math.hypot(pose[0] - last[0], pose[1] - last[1])
        self.times.append(t)
        self.poses.append(tuple(float(v) for v in pose))
        self.travel.append(travel)
        # Trim in blocks (amortised O(1)) once the oldest samples fall out of the span.
        cut = bisect.bisect_left(self.times, t - self.span)
        cut = max(cut, len(self.times) - self.max_samples)
        if cut > 64 or len(self.times) > self.max_samples:
            del self.times[:cut], self.poses[:cut], self.travel[:cut]
        return True

    def at(self, t):
        """The pose and travel at time ``t``, interpolated; None outside the buffer.

        Returns
        -------
        (ndarray of shape (3,), float) or None
            ``(x, y, yaw)`` in the odometry frame (metres, radians), and metres travelled.
        """
        if not self.times or t < self.times[0] or t > self.times[-1]:
            return None
        k = bisect.bisect_left(self.times, t)
        if self.times[k] == t:
            return np.array(self.poses[k]), self.travel[k]
        t0, t1 = self.times[k - 1], self.times[k]
        w = (t - t0) / (t1 - t0)
        (x0, y0, a0), (x1, y1, a1) = self.poses[k - 1], self.poses[k]
        yaw = conversions.wrap_angle(a0 + w * conversions.wrap_angle(a1 - a0))
        pose = np.array([x0 + w * (x1 - x0), y0 + w * (y1 - y0), yaw])
        return pose, self.travel[k - 1] + w * (self.travel[k] - self.travel[k - 1])

    @property
    def newest_time(self):
        return self.times[-1] if self.times else None

    @property
    def total_travel(self):
        return self.travel[-1] if self.travel else 0.0


def stamp_or(stamp, now):
    """A header stamp in seconds, or ``now`` when it is unset."""
    return now if conversions.time_is_zero(stamp) else conversions.time_to_seconds(stamp)


class Localisation:
    """The latest odometry, turned into a global-frame pose with an age.

    Parameters
    ----------
    mode : str
        :data:`ODOM` or :data:`AMCL`.
    odom_frame : str
        The only odometry ``header.frame_id`` accepted.
    global_frame : str
        The frame of AMCL fixes (and of goals and the workspace).
    odom_to_global : tuple of float
        ``(x, y, yaw)`` of the odometry frame in the global frame (metres, radians);
        :data:`ODOM` mode only.
    amcl_max_travel : float
        Metres of odometry travel after a fix's stamp beyond which the fix is stale.
    amcl_timeout : float
        Seconds after a fix's stamp beyond which it is stale; 0 for no age limit.
    """

    def __init__(self, mode, odom_frame, global_frame, odom_to_global=(0.0, 0.0, 0.0),
                 amcl_max_travel=1.0, amcl_timeout=0.0):
        self.mode = mode
        self.odom_frame = odom_frame
        self.global_frame = global_frame
        self.odom_to_global = np.asarray(odom_to_global, dtype=float)
        self.amcl_max_travel = amcl_max_travel
        self.amcl_timeout = amcl_timeout
        self.odom = None          # (3,) latest odometry pose, odometry frame
        self.time = None          # its time: the older of stamp and receipt, seconds
        self.buffer = OdometryBuffer()
        self.correction = None    # (3,) map -> odom from the last fix
        self.fix_time = None      # stamp of that fix, seconds
        self.fix_travel = None    # buffer travel at that stamp, metres
        self._pending = None      # (t, pose) of a fix newer than every odometry

    # ------------------------------------------------------------------ input

    def update_odometry(self, msg, now):
        """Take one ``nav_msgs/Odometry``.

        Parameters
        ----------
        msg : nav_msgs.msg.Odometry
        now : float
            Receipt time on the node's clock, seconds.

        Returns
        -------
        str
            :data:`OK`; :data:`WRONG_FRAME` (ignored, the previous pose is kept); or
            :data:`NON_FINITE` (the pose is cleared: a robot that reports NaN does not
            know where it is, and the last good pose would only grow stale anyway).
        """
        if msg.header.frame_id != self.odom_frame:
            return WRONG_FRAME
        pose = conversions.pose_from_odometry(msg)
        if not np.all(np.isfinite(pose)):
            self.odom = None
            self.time = None
            return NON_FINITE
        stamp = stamp_or(msg.header.stamp, now)
        self.odom = pose
        # The older of stamp and receipt: an old stamp (a stalled driver, a replayed bag)
        # makes the pose stale, and so does a stamp from a clock running ahead once
        # messages stop arriving.
        self.time = min(now, stamp)
        if self.mode == AMCL:
            self.buffer.add(stamp, pose)
            if self._pending is not None and stamp >= self._pending[0]:
                self._apply_fix(*self._pending)
        return OK

    def update_fix(self, msg, now):
        """Take one AMCL fix (``geometry_msgs/PoseWithCovarianceStamped``).

        Returns
        -------
        str
            :data:`OK` (applied), :data:`PENDING` (newer than the odometry: applied when
            odometry catches up), :data:`TOO_OLD` (older than the buffer: ignored),
            :data:`WRONG_FRAME` (ignored) or :data:`NON_FINITE` (the correction is
            cleared: the localiser has lost the robot).
        """
        if msg.header.frame_id != self.global_frame:
            return WRONG_FRAME
        pose = conversions.pose_from_odometry(msg)
        if not np.all(np.isfinite(pose)):
            self.correction = self.fix_time = self.fix_travel = None
            self._pending = None
            return NON_FINITE
        t = stamp_or(msg.header.stamp, now)
        newest = self.buffer.newest_time
        if newest is None or t > newest:
            self._pending = (t, pose)
            return PENDING
        if not self._apply_fix(t, pose):
            return TOO_OLD
        return OK

    def _apply_fix(self, t, pose):
        self._pending = None
        found = self.buffer.at(t)
        if found is None:
            return False
        odom_then, travel = found
        self.correction = conversions.compose_se2(pose, conversions.invert_se2(odom_then))
        self.fix_time = t
        self.fix_travel = travel
        return True

    # ------------------------------------------------------------------ output

    @property
    def pose(self):
        """The latest global-frame pose ``(x, y, yaw)``, or None (see :meth:`fresh_pose`)."""
        if self.odom is None:
            return None
        if self.mode == ODOM:
            if not np.any(self.odom_to_global):
                return self.odom
            return conversions.compose_se2(self.odom_to_global, self.odom)
        if self.correction is None:
            return None
        return conversions.compose_se2(self.correction, self.odom)

    def age(self, now):
        """Seconds since the odometry pose's time, ``inf`` if there is none."""
        return math.inf if self.time is None else now - self.time

    def fresh_pose(self, now, odom_timeout):
        """The global pose if every input is fresh enough, else why not.

        Parameters
        ----------
        now : float
            Seconds, the node's clock.
        odom_timeout : float
            Seconds.

        Returns
        -------
        pose : ndarray of shape (3,) or None
        reason : str or None
            Why there is no usable pose (None when there is one).
        """
        if self.odom is None:
            return None, 'no finite odometry'
        if self.age(now) > odom_timeout:
            return None, f'odometry is {self.age(now):.2f} s old (odom_timeout_s ' \
                f'{odom_timeout:g})'
        if self.mode == AMCL:
            if self.correction is None:
                return None, 'no usable amcl_pose yet'
            travelled = self.buffer.total_travel - self.fix_travel
            if travelled > self.amcl_max_travel:
                return None, f'the last amcl_pose is {travelled:.2f} m of travel old ' \
                    f'(amcl_max_travel_m {self.amcl_max_travel:g})'
            if self.amcl_timeout > 0 and now - self.fix_time > self.amcl_timeout:
                return None, f'the last amcl_pose is {now - self.fix_time:.2f} s old ' \
                    f'(amcl_timeout_s {self.amcl_timeout:g})'
        return self.pose, None


class PoseInput:
    """A node's localisation: its parameters, subscriptions and log lines.

    Declares ``global_frame``, ``odom_frame``, ``odom_to_global``, ``localisation``,
    ``amcl_max_travel_m`` and ``amcl_timeout_s``; subscribes ``odom`` and, in
    ``amcl_pose`` mode, ``amcl_pose`` (both :data:`~ahpf_nav_ros.ros.qos.SENSOR_QOS`).

    Parameters
    ----------
    node : rclpy.node.Node
    on_odometry : callable
        ``on_odometry(status)`` after every odometry message in ``odom_frame`` (status
        :data:`OK` or :data:`NON_FINITE`).
    global_frame_description : str
        What ``global_frame`` means to this node.
    """

    def __init__(self, node, on_odometry, global_frame_description):
        self.node = node
        self._on_odometry = on_odometry
        self.global_frame = declare(node, 'global_frame', 'map', global_frame_description,
                                    read_only=True)
        self.odom_frame = declare(
            node, 'odom_frame', 'odom', 'The only odometry header.frame_id accepted.',
            read_only=True)
        self.mode = one_of(declare(
            node, 'localisation', ODOM, "odom: the pose is odometry moved by "
            "odom_to_global; amcl_pose: odometry corrected by AMCL's amcl_pose "
            '(amcl_pose (+) odom(t_amcl)^-1 (+) odom(now)).', read_only=True,
            constraints='odom or amcl_pose'), 'localisation', MODES)
        odom_to_global = finite_triple(declare(
            node, 'odom_to_global', [0.0, 0.0, 0.0], 'localisation odom: static pose '
            '[x m, y m, yaw rad] of odom_frame in global_frame (tf2 is not used).',
            read_only=True), 'odom_to_global')
        max_travel = declare(
            node, 'amcl_max_travel_m', 1.0, 'localisation amcl_pose: odometry travel after '
            'the last fix beyond which it is stale and the robot stops, m (AMCL publishes '
            'only after moving update_min_d, 0.25 m by default).', low=0.01, high=100.0,
            read_only=True)
        timeout = declare(
            node, 'amcl_timeout_s', 0.0, 'localisation amcl_pose: age of the last fix '
            'beyond which it is stale and the robot stops, s; 0 = no age limit (AMCL '
            'does not publish while the robot stands still).', low=0.0, high=3600.0,
            read_only=True)
        self.state = Localisation(self.mode, self.odom_frame, self.global_frame,
                                  odom_to_global, max_travel, timeout)
        node.create_subscription(Odometry, 'odom', self._odom_callback, qos.SENSOR_QOS)
        if self.mode == AMCL:
            node.create_subscription(PoseWithCovarianceStamped, 'amcl_pose',
                                     self._fix_callback, qos.SENSOR_QOS)

    def now(self):
        """The node's clock, seconds."""
        return self.node.get_clock().now().nanoseconds * 1e-9

    @property
    def pose(self):
        return self.state.pose

    def fresh_pose(self, timeout):
        """``(pose, reason)`` at the node's current time; see :meth:`Localisation.fresh_pose`."""
        return self.state.fresh_pose(self.now(), timeout)

    def _odom_callback(self, msg):
        status = self.state.update_odometry(msg, self.now())
        if status == WRONG_FRAME:
            self.node.get_logger().warning(
                f'ignoring odometry in frame {msg.header.frame_id!r}: expected '
                f'odom_frame {self.odom_frame!r}', throttle_duration_sec=5.0)
            return
        if status == NON_FINITE:
            self.node.get_logger().error('odometry pose is not finite; stopping until a '
                                         'finite pose arrives', throttle_duration_sec=2.0)
        self._on_odometry(status)

    def _fix_callback(self, msg):
        status = self.state.update_fix(msg, self.now())
        logger = self.node.get_logger()
        if status == WRONG_FRAME:
            logger.warning(f'ignoring amcl_pose in frame {msg.header.frame_id!r}: expected '
                           f'global_frame {self.global_frame!r}', throttle_duration_sec=5.0)
        elif status == NON_FINITE:
            logger.error('amcl_pose is not finite: localisation lost; stopping until a '
                         'finite fix arrives', throttle_duration_sec=2.0)
        elif status == TOO_OLD:
            logger.warning('ignoring amcl_pose stamped before the buffered odometry '
                           f'({BUFFER_S:g} s): cannot place it', throttle_duration_sec=5.0)
