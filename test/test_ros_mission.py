"""mission_node and the demo script: one ATSP round of the paper map in four processes.

``scripts/run_mission_demo.py`` starts sim_node, planner_node and mission_node on this
module's domain; the probe here listens to what the mission node publishes, and the
order is checked against the ATSP solved here on the manifest's final costs.
"""

import importlib.util
import os
import subprocess
import sys

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32

from nav_msgs.msg import Odometry

from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros.mission_node import MissionNode
from ahpf_nav_ros.ros.parameters import StartupError
from ros_testing import (allocate_domain_id, domain_id, fail_waypoint, REPO,  # noqa: F401
                         ros_env, RosHarness, RosoutLog, trained_policy_dir, wait_until,
                         WAIT_S)

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
DEMO = os.path.join(REPO, 'scripts', 'run_mission_demo.py')


def _demo_module():
    spec = importlib.util.spec_from_file_location('run_mission_demo', DEMO)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_measured_leg_cost_of_the_exact_exponential_approach():
    # u = -(p - g) from r0 = 3: cost int (alpha + beta) r0^2 e^{-2t} dt = r0^2 / 2 with
    # alpha = beta = 0.5, whatever the tolerance (the tail closes the gap).
    t = np.arange(0.0, 8.0, 0.001)
    r = 3.0 * np.exp(-t)
    odom = np.stack([t, r, np.zeros_like(t), -r, np.zeros_like(t)], axis=1)
    legs = _demo_module().measure_legs(odom, np.array([[3.0, 0.0], [0.0, 0.0]]), 0.1,
                                       0.5, 0.5)
    assert legs[0]['cost'] == 0.0 and legs[0]['time_s'] == 0.0
    assert legs[1]['cost'] == pytest.approx(4.5, rel=1e-3)
    assert legs[1]['time_s'] == pytest.approx(np.log(30.0), abs=2e-3)


def test_bad_mission_parameters_are_refused(trained_policy_dir, domain_id):  # noqa: F811
    harness = RosHarness(domain_id, name='params_probe')
    try:
        for params, key in [({'waypoints': [1, 9]}, 'waypoints'),
                            ({'waypoints': [1, 1]}, 'waypoints'),
                            ({'start': '7'}, 'start'),
                            ({'start': 'far'}, 'start'),
                            ({'loop': True, 'return_to_start': False}, 'loop')]:
            overrides = [Parameter('policy_dir', value=trained_policy_dir)] + [
                Parameter(k, value=v) for k, v in params.items()]
            with pytest.raises(StartupError, match=key):
                MissionNode(context=harness.context, parameter_overrides=overrides)
    finally:
        harness.close()


def expected_round(policy, start):
    from ahpf_nav_ros.core.tsp import solve_atsp_cycle

    ids, costs = policy.transition_costs('final')
    ids = [int(i) for i in ids]
    order, _ = solve_atsp_cycle(costs)
    k = order.index(ids.index(start))
    order = order[k:] + order[:k]
    return [ids[i] for i in order] + [start]


def test_demo_runs_one_atsp_round_and_the_mission_publishes_it(trained_policy_dir,  # noqa: F811
                                                               domain_id, tmp_path):  # noqa: F811
    from ahpf_nav_ros.core.policy_set import PolicySet

    policy = PolicySet.load(trained_policy_dir)
    start = policy.waypoint_ids[0]
    harness = RosHarness(domain_id)
    try:
        path = harness.collect(Path, 'mission/waypoints', LATCHED)
        goals = harness.collect(PoseStamped, 'goal_pose')
        reached = harness.collect(UInt32, 'mission_node/reached_count', LATCHED)
        result = subprocess.run(
            [sys.executable, DEMO, trained_policy_dir, '--max-speed', '4.0',
             '--log-dir', str(tmp_path / 'logs'), '--timeout', '150'],
            env=ros_env(domain_id), capture_output=True, text=True, timeout=200)
        out = result.stdout + result.stderr
        assert result.returncode == 0, out
    finally:
        harness.close()

    want = expected_round(policy, start)
    # The published Path: the waypoint centres in visiting order, closing the cycle.
    _, msg = path.wait_for()
    assert msg is not None and msg.header.frame_id == 'map'
    centres = np.array([policy.workspace.waypoint(w).center for w in want])
    np.testing.assert_allclose(cv.points_from_path(msg), centres)
    # Goals, in the same order (the robot starts on the first, so that one is reached
    # without being sent; repeats are re-sends to a newly matched subscriber).
    sent = [policy.waypoint_for(cv.point_from_pose_stamped(g)) for g in goals.snapshot()]
    sent = [w for k, w in enumerate(sent) if k == 0 or w != sent[k - 1]]
    assert sent == want[1:]
    assert reached.last().data == len(want)
    assert f'visiting order: {" -> ".join(str(w) for w in want)}' in out
    assert 'collisions: 0' in out
    for a, b in zip(want[:-1], want[1:]):
        assert f'{a}->{b}' in out


