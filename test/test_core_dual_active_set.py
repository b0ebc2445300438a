"""The compiled Goldfarb-Idnani solver against NNLS and DAQP, on random problems (some
degenerate, some infeasible), on real safety blocks, and in training."""

from dataclasses import replace

import daqp
import numpy as np
import pytest

from ahpf_nav_ros.core import dual_active_set as das
from ahpf_nav_ros.core import pipeline
from ahpf_nav_ros.core.qp import (DAQP_SETTINGS, InfeasibleError, SolverStalledError,
                                  solve_ldp, solve_ldp_daqp, solve_lsi, solve_per_goal)


def feasible_problem(rng, n, rows, spread=0.5):
    """Unit rows ``G x >= h`` with a strictly feasible point away from the origin."""
    G = rng.normal(size=(rows, n))
    G /= np.linalg.norm(G, axis=1)[:, None]
    x0 = rng.normal(size=n) * 2.0
    h = G @ x0 - rng.uniform(0.0, spread, rows)
    return G, h


def assert_optimum(x, G, h, x_ref):
    scale = max(1.0, float(np.linalg.norm(x_ref)))
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9 * scale)
    assert float(np.min(G @ x - h)) > -1e-9 * scale


@pytest.mark.parametrize('seed', range(10))
def test_cold_and_warm_solves_reach_the_exact_optimum(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 60))
    rows = int(rng.integers(n, 4 * n))
    G, h = feasible_problem(rng, n, rows)
    x_ref, active = solve_ldp(G, h)
    x, flag, info = das.solve(G, h)
    assert flag == das.OPTIMAL
    assert_optimum(x, G, h, x_ref)
    lam = info['lam']
    assert lam.shape == (rows,)
    # DAQP's sign: negative on an active lower bound; stationarity x = -G^T lam
    assert np.all(lam <= 0) and np.count_nonzero(lam) == active
    np.testing.assert_allclose(-G.T @ lam, x, rtol=0, atol=1e-9 * max(1, np.linalg.norm(x)))
    # from its own answer: nothing left to do
    x2, flag, info2 = das.solve(G, h, lam)
    assert flag == das.OPTIMAL and info2['iterations'] == 0
    assert_optimum(x2, G, h, x_ref)
    # from every row (more than the columns: dependent) and from a random half
    for start in (np.ones(rows), rng.integers(0, 2, rows).astype(float)):
        x3, flag, _ = das.solve(G, h, start)
        assert flag == das.OPTIMAL
        assert_optimum(x3, G, h, x_ref)


def test_repeated_and_parallel_rows_are_handled():
    """Rows met with equality many times over (duplicates, positive multiples after
    normalising) are dependent: the active rows must stay independent."""
    rng = np.random.default_rng(7)
    G, h = feasible_problem(rng, 12, 30, spread=0.0)
    G = np.vstack([G, G[:10], G[:10]])
    h = np.concatenate([h, h[:10], h[:10] - 1e-3])
    x_ref, _ = solve_ldp(G, h)
    for start in (None, np.ones(len(h))):
        x, flag, info = das.solve(G, h, start)
        assert flag == das.OPTIMAL
        assert_optimum(x, G, h, x_ref)
        active = G[info['lam'] != 0]
        assert np.linalg.matrix_rank(active) == len(active)


