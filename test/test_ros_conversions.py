"""Message conversions and planar kinematics of the ROS layer (no DDS traffic)."""

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest

from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros.mission_node import plan_mission
from ahpf_nav_ros.ros import localisation as loc
from ahpf_nav_ros.ros.localisation import Localisation, NON_FINITE, OK, WRONG_FRAME
from ahpf_nav_ros.ros.planner_node import predict_path
from ahpf_nav_ros.ros.sim_node import integrate_body_twist


@pytest.mark.parametrize('yaw', [0.0, 0.3, -2.0, 3.0, 4.0])
def test_quaternion_yaw_round_trip(yaw):
    back = cv.yaw_from_quaternion(cv.quaternion_from_yaw(yaw))
    assert -math.pi <= back <= math.pi
    assert (math.cos(back), math.sin(back)) == pytest.approx((math.cos(yaw), math.sin(yaw)))


def test_yaw_of_unnormalised_and_degenerate_quaternions():
    q = cv.quaternion_from_yaw(0.7)
    q.z *= 3.0
    q.w *= 3.0
    assert cv.yaw_from_quaternion(q) == pytest.approx(0.7)
    q.x = q.y = q.z = q.w = 0.0
    assert math.isnan(cv.yaw_from_quaternion(q))
    q.w = math.nan
    assert math.isnan(cv.yaw_from_quaternion(q))


def test_world_to_base_rotation():
    # A robot facing +y sees a world +x velocity on its right (negative y in base).
    np.testing.assert_allclose(cv.world_to_base([1.0, 0.0], math.pi / 2), [0.0, -1.0],
                               atol=1e-12)
    np.testing.assert_allclose(cv.world_to_base([0.0, 2.0], math.pi / 2), [2.0, 0.0],
                               atol=1e-12)
    v = np.array([0.3, -0.4])
    for yaw in (0.1, 1.0, -2.5):
        np.testing.assert_allclose(cv.rotate(cv.world_to_base(v, yaw), yaw), v, atol=1e-12)


def test_saturate_keeps_direction():
    v = cv.saturate([3.0, 4.0], 1.0)
    np.testing.assert_allclose(v, [0.6, 0.8])
    np.testing.assert_allclose(cv.saturate([0.3, 0.4], 1.0), [0.3, 0.4])


def test_diff_drive_point_offset_reproduces_the_velocity():
    rng = np.random.default_rng(0)
    for _ in range(20):
        yaw = rng.uniform(-math.pi, math.pi)
        u = rng.normal(size=2)
        offset = rng.uniform(0.01, 0.5)
        v, omega = cv.diff_drive_from_world(u, yaw, offset)
        # Velocity of the point offset ahead: v * heading + omega * offset * normal.
        point_velocity = (v * np.array([math.cos(yaw), math.sin(yaw)])
                          + omega * offset * np.array([-math.sin(yaw), math.cos(yaw)]))
        np.testing.assert_allclose(point_velocity, u, atol=1e-12)


def test_limit_unicycle_scales_both_by_one_factor():
    v, omega = cv.limit_unicycle(1.0, 4.0, max_linear=0.5, max_angular=1.0)
    assert (v, omega) == pytest.approx((0.25, 1.0))
    assert v / omega == pytest.approx(1.0 / 4.0)
    assert cv.limit_unicycle(0.2, 0.1, 0.5, 1.0) == (0.2, 0.1)


def test_compose_se2():
    a = (1.0, 2.0, math.pi / 2)
    np.testing.assert_allclose(cv.compose_se2(a, (1.0, 0.0, 0.0)),
                               [1.0, 3.0, math.pi / 2], atol=1e-12)


def test_time_conversions():
    t = cv.seconds_to_time(12.25)
    assert (t.sec, t.nanosec) == (12, 250_000_000)
    assert cv.time_to_seconds(t) == pytest.approx(12.25)
    assert cv.time_is_zero(Time())


def test_path_round_trip_and_headings():
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    msg = cv.path_from_points(pts, 'map', Time())
    np.testing.assert_allclose(cv.points_from_path(msg), pts)
    yaws = [cv.yaw_from_quaternion(p.pose.orientation) for p in msg.poses]
    assert yaws == pytest.approx([0.0, math.pi / 2, math.pi / 2])
    assert all(p.header.frame_id == 'map' for p in msg.poses)


def _stamped_pose(msg, x, y, yaw, frame, stamp):
    """``msg`` (Odometry or PoseWithCovarianceStamped) with a planar pose and header."""
    msg.header.frame_id = frame
    if stamp is not None:
        msg.header.stamp = cv.seconds_to_time(stamp)
    msg.pose.pose.position.x = x
    msg.pose.pose.position.y = y
    msg.pose.pose.orientation = cv.quaternion_from_yaw(yaw)
    return msg


