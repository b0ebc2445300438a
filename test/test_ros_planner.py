"""planner_node: goal and odometry in, cmd_vel out, through real DDS.

The planner runs in this process on an executor thread (so the test can compare with
``PolicySet.velocity`` directly); the probe node publishes odometry and goals and records
what comes back. The planners run on simulated time (``use_sim_time``, ``/clock`` from
the probe, :class:`ros_testing.SimClock`): time stands still unless a test moves it, so
every command is the answer to one odometry message, no timer fires behind a test's back,
and a sample that DDS delivers late is not stale. Tests that move the clock have a domain
of their own. Start-up failures and the shutdown stop run the node as a separate process,
as ``ros2 run`` would.
"""

import json
import math
import os
import shutil
import signal
import threading
import time

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.parameter import Parameter
from shapely.geometry import LineString
from std_msgs.msg import Bool

from ahpf_nav_ros.core.workspace import Workspace
from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros import planner_node
from ahpf_nav_ros.ros.planner_node import PlannerNode
from ahpf_nav_ros.ros.qos import LATCHED_QOS as LATCHED
from ros_testing import (allocate_domain_id, domain_id, fail_waypoint,  # noqa: F401
                         PAPER_WORKSPACE,
                         node_process, RosHarness, RosoutLog, SimClock, trained_policy_dir,
                         WAIT_S)

MAX_LINEAR = 0.5
MAX_ANGULAR = 1.5
LOOKAHEAD = 0.02
TOLERANCE = 0.05
#: The default. On simulated time a sample delivered late by DDS is not stale: only the
#: stamps and the clock the test sets count.
ODOM_TIMEOUT = 0.5

#: Free-space test poses (x, y, yaw) of the paper map, including headings far from 0.
POSES = [(1.3, 0.6, 0.0), (4.5, 2.0, math.pi / 2), (2.0, 3.5, -2.5), (0.6, 4.4, 3.0),
         (3.6, 3.2, 1.0), (2.1, 0.4, -math.pi / 2)]


@pytest.fixture(scope='module')
def policy(trained_policy_dir):  # noqa: F811
    from ahpf_nav_ros.core.policy_set import PolicySet
    return PolicySet.load(trained_policy_dir)


@pytest.fixture(scope='module')
def harness(domain_id):  # noqa: F811
    h = RosHarness(domain_id)
    yield h
    h.close()


@pytest.fixture(scope='module')
def clock(harness):
    return SimClock(harness)


class PlannerIO:
    """A planner in namespace ``ns`` on simulated time, with the probe's publishers and
    recorders."""

    def __init__(self, harness, clock, ns, policy_dir, **params):
        values = {'policy_dir': policy_dir, 'control_rate_hz': 0.1,
                  'max_linear_speed': MAX_LINEAR, 'max_angular_speed': MAX_ANGULAR,
                  'goal_tolerance': TOLERANCE, 'odom_timeout_s': ODOM_TIMEOUT,
                  'lookahead_offset': LOOKAHEAD, 'use_sim_time': True}
        values.update(params)
        self.node = harness.add_node(PlannerNode(
            context=harness.context, namespace=ns,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]))
        self.harness = harness
        self.clock = clock
        clock.set(clock.now, [self.node])
        cmd_type = TwistStamped if values.get('enable_stamped_cmd_vel') else Twist
        self.odom_pub = harness.publisher(Odometry, f'/{ns}/odom')
        self.fix_pub = harness.publisher(PoseWithCovarianceStamped, f'/{ns}/amcl_pose')
        self.goal_pub = harness.publisher(PoseStamped, f'/{ns}/goal_pose')
        self.cmd = harness.collect(cmd_type, f'/{ns}/cmd_vel')
        self.reached = harness.collect(Bool, f'/{ns}/planner_node/goal_reached', LATCHED)
        self.path = harness.collect(Path, f'/{ns}/planner_node/predicted_path', LATCHED)
        assert _wait(lambda: self.odom_pub.get_subscription_count() > 0
                     and self.goal_pub.get_subscription_count() > 0
                     and self.cmd.subscription.get_publisher_count() > 0)

    def odom(self, x, y, yaw, frame='odom', age=0.0):
        msg = Odometry()
        msg.header.frame_id = frame
        msg.header.stamp = self.clock.stamp(age)
        msg.child_frame_id = 'base_link'
        msg.pose.pose.position.x = float(x)
        msg.pose.pose.position.y = float(y)
        msg.pose.pose.orientation = cv.quaternion_from_yaw(yaw)
        return msg

    def send_odom(self, *args, **kwargs):
        """Publish odometry; return the first command that follows it (None on timeout)."""
        start = self.cmd.count()
        self.odom_pub.publish(self.odom(*args, **kwargs))
        return self.cmd.wait_for(start=start)[1]

    def send_goal(self, x, y, frame='map'):
        """Publish a goal; wait until the planner has processed it (goal_reached False)."""
        start = self.reached.count()
        msg = cv.pose_stamped(x, y, 0.0, frame, self.clock.stamp())
        self.goal_pub.publish(msg)
        assert self.reached.wait_for(lambda m: not m.data, start=start)[1] is not None


