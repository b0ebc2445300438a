"""Circulation terms: the vortex columns of the basis, their safety rows, the policy
files that hold them, and the route-aware search of their weights (real solvers).

The paper map has one hole (the block at x 2.4-3.2, y 1.6-2.9; the other obstacle
touches the wall), so its basis has ``K`` panel sources and one vortex.
"""

import io
from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core.basis import HarmonicBasis, hole_centres, vortex_gradient
from ahpf_nav_ros.core.optimise import (_Context, circulation_candidates,
                                        circulation_search, fixed_column_policy)
from ahpf_nav_ros.core.policy import FatasPolicy
from ahpf_nav_ros.core.policy_set import policy_bytes
from ahpf_nav_ros.core.rollout import CONVERGED, policy_field, rollout, rollout_policy
from ahpf_nav_ros.core.safety import (BoundarySample, basis_gradients, constraint_points,
                                      dense_check, dense_sample, normal_derivatives,
                                      normalised_rows)


def test_one_vortex_inside_the_block(paper_workspace, paper_circ_basis, paper_basis):
    _, basis = paper_circ_basis
    assert basis.n_vortices == 1
    assert len(basis) == basis.n_sources + 1 == paper_basis[1].n_sources + 1
    cx, cy = basis.vortices[0]
    # the pole of inaccessibility of the 0.8 x 1.3 m block: its centre line x = 2.8
    assert 2.4 < cx < 3.2 and 1.6 < cy < 2.9
    assert cx == pytest.approx(2.8, abs=1e-3)
    assert not paper_workspace.contains(basis.vortices)[0]
    # without circulation the default basis' vortices are the wall doublets only: none
    # at the block's centre
    doublets = paper_basis[1].vortices
    assert np.linalg.norm(doublets - [cx, cy], axis=1).min() > 0.1
    assert hole_centres(paper_workspace.free_space).shape == (1, 2)


def test_vortex_gradient_is_the_gradient_of_atan2_and_divergence_free():
    rng = np.random.default_rng(3)
    centres = np.array([[0.3, -0.2], [2.0, 1.5]])
    basis = HarmonicBasis('point', _one_panel(), centres)
    # away from the centres and from the branch cuts (the rays x < c_x, y = c_y)
    pts = rng.uniform(-1.0, 3.0, (400, 2))
    far = np.all(np.linalg.norm(pts[:, None] - centres[None], axis=2) > 0.3, axis=1)
    off_cut = np.all(np.abs(pts[:, None, 1] - centres[None, :, 1]) > 0.05, axis=1)
    pts = pts[far & off_cut]
    eps = 1e-6
    grad = basis.gradient(pts)[:, 1:]
    np.testing.assert_allclose(grad, vortex_gradient(pts, centres), rtol=1e-14)
    fd = np.stack([(basis.potential(pts + [eps, 0]) - basis.potential(pts - [eps, 0])),
                   (basis.potential(pts + [0, eps]) - basis.potential(pts - [0, eps]))],
                  axis=-1)[:, 1:] / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7)
    # divergence and curl of grad theta vanish (harmonic), by central differences
    dx = (vortex_gradient(pts + [eps, 0], centres) - vortex_gradient(pts - [eps, 0], centres))
    dy = (vortex_gradient(pts + [0, eps], centres) - vortex_gradient(pts - [0, eps], centres))
    div = (dx[..., 0] + dy[..., 1]) / (2 * eps)
    curl = (dx[..., 1] - dy[..., 0]) / (2 * eps)
    scale = np.abs(dx).max() / (2 * eps)
    assert np.abs(div).max() < 1e-6 * scale
    assert np.abs(curl).max() < 1e-6 * scale
    # circulation 2 pi around a circle enclosing one centre only
    t = np.linspace(0, 2 * np.pi, 4001)[:-1]
    circle = centres[0] + 0.5 * np.stack([np.cos(t), np.sin(t)], axis=1)
    tangent = 0.5 * np.stack([-np.sin(t), np.cos(t)], axis=1)
    g = vortex_gradient(circle, centres)
    loops = np.einsum('nhd,nd->h', g, tangent) * (2 * np.pi / len(t))
    np.testing.assert_allclose(loops, [2 * np.pi, 0.0], atol=1e-9)


def _one_panel():
    from ahpf_nav_ros.core.basis import Panels

    return Panels(np.array([[5.0, 5.0]]), np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]),
                  np.array([0.5]))


