"""sim_node: kinematics, odometry messages and collision refusal, through real DDS."""

import math

from geometry_msgs.msg import PoseWithCovarianceStamped, Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from shapely.geometry import LineString
from std_msgs.msg import UInt32

from ahpf_nav_ros.core.workspace import Workspace
from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros.parameters import StartupError
from ahpf_nav_ros.ros.sim_node import SimNode
from ros_testing import domain_id, PAPER_WORKSPACE, RosHarness, wait_until  # noqa: F401

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope='module')
def harness(domain_id):  # noqa: F811
    h = RosHarness(domain_id)
    yield h
    h.close()


def _sim(harness, name, **params):
    overrides = [Parameter(k, value=v) for k, v in params.items()]
    return harness.add_node(SimNode(context=harness.context, namespace=name,
                                    parameter_overrides=overrides))


def _drive(harness, name, twist, until):
    """Publish ``twist`` to /name/cmd_vel at ~50 Hz until ``until()`` holds."""
    pub = harness.publisher(Twist, f'/{name}/cmd_vel')
    assert wait_until(lambda: pub.get_subscription_count() > 0)

    def step():
        pub.publish(twist)
        return until()
    return wait_until(step, interval=0.02)


def _pose(msg):
    return cv.pose_from_odometry(msg)


def test_holonomic_motion_in_base_frame(harness):
    _sim(harness, 'holo', initial_pose=[1.0, 1.0, math.pi / 2], rate_hz=50.0)
    odom = harness.collect(Odometry, '/holo/odom')
    _, first = odom.wait_for()
    assert first is not None
    assert first.header.frame_id == 'odom' and first.child_frame_id == 'base_link'
    np.testing.assert_allclose(_pose(first), [1.0, 1.0, math.pi / 2], atol=1e-9)
    # Forward in the base frame of a robot facing +y is +y in the world.
    cmd = cv.twist(0.5, 0.0, 0.0)
    assert _drive(harness, 'holo', cmd, lambda: _pose(odom.last())[1] > 1.5)
    last = odom.last()
    x, y, yaw = _pose(last)
    assert x == pytest.approx(1.0, abs=1e-9) and yaw == pytest.approx(math.pi / 2)
    assert last.twist.twist.linear.x == pytest.approx(0.5)
    # Odometry stamps advance with the motion: each step moves by the reported (applied)
    # twist times the stamp interval, which the simulator caps at 5 periods (0.1 s at
    # 50 Hz) after a stall. Summed step by step, so that a command that lapsed for a while
    # (a late DDS sample) or a starved timer does not count as motion time.
    msgs = odom.snapshot()
    stamps = [cv.time_to_seconds(m.header.stamp) for m in msgs]
    expected = sum(msgs[k + 1].twist.twist.linear.x * min(stamps[k + 1] - stamps[k], 0.1)
                   for k in range(len(msgs) - 1))
    assert expected > 0.4
    assert _pose(msgs[-1])[1] - _pose(msgs[0])[1] == pytest.approx(expected, rel=0.05)


def test_unicycle_ignores_sideways_command_and_turns(harness):
    _sim(harness, 'uni', robot_model='unicycle', initial_pose=[2.0, 1.0, 0.0])
    odom = harness.collect(Odometry, '/uni/odom')
    assert odom.wait_for()[1] is not None
    cmd = cv.twist(0.0, 0.7, 1.0)
    assert _drive(harness, 'uni', cmd, lambda: _pose(odom.last())[2] > 1.0)
    x, y, _ = _pose(odom.last())
    assert (x, y) == pytest.approx((2.0, 1.0), abs=1e-9)


def wall_edge():
    """Where the free space ends below the wall at x = 1 (the wall's face, y = 2.35, less
    the inflation), metres."""
    ws = Workspace.from_yaml(PAPER_WORKSPACE)
    return ws.free_space.intersection(LineString([(1.0, 0.5), (1.0, 2.5)])).bounds[3]


def test_refuses_to_enter_an_obstacle_and_counts_the_collision(harness):
    # Below the wall (y in [2.35, 2.65] for x < 1.9), driving up into it.
    _sim(harness, 'coll', workspace_file=PAPER_WORKSPACE, initial_pose=[1.0, 2.0, 0.0])
    odom = harness.collect(Odometry, '/coll/odom')
    collisions = harness.collect(UInt32, '/coll/sim_node/collisions', LATCHED)
    assert collisions.wait_for(lambda m: m.data == 0)[1] is not None
    assert _drive(harness, 'coll', cv.twist(0.0, 1.0, 0.0),
                  lambda: collisions.last().data >= 1)
    stopped = odom.wait_for(lambda m: m.twist.twist.linear.y == 0.0, start=odom.count())[1]
    assert stopped is not None
    ws = Workspace.from_yaml(PAPER_WORKSPACE)
    xy = np.array([_pose(m)[:2] for m in odom.snapshot()])
    assert np.all(ws.contains(xy))
    # stopped against the wall, within one collision_check_step (0.01 m) of it
    edge = wall_edge()
    assert 2.25 < edge <= 2.35
    assert edge - 0.011 < _pose(stopped)[1] < edge
    # Still pushing: the same contact, not a new collision.
    assert _drive(harness, 'coll', cv.twist(0.0, 1.0, 0.0),
                  lambda: odom.count() > len(xy) + 10)
    assert collisions.last().data == 1