def _wait(predicate):
    from ros_testing import wait_until
    return wait_until(predicate, WAIT_S)


def _twist(cmd):
    return cmd.twist if isinstance(cmd, TwistStamped) else cmd


def _speed(cmd):
    cmd = _twist(cmd)
    return math.hypot(cmd.linear.x, cmd.linear.y)


def _is_zero(cmd):
    if cmd is None:
        return False
    cmd = _twist(cmd)
    return cmd.linear.x == 0.0 and cmd.linear.y == 0.0 and cmd.angular.z == 0.0


@pytest.fixture(scope='module')
def holo(harness, clock, trained_policy_dir):  # noqa: F811
    return PlannerIO(harness, clock, 'holo', trained_policy_dir)


@pytest.fixture(scope='module')
def diff(harness, clock, trained_policy_dir):  # noqa: F811
    return PlannerIO(harness, clock, 'diff', trained_policy_dir, drive_mode='diff_drive')


def _centre(policy, wid):
    return np.asarray(policy.workspace.waypoint(wid).center, dtype=float)


def test_holonomic_command_follows_the_field_in_the_base_frame(holo, policy):
    for wid in policy.waypoint_ids:
        goal = _centre(policy, wid) + np.array([0.1, -0.05])
        holo.send_goal(*goal)
        for x, y, yaw in POSES:
            cmd = holo.send_odom(x, y, yaw)
            assert cmd is not None
            u = np.asarray(policy.velocity(np.array([x, y]), goal))
            # Back to the world frame with the robot's heading: the field's direction.
            world = cv.rotate((cmd.linear.x, cmd.linear.y), yaw)
            cosine = world @ u / (np.linalg.norm(world) * np.linalg.norm(u))
            assert cosine == pytest.approx(1.0, abs=1e-9)
            assert _speed(cmd) == pytest.approx(min(np.linalg.norm(u), MAX_LINEAR),
                                                rel=1e-9)
            assert cmd.angular.z == 0.0


def test_holonomic_rotation_of_a_turned_robot(holo, policy):
    goal = _centre(policy, 4)
    holo.send_goal(*goal)
    x, y = 3.6, 3.2
    u = cv.saturate(policy.velocity(np.array([x, y]), goal), MAX_LINEAR)
    # Facing along the field, the command is pure forward; turned by +90 deg, the field
    # is on the robot's right (negative y in the base frame).
    heading = math.atan2(u[1], u[0])
    ahead = holo.send_odom(x, y, heading)
    assert ahead.linear.x == pytest.approx(np.linalg.norm(u), rel=1e-9)
    assert ahead.linear.y == pytest.approx(0.0, abs=1e-9)
    right = holo.send_odom(x, y, heading + math.pi / 2)
    assert right.linear.x == pytest.approx(0.0, abs=1e-9)
    assert right.linear.y == pytest.approx(-np.linalg.norm(u), rel=1e-9)