def _odom(x, y, yaw, frame='odom', stamp=None):
    return _stamped_pose(Odometry(), x, y, yaw, frame, stamp)


def test_odometry_input_frames_offset_and_age():
    odom = Localisation(loc.ODOM, 'odom', 'map', (1.0, 0.0, math.pi / 2))
    assert odom.update_odometry(_odom(1.0, 0.0, 0.0, frame='world'), now=10.0) == WRONG_FRAME
    assert odom.pose is None
    assert odom.update_odometry(_odom(1.0, 0.0, 0.0, stamp=9.5), now=10.0) == OK
    np.testing.assert_allclose(odom.pose, [1.0, 1.0, math.pi / 2], atol=1e-12)
    # Age counts from the older of stamp and receipt.
    assert odom.age(10.0) == pytest.approx(0.5)
    assert odom.fresh_pose(10.0, 0.4)[0] is None
    assert 'odometry is 0.50 s old' in odom.fresh_pose(10.0, 0.4)[1]
    assert odom.fresh_pose(10.0, 0.6)[0] is not None
    # A stamp from a clock ahead: receipt time rules.
    odom.update_odometry(_odom(1.0, 0.0, 0.0, stamp=50.0), now=11.0)
    assert odom.age(12.0) == pytest.approx(1.0)
    assert odom.update_odometry(_odom(math.nan, 0.0, 0.0, stamp=11.0), now=11.0) == NON_FINITE
    assert odom.pose is None and odom.age(11.0) == math.inf


def _fix(x, y, yaw, stamp, frame='map'):
    return _stamped_pose(PoseWithCovarianceStamped(), x, y, yaw, frame, stamp)


def test_invert_se2():
    a = np.array([1.0, -2.0, 0.7])
    np.testing.assert_allclose(cv.compose_se2(a, cv.invert_se2(a)), 0.0, atol=1e-12)
    np.testing.assert_allclose(cv.compose_se2(cv.invert_se2(a), a), 0.0, atol=1e-12)


def test_amcl_pose_corrects_odometry_at_the_fix_stamp():
    """map = amcl (+) odom(t_amcl)^-1 (+) odom(now), with odom(t_amcl) interpolated."""
    state = Localisation(loc.AMCL, 'odom', 'map', amcl_max_travel=5.0)
    # The odometry frame is the map frame turned by 0.3 rad and moved by (2, 1).
    truth = np.array([2.0, 1.0, 0.3])
    assert state.update_odometry(_odom(0.0, 0.0, 0.0, stamp=1.0), now=1.0) == OK
    assert state.pose is None and state.fresh_pose(1.0, 1.0)[1] == 'no usable amcl_pose yet'
    for t in (1.1, 1.2, 1.3):
        state.update_odometry(_odom(t - 1.0, 0.0, 0.0, stamp=t), now=t)
    # A fix at 1.15 s, between two odometry samples: the robot was at x = 0.15 in odom.
    fix = cv.compose_se2(truth, (0.15, 0.0, 0.0))
    assert state.update_fix(_fix(*fix, stamp=1.15), now=1.3) == loc.OK
    pose, reason = state.fresh_pose(1.3, 1.0)
    assert reason is None
    np.testing.assert_allclose(pose, cv.compose_se2(truth, (0.3, 0.0, 0.0)), atol=1e-12)
    # Odometry goes on, the correction stays.
    state.update_odometry(_odom(0.3, 0.5, 0.2, stamp=1.4), now=1.4)
    np.testing.assert_allclose(state.pose, cv.compose_se2(truth, (0.3, 0.5, 0.2)),
                               atol=1e-12)
    # Rejected fixes: wrong frame, older than the buffer, newer than the odometry (kept).
    assert state.update_fix(_fix(*fix, stamp=1.2, frame='odom'), now=1.4) == WRONG_FRAME
    assert state.update_fix(_fix(*fix, stamp=0.5), now=1.4) == loc.TOO_OLD
    assert state.update_fix(_fix(0.0, 0.0, 0.0, stamp=1.5), now=1.5) == loc.PENDING
    state.update_odometry(_odom(0.3, 0.5, 0.2, stamp=1.6), now=1.6)
    np.testing.assert_allclose(state.pose, [0.0, 0.0, 0.0], atol=1e-12)
    # A lost localiser clears the correction: no pose until the next fix.
    assert state.update_fix(_fix(math.nan, 0.0, 0.0, stamp=1.6), now=1.6) == NON_FINITE
    assert state.fresh_pose(1.6, 1.0)[0] is None


