"""mission_node: visit waypoints in the order of least learned transition cost.

On the first odometry the node picks the start waypoint (``start``: the one whose centre
is nearest to the robot, or a given id) and orders the selected waypoints by solving the
asymmetric TSP on the policy manifest's transition costs (``transition_costs``, default
the trained ``final`` matrix): the least-cost cycle, entered at the start waypoint.

Publishes
    ``mission/waypoints`` (nav_msgs/Path, transient local): the waypoint centres in
    visiting order — the start, the others, and the start again when the round closes the
    cycle (``return_to_start``).
    ``goal_pose`` (geometry_msgs/PoseStamped): the current waypoint's centre, in
    ``global_frame``. It is sent once a subscriber (the planner) is matched, and again
    when a new subscriber appears (a restarted planner would otherwise wait forever).
    ``~/reached_count`` (std_msgs/UInt32, transient local): waypoints reached so far;
    the round is complete when it equals the number of poses in ``mission/waypoints``
    (with ``loop`` it keeps counting over the following rounds).

A waypoint counts as reached when the odometry pose is within ``goal_tolerance`` of its
centre. The planner stops at its own ``goal_tolerance``, so this one must not be smaller
(the mission would wait for a robot that has already stopped); a little larger lets the
robot roll on to the next waypoint without stopping.
"""

import math
import sys

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32

from ahpf_nav_ros.ros import conversions, odometry
from ahpf_nav_ros.ros.parameters import declare, finite_triple, one_of, StartupError
from ahpf_nav_ros.ros.runner import load_policy_set, run_node

ODOM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def plan_mission(ids, costs, selected, start, return_to_start=True):
    """Order waypoints by the asymmetric TSP on their transition costs.

    Parameters
    ----------
    ids : sequence of int
        Waypoint ids, the rows / columns of ``costs``.
    costs : array_like, shape (n, n)
        Transition cost from row to column waypoint (cost units of the policy); the
        diagonal is ignored.
    selected : sequence of int
        Ids to visit, each once.
    start : int
        Id to start at; one of ``selected``.
    return_to_start : bool
        True: the least-cost cycle through ``selected``, entered at ``start``, closed
        by returning to it. False: the least-cost open path from ``start``.

    Returns
    -------
    sequence : list of int
        Ids in visiting order, starting at ``start`` (and, for a cycle, ending there).
    leg_costs : list of float
        Predicted cost of each leg ``sequence[k] -> sequence[k + 1]``.
    """
    from ahpf_nav_ros.core.tsp import solve_atsp_cycle, solve_atsp_path

    index = {wid: k for k, wid in enumerate(ids)}
    rows = [index[wid] for wid in selected]
    sub = np.asarray(costs, dtype=float)[np.ix_(rows, rows)]
    s = list(selected).index(start)
    if len(selected) == 1:
        return [start], []
    if return_to_start:
        order, _ = solve_atsp_cycle(sub)
        k = order.index(s)
        order = order[k:] + order[:k] + [s]
    else:
        order, _ = solve_atsp_path(sub, s)
    sequence = [selected[k] for k in order]
    legs = [float(sub[a, b]) for a, b in zip(order[:-1], order[1:])]
    return sequence, legs


