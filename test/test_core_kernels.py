"""The compiled paths against their numpy references: rollouts, normal derivatives,
precomputed boundary margins, and the optimal speed law.

The compiled rollout integrates adaptively (Dormand-Prince 5(4)); the reference
(:func:`rollout.rollout`) takes fixed 5 mm RK4 steps, so the two must agree on every
status and, trajectory by trajectory, on the cost.
"""

import numpy as np
import pytest

from ahpf_nav_ros.core.policy import FatasPolicy
from ahpf_nav_ros.core.rollout import (CONVERGED, LEFT_WORKSPACE, policy_field, rollout,
                                       rollout_policy)
from ahpf_nav_ros.core.safety import (BoundarySample, basis_gradients, constraint_points,
                                      dense_margins, normal_derivatives, normalised_rows)


def free_points(workspace, rng, count):
    lo, hi = np.array(workspace.bounds[:2]), np.array(workspace.bounds[2:])
    pts = rng.uniform(lo, hi, (3 * count, 2))
    return pts[workspace.contains(pts)][:count]


def with_law(policy, law):
    return FatasPolicy(policy.basis, policy.features, policy.W, law, 1.0)


@pytest.mark.parametrize('law', ['paper', 'optimal'])
@pytest.mark.parametrize('wid', [2, 3])
def test_compiled_rollout_matches_the_fine_numpy_reference(paper_workspace, paper_config,
                                                           paper_initial, wid, law):
    policy = with_law(paper_initial[wid][0], law)
    wp = paper_workspace.waypoint(wid)
    rng = np.random.default_rng(40 + wid)
    starts = free_points(paper_workspace, rng, 120)
    goals = rng.uniform(wp.lower, wp.upper, (len(starts), 2))
    fast = rollout_policy(policy, paper_workspace, starts, goals, paper_config, record=True)
    ref = rollout(policy_field(policy, goals), starts, goals, paper_workspace.alpha,
                  paper_workspace.beta, contains=paper_workspace.contains, max_step=0.005,
                  max_dt=0.01, tail=policy.speed_law)
    np.testing.assert_array_equal(fast.status, ref.status)
    assert np.all(fast.status == CONVERGED)
    np.testing.assert_allclose(fast.cost, ref.cost, rtol=2e-3)
    # far fewer steps than the reference's fixed ones
    assert fast.steps.sum() < ref.steps.sum() / 10
    # the record: starts at the start, ends at the goal, cost-to-go falls to ~0
    for m in range(0, len(starts), 17):
        path, togo = fast.paths[m], fast.cost_to_go[m]
        np.testing.assert_array_equal(path[0], starts[m])
        assert togo[0] == pytest.approx(fast.cost[m], rel=1e-12)
        assert np.all(np.diff(togo) <= 1e-12)
        assert np.linalg.norm(path[-1] - goals[m]) < paper_config.rollout_tolerance
        # spacing along the path about the configured one (Hermite points on the path)
        gaps = np.linalg.norm(np.diff(path, axis=0), axis=1)
        assert gaps.max() <= 1.25 * paper_config.record_spacing   # equal steps in time


def test_compiled_rollout_reports_leaving_and_timing_out(paper_workspace, paper_config,
                                                         paper_initial):
    """A field that pushes out of the workspace, and one that circles the goal."""
    policy = paper_initial[1][0]
    wall = np.zeros_like(policy.W_free)
    # a strong attraction to every source: the field drives into the boundary
    outward = policy.with_weights(wall + 5.0)
    res = rollout_policy(outward, paper_workspace, [[2.0, 4.5]], [4.0, 1.0], paper_config)
    assert res.status[0] == LEFT_WORKSPACE
    assert np.isnan(res.cost[0])
    assert not paper_workspace.contains(res.final[0])
    short = type(paper_config)(**{**paper_config.to_dict(), 'rollout_max_steps': 3})
    res = rollout_policy(policy, paper_workspace, [[1.0, 4.0]], [4.0, 1.0], short)
    assert res.counts() == {'converged': 0, 'left_workspace': 0, 'timed_out': 1}
    assert res.steps[0] == 3


def test_normal_derivatives_match_the_numpy_gradient(paper_basis, paper_config):
    panels, basis = paper_basis
    points, normals = constraint_points(panels, paper_config)
    fast = normal_derivatives(basis, points, normals)
    ref = np.einsum('rkd,rd->rk', basis.gradient(points), normals)
    np.testing.assert_allclose(fast, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())


def test_compiled_basis_gradients_match_the_numpy_gradient(paper_workspace, paper_basis):
    _, basis = paper_basis
    points = free_points(paper_workspace, np.random.default_rng(2), 300)
    fast = basis_gradients(basis, points)
    ref = basis.gradient(points)
    assert fast.shape == ref.shape == (len(points), len(basis), 2)
    np.testing.assert_allclose(fast, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())


def test_precomputed_margins_and_rows_match_the_field(paper_workspace, paper_basis,
                                                      paper_config, paper_initial):
    panels, basis = paper_basis
    policy = paper_initial[3][0]
    wp = paper_workspace.waypoint(3)
    points, normals = panels.sample(np.linspace(0, 1, 11))
    sample = BoundarySample.on(basis, points, normals)
    goals = np.random.default_rng(5).uniform(wp.lower, wp.upper, (6, 2))
    fast = sample.margins(goals, policy.weights(goals))
    ref = dense_margins(policy, points, normals, goals)
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())
    for g in goals[:2]:
        A, b = sample.rows(g, 0.07)
        A_ref, b_ref = normalised_rows(basis, points, normals, g, 0.07)
        np.testing.assert_allclose(A, A_ref, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(b, b_ref, rtol=1e-9, atol=1e-12)
    # the margins under the optimal law have the same sign (a positive rescaling)
    optimal = with_law(policy, 'optimal')
    scaled = dense_margins(optimal, points, normals, goals)
    np.testing.assert_array_equal(scaled, ref)    # dense_margins judges the paper law
    u = optimal.velocity(points, goals[0])
    assert np.all(np.sign(np.einsum('rd,rd->r', u, normals)) == np.sign(ref[0]))


def test_optimal_law_keeps_direction_at_the_optimal_speed(paper_workspace, paper_initial):
    trained = paper_initial[4][0]
    policy = FatasPolicy(trained.basis, trained.features, trained.W, 'paper')
    optimal = FatasPolicy(policy.basis, policy.features, policy.W, 'optimal', 0.8)
    rng = np.random.default_rng(6)
    pts = free_points(paper_workspace, rng, 300)
    goal = paper_workspace.waypoint(4).center
    u = policy.velocity(pts, goal)
    v = optimal.velocity(pts, goal)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1),
                               0.8 * np.linalg.norm(pts - goal, axis=1), rtol=1e-12)
    cos = np.einsum('nd,nd->n', u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    np.testing.assert_allclose(v, optimal.velocity_reference(pts, goal), rtol=1e-9,
                               atol=1e-12)
    # the law survives the file round trip; paper-law files keep their old arrays
    again = FatasPolicy.from_arrays(optimal.to_arrays())
    assert again.speed_law == 'optimal' and again.gain == 0.8
    np.testing.assert_array_equal(again.velocity(pts, goal), v)
    assert 'speed_law' not in policy.to_arrays()
    assert FatasPolicy.from_arrays(policy.to_arrays()).speed_law == 'paper'
    with pytest.raises(ValueError, match='speed_law'):
        FatasPolicy(policy.basis, policy.features, policy.W, 'fast')