def test_diff_drive_offset_point_follows_the_field(diff, policy):
    for wid in policy.waypoint_ids:
        goal = _centre(policy, wid)
        diff.send_goal(*goal)
        for x, y, yaw in POSES:
            cmd = diff.send_odom(x, y, yaw)
            assert cmd is not None and cmd.linear.y == 0.0
            v, omega = cmd.linear.x, cmd.angular.z
            assert abs(v) <= MAX_LINEAR * (1 + 1e-9)
            assert abs(omega) <= MAX_ANGULAR * (1 + 1e-9)
            heading = np.array([math.cos(yaw), math.sin(yaw)])
            point = np.array([x, y]) + LOOKAHEAD * heading
            u = np.asarray(policy.velocity(point, goal))
            # Unicycle kinematics of the point ahead of the axle.
            normal = np.array([-heading[1], heading[0]])
            point_velocity = v * heading + omega * LOOKAHEAD * normal
            cosine = point_velocity @ u / (np.linalg.norm(point_velocity)
                                           * np.linalg.norm(u))
            assert cosine == pytest.approx(1.0, abs=1e-9)
            # Unless a limit binds, the point moves at the saturated field speed.
            if abs(v) < MAX_LINEAR * 0.999 and abs(omega) < MAX_ANGULAR * 0.999:
                assert np.linalg.norm(point_velocity) == pytest.approx(
                    min(np.linalg.norm(u), MAX_LINEAR), rel=1e-9)


def test_goal_reached_stops_and_latches(holo, policy):
    goal = _centre(policy, 3)
    holo.send_goal(*goal)
    moving = holo.send_odom(1.0, 3.6, 0.0)
    assert _speed(moving) > 0.0
    start = holo.reached.count()
    stop = holo.send_odom(goal[0] + 0.03, goal[1], 0.0)
    assert _is_zero(stop)
    assert holo.reached.wait_for(lambda m: m.data, start=start)[1] is not None


def test_predicted_path_runs_from_the_robot_to_the_goal(holo, policy):
    # A command shows the pose was taken in before the goal whose path is checked.
    holo.send_goal(*_centre(policy, 1))
    assert holo.send_odom(4.5, 1.3, 0.0) is not None
    start = holo.path.count()
    goal = _centre(policy, 3)
    holo.send_goal(*goal)
    # The path of the first goal, computed on the planner's path thread, may still come
    # in after ``start``: wait for the one toward the second.
    _, path = holo.path.wait_for(lambda m: np.linalg.norm(
        cv.points_from_path(m)[-1] - goal) <= TOLERANCE, start=start)
    assert path is not None and path.header.frame_id == 'map'
    pts = cv.points_from_path(path)
    np.testing.assert_allclose(pts[0], [4.5, 1.3])
    assert np.linalg.norm(pts[-1] - goal) <= TOLERANCE
    assert np.all(policy.workspace.contains(pts))


def _moving(io, policy, wid=4, pose=(1.3, 0.6, 0.0)):
    """Accept a valid goal and show that the robot is driven."""
    io.send_goal(*_centre(policy, wid))
    cmd = io.send_odom(*pose)
    assert cmd is not None and _speed(cmd) > 0.0


@pytest.mark.parametrize('goal, frame', [
    ((2.5, 1.0), 'map'),            # free space, but in no waypoint region
    ((2.8, 2.0), 'map'),            # inside an obstacle
    ((4.0, 4.0), 'odom'),           # a waypoint centre, in the wrong frame
    ((math.nan, 4.0), 'map'),
    ((4.0, math.inf), 'map'),
], ids=['no-region', 'obstacle', 'wrong-frame', 'nan', 'inf'])
def test_rejected_goal_stops_the_robot_and_the_next_goal_is_served(holo, policy, goal,
                                                                   frame):
    _moving(holo, policy)
    start = holo.cmd.count()
    holo.goal_pub.publish(cv.pose_stamped(goal[0], goal[1], 0.0, frame,
                                          holo.clock.stamp()))
    _, stop = holo.cmd.wait_for(start=start)
    assert _is_zero(stop)
    # No goal is active now: odometry produces no command until a valid goal comes.
    holo.send_goal(*_centre(policy, 2))
    cmd = holo.send_odom(4.0, 4.0, 0.0)
    u = cv.saturate(policy.velocity(np.array([4.0, 4.0]), _centre(policy, 2)), MAX_LINEAR)
    np.testing.assert_allclose([cmd.linear.x, cmd.linear.y], u, rtol=1e-9)


