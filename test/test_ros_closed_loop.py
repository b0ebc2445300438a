"""Closed loop in separate processes: sim_node + planner_node (+ mission_node), on the
optimised policies (``method='qp'``, the ones users deploy).

The robot starts on waypoint 1 and is sent along a route that contains every ordered
pair of waypoints of the paper map exactly once (an Euler circuit of the complete
directed graph), so it travels from every waypoint to every other. Goals are placed off
the region centres, since any goal in a region must work. Each leg must end within the
planner's goal tolerance, the simulator must report no collision, and every odometry
pose must lie in the free space. A second loop runs a whole mission with a drifting
odometry, localised by AMCL-like fixes from the simulator.
"""

from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from std_msgs.msg import Bool, UInt32

from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros.qos import LATCHED_QOS as LATCHED
from ros_testing import (domain_id, node_process, optimised_policy_dir,  # noqa: F401
                         PAPER_WORKSPACE, RosHarness, wait_until, WAIT_S)
TOLERANCE = 0.1
#: Fast enough that the 12 legs take about a minute; the simulator runs at 100 Hz so a
#: step is at most 2 cm.
MAX_SPEED = 4.0
#: Goal offsets from the region centres (regions are 0.4 m squares).
OFFSETS = [(0.0, 0.0), (0.15, -0.1), (-0.12, 0.15), (0.1, 0.12)]


def euler_circuit(ids):
    """A closed walk using every ordered pair ``(a, b)``, ``a != b``, exactly once."""
    unused = {a: [b for b in ids if b != a] for a in ids}
    stack, walk = [ids[0]], []
    while stack:
        a = stack[-1]
        if unused[a]:
            stack.append(unused[a].pop())
        else:
            walk.append(stack.pop())
    return walk[::-1]


def test_euler_circuit_covers_every_ordered_pair():
    walk = euler_circuit([1, 2, 3, 4])
    pairs = list(zip(walk[:-1], walk[1:]))
    assert len(pairs) == 12 and len(set(pairs)) == 12 and walk[0] == walk[-1]


@pytest.fixture
def loop(domain_id, optimised_policy_dir, tmp_path):  # noqa: F811
    from ahpf_nav_ros.core.policy_set import PolicySet

    policy = PolicySet.load(optimised_policy_dir)
    logs = tmp_path
    start = policy.workspace.waypoint(policy.waypoint_ids[0]).center
    harness = RosHarness(domain_id)
    sim = node_process('ahpf_nav_ros.ros.sim_node', domain_id, logs / 'sim.log', {
        'workspace_file': PAPER_WORKSPACE, 'rate_hz': 100.0,
        'initial_pose': [float(start[0]), float(start[1]), 0.0]})
    planner = node_process('ahpf_nav_ros.ros.planner_node', domain_id, logs / 'planner.log', {
        'policy_dir': optimised_policy_dir, 'max_linear_speed': MAX_SPEED,
        'goal_tolerance': TOLERANCE})
    try:
        yield policy, harness, sim, planner
    finally:
        codes = {'sim': sim.stop(), 'planner': planner.stop()}
        harness.close()
        # A clean SIGINT shutdown, not a crash.
        assert codes == {'sim': 0, 'planner': 0}, (codes, sim.output(), planner.output())