def _odom_at(point, clock):
    msg = Odometry()
    msg.header.frame_id = 'odom'
    msg.header.stamp = clock.now().to_msg()
    msg.pose.pose = cv.pose_stamped(point[0], point[1], 0.0, 'odom', msg.header.stamp).pose
    return msg


def test_null_cost_leg_is_skipped_and_a_failed_waypoint_left_out(trained_policy_dir,  # noqa: F811
                                                                 tmp_path):
    """Waypoint 3 failed training; 2->4 and 4->2 did not converge, so every round through
    1, 2, 4 has a null leg. The mission plans, skips that leg with a warning, drives the
    others and completes; it never raises in a callback."""
    from ahpf_nav_ros.core.policy_set import PolicySet

    policy_dir = fail_waypoint(trained_policy_dir, tmp_path / 'p', 3,
                               null_legs=[(2, 4), (4, 2)])
    policy = PolicySet.load(policy_dir)
    harness = RosHarness(allocate_domain_id(), name='skip_probe')
    try:
        log = RosoutLog(harness)
        path = harness.collect(Path, 'mission/waypoints', LATCHED)
        goals = harness.collect(PoseStamped, 'goal_pose')
        reached = harness.collect(UInt32, 'mission_node/reached_count', LATCHED)
        skipped = harness.collect(UInt32, 'mission_node/skipped_count', LATCHED)
        odom_pub = harness.publisher(Odometry, 'odom')
        node = harness.add_node(MissionNode(context=harness.context, parameter_overrides=[
            Parameter('policy_dir', value=policy_dir), Parameter('start', value='1')]))
        assert node is not None
        clock = harness.node.get_clock()
        centre = {w: np.asarray(policy.workspace.waypoint(w).center) for w in (1, 2, 4)}
        assert wait_until(lambda: odom_pub.get_subscription_count() > 0)
        # The robot "drives" by odometry: each goal is answered by a pose on it.
        odom_pub.publish(_odom_at(centre[1], clock))
        _, msg = path.wait_for()
        assert msg is not None
        order = [policy.waypoint_for(p) for p in cv.points_from_path(msg)]
        assert order in ([1, 2, 4, 1], [1, 4, 2, 1])
        first = order[1]
        _, goal = goals.wait_for()
        assert goal is not None and policy.waypoint_for(cv.point_from_pose_stamped(goal)) \
            == first
        odom_pub.publish(_odom_at(centre[first], clock))
        # first -> order[2] is null: skipped; the next goal is the start again.
        _, back = goals.wait_for(lambda g: policy.waypoint_for(
            cv.point_from_pose_stamped(g)) == 1)
        assert back is not None
        assert skipped.wait_for(lambda m: m.data == 1)[1] is not None
        odom_pub.publish(_odom_at(centre[1], clock))
        assert reached.wait_for(lambda m: m.data == 3)[1] is not None
        assert log.wait_for('mission complete (1 leg(s) skipped)') is not None
        warnings = [line for line in log.lines('mission_node') if 'left out of the tour' in line]
        assert warnings == ['left out of the tour: waypoint 3 failed training: safety rows '
                            'infeasible (fabricated by the test)']
        skip = log.wait_for(f'leg {first}->{order[2]} skipped')
        assert skip is not None and 'transition cost is null' in skip
        sent = [policy.waypoint_for(cv.point_from_pose_stamped(g)) for g in goals.snapshot()]
        assert order[2] not in sent and 3 not in sent
    finally:
        harness.close()


def test_a_failed_start_or_no_trained_waypoint_is_refused(trained_policy_dir,  # noqa: F811
                                                          tmp_path, domain_id):  # noqa: F811
    one = fail_waypoint(trained_policy_dir, tmp_path / 'one', 3)
    harness = RosHarness(domain_id, name='refuse_probe')
    try:
        with pytest.raises(StartupError, match='start: waypoint 3 failed training'):
            MissionNode(context=harness.context, parameter_overrides=[
                Parameter('policy_dir', value=one), Parameter('start', value='3')])
        with pytest.raises(StartupError, match='every selected waypoint failed training'):
            MissionNode(context=harness.context, parameter_overrides=[
                Parameter('policy_dir', value=one), Parameter('waypoints', value=[3])])
        with pytest.raises(StartupError, match=r'loop: true needs at least two waypoints; '
                           r'trained among those selected: \[1\]'):
            MissionNode(context=harness.context, parameter_overrides=[
                Parameter('policy_dir', value=one), Parameter('waypoints', value=[1, 3]),
                Parameter('loop', value=True)])
    finally:
        harness.close()
