"""Policy iteration: it lowers the cost, stays safe, is deterministic, and PGD runs."""

from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core.optimise import (FreeGrid, _Context, _cyclic_projection,
                                        design_matrix, first_fit_starts, no_progress,
                                        optimise_policy, step_floor)
from ahpf_nav_ros.core.rollout import rollout_policy
from ahpf_nav_ros.core.safety import dense_check, solve_safe

# Small but real: few starts, three rounds, on waypoint 4 (the cheapest to optimise).
SMALL = dict(iterations=3, boundary_starts=24, grid_spacing=0.1)


@pytest.fixture(scope='module')
def optimised(paper_workspace, paper_config, paper_basis, paper_initial):
    panels, _ = paper_basis
    config = replace(paper_config, **SMALL)
    wp = paper_workspace.waypoint(4)
    initial, info = paper_initial[4]
    policy, opt = optimise_policy(paper_workspace, initial, panels, wp, config, seed=3,
                                  log=lambda m: None, constraints=info['constraints'])
    return initial, policy, opt, config


def test_policy_iteration_lowers_the_evaluated_cost(optimised):
    _, _, opt, _ = optimised
    costs = [h['mean_cost'] for h in opt['history']]
    assert opt['best_mean_cost'] == min(costs)
    # the optimal speed law (the default) leaves the fits less to gain than the paper
    # law did: waypoint 4 went 6.28 -> 6.13 under it (and 10.6 -> 6.1 under the paper law)
    assert opt['best_mean_cost'] < 0.98 * opt['initial_mean_cost']


def test_the_optimisers_parts_are_timed_within_its_run(optimised):
    _, _, opt, _ = optimised
    parts = opt['timings']
    assert set(parts) == {'rollouts_s', 'targets_s', 'fits_s', 'safe_steps_s',
                          'circulation_qps_s'}
    # every round rolls out, derives targets, fits and steps; no part overlaps another
    assert all(parts[k] > 0 for k in ('rollouts_s', 'targets_s', 'fits_s', 'safe_steps_s'))
    assert sum(parts.values()) <= opt['time_s']


def test_optimised_policy_is_safe_and_converges(optimised, paper_workspace, paper_basis):
    _, policy, _, config = optimised
    panels, _ = paper_basis
    wp = paper_workspace.waypoint(4)
    assert dense_check(policy, panels, wp, config).passed
    rng = np.random.default_rng(7)
    pts = rng.uniform(0, 5, (1200, 2))
    pts = pts[paper_workspace.contains(pts)][:400]
    goals = rng.uniform(wp.lower, wp.upper, (len(pts), 2))
    res = rollout_policy(policy, paper_workspace, pts, goals, config)
    assert res.counts() == {'converged': len(pts), 'left_workspace': 0, 'timed_out': 0}


def test_optimised_transitions_cost_less(optimised, paper_workspace):
    initial, policy, _, config = optimised
    starts = np.array([wp.center for wp in paper_workspace.waypoints if wp.id != 4])
    goal = paper_workspace.waypoint(4).center
    before = rollout_policy(initial, paper_workspace, starts, goal, config).cost
    after = rollout_policy(policy, paper_workspace, starts, goal, config).cost
    assert np.all(np.isfinite(after))
    assert after.sum() < before.sum()


def test_same_seed_same_policy(optimised, paper_workspace, paper_basis, paper_initial):
    _, policy, _, config = optimised
    panels, _ = paper_basis
    initial, info = paper_initial[4]
    again, _ = optimise_policy(paper_workspace, initial, panels,
                               paper_workspace.waypoint(4), config, seed=3,
                               log=lambda m: None, constraints=info['constraints'])
    np.testing.assert_array_equal(again.W, policy.W)


def test_no_progress_needs_two_rounds_in_a_row_that_gain_too_little():
    # gen-11 waypoint 2's costs: a round that loses, then one that gains 14 %
    assert not no_progress([21.3, 25.5], 0.01)
    assert not no_progress([21.3, 25.5, 18.4], 0.01)
    # 0.5 % and 0.4 % below the best: progress at 0.001, none at 0.01
    costs = [100.0, 99.5, 99.1]
    assert no_progress(costs, 0.01)
    assert not no_progress(costs, 0.001)
    # the count restarts after a round that gains enough
    assert not no_progress([100.0, 101.0, 90.0, 89.5], 0.01)
    assert no_progress([100.0, 101.0, 90.0, 89.5, 90.2], 0.01)


def test_policy_iteration_stops_when_rounds_gain_too_little(paper_workspace, paper_config,
                                                            paper_basis, paper_initial):
    panels, _ = paper_basis
    # no round of waypoint 4 halves its cost, so every round counts as no progress
    config = replace(paper_config, **dict(SMALL, iterations=6, convergence_tolerance=0.5))
    initial, info = paper_initial[4]
    _, opt = optimise_policy(paper_workspace, initial, panels, paper_workspace.waypoint(4),
                             config, seed=3, log=lambda m: None,
                             constraints=info['constraints'])
    assert [h['label'] for h in opt['history']] == ['initial', 'qp', 'qp']