def test_robot_reaches_every_waypoint_from_every_other_in_free_space(loop):
    policy, harness, sim, planner = loop
    odom = harness.collect(Odometry, 'odom', 100)
    reached = harness.collect(Bool, 'planner_node/goal_reached', LATCHED)
    collisions = harness.collect(UInt32, 'sim_node/collisions', LATCHED)
    goal_pub = harness.publisher(PoseStamped, 'goal_pose')
    assert wait_until(lambda: goal_pub.get_subscription_count() > 0
                      and odom.count() > 0 and collisions.count() > 0), \
        sim.output() + planner.output()

    walk = euler_circuit(list(policy.waypoint_ids))
    ends = []
    for leg, (a, b) in enumerate(zip(walk[:-1], walk[1:])):
        goal = np.asarray(policy.workspace.waypoint(b).center) + OFFSETS[leg % len(OFFSETS)]
        assert policy.waypoint_for(goal) == b
        start = reached.count()
        goal_pub.publish(cv.pose_stamped(goal[0], goal[1], 0.0, 'map',
                                         harness.node.get_clock().now().to_msg()))
        # The planner answers every goal with False (accepted), then True on arrival.
        _, done = reached.wait_for(lambda m: m.data, start=start, timeout=3 * WAIT_S)
        assert done is not None, f'leg {a}->{b} not reached\n{planner.output()[-2000:]}'
        # Where the robot comes to rest (the simulator reports the applied velocity, zero
        # once the planner's stop arrives). Odometry still queued from before arrival
        # shows a moving robot and is skipped. Slack: at ~tolerance m/s near the goal,
        # the one or two simulator steps before the stop arrives move it millimetres.
        _, rest = odom.wait_for(lambda m: m.twist.twist.linear.x == 0.0
                                and m.twist.twist.linear.y == 0.0, start=odom.count())
        assert rest is not None
        ends.append(np.hypot(*(cv.pose_from_odometry(rest)[:2] - goal)))
        assert ends[-1] <= TOLERANCE + 0.01, f'leg {a}->{b} ended {ends[-1]:.3f} m away'

    assert len(ends) == 12
    assert collisions.last().data == 0, sim.output()
    xy = np.array([cv.pose_from_odometry(m)[:2] for m in odom.snapshot()])
    assert np.all(policy.workspace.contains(xy))
    # The robot did travel: the path visits all four regions.
    assert {policy.waypoint_for(p) for p in xy} >= set(policy.waypoint_ids)


def test_diff_drive_robot_reaches_a_waypoint_behind_the_obstacles(
        domain_id, optimised_policy_dir, tmp_path):  # noqa: F811
    """A unicycle (diff-drive planner, point offset) from waypoint 1 to waypoint 3."""
    from ahpf_nav_ros.core.policy_set import PolicySet

    policy = PolicySet.load(optimised_policy_dir)
    start = policy.workspace.waypoint(1).center
    goal = np.asarray(policy.workspace.waypoint(3).center)
    ns = ['-r', '__ns:=/diff']
    # Facing away from the goal, so the robot must turn first.
    sim = node_process('ahpf_nav_ros.ros.sim_node', domain_id, tmp_path / 'sim.log', {
        'workspace_file': PAPER_WORKSPACE, 'rate_hz': 100.0, 'robot_model': 'unicycle',
        'initial_pose': [float(start[0]), float(start[1]), -0.5]}, ns)
    planner = node_process('ahpf_nav_ros.ros.planner_node', domain_id,
                           tmp_path / 'planner.log', {
                               'policy_dir': optimised_policy_dir, 'drive_mode': 'diff_drive',
                               'max_linear_speed': 2.0, 'max_angular_speed': 4.0,
                               'lookahead_offset': 0.05, 'goal_tolerance': TOLERANCE}, ns)
    harness = RosHarness(domain_id, name='diff_probe')
    try:
        odom = harness.collect(Odometry, '/diff/odom', 100)
        reached = harness.collect(Bool, '/diff/planner_node/goal_reached', LATCHED)
        collisions = harness.collect(UInt32, '/diff/sim_node/collisions', LATCHED)
        goal_pub = harness.publisher(PoseStamped, '/diff/goal_pose')
        assert wait_until(lambda: goal_pub.get_subscription_count() > 0
                          and odom.count() > 0 and collisions.count() > 0)
        goal_pub.publish(cv.pose_stamped(goal[0], goal[1], 0.0, 'map',
                                         harness.node.get_clock().now().to_msg()))
        _, done = reached.wait_for(lambda m: m.data, timeout=3 * WAIT_S)
        assert done is not None, planner.output()[-2000:]
        _, rest = odom.wait_for(lambda m: m.twist.twist.linear.x == 0.0
                                and m.twist.twist.angular.z == 0.0, start=odom.count())
        assert np.hypot(*(cv.pose_from_odometry(rest)[:2] - goal)) <= TOLERANCE + 0.01
        assert collisions.last().data == 0, sim.output()
        msgs = odom.snapshot()
        xy = np.array([cv.pose_from_odometry(m)[:2] for m in msgs])
        assert np.all(policy.workspace.contains(xy))
        # A unicycle: never any sideways velocity.
        assert all(m.twist.twist.linear.y == 0.0 for m in msgs)
    finally:
        codes = (sim.stop(), planner.stop())
        harness.close()
    assert codes == (0, 0)