def _random_vortex_policy(paper_workspace, basis, seed, law='paper'):
    from ahpf_nav_ros.core.policy import RbfGoalFeatures

    rng = np.random.default_rng(seed)
    wp = paper_workspace.waypoint(3)
    features = RbfGoalFeatures.for_region(wp, 3, 0.6)
    W_free = rng.normal(0.0, 0.05, (len(features), len(basis)))
    W_free[:, -1] = rng.uniform(0.1, 0.3, len(features))       # a real swirl
    return FatasPolicy.from_free_weights(basis, features, W_free, law, 0.9), wp


@pytest.mark.parametrize('law', ['paper', 'optimal'])
def test_compiled_field_with_vortices_matches_the_numpy_reference(paper_workspace,
                                                                  paper_circ_basis, law):
    panels, basis = paper_circ_basis
    policy, wp = _random_vortex_policy(paper_workspace, basis, 21, law)
    rng = np.random.default_rng(22)
    pts = rng.uniform(0.0, 5.0, (3000, 2))
    pts = pts[paper_workspace.contains(pts)]
    near, _ = panels.sample(np.linspace(0, 1, 5))
    pts = np.concatenate([pts, near])
    goals = rng.uniform(wp.lower, wp.upper, (len(pts), 2))
    fast = policy.velocity(pts, goals)
    ref = policy.velocity_reference(pts, goals)
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max())
    # the vortex column matters: without it the field differs
    plain = policy.with_weights(np.where(np.arange(len(basis)) == len(basis) - 1, 0.0,
                                         policy.W_free))
    assert np.abs(plain.velocity(pts, goals) - fast).max() > 0.1