def test_non_finite_odometry_stops_the_robot_until_a_finite_pose(holo, policy):
    _moving(holo, policy)
    assert _is_zero(holo.send_odom(math.nan, 1.0, 0.0))
    assert _is_zero(holo.send_odom(1.0, 1.0, math.nan))
    # The goal is kept: a finite pose drives again, and a new goal is served.
    assert _speed(holo.send_odom(1.0, 1.0, 0.0)) > 0.0
    _moving(holo, policy, wid=3, pose=(4.0, 1.0, 0.0))


def test_stale_odometry_stops_the_robot(holo, policy):
    _moving(holo, policy)
    # Stamped older than odom_timeout_s.
    assert _is_zero(holo.send_odom(1.0, 1.0, 0.0, age=2.0 * ODOM_TIMEOUT))
    assert _speed(holo.send_odom(1.0, 1.0, 0.0)) > 0.0
    _moving(holo, policy, wid=1, pose=(1.0, 4.0, 0.0))


def test_odometry_in_another_frame_is_ignored(holo, policy):
    goal = _centre(policy, 4)
    holo.send_goal(*goal)
    start = holo.cmd.count()
    holo.odom_pub.publish(holo.odom(0.6, 4.4, 0.0, frame='base_link'))
    holo.odom_pub.publish(holo.odom(1.0, 1.0, 0.0))
    # The first command after both answers the pose in the accepted frame.
    _, first = holo.cmd.wait_for(start=start)
    u = cv.saturate(policy.velocity(np.array([1.0, 1.0]), goal), MAX_LINEAR)
    np.testing.assert_allclose([first.linear.x, first.linear.y], u, rtol=1e-9)


def test_new_goal_replaces_the_old(holo, policy):
    pose = (2.0, 3.5, 0.0)
    for wid in (1, 3):
        goal = _centre(policy, wid)
        holo.send_goal(*goal)
        cmd = holo.send_odom(*pose)
        u = cv.saturate(policy.velocity(np.array(pose[:2]), goal), MAX_LINEAR)
        np.testing.assert_allclose([cmd.linear.x, cmd.linear.y], u, rtol=1e-9)


# ------------------------------------------------------------------ faults and bad states


class OwnDomain:
    """A harness and a simulated clock on a domain of their own, for tests that move time
    (the module's other planners would see the jump)."""

    def __enter__(self):
        self.harness = RosHarness(allocate_domain_id(), name='own_probe')
        self.clock = SimClock(self.harness)
        return self

    def __exit__(self, *exc):
        self.harness.close()


def test_pose_outside_the_free_space_stops_the_robot(holo, policy):
    _moving(holo, policy)
    # Inside the central block, then beyond the outer boundary: there the field has no
    # guarantee and grows without bound near its sources.
    assert _is_zero(holo.send_odom(2.8, 2.0, 0.0))
    assert _is_zero(holo.send_odom(5.3, 1.0, 0.0))
    # Back in the free space the goal is still active and drives again.
    assert _speed(holo.send_odom(1.3, 0.6, 0.0)) > 0.0


