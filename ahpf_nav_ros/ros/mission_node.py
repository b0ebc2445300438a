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

Waypoints that failed training are left out of the tour (one warning line names them and
the reasons). A transition whose manifest cost is null (its rollout did not converge in
training) is avoided by the ATSP where a tour without it exists; a leg that still has
one is skipped with a warning (the mission goes on to the next waypoint from where the
robot is), counted on ``~/skipped_count`` (std_msgs/UInt32, transient local).

A waypoint counts as reached when the localised pose (see
:mod:`ahpf_nav_ros.ros.localisation`) is within ``goal_tolerance`` of its centre. The
planner stops at its own ``goal_tolerance``, so this one must not be smaller (the mission
would wait for a robot that has already stopped); a little larger lets the robot roll on
to the next waypoint without stopping.
"""

import math
import sys

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import UInt32

from ahpf_nav_ros.ros import conversions, localisation, qos
from ahpf_nav_ros.ros.parameters import declare, one_of, StartupError
from ahpf_nav_ros.ros.runner import load_policy_set, run_node


def plan_mission(ids, costs, selected, start, return_to_start=True):
    """Order waypoints by the asymmetric TSP on their transition costs.

    Parameters
    ----------
    ids : sequence of int
        Waypoint ids, the rows / columns of ``costs``.
    costs : array_like, shape (n, n)
        Transition cost from row to column waypoint (cost units of the policy); the
        diagonal is ignored. NaN (a null cost in the manifest: the transition did not
        converge in training) is a leg the tour avoids whenever it can.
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
        Predicted cost of each leg ``sequence[k] -> sequence[k + 1]``; NaN for a leg
        with a null cost that no tour could avoid.
    """
    from ahpf_nav_ros.core.tsp import penalised, solve_atsp_cycle, solve_atsp_path

    index = {wid: k for k, wid in enumerate(ids)}
    rows = [index[wid] for wid in selected]
    sub = np.asarray(costs, dtype=float)[np.ix_(rows, rows)]
    s = list(selected).index(start)
    if len(selected) == 1:
        return [start], []
    if return_to_start:
        order, _ = solve_atsp_cycle(penalised(sub))
        k = order.index(s)
        order = order[k:] + order[:k] + [s]
    else:
        order, _ = solve_atsp_path(penalised(sub), s)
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
        Bad parameters or an unusable ``policy_dir`` (including one where no selected
        waypoint was trained).
    """

    DEFAULT_NAME = 'mission_node'

    def __init__(self, node_name=DEFAULT_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        try:
            self._declare_parameters()
            self._pose = localisation.PoseInput(
                self, self._on_odom, 'Frame of the published goals and path.')
            self._policy = load_policy_set(self._policy_dir)
            self._ids, self._costs = self._policy.transition_costs(self._cost_set)
            self._ids = [int(i) for i in self._ids]
            self._selected = self._check_selection()
        except BaseException:
            self.destroy_node()
            raise
        self._sequence = None        # ids in visiting order, once planned
        self._legs = None            # predicted leg costs
        self._current = 0            # index into the sequence of the current goal
        self._last_reached = None    # id of the waypoint the robot was last at
        self._reached = 0            # goals reached, over all rounds
        self._skipped = 0            # legs skipped for a null cost, over all rounds
        self._leg_start = None       # node-clock seconds the current goal was sent
        self._goal_sent = False
        self._subscribers = 0        # goal_pose subscribers seen at the last send
        self._done = False
        self._round = 1

        self._goal_pub = self.create_publisher(PoseStamped, 'goal_pose', qos.DEFAULT_QOS)
        self._path_pub = self.create_publisher(Path, 'mission/waypoints', qos.LATCHED_QOS)
        self._count_pub = self.create_publisher(UInt32, '~/reached_count', qos.LATCHED_QOS)
        self._skip_pub = self.create_publisher(UInt32, '~/skipped_count', qos.LATCHED_QOS)
        self._timer = self.create_timer(0.1, self._on_timer)
        self._count_pub.publish(UInt32(data=0))
        self._skip_pub.publish(UInt32(data=0))
        self.get_logger().info(
            f'mission over waypoints {self._selected} ({self._cost_set} costs from '
            f'{self._policy_dir}); waiting for odometry')

    def _declare_parameters(self):
        self._policy_dir = declare(
            self, 'policy_dir', '', 'Policy directory written by train_policies; its '
            'manifest holds the transition costs.', read_only=True)
        self._waypoints = declare(
            self, 'waypoints', None, 'Ids of the waypoints to visit; unset means all '
            '(waypoints that failed training are left out either way).',
            type_=Parameter.Type.INTEGER_ARRAY, read_only=True)
        self._start = str(declare(
            self, 'start', 'nearest', "'nearest' (the waypoint whose centre is nearest "
            'to the first pose) or a waypoint id.', read_only=True,
            dynamic_typing=True, constraints="'nearest' or one of the waypoint ids"))
        self._loop = declare(
            self, 'loop', False, 'Repeat the cycle forever instead of stopping after one '
            'round.', read_only=True)
        self._return = declare(
            self, 'return_to_start', True, 'Close the round by returning to the start '
            "waypoint (ATSP cycle); false gives the open ATSP path. 'loop' needs true.",
            read_only=True)
        self._tolerance = declare(
            self, 'goal_tolerance', 0.1, 'Distance of the localised pose from a waypoint '
            "centre at which it counts as reached, m; not below the planner's.",
            low=1e-4, high=10.0)
        self._cost_set = one_of(declare(
            self, 'transition_costs', 'final', "Which manifest cost matrix orders the "
            "waypoints: 'final' (trained) or 'initial'.", read_only=True,
            constraints='final or initial'), 'transition_costs', ('final', 'initial'))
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
        failed = [w for w in selected if not self._policy.available(w)]
        if failed:
            self.get_logger().warning(
                'left out of the tour: ' + '; '.join(self._policy.unavailable_reason(w)
                                                     for w in failed))
            selected = [w for w in selected if w not in failed]
        if not selected:
            raise StartupError('no waypoint to visit: every selected waypoint failed '
                               'training')
        if self._loop and len(selected) < 2:
            raise StartupError(f'loop: true needs at least two waypoints; trained among '
                               f'those selected: {selected}')
        if self._start != 'nearest':
            try:
                start = int(self._start)
            except ValueError:
                raise StartupError(f"start: expected 'nearest' or a waypoint id, got "
                                   f'{self._start!r}') from None
            if start in failed:
                raise StartupError(f'start: {self._policy.unavailable_reason(start)}')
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
            [self._centre(w) for w in self._sequence], self._pose.global_frame, stamp))
        legs = ', '.join(f'{a}->{b}: ' + (f'{c:.3f}' if math.isfinite(c) else 'null')
                         for a, b, c in zip(self._sequence[:-1], self._sequence[1:],
                                            self._legs))
        nulls = sum(1 for c in self._legs if not math.isfinite(c))
        note = f'; {nulls} null leg(s) cannot be avoided and will be skipped' if nulls else ''
        self.get_logger().info(
            f'visiting order {self._sequence}, predicted cost '
            f'{sum(c for c in self._legs if math.isfinite(c)):.3f} '
            f'({legs or "no legs"}){note}')

    def _centre(self, wid):
        return np.asarray(self._policy.workspace.waypoint(wid).center, dtype=float)

    def _leg_cost(self, a, b):
        index = {wid: k for k, wid in enumerate(self._ids)}
        return float(self._costs[index[a], index[b]])

    # ------------------------------------------------------------------ callbacks

    def _now(self):
        return self._pose.now()

    def _on_odom(self, status):
        pose = self._pose.pose
        if status != localisation.OK or self._done or pose is None:
            return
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
            self._last_reached = self._sequence[self._current]
            self._goal_sent = False
            self._advance()
        if not self._done and not self._goal_sent:
            self._send_goal()

    def _advance(self):
        """Move on to the next goal of the sequence, skipping legs with a null cost."""
        for _ in range(len(self._sequence) + 1):
            self._current += 1
            if self._current == len(self._sequence):
                if not self._loop:
                    self._done = True
                    self.get_logger().info(f'mission complete ({self._skipped} leg(s) '
                                           'skipped)' if self._skipped else
                                           'mission complete')
                    return
                # The last pose of a cycle is its first: the next round starts at leg 1.
                self._current = 1
                self._round += 1
            a, b = self._last_reached, self._sequence[self._current]
            if a == b or math.isfinite(self._leg_cost(a, b)):
                return
            self._skipped += 1
            self._skip_pub.publish(UInt32(data=self._skipped))
            self.get_logger().warning(
                f'leg {a}->{b} skipped: its {self._cost_set} transition cost is null (the '
                f'policy of waypoint {b} did not converge from waypoint {a} in training)')
        self._done = True
        self.get_logger().error(f'mission stopped: no leg from waypoint {self._last_reached} '
                                'has a transition cost')

    def _on_timer(self):
        if self._sequence is None or self._done:
            if self._sequence is None and self._pose.pose is None:
                self.get_logger().info('waiting for a pose (odometry'
                                       + (', amcl_pose' if self._pose.mode ==
                                          localisation.AMCL else '') + ')',
                                       throttle_duration_sec=10.0)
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
            centre[0], centre[1], 0.0, self._pose.global_frame,
            self.get_clock().now().to_msg()))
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