def test_normal_derivatives_and_rows_with_vortices_match_the_reference(paper_circ_basis,
                                                                       paper_circ_config):
    panels, basis = paper_circ_basis
    points, normals = constraint_points(panels, paper_circ_config)
    fast = normal_derivatives(basis, points, normals)
    ref = np.einsum('rkd,rd->rk', basis.gradient(points), normals)
    assert fast.shape == (len(points), basis.n_sources + 1)
    np.testing.assert_allclose(fast, ref, rtol=1e-11, atol=1e-12 * np.abs(ref).max())
    grad = basis_gradients(basis, points)
    np.testing.assert_allclose(grad, basis.gradient(points), rtol=1e-11,
                               atol=1e-12 * np.abs(grad).max())
    sample = BoundarySample(points, normals, fast)
    goal = np.array([1.1, 3.9])
    A, b = sample.rows(goal, 0.05)
    A_ref, b_ref = normalised_rows(basis, points, normals, goal, 0.05)
    np.testing.assert_allclose(A, A_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(b, b_ref, rtol=1e-9, atol=1e-12)


def test_compiled_rollout_with_a_vortex_matches_the_fine_reference(paper_workspace,
                                                                   paper_circ_basis,
                                                                   paper_circ_config,
                                                                   paper_circ_initial):
    ctx = _context(paper_workspace, paper_circ_basis, paper_circ_config, paper_circ_initial,
                   3)
    policy = paper_circ_initial[3][0]
    # clockwise around the block, the rest of the field re-solved to stay safe
    swirl, _ = fixed_column_policy(ctx, policy, {len(policy.basis) - 1: 0.15})
    rng = np.random.default_rng(23)
    starts = rng.uniform(0.1, 4.9, (150, 2))
    starts = starts[paper_workspace.contains(starts)][:40]
    goal = paper_workspace.waypoint(3).center
    goals = np.tile(goal, (len(starts), 1))
    fast = rollout_policy(swirl, paper_workspace, starts, goals, paper_circ_config)
    ref = rollout(policy_field(swirl, goals), starts, goals, paper_workspace.alpha,
                  paper_workspace.beta, contains=paper_workspace.contains, max_step=0.005,
                  max_dt=0.01, tail=swirl.speed_law)
    np.testing.assert_array_equal(fast.status, ref.status)
    assert np.all(fast.status == CONVERGED)
    np.testing.assert_allclose(fast.cost, ref.cost, rtol=2e-3)


def test_policy_files_keep_the_vortices_and_old_files_load_without(paper_workspace,
                                                                   paper_config,
                                                                   paper_circ_initial):
    from ahpf_nav_ros.core.basis import build_basis
    from ahpf_nav_ros.core.safety import initial_policy

    policy = paper_circ_initial[2][0]
    arrays = dict(np.load(io.BytesIO(policy_bytes(policy))))
    np.testing.assert_array_equal(arrays['vortex_centres'], policy.basis.vortices)
    again = FatasPolicy.from_arrays(arrays)
    assert again.basis.n_vortices == 1 and again.speed_law == 'optimal'
    pts = np.array([[1.0, 1.5], [2.2, 2.5], [4.0, 3.0]])
    np.testing.assert_array_equal(again.velocity(pts, [1.0, 1.0]),
                                  policy.velocity(pts, [1.0, 1.0]))
    # a file written before circulation and doublets (no 'vortex_centres'): H = 0
    plain = replace(paper_config, wall_doublets=False)
    panels, basis = build_basis(paper_workspace, plain)
    old, _ = initial_policy(basis, panels, paper_workspace.waypoint(2), plain)
    old_arrays = dict(np.load(io.BytesIO(policy_bytes(old))))
    assert 'vortex_centres' not in old_arrays
    loaded = FatasPolicy.from_arrays(old_arrays)
    assert loaded.basis.n_vortices == 0 and loaded.W.shape == old.W.shape
    np.testing.assert_array_equal(loaded.velocity(pts, [1.0, 1.0]),
                                  old.velocity(pts, [1.0, 1.0]))
    # dropping the centres of a vortex file breaks its shape check, not silently
    del arrays['vortex_centres']
    with pytest.raises(ValueError, match='shape'):
        FatasPolicy.from_arrays(arrays)


def test_initial_policy_with_vortices_passes_the_dense_check(paper_workspace,
                                                             paper_circ_basis,
                                                             paper_circ_config,
                                                             paper_circ_initial):
    panels, _ = paper_circ_basis
    for wid, (policy, info) in paper_circ_initial.items():
        report = dense_check(policy, panels, paper_workspace.waypoint(wid),
                             paper_circ_config)
        assert report.passed, (wid, report)
        assert info['safety']['passed']


def _context(paper_workspace, paper_circ_basis, config, initial, wid):
    panels, _ = paper_circ_basis
    policy, info = initial[wid]
    dense = dense_sample(policy.basis, panels, config)
    return _Context(paper_workspace, policy, panels, paper_workspace.waypoint(wid), config,
                    0, dense=dense, constraints=info['constraints'])


def test_fixed_vortex_weights_give_safe_fields_or_none(paper_workspace, paper_circ_basis,
                                                       paper_circ_config, paper_circ_initial):
    ctx = _context(paper_workspace, paper_circ_basis, paper_circ_config, paper_circ_initial,
                   3)
    policy = paper_circ_initial[3][0]
    col = len(policy.basis) - 1
    safe, _ = fixed_column_policy(ctx, policy, {col: 0.15})
    assert safe is not None
    np.testing.assert_allclose(safe.weights(ctx.dense_goals)[:, -1], 0.15, atol=1e-12)
    assert dense_check(safe, ctx.panels, ctx.waypoint, paper_circ_config).passed
    # a swirl far beyond what the rows admit: no field, rather than an unsafe one
    none, _ = fixed_column_policy(ctx, policy, {col: 3.0})
    assert none is None


def test_search_skips_infeasible_weights_and_never_returns_an_unsafe_policy(
        paper_workspace, paper_circ_basis, paper_circ_config, paper_circ_initial):
    # candidates +-4, +-8: swirls too strong for the rows are skipped, not returned
    config = replace(paper_circ_config, circulation_strength=8.0, circulation_steps=2)
    np.testing.assert_allclose(circulation_candidates(config), [-8.0, -4.0, 4.0, 8.0])
    ctx = _context(paper_workspace, paper_circ_basis, config, paper_circ_initial, 3)
    initial = paper_circ_initial[3][0]
    cost0, _, _ = ctx.evaluate(initial, record=False)
    found, info = circulation_search(ctx, initial, cost0, log=lambda m: None)
    skipped = [t['gamma'] for t in info['tried'] if t['cost'] is None]
    assert 8.0 in skipped and -8.0 in skipped
    assert len(info['tried']) == 4
    if found is not None:
        assert found[1] < cost0
        assert dense_check(found[0], ctx.panels, ctx.waypoint, config).passed
    else:
        assert info['chosen'] == {}


def test_search_sends_waypoint_2_through_the_gap_to_waypoint_3(paper_workspace,
                                                               paper_circ_basis,
                                                               paper_circ_config,
                                                               paper_circ_initial):
    ctx = _context(paper_workspace, paper_circ_basis, paper_circ_config, paper_circ_initial,
                   3)
    initial = paper_circ_initial[3][0]
    goal = ctx.waypoint.center
    start = [paper_workspace.waypoint(2).center]

    def crossing(policy):
        res = rollout_policy(policy, paper_workspace, start, goal, paper_circ_config,
                             record=True)
        path = res.paths[0]
        assert res.status[0] == CONVERGED
        up = np.flatnonzero((path[:-1, 1] < 2.5) & (path[1:, 1] >= 2.5))
        assert len(up) == 1
        return path[up[0], 0]

    # the minimum-norm field passes the block on its right
    assert crossing(initial) > 3.2
    cost0, _, _ = ctx.evaluate(initial, record=False)
    found, info = circulation_search(ctx, initial, cost0, log=lambda m: None)
    assert found is not None
    policy, cost, _, _ = found
    assert cost < cost0 and cost == min(t['cost'] for t in info['tried'] if t['cost'])
    assert dense_check(policy, ctx.panels, ctx.waypoint, paper_circ_config).passed
    # clockwise (positive) around the block: through the 0.5 m gap at x 1.9-2.4
    assert info['chosen'][0] > 0
    assert 1.9 < crossing(policy) < 2.4


def test_rollouts_from_a_dense_grid_converge_for_every_waypoint(paper_workspace,
                                                                paper_circ_basis,
                                                                paper_circ_config,
                                                                paper_circ_initial):
    """Safe fields with circulation have no closed streamlines (docs/method.md)."""
    xs = np.arange(0.0625, 5.0, 0.125)
    grid = np.stack(np.meshgrid(xs, xs), axis=-1).reshape(-1, 2)
    starts = grid[paper_workspace.contains(grid)]
    assert len(starts) > 1400
    for wid, (policy, _) in paper_circ_initial.items():
        ctx = _context(paper_workspace, paper_circ_basis, paper_circ_config,
                       paper_circ_initial, wid)
        fields = [policy]
        for gamma in (0.15, -0.15):
            field, _ = fixed_column_policy(ctx, policy, {len(policy.basis) - 1: gamma})
            assert field is not None
            fields.append(field)
        for field in fields:
            goal = paper_workspace.waypoint(wid).center
            res = rollout_policy(field, paper_workspace, starts, goal, paper_circ_config)
            assert np.all(res.status == CONVERGED), (wid, res.counts())


def test_circulation_settings_are_typed_and_checked():
    from ahpf_nav_ros.core.config import TrainingConfig
    from ahpf_nav_ros.core.errors import WorkspaceError

    assert TrainingConfig().circulation is False
    assert TrainingConfig.from_dict({'circulation': True}).circulation is True
    for bad in ({'circulation': 1}, {'circulation': 'yes'}, {'circulation_steps': 0},
                {'circulation_strength': 0.0}, {'circulation_holes': -1}):
        with pytest.raises(WorkspaceError, match=f'training.{next(iter(bad))}'):
            TrainingConfig.from_dict(bad)
    assert TrainingConfig.from_dict({'circulation_holes': 0}).circulation_holes == 0


def test_the_search_tries_the_holes_vortices_not_the_wall_doublets(paper_workspace):
    from ahpf_nav_ros.core.basis import build_basis
    from ahpf_nav_ros.core.safety import initial_policy

    config = replace(paper_workspace.training_config, circulation=True, wall_doublets=True)
    panels, basis = build_basis(paper_workspace, config)
    assert basis.n_vortices > 1                    # the block's vortex, then the doublets
    wp = paper_workspace.waypoint(3)
    initial, info = initial_policy(basis, panels, wp, config)
    ctx = _Context(paper_workspace, initial, panels, wp, config, 0,
                   dense=dense_sample(basis, panels, config),
                   constraints=info['constraints'])
    cost0, _, _ = ctx.evaluate(initial, record=False)
    _, search = circulation_search(ctx, initial, cost0, log=lambda m: None)
    # one hole, two weights per sign; the doublet vortices are never candidates
    assert {t['hole'] for t in search['tried']} == {0}
    assert len(search['tried']) == 2 * config.circulation_steps