def test_diff_drive_controlled_point_outside_the_free_space_stops(diff, policy):
    diff.send_goal(*_centre(policy, 2))
    # The axle 1 cm below the free space's edge under the wall, facing it: the point
    # 2 cm ahead is outside.
    ws = Workspace.from_yaml(PAPER_WORKSPACE)
    edge = ws.free_space.intersection(LineString([(1.0, 0.5), (1.0, 2.5)])).bounds[3]
    assert _is_zero(diff.send_odom(1.0, edge - 0.01, math.pi / 2))
    cmd = diff.send_odom(1.0, edge - 0.01, -math.pi / 2)
    assert cmd is not None and not _is_zero(cmd)


def test_goal_in_the_region_of_a_failed_waypoint_is_rejected(
        harness, clock, policy, trained_policy_dir, tmp_path_factory):  # noqa: F811
    failed = fail_waypoint(trained_policy_dir, tmp_path_factory.mktemp('failed') / 'p', 3,
                           error='no safe policy for goal (1.0, 4.0)')
    log = RosoutLog(harness)
    io = PlannerIO(harness, clock, 'failed', failed)
    assert log.wait_for('waypoint 3 failed training: no safe policy for goal (1.0, 4.0): '
                        'goals in its region will be rejected') is not None
    _moving(io, policy)
    start = io.cmd.count()
    io.goal_pub.publish(cv.pose_stamped(1.1, 3.9, 0.0, 'map', clock.stamp()))
    _, stop = io.cmd.wait_for(start=start)
    assert _is_zero(stop)
    line = log.wait_for('is in the region of waypoint 3')
    assert line is not None and line.startswith('goal rejected: (1.100, 3.900) is in the '
                                                'region of waypoint 3 failed training: no '
                                                'safe policy for goal (1.0, 4.0); stopping')
    # Still running: the next goal is served.
    _moving(io, policy, wid=1, pose=(1.0, 1.0, 0.0))


def test_stamped_cmd_vel_as_nav2_jazzy(harness, clock, trained_policy_dir, policy):  # noqa: F811
    io = PlannerIO(harness, clock, 'stamped', trained_policy_dir, enable_stamped_cmd_vel=True)
    goal = _centre(policy, 4)
    io.send_goal(*goal)
    cmd = io.send_odom(1.3, 0.6, 0.0)
    assert isinstance(cmd, TwistStamped) and cmd.header.frame_id == 'base_link'
    assert cv.time_to_seconds(cmd.header.stamp) == pytest.approx(clock.now, abs=1e-6)
    u = cv.saturate(policy.velocity(np.array([1.3, 0.6]), goal), MAX_LINEAR)
    np.testing.assert_allclose([cmd.twist.linear.x, cmd.twist.linear.y], u, rtol=1e-9)
    assert _is_zero(io.send_odom(goal[0], goal[1], 0.0))


def test_first_command_does_not_wait_for_the_predicted_path(holo, policy, monkeypatch):
    release = threading.Event()
    original = planner_node.predict_path

    def slow(*args, **kwargs):
        # Longer than any wait of this test: a planner that computes the path before
        # commanding cannot answer the odometry below.
        release.wait(2 * WAIT_S)
        return original(*args, **kwargs)

    monkeypatch.setattr(planner_node, 'predict_path', slow)
    try:
        start = holo.path.count()
        holo.send_goal(*_centre(policy, 1))
        cmd = holo.send_odom(1.0, 4.0, 0.0)
        assert cmd is not None and _speed(cmd) > 0.0
        assert holo.path.count() == start
    finally:
        release.set()
    assert holo.path.wait_for(start=start)[1] is not None


def test_watchdog_stops_the_robot_within_the_timeout_at_a_low_control_rate(
        trained_policy_dir, policy):  # noqa: F811
    with OwnDomain() as own:
        wd = PlannerIO(own.harness, own.clock, 'wd', trained_policy_dir, control_rate_hz=0.1)
        _moving(wd, policy)
        start = wd.cmd.count()
        # No odometry for 1.5 timeouts of simulated time: far less than one control period
        # (10 s), yet the watchdog (every half timeout) stops the robot.
        own.clock.advance(1.5 * ODOM_TIMEOUT + 0.01, [wd.node])
        k, stop = wd.cmd.wait_for(_is_zero, start=start)
        assert stop is not None
        # It stays stopped, and fresh odometry drives again.
        own.clock.advance(ODOM_TIMEOUT, [wd.node])
        assert wd.cmd.wait_for(start=k + 1)[1] is not None
        assert all(_is_zero(c) for c in wd.cmd.snapshot()[start:])
        _moving(wd, policy, wid=2)