def test_infeasible_rows_are_reported():
    G = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]])
    h = np.array([1.0, 0.0, 0.5])          # x0 >= 1 and x0 <= 0
    _, flag, _ = das.solve(G, h)
    assert flag == das.INFEASIBLE
    with pytest.raises(InfeasibleError) as err:
        solve_ldp_daqp(G, h, engine='goldfarb_idnani')
    # NNLS confirms and gives the certificate on the two conflicting rows
    cert = err.value.certificate
    assert cert[0] > 0 and cert[1] > 0 and cert[2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('seed', range(4))
def test_infeasible_rows_that_fill_the_space_are_reported(seed):
    """Many more rows than columns, nearly parallel in pairs and none met: the active
    set fills all ``n`` dimensions before the conflict shows. It must stop there (a
    row past ``n`` wrote beyond the factor's buffers: a gen-05 waypoint raised
    ``ValueError`` from inside the solver)."""
    rng = np.random.default_rng(40 + seed)
    n = 12
    G = rng.normal(size=(6 * n, n))
    G = np.vstack([G, -G + 1e-7 * rng.normal(size=G.shape)])
    G /= np.linalg.norm(G, axis=1)[:, None]
    h = np.full(len(G), 0.5)               # g x >= 0.5 and about -g x >= 0.5
    for start in (None, np.ones(len(h))):
        x, flag, info = das.solve(G, h, start)
        assert flag == das.INFEASIBLE
        assert np.count_nonzero(info['lam']) <= n
    ws = das.ActiveSetWorkspace()
    for shift in (0.0, 0.1, 0.2):
        _, flag, _, _ = ws.solve(G, h + shift, None, {'primal_tol': 1e-10, 'iter_limit': 10**5})
        assert flag == das.INFEASIBLE


def test_the_iteration_limit_is_a_stall():
    rng = np.random.default_rng(3)
    G, h = feasible_problem(rng, 30, 90)
    _, flag, info = das.solve(G, h, iter_limit=3)
    assert flag == das.ITERATION_LIMIT and info['iterations'] > 3
    with pytest.raises(SolverStalledError):
        solve_ldp_daqp(G, h, fallback=False, iter_limit=3, engine='goldfarb_idnani')
    # with the fallback NNLS answers
    x_ref, _ = solve_ldp(G, h)
    x, _, _ = solve_ldp_daqp(G, h, iter_limit=3, engine='goldfarb_idnani')
    assert_optimum(x, G, h, x_ref)


def test_a_workspace_continues_on_the_same_rows_with_another_right_hand_side():
    rng = np.random.default_rng(11)
    G, h = feasible_problem(rng, 40, 160)
    ws = das.ActiveSetWorkspace()
    settings = {'primal_tol': 1e-10, 'iter_limit': 10000}
    total = 0
    for shift in np.linspace(0.0, 0.3, 5):
        hk = h - shift * rng.uniform(0.0, 1.0, len(h))
        x, flag, info, warm = ws.solve(G, hk, None, settings)
        assert flag == das.OPTIMAL
        assert warm == (shift > 0)
        assert_optimum(x, G, hk, solve_ldp(G, hk)[0])
        total += info['iterations'] if shift > 0 else 0
    cold = sum(das.solve(G, h - s * rng.uniform(0.0, 1.0, len(h)))[2]['iterations']
               for s in np.linspace(0.0, 0.3, 5)[1:])
    assert total < cold
    ws.reset()
    assert ws.model is None
    # other rows: a fresh start, not the old working set
    G2, h2 = feasible_problem(rng, 40, 160)
    x, flag, _, warm = ws.solve(G2, h2, None, settings)
    assert flag == das.OPTIMAL and not warm
    assert_optimum(x, G2, h2, solve_ldp(G2, h2)[0])


def test_multipliers_start_daqp_and_daqp_multipliers_start_it():
    rng = np.random.default_rng(5)
    G, h = feasible_problem(rng, 50, 200)
    n = G.shape[1]
    x_gi, _, info = das.solve(G, h)
    _, _, flag, daqp_info = daqp.solve(np.eye(n), np.zeros(n), G, np.full(len(h), 1e30), h,
                                       np.zeros(len(h), dtype=np.int32),
                                       dual_start=info['lam'], **DAQP_SETTINGS)
    assert flag == 1 and daqp_info['iterations'] <= 1
    _, _, gi_info = das.solve(G, h, np.asarray(daqp_info['lam']))
    assert gi_info['iterations'] == 0


def test_fits_through_the_least_squares_reduction_match_nnls():
    rng = np.random.default_rng(21)
    G, h = feasible_problem(rng, 25, 80)
    B, c = rng.normal(size=(60, 25)), rng.normal(size=60) * 3.0
    x_ref, _ = solve_lsi(B, c, 1e-3, G, h)
    x, duals = solve_lsi(B, c, 1e-3, G, h, solver='goldfarb_idnani')
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9 * max(1, np.linalg.norm(x_ref)))
    assert duals.shape == (80,) and np.any(duals != 0)


@pytest.fixture(scope='module')
def waypoint_blocks(paper_safety_blocks):
    """Real safety rows of the paper workspace's waypoint 3 (behind the wall) at its
    nine training goals."""
    return paper_safety_blocks(3)


def test_the_policy_qp_of_a_real_waypoint_matches_nnls_and_daqp(waypoint_blocks):
    blocks, S = waypoint_blocks
    exact = solve_per_goal(blocks, S, solver='nnls')
    ref = solve_per_goal(blocks, S, solver='daqp')
    gi = solve_per_goal(blocks, S, solver='goldfarb_idnani')
    scale = np.abs(exact.W_free).max()
    np.testing.assert_allclose(gi.W_free, exact.W_free, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(gi.W_free, ref.W_free, rtol=0, atol=1e-9 * scale)
    assert gi.worst_row_margin > -1e-9
    assert len(gi.duals) == len(blocks)
    for blk, y, mine, theirs in zip(blocks, (gi.W_free.T @ S.T).T, gi.duals, ref.duals):
        # on ties (neighbouring points) the two may pick other rows, all tight at the
        # common optimum
        slack = blk.A @ y - blk.b
        assert np.abs(slack[(mine != 0) | (theirs != 0)]).max() < 1e-8
    # the goals after the first continued from their neighbour's working set
    cold = sum(das.solve(b.A, b.b)[2]['iterations'] for b in blocks[1:])
    assert gi.iterations - das.solve(blocks[0].A, blocks[0].b)[2]['iterations'] < cold


def test_a_waypoint_trains_to_the_same_policy_with_either_solver(paper_workspace,
                                                                 paper_config):
    """The whole trainer (initial policy, cutting rounds, fits, safe steps) on the paper
    map's waypoint 3: the solvers find the same optima, so the policy and every round's
    cost agree to round-off."""
    runs = {}
    for solver in ('daqp', 'goldfarb_idnani'):
        config = replace(paper_config, qp_solver=solver)
        runs[solver] = pipeline.train_waypoint(paper_workspace, 3, config, seed=0,
                                               log=lambda _: None)
    (_, pol_d, info_d), (_, pol_g, info_g) = runs['daqp'], runs['goldfarb_idnani']
    costs_d = [h['mean_cost'] for h in info_d['optimiser']['history']]
    costs_g = [h['mean_cost'] for h in info_g['optimiser']['history']]
    assert len(costs_g) == len(costs_d) >= 2
    np.testing.assert_allclose(costs_g, costs_d, rtol=1e-6)
    np.testing.assert_allclose(pol_g.W, pol_d.W, rtol=0, atol=1e-6 * np.abs(pol_d.W).max())