def test_a_late_timer_tick_against_a_wall_counts_one_collision(harness):
    """A stalled tick makes a long step that is refused; the robot stops at the wall, so
    the normal steps after it do not creep on and count a second collision (they did,
    and flaked the test above on a loaded machine)."""
    node = SimNode(context=harness.context, namespace='late', parameter_overrides=[
        Parameter('workspace_file', value=PAPER_WORKSPACE),
        Parameter('initial_pose', value=[1.0, wall_edge() - 0.09, 0.0]),
        Parameter('rate_hz', value=50.0)])
    edge = wall_edge()
    try:
        def tick(dt):
            # the node is not spun: its timer callback runs here, after dt seconds
            now = node._now()
            node._cmd, node._cmd_time = (0.0, 1.0, 0.0), now
            node._last_step = now - dt
            node._on_timer()

        tick(0.1)        # the 5-period cap: a 0.1 m step toward a wall 0.09 m away
        assert node.collisions == 1
        assert edge - 0.011 < node._pose[1] < edge
        for _ in range(20):
            tick(0.02)
        assert node.collisions == 1
        assert node._pose[1] < edge
    finally:
        node.destroy_node()


def test_rejects_an_initial_pose_inside_an_obstacle(harness):
    with pytest.raises(StartupError, match='initial_pose'):
        SimNode(context=harness.context, namespace='bad', parameter_overrides=[
            Parameter('workspace_file', value=PAPER_WORKSPACE),
            Parameter('initial_pose', value=[2.8, 2.0, 0.0])])


def test_drifting_odometry_and_the_amcl_like_fixes(harness):
    """odom_drift [0.1, 0.2]: 10 % too much translation and 0.2 rad per metre of yaw; the
    fixes on amcl_pose are the true pose of amcl_delay_s ago, stamped with that time."""
    _sim(harness, 'drift', initial_pose=[1.0, 1.0, 0.0], odom_drift=[0.1, 0.2],
         amcl_rate_hz=20.0, amcl_delay_s=0.1)
    odom = harness.collect(Odometry, '/drift/odom', 100)
    fixes = harness.collect(PoseWithCovarianceStamped, '/drift/amcl_pose', 100)
    assert odom.wait_for()[1] is not None and fixes.wait_for()[1] is not None
    assert _drive(harness, 'drift', cv.twist(0.5, 0.0, 0.0),
                  lambda: fixes.last() is not None and _pose(fixes.last())[0] > 2.0)
    # Stop, and wait for a fix taken after the robot came to rest.
    _, rest = odom.wait_for(lambda m: m.twist.twist.linear.x == 0.0, start=odom.count())
    rest_stamp = cv.time_to_seconds(rest.header.stamp)
    _, fix = fixes.wait_for(lambda m: cv.time_to_seconds(m.header.stamp) >= rest_stamp)
    assert fix is not None and fix.header.frame_id == 'map'
    x, y, yaw = _pose(fix)
    # The true robot drove straight along +x (no yaw rate was commanded).
    assert y == pytest.approx(1.0, abs=1e-9) and yaw == pytest.approx(0.0, abs=1e-9)
    travelled = x - 1.0
    # The odometry believes in 1.1 times the distance along a heading that turns by
    # 0.2 rad per metre the robot travels: an arc of radius 1.1 / 0.2 = 5.5 m.
    theta = 0.2 * travelled
    radius = 1.1 / 0.2
    np.testing.assert_allclose(_pose(rest), [1.0 + radius * math.sin(theta),
                                             1.0 + radius * (1.0 - math.cos(theta)), theta],
                               atol=1e-6)
    # Each fix is stamped when its pose was true: its stamp is one of the odometry stamps.
    stamps = {cv.time_to_seconds(m.header.stamp) for m in odom.snapshot()}
    assert all(cv.time_to_seconds(f.header.stamp) in stamps for f in fixes.snapshot()[-5:])


def test_stamped_cmd_vel_moves_the_robot(harness):
    _sim(harness, 'stamped', initial_pose=[1.0, 1.0, 0.0], enable_stamped_cmd_vel=True)
    odom = harness.collect(Odometry, '/stamped/odom')
    assert odom.wait_for()[1] is not None
    pub = harness.publisher(TwistStamped, '/stamped/cmd_vel')
    assert wait_until(lambda: pub.get_subscription_count() > 0)
    msg = TwistStamped()
    msg.header.frame_id = 'base_link'
    msg.twist = cv.twist(0.5, 0.0, 0.0)

    def step():
        msg.header.stamp = harness.node.get_clock().now().to_msg()
        pub.publish(msg)
        return _pose(odom.last())[0] > 1.3
    assert wait_until(step, interval=0.02)