def _wait_driving(io, pose, clock, tries=100):
    """Odometry at ``pose`` until a command drives (a fix on another topic may still be
    on its way); the driving command, or None."""
    for _ in range(tries):
        cmd = io.send_odom(*pose)
        if cmd is not None and not _is_zero(cmd):
            return cmd
        time.sleep(0.02)
    return None


def test_amcl_pose_corrects_the_odometry(trained_policy_dir, policy):  # noqa: F811
    with OwnDomain() as own:
        io = PlannerIO(own.harness, own.clock, 'amcl', trained_policy_dir,
                       localisation='amcl_pose', amcl_max_travel_m=1.0)
        goal = _centre(policy, 4)
        io.send_goal(*goal)
        # Odometry alone is not a pose in this mode: the robot does not move.
        assert _is_zero(io.send_odom(0.2, 0.1, 0.0))
        # AMCL puts the odometry frame at (1.0, 0.5), turned by 0.4 rad, in the map: the
        # robot, at (0.2, 0.1, 0) in odometry, is at map_from_odom (+) that in the map.
        map_from_odom = np.array([1.0, 0.5, 0.4])
        fix = cv.compose_se2(map_from_odom, (0.2, 0.1, 0.0))
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = 'map'
        msg.header.stamp = own.clock.stamp()
        msg.pose.pose = cv.pose_stamped(fix[0], fix[1], fix[2], 'map', msg.header.stamp).pose
        io.fix_pub.publish(msg)
        assert _wait_driving(io, (0.2, 0.1, 0.0), own.clock) is not None
        # Later odometry is carried by the correction: the command is the field at the
        # corrected pose, rotated into the base frame of the corrected heading.
        odom_pose = (0.5, 0.3, 0.2)
        own.clock.advance(0.1, [io.node])
        cmd = io.send_odom(*odom_pose)
        x, y, yaw = cv.compose_se2(map_from_odom, odom_pose)
        u = cv.saturate(policy.velocity(np.array([x, y]), goal), MAX_LINEAR)
        np.testing.assert_allclose([cmd.linear.x, cmd.linear.y], cv.world_to_base(u, yaw),
                                   rtol=1e-9, atol=1e-12)
        # A fix 1 m of travel old (amcl_max_travel_m) is stale: the robot stops.
        for k in range(1, 12):
            own.clock.advance(0.1, [io.node])
            cmd = io.send_odom(0.5 + 0.1 * k, 0.3, 0.2)
        assert _is_zero(cmd)


def test_shutdown_sends_a_zero_twist(harness, domain_id, trained_policy_dir,  # noqa: F811
                                     policy, tmp_path):
    proc = node_process('ahpf_nav_ros.ros.planner_node', domain_id, tmp_path / 'p.log',
                        {'policy_dir': trained_policy_dir, 'odom_timeout_s': 10.0},
                        ['-r', '__ns:=/shut'])
    try:
        cmd = harness.collect(Twist, '/shut/cmd_vel')
        reached = harness.collect(Bool, '/shut/planner_node/goal_reached', LATCHED)
        goal_pub = harness.publisher(PoseStamped, '/shut/goal_pose')
        odom_pub = harness.publisher(Odometry, '/shut/odom')
        assert _wait(lambda: goal_pub.get_subscription_count() > 0
                     and odom_pub.get_subscription_count() > 0
                     and cmd.subscription.get_publisher_count() > 0
                     and reached.subscription.get_publisher_count() > 0), proc.output()
        clock = harness.node.get_clock()
        goal = _centre(policy, 4)
        goal_pub.publish(cv.pose_stamped(goal[0], goal[1], 0.0, 'map', clock.now().to_msg()))
        assert reached.wait_for(lambda m: not m.data)[1] is not None, proc.output()
        msg = Odometry()
        msg.header.frame_id = 'odom'
        msg.header.stamp = clock.now().to_msg()
        msg.pose.pose = cv.pose_stamped(1.3, 0.6, 0.0, 'odom', msg.header.stamp).pose
        odom_pub.publish(msg)
        k, driving = cmd.wait_for(lambda m: _speed(m) > 0.0)
        assert driving is not None, proc.output()
        proc.proc.send_signal(signal.SIGINT)
        assert proc.wait(WAIT_S) == 0, proc.output()
        _, stop = cmd.wait_for(_is_zero, start=k + 1)
        assert stop is not None, proc.output()
        assert _is_zero(cmd.last())
        assert 'shutting down: stopping the robot' in proc.output()
    finally:
        proc.stop()