def test_mission_with_drifting_odometry_localised_by_amcl_reaches_every_waypoint(
        domain_id, optimised_policy_dir, tmp_path):  # noqa: F811
    """The odometry drifts (5 % scale, 0.1 rad/m of yaw); planner and mission localise
    with amcl_pose (the simulator's AMCL-like fixes: the true pose, 0.1 s old, at 10 Hz).
    The true robot must enter every waypoint region of the round, without collision, while
    the odometry alone ends far from the truth."""
    from ahpf_nav_ros.core.policy_set import PolicySet

    policy = PolicySet.load(optimised_policy_dir)
    start = policy.workspace.waypoint(1).center
    ns = ['-r', '__ns:=/amcl']
    amcl = {'localisation': 'amcl_pose', 'amcl_max_travel_m': 1.0}
    sim = node_process('ahpf_nav_ros.ros.sim_node', domain_id, tmp_path / 'sim.log', {
        'workspace_file': PAPER_WORKSPACE, 'rate_hz': 100.0, 'odom_drift': [0.05, 0.1],
        'amcl_rate_hz': 10.0, 'amcl_delay_s': 0.1,
        'initial_pose': [float(start[0]), float(start[1]), 0.0]}, ns)
    planner = node_process('ahpf_nav_ros.ros.planner_node', domain_id,
                           tmp_path / 'planner.log', dict(amcl, **{
                               'policy_dir': optimised_policy_dir, 'max_linear_speed': 2.0,
                               'goal_tolerance': 0.05}), ns)
    mission = node_process('ahpf_nav_ros.ros.mission_node', domain_id,
                           tmp_path / 'mission.log', dict(amcl, **{
                               'policy_dir': optimised_policy_dir, 'start': '1',
                               'goal_tolerance': TOLERANCE}), ns)
    harness = RosHarness(domain_id, name='amcl_probe')
    procs = (sim, planner, mission)
    try:
        odom = harness.collect(Odometry, '/amcl/odom', 100)
        fixes = harness.collect(PoseWithCovarianceStamped, '/amcl/amcl_pose', 100)
        path = harness.collect(Path, '/amcl/mission/waypoints', LATCHED)
        reached = harness.collect(UInt32, '/amcl/mission_node/reached_count', LATCHED)
        collisions = harness.collect(UInt32, '/amcl/sim_node/collisions', LATCHED)
        _, plan = path.wait_for()
        assert plan is not None, mission.output()
        order = [policy.waypoint_for(p) for p in cv.points_from_path(plan)]
        assert sorted(set(order)) == policy.waypoint_ids
        done = reached.wait_for(lambda m: m.data == len(order), timeout=4 * WAIT_S)[1]
        assert done is not None, '\n'.join(p.output()[-1500:] for p in procs)
        assert all(p.running() for p in procs)
        truth = np.array([cv.pose_from_odometry(m) for m in fixes.snapshot()])
        assert np.all(policy.workspace.contains(truth[:, :2]))
        visited = {policy.waypoint_for(p) for p in truth[:, :2]}
        assert visited >= set(order)
        assert collisions.last().data == 0, sim.output()
        # Without the fixes the robot would be lost: by the end its odometry is more
        # than 0.3 m (and some degrees) from where it really is.
        last_odom = cv.pose_from_odometry(odom.last())
        assert np.hypot(*(last_odom[:2] - truth[-1, :2])) > 0.3
    finally:
        codes = [p.stop() for p in procs]
        harness.close()
    assert codes == [0, 0, 0]
