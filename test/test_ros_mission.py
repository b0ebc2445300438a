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

from ahpf_nav_ros.ros import conversions as cv
from ahpf_nav_ros.ros.mission_node import MissionNode
from ahpf_nav_ros.ros.parameters import StartupError
from ros_testing import (domain_id, REPO, ros_env, RosHarness,  # noqa: F401
                         trained_policy_dir, WAIT_S)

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
