"""Robot pose in the global frame from ``nav_msgs/Odometry``, without tf2.

tf2 is not available from this package index, so the nodes take the pose from odometry
directly. By default the odometry frame (``odom_frame``) is taken to coincide with the
global (map) frame: right for the kinematic simulator and for a robot whose odometry is
started at the map origin. Where it does not, a static ``odom_to_global`` offset
``(x, y, yaw)`` — the pose of the odometry frame in the global frame — is applied. A
localisation that drifts (AMCL's ``map -> odom``) needs tf2 and is out of scope here.
"""

from ahpf_nav_ros.ros import conversions
import numpy as np

#: ``update`` results.
OK = 'ok'
WRONG_FRAME = 'wrong_frame'
NON_FINITE = 'non_finite'


class OdometryInput:
    """The latest odometry, turned into a global-frame pose with an age.

    Parameters
    ----------
    odom_frame : str
        The only ``header.frame_id`` accepted; messages in other frames are ignored.
    odom_to_global : tuple of float
        ``(x, y, yaw)`` of the odometry frame in the global frame, metres and radians.
    """

    def __init__(self, odom_frame, odom_to_global=(0.0, 0.0, 0.0)):
        self.odom_frame = odom_frame
        self.odom_to_global = np.asarray(odom_to_global, dtype=float)
        self._identity = not np.any(self.odom_to_global)
        self.pose = None
        self.time = None
        self.last_frame = None

    def update(self, msg, now):
        """Take one odometry message.

        Parameters
        ----------
        msg : nav_msgs.msg.Odometry
        now : float
            Receipt time on the node's clock, seconds.

        Returns
        -------
        str
            :data:`OK`; :data:`WRONG_FRAME` (message ignored, the previous pose is kept);
            or :data:`NON_FINITE` (the pose is cleared: a robot that reports NaN does not
            know where it is, and the last good pose would only grow stale anyway).
        """
        self.last_frame = msg.header.frame_id
        if msg.header.frame_id != self.odom_frame:
            return WRONG_FRAME
        pose = conversions.pose_from_odometry(msg)
        if not np.all(np.isfinite(pose)):
            self.pose = None
            self.time = None
            return NON_FINITE
        self.pose = pose if self._identity else conversions.compose_se2(
            self.odom_to_global, pose)
        stamp = msg.header.stamp
        # The older of header stamp and receipt time: an old stamp (a stalled driver, a
        # replayed bag) makes the pose stale, and so does a stamp from a clock running
        # ahead once messages stop arriving. An unset stamp falls back to receipt.
        self.time = now if conversions.time_is_zero(stamp) else min(
            now, conversions.time_to_seconds(stamp))
        return OK

    def age(self, now):
        """Return the age of the pose in seconds, or ``inf`` if there is none."""
        if self.pose is None:
            return float('inf')
        return now - self.time

    def fresh_pose(self, now, timeout):
        """Return the pose, shape (3,), if younger than ``timeout`` seconds, else None."""
        if self.age(now) > timeout:
            return None
        return self.pose
