"""planner_node: goal and odometry in, cmd_vel out, through real DDS.

The planner runs in this process on an executor thread (so the test can compare with
``PolicySet.velocity`` directly); the probe node publishes odometry and goals and records
what comes back. Its control timer is slowed to 0.1 Hz so that every command is the
answer to one odometry message (the timer only acts after 10 s without odometry, which
these tests never leave) and each command can be paired with the pose that caused it; the
watchdog test uses a planner with a 5 Hz timer. Start-up failures run the node as a
separate process, as ``ros2 run`` would.
"""

import json
import math
import os
import shutil

from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros.planner_node import PlannerNode
from ros_testing import (domain_id, node_process, RosHarness,  # noqa: F401
                         trained_policy_dir, WAIT_S)

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
MAX_LINEAR = 0.5
MAX_ANGULAR = 1.5
LOOKAHEAD = 0.02
TOLERANCE = 0.05
# 2 s, not 0.5 s: on this machine a reliable DDS sample is now and then delivered ~2 s
# late (seen in 1-4 of 16 tests per run at 0.5 s, in the old code too); staleness itself
# is tested with explicit ages (2 x ODOM_TIMEOUT) and by the watchdog test.
ODOM_TIMEOUT = 2.0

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


class PlannerIO:
    """A planner in namespace ``ns`` with the probe's publishers and recorders."""

    def __init__(self, harness, ns, policy_dir, **params):
        values = {'policy_dir': policy_dir, 'control_rate_hz': 0.1,
                  'max_linear_speed': MAX_LINEAR, 'max_angular_speed': MAX_ANGULAR,
                  'goal_tolerance': TOLERANCE, 'odom_timeout_s': ODOM_TIMEOUT,
                  'lookahead_offset': LOOKAHEAD}
        values.update(params)
        self.node = harness.add_node(PlannerNode(
            context=harness.context, namespace=ns,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()]))
        self.harness = harness
        self.clock = harness.node.get_clock()
        self.odom_pub = harness.publisher(Odometry, f'/{ns}/odom')
        self.goal_pub = harness.publisher(PoseStamped, f'/{ns}/goal_pose')
        self.cmd = harness.collect(Twist, f'/{ns}/cmd_vel')
        self.reached = harness.collect(Bool, f'/{ns}/planner_node/goal_reached', LATCHED)
        self.path = harness.collect(Path, f'/{ns}/planner_node/predicted_path', LATCHED)
        assert _wait(lambda: self.odom_pub.get_subscription_count() > 0
                     and self.goal_pub.get_subscription_count() > 0
                     and self.cmd.subscription.get_publisher_count() > 0)

    def odom(self, x, y, yaw, frame='odom', age=0.0):
        msg = Odometry()
        msg.header.frame_id = frame
        now = self.clock.now().nanoseconds * 1e-9
        msg.header.stamp = cv.seconds_to_time(now - age)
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
        msg = cv.pose_stamped(x, y, 0.0, frame, self.clock.now().to_msg())
        self.goal_pub.publish(msg)
        assert self.reached.wait_for(lambda m: not m.data, start=start)[1] is not None


def _wait(predicate):
    from ros_testing import wait_until
    return wait_until(predicate, WAIT_S)


def _speed(cmd):
    return math.hypot(cmd.linear.x, cmd.linear.y)


def _is_zero(cmd):
    return cmd is not None and cmd.linear.x == 0.0 and cmd.linear.y == 0.0 \
        and cmd.angular.z == 0.0


@pytest.fixture(scope='module')
def holo(harness, trained_policy_dir):  # noqa: F811
    return PlannerIO(harness, 'holo', trained_policy_dir)


@pytest.fixture(scope='module')
def diff(harness, trained_policy_dir):  # noqa: F811
    return PlannerIO(harness, 'diff', trained_policy_dir, drive_mode='diff_drive')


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
    _, path = holo.path.wait_for(start=start)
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
                                          holo.clock.now().to_msg()))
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


def test_watchdog_stops_the_robot_when_odometry_stops(harness, trained_policy_dir,  # noqa: F811
                                                      policy):
    wd = PlannerIO(harness, 'wd', trained_policy_dir, control_rate_hz=5.0)
    _driven_by_timer(wd, policy)
    start = wd.cmd.count()
    # No more odometry: the timer finds the pose stale and stops the robot.
    k, stop = wd.cmd.wait_for(_is_zero, start=start)
    assert stop is not None
    # Once stopped it stays stopped (the timer may drive on with the last pose for up to
    # odom_timeout_s before), and fresh odometry drives again.
    assert wd.cmd.wait_for(lambda m: True, start=wd.cmd.count() + 1)[1] is not None
    assert all(_is_zero(c) for c in wd.cmd.snapshot()[k:])
    _driven_by_timer(wd, policy, wid=2)


def _driven_by_timer(io, policy, wid=4, pose=(1.3, 0.6, 0.0)):
    """:func:`_moving` for a planner whose timer runs fast: the first command after the
    odometry may come from a tick that ran before the odometry was taken in (a stale
    stop, as in CI once), so wait for the first driving command after it instead."""
    io.send_goal(*_centre(policy, wid))
    start = io.cmd.count()
    io.odom_pub.publish(io.odom(*pose))
    _, cmd = io.cmd.wait_for(lambda m: _speed(m) > 0.0, start=start)
    assert cmd is not None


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
    # Started together: each costs an interpreter start-up, not a discovery.
    procs = {name: _start_planner(tmp_path, domain_id, name, **params)
             for name, params in cases.items()}
    for name, proc in procs.items():
        status = proc.wait(timeout=WAIT_S)
        out = proc.output()
        assert status == 1, f'{name}: status {status}\n{out}'
        assert out.count('cannot start:') == 1, f'{name}:\n{out}'
        assert 'Traceback' not in out, f'{name}:\n{out}'
    assert 'policy_dir' in procs['missing'].output()
    assert 'drive_mode' in procs['drive_mode'].output()
    assert 'max_linear_speed' in procs['range'].output()
    assert 'lookahead_offset' in procs['lookahead'].output()