def test_pgd_step_runs_and_stays_safe(paper_workspace, paper_config, paper_basis,
                                      paper_initial):
    panels, _ = paper_basis
    config = replace(paper_config, method='pgd', warm_start='min_norm', iterations=1,
                     boundary_starts=12, grid_spacing=0.2)
    wp = paper_workspace.waypoint(1)
    initial, info = paper_initial[1]
    policy, opt = optimise_policy(paper_workspace, initial, panels, wp, config, seed=0,
                                  log=lambda m: None, constraints=info['constraints'])
    assert [h['label'] for h in opt['history']] == ['initial', 'pgd']
    assert dense_check(policy, panels, wp, config).passed
    # one ADADELTA step from a good initial policy may overshoot a little (measured
    # 1.07 x with wall doublets, 0.74 x without), but not blow up; the best is kept
    initial_cost = opt['history'][0]['mean_cost']
    assert opt['history'][1]['mean_cost'] <= 1.15 * initial_cost
    assert opt['best_mean_cost'] == min(h['mean_cost'] for h in opt['history'])


def test_cyclic_projection_reaches_the_half_spaces():
    rng = np.random.default_rng(0)
    normals = rng.normal(size=(30, 6))
    offsets = rng.normal(size=30) - 3.0          # the origin is strictly feasible
    x = _cyclic_projection(rng.normal(size=(2, 3)) * 10, (normals, offsets), 200)
    assert np.min(normals @ x.ravel() - offsets) > -1e-9


def test_free_grid_gradient_of_a_linear_field_and_no_bridging(paper_workspace):
    grid = FreeGrid(paper_workspace, 0.1)
    pts = grid.points
    grad, valid = grid.gradient(pts, 2.0 * pts[:, 0] - pts[:, 1])
    assert valid.mean() > 0.8
    np.testing.assert_allclose(grad[valid], np.tile([2.0, -1.0], (valid.sum(), 1)),
                               atol=1e-9)
    # No link crosses the 0.3 m wall: cells just below and above it are not joined.
    below = np.argmin(np.linalg.norm(grid.centres - [1.0, 2.3], axis=2))
    iy, ix = np.unravel_index(below, grid.shape)
    assert not grid.link_y[iy:iy + 4, ix].any()


def test_eikonal_warm_start_fits_the_optimal_field_safely(paper_workspace, paper_config,
                                                          paper_basis, paper_initial):
    panels, _ = paper_basis
    config = replace(paper_config, warm_start='eikonal', iterations=0, boundary_starts=16,
                     grid_spacing=0.15)
    wp = paper_workspace.waypoint(4)
    initial, info = paper_initial[4]
    policy, opt = optimise_policy(paper_workspace, initial, panels, wp, config, seed=0,
                                  log=lambda m: None, constraints=info['constraints'])
    labels = [h['label'] for h in opt['history']]
    assert labels == ['initial', 'eikonal fit']
    # measured 0.88 x the initial cost (0.57 x without wall doublets, whose initial
    # policy costs 1.5 x more: both fits end near 6.1)
    assert opt['history'][1]['mean_cost'] < 0.95 * opt['history'][0]['mean_cost']
    assert dense_check(policy, panels, wp, config).passed


def _waypoint_2_rollouts(paper_workspace, paper_config, paper_basis, paper_initial):
    """The optimiser's context of waypoint 2 and one evaluation of its initial policy."""
    panels, _ = paper_basis
    config = replace(paper_config, **SMALL)
    initial, info = paper_initial[2]
    ctx = _Context(paper_workspace, initial, panels, paper_workspace.waypoint(2), config,
                   seed=0, constraints=info['constraints'])
    _, res, goals_per = ctx.evaluate(initial)
    return ctx, initial, info, config, res, goals_per


def test_the_first_fit_starts_each_goal_from_its_neighbours_fit(paper_workspace,
                                                                paper_config, paper_basis,
                                                                paper_initial):
    # the same exact solution, in fewer DAQP iterations than from the minimum-norm
    # multipliers, whose active sets are about half the fit's
    ctx, initial, info, config, res, goals_per = _waypoint_2_rollouts(
        paper_workspace, paper_config, paper_basis, paper_initial)
    fit = ctx.fit_terms(*ctx.targets_from_rollouts(res, goals_per))
    solved = {}
    for name, duals in (('min-norm', info['constraints'].duals),
                        ('chained', first_fit_starts(info['constraints'].duals))):
        constraints = ctx.constraints.copy()
        constraints.duals = duals
        solved[name] = solve_safe(initial.features, ctx.goals, constraints, fit=fit,
                                  ridge=config.ridge, solver='daqp', confirm=False)
    assert ctx.constraints.duals[1:] == [None] * (len(ctx.goals) - 1)
    np.testing.assert_allclose(solved['chained'].W_free, solved['min-norm'].W_free,
                               rtol=0, atol=1e-8 * np.abs(solved['min-norm'].W_free).max())
    assert solved['chained'].iterations < solved['min-norm'].iterations