def test_amcl_fix_goes_stale_by_travel_and_by_age():
    state = Localisation(loc.AMCL, 'odom', 'map', amcl_max_travel=1.0, amcl_timeout=5.0)
    state.update_odometry(_odom(0.0, 0.0, 0.0, stamp=1.0), now=1.0)
    state.update_odometry(_odom(0.1, 0.0, 0.0, stamp=1.1), now=1.1)
    assert state.update_fix(_fix(0.0, 0.0, 0.0, stamp=1.0), now=1.1) == loc.OK
    # Standing still, the fix stays good within its age limit.
    state.update_odometry(_odom(0.1, 0.0, 0.0, stamp=5.9), now=5.9)
    assert state.fresh_pose(5.9, 1.0)[0] is not None
    state.update_odometry(_odom(0.1, 0.0, 0.0, stamp=6.1), now=6.1)
    assert 'amcl_timeout_s' in state.fresh_pose(6.1, 1.0)[1]
    # Travel: more than 1 m of odometry after the fix's stamp.
    state = Localisation(loc.AMCL, 'odom', 'map', amcl_max_travel=1.0)
    state.update_odometry(_odom(0.0, 0.0, 0.0, stamp=1.0), now=1.0)
    assert state.update_fix(_fix(0.0, 0.0, 0.0, stamp=1.0), now=1.0) == loc.OK
    for k in range(1, 12):
        state.update_odometry(_odom(0.1 * k, 0.0, 0.0, stamp=1.0 + 0.1 * k),
                              now=1.0 + 0.1 * k)
        stale = state.fresh_pose(1.0 + 0.1 * k, 1.0)[0] is None
        assert stale == (k > 10), k
    assert 'amcl_max_travel_m' in state.fresh_pose(2.1, 1.0)[1]


def test_odometry_buffer_trims_and_interpolates_yaw_across_pi():
    buf = loc.OdometryBuffer(span=1.0)
    buf.add(0.0, (0.0, 0.0, 3.0))
    buf.add(1.0, (1.0, 0.0, -3.0))
    pose, travel = buf.at(0.5)
    # Halfway between 3.0 and -3.0 the short way round is pi, not 0.
    assert abs(abs(pose[2]) - math.pi) < 1e-9 and travel == pytest.approx(0.5)
    assert not buf.add(0.5, (0.0, 0.0, 0.0))            # out of order: ignored
    for k in range(2, 300):
        buf.add(k * 0.01 + 1.0, (1.0, 0.0, 0.0))
    assert buf.at(0.0) is None and len(buf) < 200


def test_integrate_body_twist_exact_arcs():
    # Unicycle at 1 m/s, 1 rad/s for pi seconds: a half circle of radius 1 to the left.
    np.testing.assert_allclose(integrate_body_twist((0.0, 0.0, 0.0), 1.0, 0.0, 1.0, math.pi),
                               [0.0, 2.0, -math.pi], atol=1e-12)
    # Holonomic sideways motion of a robot facing +y goes to -x.
    np.testing.assert_allclose(integrate_body_twist((0.0, 0.0, math.pi / 2), 0.0, 1.0, 0.0,
                                                    2.0), [-2.0, 0.0, math.pi / 2],
                               atol=1e-12)
    poses = integrate_body_twist((0.0, 0.0, 0.0), 1.0, 0.0, 0.0, np.array([0.5, 1.0]))
    np.testing.assert_allclose(poses[:, 0], [0.5, 1.0])


def test_predict_path_follows_a_linear_field_to_the_goal():
    goal = np.array([1.0, 2.0])
    path = predict_path(lambda p: -(np.asarray(p) - goal), [4.0, 6.0], goal, 0.01)
    np.testing.assert_allclose(path[0], [4.0, 6.0])
    assert np.linalg.norm(path[-1] - goal) <= 0.01
    # The streamline of -(p - goal) is the straight segment.
    d = path - goal
    cross = d[:, 0] * 0.8 - d[:, 1] * 0.6
    np.testing.assert_allclose(cross, 0.0, atol=1e-9)


def test_plan_mission_cycle_and_path():
    ids = [1, 2, 3]
    c = np.array([[np.nan, 1.0, 10.0], [10.0, np.nan, 1.0], [1.0, 10.0, np.nan]])
    seq, legs = plan_mission(ids, c, [1, 2, 3], start=2)
    assert seq == [2, 3, 1, 2] and legs == [1.0, 1.0, 1.0]
    seq, legs = plan_mission(ids, c, [3, 1], start=3, return_to_start=False)
    assert seq == [3, 1] and legs == [1.0]
    assert plan_mission(ids, c, [2], start=2) == ([2], [])