# ------------------------------------------------------------------ start-up failures

def _start_planner(tmp_path, domain, name, **params):
    return node_process('ahpf_nav_ros.ros.planner_node', domain, tmp_path / f'{name}.log',
                        params)


def _corrupt_copy(src, dst, how):
    shutil.copytree(src, dst)
    if how == 'npz':
        npz = sorted(f for f in os.listdir(dst) if f.endswith('.npz'))[0]
        with open(os.path.join(dst, npz), 'r+b') as f:
            f.seek(100)
            f.write(b'\0corrupt\0')
    elif how == 'manifest':
        with open(os.path.join(dst, 'manifest.json'), 'w') as f:
            f.write('{"schema_version": ')
    elif how == 'mismatch':
        path = os.path.join(dst, 'manifest.json')
        with open(path) as f:
            manifest = json.load(f)
        manifest['workspace']['waypoints'][0]['center'][0] += 0.1
        with open(path, 'w') as f:
            json.dump(manifest, f)
    return str(dst)


def test_startup_failures_exit_non_zero_with_one_clear_message(tmp_path, domain_id,  # noqa: F811
                                                               trained_policy_dir):  # noqa: F811
    cases = {
        'missing': {'policy_dir': str(tmp_path / 'absent')},
        'empty': {},
        'corrupt_npz': {'policy_dir': _corrupt_copy(trained_policy_dir,
                                                    tmp_path / 'npz', 'npz')},
        'corrupt_manifest': {'policy_dir': _corrupt_copy(trained_policy_dir,
                                                         tmp_path / 'man', 'manifest')},
        'mismatched': {'policy_dir': _corrupt_copy(trained_policy_dir,
                                                   tmp_path / 'mis', 'mismatch')},
        'drive_mode': {'policy_dir': trained_policy_dir, 'drive_mode': 'tank'},
        'range': {'policy_dir': trained_policy_dir, 'max_linear_speed': -1.0},
        'lookahead': {'policy_dir': trained_policy_dir, 'drive_mode': 'diff_drive',
                      'lookahead_offset': 0.1, 'goal_tolerance': 0.05},
    }
    # Started together: each costs an interpreter start-up, not a discovery. Eight
    # start-ups share two cores, so the hang guard is one deadline for the batch, not
    # WAIT_S for the first: beside two training jobs the eight took 22.5 s, and beside
    # one job and a CI run the first had not exited after 30 s.
    deadline = time.monotonic() + len(cases) / 2 * WAIT_S
    procs = {name: _start_planner(tmp_path, domain_id, name, **params)
             for name, params in cases.items()}
    for name, proc in procs.items():
        status = proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
        out = proc.output()
        assert status == 1, f'{name}: status {status}\n{out}'
        assert out.count('cannot start:') == 1, f'{name}:\n{out}'
        assert 'Traceback' not in out, f'{name}:\n{out}'
    assert 'policy_dir' in procs['missing'].output()
    assert 'drive_mode' in procs['drive_mode'].output()
    assert 'max_linear_speed' in procs['range'].output()
    assert 'lookahead_offset' in procs['lookahead'].output()