def test_fit_terms_are_the_gram_matrices_of_the_goals_designs(paper_workspace, paper_config,
                                                              paper_basis, paper_initial,
                                                              monkeypatch):
    # the nine design matrices are summed into Gram matrices a chunk of cells at a time
    # (on gen-04 they would take 6.8 GB, the grid's gradients 2.3 GB): the same terms
    from ahpf_nav_ros.core import optimise

    monkeypatch.setattr(optimise, 'FIT_CHUNK_CELLS', 97)
    ctx, _, _, _, res, goals_per = _waypoint_2_rollouts(paper_workspace, paper_config,
                                                        paper_basis, paper_initial)
    targets, valid = ctx.targets_from_rollouts(res, goals_per)
    assert len(np.flatnonzero(np.any(valid, axis=0))) > 3 * 97
    fit = ctx.fit_terms(targets, valid)
    for j, (B, c, weight, cache) in enumerate(fit):
        assert B is None and c is None
        cells = np.flatnonzero(valid[j])
        # the whole design at once, from the numpy reference's gradients
        B = design_matrix(ctx.basis, ctx.grid[cells], ctx.goals[j])
        c = (targets[j] - ctx.base[j])[cells].ravel()
        assert weight == 1.0 / (2 * len(cells))
        gram, rhs = cache['gram']
        np.testing.assert_allclose(gram, weight * (B.T @ B), rtol=0,
                                   atol=1e-12 * np.abs(gram).max())
        np.testing.assert_allclose(rhs, weight * (B.T @ c), rtol=0,
                                   atol=1e-12 * np.abs(rhs).max())
    # one escalation record for the goals of the fit
    assert len({id(term[3]['escalation']) for term in fit}) == 1


def test_a_fit_on_few_target_cells_is_solved_not_called_infeasible(tmp_path):
    # gen-06 waypoint 1: its first rollouts give targets on 436 grid cells for 504 basis
    # functions, B^T B is nearly singular, and DAQP called the fit's rows infeasible
    # although the initial policy had just met them: the optimiser stopped at once.
    # That basis had no wall doublets (with them the targets cover 3,560 cells) and flew
    # the paper's speed law (with the optimal one, 3,027)
    from ahpf_nav_ros.core import map_suite
    from ahpf_nav_ros.core.pipeline import _safe_initial

    ws = map_suite.load('gen-06', str(tmp_path)).workspace
    config = replace(ws.training_config, wall_doublets=False, speed_law='paper')
    panels, _, dense, initial, info, _, _ = _safe_initial(ws, 1, config, log=lambda m: None)
    ctx = _Context(ws, initial, panels, ws.waypoint(1), config, seed=0, dense=dense,
                   constraints=info['constraints'])
    _, res, goals_per = ctx.evaluate(initial)
    targets, valid = ctx.targets_from_rollouts(res, goals_per)
    assert min(v.sum() for v in valid) < len(initial.basis)
    result = solve_safe(initial.features, ctx.goals, ctx.constraints.copy(),
                        fit=ctx.fit_terms(targets, valid), ridge=config.ridge, solver='daqp',
                        confirm=False)
    assert result.worst_row_margin > -1e-6


def test_the_step_floor_is_a_quarter_margin_or_half_a_lower_initial_worst():
    # an initial policy far above a quarter of the margin keeps that buffer; one below
    # it may lose half of its own worst, so that iterates are not pinned at it
    assert step_floor(0.09, 0.1) == pytest.approx(0.025)
    assert step_floor(0.025, 0.1) == pytest.approx(0.025)
    assert step_floor(0.0033, 0.1) == pytest.approx(0.00165)


def test_a_slow_fit_says_what_its_goals_do_and_a_quick_one_stays_quiet(
        optimised, monkeypatch, paper_workspace, paper_basis, paper_initial):
    from ahpf_nav_ros.core import optimise

    initial, policy, _, config = optimised
    panels, _ = paper_basis
    info = paper_initial[4][1]
    lines = []
    optimise_policy(paper_workspace, initial, panels, paper_workspace.waypoint(4), config,
                    seed=3, log=lines.append, constraints=info['constraints'])
    # seconds here: only the round lines
    assert all(line.startswith('iteration') for line in lines), lines
    monkeypatch.setattr(optimise, 'SLOW_FIT_S', 0.0)
    lines = []
    again, _ = optimise_policy(paper_workspace, initial, panels, paper_workspace.waypoint(4),
                               config, seed=3, log=lines.append,
                               constraints=info['constraints'])
    fit_lines = [line for line in lines if line.startswith('round 1 fit:')]
    # every cutting round of the fit says how many goals and points it solved
    assert any('9 goals x' in line for line in fit_lines), lines
    # logging changes nothing
    np.testing.assert_array_equal(again.W, policy.W)
