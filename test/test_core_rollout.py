"""Rollout cost accounting against closed forms of the goal term alone.

With ``u = -(p - p_d)`` the distance decays as ``r0 exp(-t)`` and the cost is
``int (alpha + beta) r^2 dt = (alpha + beta) r0^2 / 2``; in free space the optimum is
``V* = sqrt(alpha beta) r0^2``, equal to it when ``alpha = beta``.
"""

from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.policy import FatasPolicy, RbfGoalFeatures
from ahpf_nav_ros.core.rollout import (CONVERGED, LEFT_WORKSPACE, TIMED_OUT, rollout,
                                       rollout_policy)
from ahpf_nav_ros.core.workspace import Workspace


def goal_term(goals):
    def field(points, index):
        return -(points - goals[index])

    return field


def big_square(alpha, beta):
    return Workspace.from_dict({
        'name': 'big_empty_square', 'boundary': [[-50, -50], [50, -50], [50, 50], [-50, 50]],
        'waypoints': [{'id': 1, 'center': [0.0, 0.0], 'size': [1.0, 1.0]}],
        'cost': {'alpha': alpha, 'beta': beta},
        'training': {'panel_length': 10.0}})


def starts_and_goals(seed, count):
    rng = np.random.default_rng(seed)
    goals = rng.uniform(-0.5, 0.5, (count, 2))
    angle = rng.uniform(0, 2 * np.pi, count)
    radius = rng.uniform(0.05, 6.0, count)
    starts = goals + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return starts, goals, radius


def test_goal_term_cost_is_the_free_space_optimum():
    alpha = beta = 0.5
    starts, goals, r0 = starts_and_goals(1, 64)
    res = rollout(goal_term(goals), starts, goals, alpha, beta)
    assert np.all(res.status == CONVERGED)
    optimum = np.sqrt(alpha * beta) * r0 ** 2
    np.testing.assert_allclose(res.cost, optimum, rtol=1e-3)
    # the paper's example: a 3 m move costs 4.5
    one = rollout(goal_term(np.zeros((1, 2))), [[3.0, 0.0]], [0.0, 0.0], alpha, beta)
    assert one.cost[0] == pytest.approx(4.5, rel=1e-3)
    # r(t) = r0 exp(-t): the time to reach the tolerance is ln(r0 / tol)
    np.testing.assert_allclose(res.time, np.log(r0 / 1e-3), rtol=0, atol=0.06)
    assert np.all(np.linalg.norm(res.final - goals, axis=1) < 1e-3)


@pytest.mark.parametrize('alpha,beta', [(1.0, 0.25), (0.2, 2.0)])
def test_goal_term_cost_with_unequal_weights(alpha, beta):
    starts, goals, r0 = starts_and_goals(2, 64)
    res = rollout(goal_term(goals), starts, goals, alpha, beta)
    assert np.all(res.status == CONVERGED)
    np.testing.assert_allclose(res.cost, (alpha + beta) * r0 ** 2 / 2, rtol=1e-3)
    # and it is then strictly worse than the optimum sqrt(alpha beta) r0^2
    assert np.all(res.cost > 1.05 * np.sqrt(alpha * beta) * r0 ** 2)


@pytest.mark.parametrize('alpha,beta', [(0.5, 0.5), (1.0, 0.25)])
def test_fatas_policy_without_boundary_terms_in_a_big_square(alpha, beta):
    ws = big_square(alpha, beta)
    config = ws.training_config
    _, basis = build_basis(ws, config)
    wp = ws.waypoints[0]
    features = RbfGoalFeatures.for_region(wp, config.rbf_grid, config.rbf_overlap)
    policy = FatasPolicy.from_free_weights(basis, features,
                                           np.zeros((len(features), len(basis))))
    starts, goals, r0 = starts_and_goals(3, 64)
    res = rollout_policy(policy, ws, starts, goals, config)
    assert np.all(res.status == CONVERGED)
    np.testing.assert_allclose(res.cost, (alpha + beta) * r0 ** 2 / 2, rtol=1e-3)
    if alpha == beta:
        np.testing.assert_allclose(res.cost, np.sqrt(alpha * beta) * r0 ** 2, rtol=1e-3)


def test_start_within_tolerance_costs_the_exact_tail():
    goals = np.zeros((2, 2))
    starts = np.array([[4e-4, 0.0], [0.0, 0.0]])
    res = rollout(goal_term(goals), starts, goals, 0.3, 0.7)
    assert np.all(res.status == CONVERGED)
    np.testing.assert_allclose(res.cost, [0.5 * (4e-4) ** 2, 0.0], rtol=1e-12, atol=0)
    assert np.all(res.steps == 0)


def test_recorded_cost_to_go_decreases_to_zero():
    starts, goals, r0 = starts_and_goals(4, 8)
    res = rollout(goal_term(goals), starts, goals, 0.5, 0.5, record=True)
    for m in range(len(starts)):
        path, togo = res.paths[m], res.cost_to_go[m]
        assert len(path) == res.steps[m] + 1 == len(togo)
        np.testing.assert_array_equal(path[0], starts[m])
        assert togo[0] == pytest.approx(res.cost[m], rel=1e-12)
        assert np.all(np.diff(togo) < 0)
        # the cost-to-go along the way is again the closed form of the remaining distance
        r = np.linalg.norm(path - goals[m], axis=1)
        np.testing.assert_allclose(togo, 0.5 * r ** 2, rtol=2e-3, atol=1e-9)


def test_leaving_the_workspace_and_timing_out_are_reported():
    ws = big_square(0.5, 0.5)
    # pushes straight out of the square: leaves it
    res = rollout(lambda p, i: np.tile([5.0, 0.0], (len(p), 1)), [[45.0, 0.0]], [0.0, 0.0],
                  0.5, 0.5, contains=ws.contains)
    assert res.status[0] == LEFT_WORKSPACE
    assert np.isnan(res.cost[0])
    assert not ws.contains(res.final[0])
    # circles the goal forever: times out
    res = rollout(lambda p, i: np.stack([-p[:, 1], p[:, 0]], axis=1), [[1.0, 0.0]],
                  [0.0, 0.0], 0.5, 0.5, contains=ws.contains, max_time=2.0)
    assert res.status[0] == TIMED_OUT
    assert res.time[0] == pytest.approx(2.0, abs=0.05)
    assert res.counts() == {'converged': 0, 'left_workspace': 0, 'timed_out': 1}


def test_rollout_policy_uses_the_config_tolerance():
    ws = big_square(0.5, 0.5)
    config = replace(ws.training_config, rollout_tolerance=1e-2)
    _, basis = build_basis(ws, config)
    wp = ws.waypoints[0]
    features = RbfGoalFeatures.for_region(wp)
    policy = FatasPolicy.from_free_weights(basis, features,
                                           np.zeros((len(features), len(basis))))
    res = rollout_policy(policy, ws, [[2.0, 0.0]], [0.0, 0.0], config)
    finer = rollout_policy(policy, ws, [[2.0, 0.0]], [0.0, 0.0], ws.training_config)
    assert ws.training_config.rollout_tolerance == 1e-3
    assert np.linalg.norm(res.final[0]) < 1e-2
    assert np.linalg.norm(finer.final[0]) < 1e-3
    # adaptive steps: the coarser tolerance ends earlier, at the same cost (exact tail)
    assert res.steps[0] < finer.steps[0]
    assert res.cost[0] == pytest.approx(2.0, rel=1e-3)
    assert finer.cost[0] == pytest.approx(2.0, rel=1e-3)