class MissionNode(Node):
    """Feed the planner one waypoint at a time, in ATSP order.

    Parameters
    ----------
    node_name : str
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    StartupError
        Bad parameters or an unusable ``policy_dir``.
    """

    DEFAULT_NAME = 'mission_node'

    def __init__(self, node_name=DEFAULT_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._declare_parameters()
            self._policy = load_policy_set(self._policy_dir)
            self._ids, self._costs = self._policy.transition_costs(self._cost_set)
            self._ids = [int(i) for i in self._ids]
            self._selected = self._check_selection()
        except BaseException:
            self.destroy_node()
            raise
        self._odom = odometry.OdometryInput(self._odom_frame, self._odom_to_global)
        self._sequence = None        # ids in visiting order, once planned
        self._legs = None            # predicted leg costs
        self._current = 0            # index into the sequence of the current goal
        self._reached = 0            # goals reached, over all rounds
        self._leg_start = None       # node-clock seconds the current goal was sent
        self._goal_sent = False
        self._subscribers = 0        # goal_pose subscribers seen at the last send
        self._done = False
        self._round = 1

        self._goal_pub = self.create_publisher(PoseStamped, 'goal_pose', 10)
        self._path_pub = self.create_publisher(Path, 'mission/waypoints', LATCHED_QOS)
        self._count_pub = self.create_publisher(UInt32, '~/reached_count', LATCHED_QOS)
        self.create_subscription(Odometry, 'odom', self._on_odom, ODOM_QOS)
        self._timer = self.create_timer(0.1, self._on_timer)
        self._count_pub.publish(UInt32(data=0))
        self.get_logger().info(
            f'mission over waypoints {self._selected} ({self._cost_set} costs from '
            f'{self._policy_dir}); waiting for odometry')

    def _declare_parameters(self):
        self._policy_dir = declare(
            self, 'policy_dir', '', 'Policy directory written by train_policies; its '
            'manifest holds the transition costs.', read_only=True)
        self._waypoints = declare(
            self, 'waypoints', None, 'Ids of the waypoints to visit; unset means all.',
            type_=Parameter.Type.INTEGER_ARRAY, read_only=True)
        self._start = str(declare(
            self, 'start', 'nearest', "'nearest' (the waypoint whose centre is nearest "
            'to the first odometry pose) or a waypoint id.', read_only=True,
            dynamic_typing=True, constraints="'nearest' or one of the waypoint ids"))
        self._loop = declare(
            self, 'loop', False, 'Repeat the cycle forever instead of stopping after one '
            'round.', read_only=True)
        self._return = declare(
            self, 'return_to_start', True, 'Close the round by returning to the start '
            "waypoint (ATSP cycle); false gives the open ATSP path. 'loop' needs true.",
            read_only=True)
        self._tolerance = declare(
            self, 'goal_tolerance', 0.1, 'Distance of the odometry pose from a waypoint '
            "centre at which it counts as reached, m; not below the planner's.",
            low=1e-4, high=10.0)
        self._cost_set = one_of(declare(
            self, 'transition_costs', 'final', "Which manifest cost matrix orders the "
            "waypoints: 'final' (trained) or 'initial'.", read_only=True,
            constraints='final or initial'), 'transition_costs', ('final', 'initial'))
        self._global_frame = declare(
            self, 'global_frame', 'map', 'Frame of the published goals and path.',
            read_only=True)
        self._odom_frame = declare(
            self, 'odom_frame', 'odom', 'The only odometry header.frame_id accepted; '
            'taken to coincide with global_frame unless odom_to_global says otherwise.',
            read_only=True)
        self._odom_to_global = finite_triple(declare(
            self, 'odom_to_global', [0.0, 0.0, 0.0], 'Static pose [x m, y m, yaw rad] of '
            'odom_frame in global_frame (tf2 is not used).', read_only=True),
            'odom_to_global')
        if self._loop and self._waypoints is not None and len(self._waypoints) < 2:
            raise StartupError('loop: true needs at least two waypoints')
        if self._loop and not self._return:
            raise StartupError('loop: true needs return_to_start: true (an open path '
                               'cannot be repeated without a leg back to its start)')

    def _check_selection(self):
        if self._waypoints is None:
            selected = list(self._ids)
        else:
            selected = [int(w) for w in self._waypoints]
            unknown = [w for w in selected if w not in self._ids]
            if unknown:
                raise StartupError(f'waypoints: ids {unknown} are not in the policy '
                                   f'(known: {self._ids})')
            if len(set(selected)) != len(selected) or not selected:
                raise StartupError(f'waypoints: must list distinct ids, at least one; '
                                   f'got {selected}')
        if self._start != 'nearest':
            try:
                start = int(self._start)
            except ValueError:
                raise StartupError(f"start: expected 'nearest' or a waypoint id, got "
                                   f'{self._start!r}') from None
            if start not in selected:
                raise StartupError(f'start: waypoint {start} is not among the waypoints '
                                   f'to visit {selected}')
        return selected

    # ------------------------------------------------------------------ planning

    def _plan(self, pose):
        if self._start == 'nearest':
            centres = np.array([self._policy.workspace.waypoint(w).center
                                for w in self._selected])
            start = self._selected[int(np.argmin(np.hypot(*(centres - pose[:2]).T)))]
        else:
            start = int(self._start)
        self._sequence, self._legs = plan_mission(self._ids, self._costs, self._selected,
                                                  start, self._return)
        stamp = self.get_clock().now().to_msg()
        self._path_pub.publish(conversions.path_from_points(
            [self._centre(w) for w in self._sequence], self._global_frame, stamp))
        legs = ', '.join(f'{a}->{b}: {c:.3f}' for a, b, c in zip(
            self._sequence[:-1], self._sequence[1:], self._legs))
        self.get_logger().info(
            f'visiting order {self._sequence}, predicted cost {sum(self._legs):.3f} '
            f'({legs or "no legs"})')

    def _centre(self, wid):
        return np.asarray(self._policy.workspace.waypoint(wid).center, dtype=float)

    # ------------------------------------------------------------------ callbacks

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg):
        status = self._odom.update(msg, self._now())
        if status == odometry.WRONG_FRAME:
            self.get_logger().warning(
                f'ignoring odometry in frame {msg.header.frame_id!r}: expected '
                f'odom_frame {self._odom_frame!r}', throttle_duration_sec=5.0)
            return
        if status != odometry.OK or self._done:
            return
        pose = self._odom.pose
        if self._sequence is None:
            self._plan(pose)
        self._check_reached(pose)

    def _check_reached(self, pose):
        # A loop, not an if: at the start the robot may already sit on the first waypoint.
        # Bounded, in case waypoint centres lie within goal_tolerance of each other.
        for _ in range(len(self._sequence)):
            if self._done:
                break
            goal = self._centre(self._sequence[self._current])
            if math.hypot(pose[0] - goal[0], pose[1] - goal[1]) > self._tolerance:
                break
            self._reached += 1
            self._count_pub.publish(UInt32(data=self._reached))
            elapsed = f' after {self._now() - self._leg_start:.2f} s' \
                if self._goal_sent else ''
            round_ = f' (round {self._round})' if self._loop else ''
            self.get_logger().info(
                f'{self._current + 1}/{len(self._sequence)} reached{round_}: waypoint '
                f'{self._sequence[self._current]}{elapsed}')
            self._current += 1
            self._goal_sent = False
            if self._current == len(self._sequence):
                if not self._loop:
                    self._done = True
                    self.get_logger().info('mission complete')
                    break
                # The last pose of a cycle is its first: the next round starts at leg 1.
                self._current = 1
                self._round += 1
        if not self._done and not self._goal_sent:
            self._send_goal()

    def _on_timer(self):
        if self._sequence is None or self._done:
            if self._sequence is None and self._odom.pose is None:
                self.get_logger().info('waiting for odometry', throttle_duration_sec=10.0)
            return
        subscribers = self._goal_pub.get_subscription_count()
        if not self._goal_sent or subscribers > self._subscribers:
            self._send_goal()
        elif subscribers < self._subscribers:
            # One left; remember it so that its return (a restart) triggers a resend.
            self._subscribers = subscribers

    def _send_goal(self):
        subscribers = self._goal_pub.get_subscription_count()
        if subscribers == 0:
            # Nobody would hear it: keep it for the timer, which retries.
            self.get_logger().info('waiting for a goal_pose subscriber (the planner)',
                                   throttle_duration_sec=10.0)
            return
        wid = self._sequence[self._current]
        centre = self._centre(wid)
        self._goal_pub.publish(conversions.pose_stamped(
            centre[0], centre[1], 0.0, self._global_frame, self.get_clock().now().to_msg()))
        if not self._goal_sent:
            self._leg_start = self._now()
            self.get_logger().info(f'goal: waypoint {wid} at ({centre[0]:.3f}, '
                                   f'{centre[1]:.3f})')
        self._goal_sent = True
        self._subscribers = subscribers


def main(args=None):
    """Run the mission node; returns the exit status (1 if it cannot start)."""
    return run_node(MissionNode, args)


if __name__ == '__main__':
    sys.exit(main())
