"""The exact least-distance / least-squares solvers against OSQP, on random problems and
on a real safety block of the paper workspace."""

from dataclasses import replace

import daqp
import numpy as np
import pytest

from ahpf_nav_ros.core import qp
from ahpf_nav_ros.core.qp import (GoalBlock, InfeasibleError, SolverStalledError, _fit_exact,
                                  solve_ldp, solve_ldp_daqp, solve_lsi, solve_per_goal,
                                  solve_policy_qp)
from ahpf_nav_ros.core.safety import dense_check, initial_policy

# osqp 1.1 warns on every solve that a default will change; not ours to fix here
pytestmark = pytest.mark.filterwarnings('ignore::PendingDeprecationWarning')


def feasible_problem(rng, n, rows):
    """``G x >= h`` with a known strictly feasible point away from the origin."""
    G = rng.normal(size=(rows, n))
    x0 = rng.normal(size=n) * 2.0
    h = G @ x0 - rng.uniform(0.0, 0.5, rows)
    return G, h


def osqp_single(G, h, B=None, c=None, ridge=0.0, eps=1e-7):
    blk = GoalBlock(np.ones(1), G, h, B, c, 1.0)
    res = solve_policy_qp([blk], ridge=ridge, min_norm=B is None, eps=eps)
    return res.W_free[0], res


@pytest.mark.parametrize('seed', range(8))
def test_ldp_matches_osqp_on_random_problems(seed):
    rng = np.random.default_rng(seed)
    n, rows = int(rng.integers(3, 12)), int(rng.integers(5, 40))
    G, h = feasible_problem(rng, n, rows)
    x, active = solve_ldp(G, h)
    x_ref, res = osqp_single(G, h)
    assert res.status == 'solved'
    assert np.min(G @ x - h) > -1e-9 * max(1.0, np.abs(h).max())
    assert np.min(G @ x_ref - h) > -1e-5 * max(1.0, np.abs(h).max())
    f, f_ref = x @ x, x_ref @ x_ref
    assert f == pytest.approx(f_ref, rel=1e-3)
    assert f > 0          # the origin is infeasible for these problems: something is active
    assert 1 <= active <= n + 1
    np.testing.assert_allclose(x, x_ref, atol=1e-3 * max(1.0, np.linalg.norm(x_ref)))


@pytest.mark.parametrize('seed', range(8))
def test_lsi_matches_osqp_on_random_problems(seed):
    rng = np.random.default_rng(100 + seed)
    n, rows, fit = int(rng.integers(3, 10)), int(rng.integers(5, 30)), int(rng.integers(4, 40))
    G, h = feasible_problem(rng, n, rows)
    B = rng.normal(size=(fit, n))
    c = rng.normal(size=fit) * 3.0
    ridge = 10.0 ** rng.uniform(-6, -1)
    x, _ = solve_lsi(B, c, ridge, G, h)
    x_ref, res = osqp_single(G, h, B, c, ridge)

    def objective(z):
        return np.sum((B @ z - c) ** 2) + ridge * z @ z

    assert np.min(G @ x - h) > -1e-9 * max(1.0, np.abs(h).max())
    assert np.min(G @ x_ref - h) > -1e-5 * max(1.0, np.abs(h).max())
    assert objective(x) == pytest.approx(objective(x_ref), rel=1e-3)
    # and the constraints matter: the unconstrained least-squares point violates them
    free = np.linalg.solve(B.T @ B + ridge * np.eye(n), B.T @ c)
    if np.min(G @ free - h) < -1e-6:
        assert objective(x) > objective(free)


def test_ldp_with_feasible_origin_returns_zero():
    rng = np.random.default_rng(7)
    G = rng.normal(size=(10, 4))
    h = -rng.uniform(0.1, 1.0, 10)
    x, active = solve_ldp(G, h)
    np.testing.assert_allclose(x, 0.0, atol=1e-15)
    assert active == 0


def test_ldp_reports_infeasible_problems():
    with pytest.raises(RuntimeError, match='infeasible'):
        solve_ldp(np.array([[1.0], [-1.0]]), np.array([1.0, 1.0]))
    # x . g >= 1 and x . g <= -1 hidden among other random rows
    rng = np.random.default_rng(8)
    g = rng.normal(size=5)
    G = np.vstack([rng.normal(size=(12, 5)), g, -g])
    h = np.concatenate([rng.normal(size=12), [1.0, 1.0]])
    with pytest.raises(RuntimeError, match='infeasible'):
        solve_ldp(G, h)
    with pytest.raises(RuntimeError, match='infeasible'):
        solve_lsi(rng.normal(size=(8, 5)), rng.normal(size=8), 1e-3, G, h)


def test_infeasibility_comes_with_a_farkas_certificate():
    """The certificate names the conflicting rows: u >= 0, G^T u = 0, h . u > 0."""
    rng = np.random.default_rng(9)
    g = rng.normal(size=5)
    G = np.vstack([rng.normal(size=(12, 5)), g, -g])
    h = np.concatenate([rng.normal(size=12) - 3.0, [1.0, 1.0]])
    for solve in (solve_ldp, solve_ldp_daqp):
        with pytest.raises(InfeasibleError) as info:
            solve(G, h)
        u = info.value.certificate
        assert u.shape == (14,) and np.all(u >= 0) and u.sum() == pytest.approx(1.0)
        np.testing.assert_allclose(G.T @ u, 0.0, atol=1e-9)
        assert h @ u > 0
        # the two contradicting rows carry it
        assert set(np.flatnonzero(u > 1e-6)) == {12, 13}


@pytest.mark.parametrize('seed', range(6))
def test_daqp_is_exact_on_random_problems(seed):
    rng = np.random.default_rng(300 + seed)
    n, rows = int(rng.integers(3, 15)), int(rng.integers(5, 60))
    G, h = feasible_problem(rng, n, rows)
    x_ref, _ = solve_ldp(G, h)
    x, duals, _ = solve_ldp_daqp(G, h)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-10 * max(1, np.linalg.norm(x_ref)))
    assert duals.shape == (rows,)
    B, c = rng.normal(size=(20, n)), rng.normal(size=20) * 3.0
    x_ref, _ = solve_lsi(B, c, 1e-3, G, h)
    x, _ = solve_lsi(B, c, 1e-3, G, h, solver='daqp')
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-9 * max(1, np.linalg.norm(x_ref)))


def test_a_stalled_daqp_raises_or_falls_back_to_nnls():
    # one iteration is too few for 40 rows in 10 dimensions: DAQP stops at its limit
    rng = np.random.default_rng(17)
    G, h = feasible_problem(rng, 10, 40)
    x_ref, _ = solve_ldp(G, h)
    with pytest.raises(SolverStalledError) as info:
        solve_ldp_daqp(G, h, iter_limit=1, fallback=False)
    assert info.value.iterations >= 1
    x, _, _ = solve_ldp_daqp(G, h, iter_limit=1)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=1e-10 * max(1, np.linalg.norm(x_ref)))


def stalling_problem(seed):
    """A feasible least-distance programme whose unit rows lie close to a few directions
    (as the normal derivatives along one wall do); DAQP cycles or ends inexact on it."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 30))
    m = int(rng.integers(n, 8 * n))
    k = int(rng.integers(2, n))
    base = rng.normal(size=(k, n))
    G = rng.normal(size=(m, k)) @ base + 10 ** rng.uniform(-9, -3) * rng.normal(size=(m, n))
    G /= np.linalg.norm(G, axis=1)[:, None]
    x0 = rng.normal(size=n) * 10 ** rng.uniform(0, 4)
    return G, G @ x0 - 10 ** rng.uniform(-12, -2) * rng.uniform(0, 1, m)


def raw_daqp(G, h):
    """DAQP itself on ``min ||x||^2, G x >= h`` at the trainer's settings: flag and info."""
    n = G.shape[1]
    _, _, flag, info = daqp.solve(np.eye(n), np.zeros(n), G, np.full(len(h), 1e30), h,
                                  np.zeros(len(h), dtype=np.int32), **qp.DAQP_SETTINGS)
    return flag, info


@pytest.mark.parametrize('seed', [0, 5])
def test_a_goal_daqp_stalls_on_counts_as_infeasible_only_when_asked(seed, monkeypatch):
    # seed 0: DAQP cycles; seed 5: it ends with an answer it flags inexact
    G, h = stalling_problem(seed)
    with pytest.raises(SolverStalledError):
        solve_ldp_daqp(G, h, fallback=False, accept_inexact=False)
    rng = np.random.default_rng(seed)
    A, b = feasible_problem(rng, G.shape[1], 30)
    S = np.array([[1.0, 0.0], [1.0, 1.0]])
    # the stalling goal first, so that DAQP meets it from a cold start
    blocks = [GoalBlock(S[0], G, h), GoalBlock(S[1], A, b)]
    with pytest.raises(InfeasibleError) as info:
        solve_per_goal(blocks, S, solver='daqp', confirm=False, stalled_is_infeasible=True)
    assert info.value.stalled and info.value.goals == [0]
    # a stall from a warm start is not tried again from scratch: the verdict would be
    # the same. One warm call per goal (the second goal starts from the first one's
    # start, in a DAQP workspace; counted, the solver is real). The start is the
    # multipliers of the same rows with a little more slack, which DAQP solves: the
    # ``lam`` of a solve that did not end optimal is never written by DAQP 0.11 (an
    # ``np.empty`` array), so starting from it started from whatever the process had
    # freed there. The stall is DAQP's iteration limit.
    flag, relaxed = raw_daqp(G, h - 1e-3 * np.abs(h).max())
    assert flag > 0
    calls = []
    real_solve = daqp.solve
    real_workspace_solve = qp.DaqpWorkspace.solve

    def counted(*args, **kwargs):
        calls.append('dual_start' in kwargs)
        return real_solve(*args, **kwargs)

    def counted_workspace(self, G, h, dual_start, settings):
        out = real_workspace_solve(self, G, h, dual_start, settings)
        calls.append(out[3])
        return out

    with monkeypatch.context() as patch:
        patch.setattr(daqp, 'solve', counted)
        patch.setattr(qp.DaqpWorkspace, 'solve', counted_workspace)
        patch.setitem(qp.DAQP_SETTINGS, 'iter_limit', 2)
        with pytest.raises(InfeasibleError) as info:
            solve_per_goal(blocks, S, solver='daqp', confirm=False, duals=[relaxed['lam']],
                           stalled_is_infeasible=True)
    assert info.value.stalled and calls == [True, True]
    # otherwise the rows are feasible and each goal gets its field: NNLS's where DAQP
    # cycled, DAQP's own where its inexact answer meets the rows to round-off
    result = solve_per_goal(blocks, S, solver='daqp', confirm=False)
    Y = S @ result.W_free
    y, _ = solve_ldp(A, b)
    np.testing.assert_allclose(Y[1], y, rtol=0, atol=1e-7 * max(1, np.linalg.norm(y)))
    if seed == 0:
        y, _ = solve_ldp(G, h)
    else:
        y, _, _ = solve_ldp_daqp(G, h, fallback=False)
        assert qp.within_round_off(G, h, y)
    np.testing.assert_allclose(Y[0], y, rtol=0, atol=1e-7 * max(1, np.linalg.norm(y)))


def test_each_goal_solved_reports_its_outcome_time_and_iterations():
    rng = np.random.default_rng(3)
    A, b = feasible_problem(rng, 6, 30)
    # x_0 >= 1 and -x_0 >= 0: no x meets both
    G = np.zeros((2, 6))
    G[0, 0], G[1, 0] = 1.0, -1.0
    h = np.array([1.0, 0.0])
    S = np.eye(3)
    blocks = [GoalBlock(S[0], A, b), GoalBlock(S[1], G, h), GoalBlock(S[2], A, b)]
    seen = []

    def on_goal(*args):
        seen.append(args)

    with pytest.raises(InfeasibleError):
        solve_per_goal(blocks, S, solver='daqp', confirm=False, on_goal=on_goal)
    assert [(j, outcome) for j, outcome, _, _ in seen] == [
        (0, 'solved'), (1, 'infeasible'), (2, 'solved')]
    assert all(seconds >= 0 for _, _, seconds, _ in seen)
    assert seen[0][3] > 0 and seen[1][3] is None
    # a stall read as infeasible says so; a goal taken from the memo is not reported
    stalling, h_s = stalling_problem(0)
    A, b = feasible_problem(rng, stalling.shape[1], 30)
    seen.clear()
    memo, keys = {}, ['a', 'b']
    # the stalling goal first, so that DAQP meets it from a cold start
    stalled = [GoalBlock(S[0, :2], stalling, h_s), GoalBlock(S[1, :2], A, b)]
    with pytest.raises(InfeasibleError):
        solve_per_goal(stalled, S[:2, :2], solver='daqp', confirm=False, memo=memo,
                       keys=keys, stalled_is_infeasible=True, on_goal=on_goal)
    assert [(j, outcome) for j, outcome, _, _ in seen] == [(0, 'stalled'), (1, 'solved')]
    seen.clear()
    with pytest.raises(InfeasibleError):
        solve_per_goal(stalled, S[:2, :2], solver='daqp', confirm=False, memo=memo,
                       keys=keys, stalled_is_infeasible=True, on_goal=on_goal)
    assert [(j, outcome) for j, outcome, _, _ in seen] == [(0, 'stalled')]


def test_goals_solved_in_a_given_order_give_the_same_field_and_stop_at_the_first_failure():
    rng = np.random.default_rng(4)
    S = np.eye(4) + 0.1 * rng.standard_normal((4, 4))
    problems = [feasible_problem(rng, 6, 30) for _ in range(4)]
    blocks = [GoalBlock(S[j], A, b) for j, (A, b) in enumerate(problems)]
    seen = []

    def on_goal(j, outcome, *_):
        seen.append((j, outcome))

    plain = solve_per_goal(blocks, S, solver='daqp', confirm=False)
    ordered = solve_per_goal(blocks, S, solver='daqp', confirm=False, order=[2, 0, 3, 1],
                             on_goal=on_goal)
    assert seen == [(2, 'solved'), (0, 'solved'), (3, 'solved'), (1, 'solved')]
    np.testing.assert_allclose(ordered.W_free, plain.W_free, rtol=0, atol=1e-9)
    assert len(ordered.duals) == 4 and all(d is not None for d in ordered.duals)
    # every goal from the memo: solved, the same field, nothing solved again
    memo, keys = {}, list('abcd')
    solve_per_goal(blocks, S, solver='daqp', confirm=False, memo=memo, keys=keys)
    seen.clear()
    again = solve_per_goal(blocks, S, solver='daqp', confirm=False, memo=memo, keys=keys,
                           on_goal=on_goal)
    assert again.status == 'solved' and not seen
    np.testing.assert_allclose(again.W_free, plain.W_free, rtol=0, atol=1e-9)
    # goal 3 infeasible (x_0 >= 1 and -x_0 >= 0) and first: nothing else is solved
    G = np.zeros((2, 6))
    G[0, 0], G[1, 0] = 1.0, -1.0
    blocks[3] = GoalBlock(S[3], G, np.array([1.0, 0.0]))
    seen.clear()
    with pytest.raises(InfeasibleError) as info:
        solve_per_goal(blocks, S, solver='daqp', confirm=False, order=[3, 0, 1, 2],
                       stop_at_first=True, on_goal=on_goal)
    assert seen == [(3, 'infeasible')] and info.value.goal == 3 and info.value.goals == [3]
    # in the default order the same failure comes last, after three solves
    seen.clear()
    with pytest.raises(InfeasibleError):
        solve_per_goal(blocks, S, solver='daqp', confirm=False, stop_at_first=True,
                       on_goal=on_goal)
    assert seen == [(0, 'solved'), (1, 'solved'), (2, 'solved'), (3, 'infeasible')]


def test_goals_sharing_their_rows_follow_on_in_one_daqp_workspace(monkeypatch):
    """The goals of a round share their unit rows: each continues in the workspace of
    the goal before it, and every field is the one a fresh solve gives."""
    rng = np.random.default_rng(6)
    G = rng.standard_normal((300, 40))
    G /= np.linalg.norm(G, axis=1)[:, None]
    x0 = rng.standard_normal(40)
    base = G @ x0 - 0.3 * rng.random(300)
    hs = [base + 0.02 * rng.standard_normal(300) for _ in range(5)]
    S = np.eye(5) + 0.1 * rng.standard_normal((5, 5))
    calls = []
    real_solve = daqp.solve
    real_workspace_solve = qp.DaqpWorkspace.solve

    def counted(*args, **kwargs):
        calls.append('solve')
        return real_solve(*args, **kwargs)

    def counted_workspace(self, G, h, dual_start, settings):
        out = real_workspace_solve(self, G, h, dual_start, settings)
        calls.append('warm' if out[3] else 'cold')
        return out

    with monkeypatch.context() as patch:
        patch.setattr(daqp, 'solve', counted)
        patch.setattr(qp.DaqpWorkspace, 'solve', counted_workspace)
        shared = solve_per_goal([GoalBlock(S[j], G, h) for j, h in enumerate(hs)], S,
                                solver='daqp', confirm=False)
        assert calls == ['cold'] + ['warm'] * 4
        # rows that are not the same array: each goal solved on its own, as before
        calls.clear()
        apart = solve_per_goal([GoalBlock(S[j], G.copy(), h) for j, h in enumerate(hs)], S,
                               solver='daqp', confirm=False)
        assert calls == ['cold'] + ['warm'] * 4      # a fresh workspace set up per goal
        # a second round on changed margins (lower here, so that the rows stay
        # feasible), with every goal's multipliers of the first: the goals still follow
        # on in one workspace, set up
        # once from the first goal's own multipliers (setting up each goal's own start
        # cost more than it saved on large maps)
        calls.clear()
        setups = []

        def counted_setups(self, G, h, dual_start, settings):
            before = self.model
            out = counted_workspace(self, G, h, dual_start, settings)
            setups.append(self.model is not before)
            return out

        patch.setattr(qp.DaqpWorkspace, 'solve', counted_setups)
        raised = [h - 0.01 * (j + 1) for j, h in enumerate(hs)]
        again = solve_per_goal([GoalBlock(S[j], G, h) for j, h in enumerate(raised)], S,
                               solver='daqp', confirm=False, duals=shared.duals)
        assert calls == ['warm'] * 5 and setups == [True] + [False] * 4
    for j, h in enumerate(hs):
        y, _ = solve_ldp(G, h)
        np.testing.assert_allclose(S[j] @ shared.W_free, y, rtol=0, atol=1e-8)
        y, _ = solve_ldp(G, raised[j])
        np.testing.assert_allclose(S[j] @ again.W_free, y, rtol=0, atol=1e-8)
    np.testing.assert_allclose(shared.W_free, apart.W_free, rtol=0, atol=1e-9)
    # a workspace set up on other rows starts again; one that did not end optimal is reset
    ws = qp.DaqpWorkspace()
    x, flag, info, warm = ws.solve(G, hs[0], None, qp.DAQP_SETTINGS)
    assert flag == qp.DAQP_OPTIMAL and not warm and ws.G is G
    x, flag, info, warm = ws.solve(G, hs[1], None, qp.DAQP_SETTINGS)
    assert flag == qp.DAQP_OPTIMAL and warm
    # each call's own settings: an iteration limit set after the setup holds
    x, flag, info, warm = ws.solve(G, hs[2], None, dict(qp.DAQP_SETTINGS, iter_limit=1))
    assert flag != qp.DAQP_OPTIMAL and info['iterations'] <= 1
    infeasible = np.vstack([G, [np.eye(40)[0]], [-np.eye(40)[0]]])
    with pytest.raises(InfeasibleError):
        solve_ldp_daqp(infeasible, np.concatenate([hs[1], [1.0, 0.0]]), confirm=False,
                       workspace=ws)
    assert ws.model is None and ws.G is None


def kkt_residuals(G, h, x, duals):
    """Relative residuals of the optimality conditions of ``min ||x||^2, G x >= h``.

    ``duals`` are DAQP's multipliers (non-positive for these rows). Returns the
    stationarity ``||x - G^T u|| / ||x||``, the most negative ``u``, the worst
    complementarity ``|u_i (G x - h)_i| / ||x||^2`` and the worst row violation.
    """
    u = -duals
    slack = G @ x - h
    return (np.linalg.norm(x - G.T @ u) / np.linalg.norm(x), float(u.min()),
            float(np.max(np.abs(u * slack))) / float(x @ x), float(-slack.min()))


@pytest.mark.parametrize('seed', [19, 22, 59])
def test_an_answer_daqp_flags_inexact_is_the_optimum_where_nnls_is_not(seed):
    # on rows close to a few directions DAQP ends with exit flag 4 (optimal, found with
    # the rounding level as its tolerance, a row violated by more than primal_tol): that
    # answer meets the optimality conditions to round-off, while NNLS's, the fallback
    # for stalls, violates the rows by 1e-6 to 4e-5 of its norm (up to 1.0)
    G, h = stalling_problem(seed)
    flag, _ = raw_daqp(G, h)
    assert flag == qp.DAQP_OPTIMAL_INEXACT
    x, duals, _ = solve_ldp_daqp(G, h, fallback=False)
    stationarity, least_dual, complementarity, violation = kkt_residuals(G, h, x, duals)
    assert stationarity < 1e-9 and least_dual > -1e-12 and complementarity < 1e-9
    assert qp.within_round_off(G, h, x)
    x_nnls, _ = solve_ldp(G, h)
    assert not qp.within_round_off(G, h, x_nnls)
    assert violation < 1e-3 * float(np.max(h - G @ x_nnls))
    with pytest.raises(SolverStalledError):
        solve_ldp_daqp(G, h, fallback=False, accept_inexact=False)
    # a row violated by more than round-off is not taken
    worst = int(np.argmin(G @ x - h))
    shifted = x - 10 * qp.INEXACT_TOLERANCE * np.linalg.norm(x) * G[worst]
    assert not qp.within_round_off(G, h, shifted)


@pytest.mark.parametrize('seed', [19, 22])
def test_a_fit_daqp_answers_inexactly_keeps_its_least_ridge(seed):
    # the fit ||y - c||^2 on those rows reduces to a least-distance programme on which
    # DAQP ends inexact too: its answer is taken at once, so the ridge is not raised
    G, h = stalling_problem(seed)
    n = G.shape[1]
    shared = {}
    blk = GoalBlock(np.ones(1), G, h, np.eye(n), np.ones(n), 1.0, {'escalation': shared})
    y, duals, iterations = _fit_exact(blk, 0.0, 'daqp', None, False)
    assert shared == {'steps': 0}
    assert iterations > 0 and duals.shape == (len(h),)
    assert qp.within_round_off(G, h, y)


def test_a_fit_on_collinear_columns_meets_its_rows_and_matches_nnls():
    # columns that are nearly copies of each other on the grid (as wall doublets beside
    # their sources are) make B^T B numerically singular; the relative ridge keeps the
    # fit well posed, and DAQP agrees with the exact NNLS reduction on the same ridge
    rng = np.random.default_rng(23)
    base = rng.normal(size=(60, 8))
    B = np.hstack([base, base + 1e-9 * rng.normal(size=base.shape)])
    c = rng.normal(size=60)
    G, h = feasible_problem(rng, 16, 50)
    blk = GoalBlock(np.ones(1), G, h, B, c, 1.0)
    y, duals, iterations = _fit_exact(blk, 0.0, 'daqp', None, False)
    y_ref, _, _ = _fit_exact(blk, 0.0, 'nnls', None, True)
    assert np.min(G @ y - h) > -1e-9
    assert iterations > 0 and duals.shape == (50,)
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-7 * max(1, np.linalg.norm(y_ref)))


def test_the_goals_of_a_fit_share_how_far_the_ridge_had_to_go(monkeypatch):
    # DAQP held to one iteration stalls on every attempt (a real stall, not a mock):
    # the first goal tries the least ridge, ten and a hundred times it, and NNLS solves
    # it at the largest; a later goal of the same fit goes there at once, and a goal of
    # another fit (its own escalation dict) starts from the least ridge again
    monkeypatch.setitem(qp.DAQP_SETTINGS, 'iter_limit', 1)
    rng = np.random.default_rng(29)
    shared = {}
    goals = []
    for _ in range(2):
        B, c = rng.normal(size=(60, 12)), rng.normal(size=60)
        G, h = feasible_problem(rng, 12, 40)
        goals.append(GoalBlock(np.ones(1), G, h, B, c, 1.0, {'escalation': shared}))
    first = _fit_exact(goals[0], 0.0, 'daqp', None, False)
    assert shared == {'steps': 2}
    second = _fit_exact(goals[1], 0.0, 'daqp', np.ones(40), False)
    alone = _fit_exact(replace(goals[1], cache={'escalation': {}}), 0.0, 'daqp',
                       np.ones(40), False)
    assert first[2] == 3 and second[2] == 1 and alone[2] == 3
    for blk, (y, _, _) in zip(goals, (first, second)):
        gram = blk.B.T @ blk.B
        ridge = qp.FIT_MAX_RELATIVE_RIDGE * np.trace(gram)
        y_ref, _ = qp.solve_lsi_gram(gram, blk.B.T @ blk.c, ridge, blk.A, blk.b)
        np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-9 * np.linalg.norm(y_ref))
    np.testing.assert_allclose(alone[0], second[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize('min_norm', [True, False])
def test_per_goal_nnls_matches_osqp_on_random_blocks(min_norm):
    rng = np.random.default_rng(11)
    n_k, n_f, n_g = 6, 5, 3
    S = np.hstack([np.ones((n_g, 1)), rng.uniform(0, 1, (n_g, n_f - 1))])
    blocks = []
    for j in range(n_g):
        A, b = feasible_problem(rng, n_k, 15)
        blk = GoalBlock(S[j], A, b)
        if not min_norm:
            blk.B, blk.c, blk.weight = rng.normal(size=(20, n_k)), rng.normal(size=20), 2.0
        blocks.append(blk)
    # above the fits' least relative ridge (FIT_RELATIVE_RIDGE ||B||_F^2 = 2.4e-4 here),
    # so every solver below solves the same problem
    ridge = 1e-3
    exact = solve_per_goal(blocks, S, ridge=ridge, min_norm=min_norm, solver='nnls')
    ref = solve_per_goal(blocks, S, ridge=ridge, min_norm=min_norm, solver='osqp', eps=1e-7)
    assert exact.status == 'solved'
    assert ref.status == 'solved'

    def objective(W):
        total = 0.0
        for blk, s in zip(blocks, S):
            y = W.T @ s
            if min_norm:
                total += y @ y
            else:
                total += blk.weight * np.sum((blk.B @ y - blk.c) ** 2) + ridge * y @ y
        return total

    assert objective(exact.W_free) == pytest.approx(objective(ref.W_free), rel=1e-3)
    assert exact.worst_row_margin > -1e-9
    assert ref.worst_row_margin > -1e-4
    # W = pinv(S) Y reproduces each goal's solution: S W = Y
    Y = np.array([solve_ldp(blk.A, blk.b)[0] if min_norm else
                  solve_lsi(np.sqrt(blk.weight) * blk.B, np.sqrt(blk.weight) * blk.c, ridge,
                            blk.A, blk.b)[0] for blk in blocks])
    np.testing.assert_allclose(S @ exact.W_free, Y, atol=1e-9)


@pytest.mark.parametrize('solver', ['daqp', 'nnls', 'osqp'])
def test_a_fit_given_as_its_gram_matrix_is_the_fit_given_as_its_design(solver):
    # large maps hand the fits their Gram matrices only (optimise._Context.fit_terms):
    # the same problem, so the same field, by every solver
    rng = np.random.default_rng(5)
    n_k, n_f, n_g = 6, 5, 3
    S = np.hstack([np.ones((n_g, 1)), rng.uniform(0, 1, (n_g, n_f - 1))])
    designs, grams = [], []
    for j in range(n_g):
        A, b = feasible_problem(rng, n_k, 15)
        B, c, weight = rng.normal(size=(20, n_k)), rng.normal(size=20), 0.5 + j
        designs.append(GoalBlock(S[j], A, b, B, c, weight))
        grams.append(GoalBlock(S[j], A, b, weight=weight,
                               cache={'gram': (weight * B.T @ B, weight * B.T @ c)}))
    assert all(blk.has_fit() for blk in grams)
    assert not GoalBlock(S[0], designs[0].A, designs[0].b).has_fit()
    kwargs = {'eps': 1e-9} if solver == 'osqp' else {}
    by_design = solve_per_goal(designs, S, ridge=1e-3, min_norm=False, solver=solver,
                               **kwargs)
    by_gram = solve_per_goal(grams, S, ridge=1e-3, min_norm=False, solver=solver, **kwargs)
    minimum_norm = solve_per_goal(designs, S, min_norm=True, solver='nnls')
    scale = np.abs(by_design.W_free).max()
    np.testing.assert_allclose(by_gram.W_free, by_design.W_free, rtol=0,
                               atol=(1e-6 if solver == 'osqp' else 1e-10) * scale)
    # and it is a fit, not the minimum-norm field
    assert np.abs(by_gram.W_free - minimum_norm.W_free).max() > 1e-3 * scale
    # the lifted form (more goals than features) takes the Gram matrices too
    lifted = solve_policy_qp(grams, ridge=1e-3, min_norm=False, eps=1e-9)
    lifted_ref = solve_policy_qp(designs, ridge=1e-3, min_norm=False, eps=1e-9)
    np.testing.assert_allclose(lifted.W_free, lifted_ref.W_free, rtol=0, atol=1e-6 * scale)


@pytest.fixture(scope='module')
def safety_blocks(paper_safety_blocks):
    """Normalised safety rows of three RBF centres of waypoint 1 (OSQP converges there in
    a few hundred iterations; behind the wall, at waypoint 3, it needs tens of
    thousands)."""
    return paper_safety_blocks(1, [0, 4, 8])


def test_ldp_matches_osqp_on_a_real_safety_block(safety_blocks):
    blocks, _ = safety_blocks
    blk = blocks[1]
    # safety_points_per_panel (4) rows per panel; a column per panel source and per wall
    # doublet (at most one per panel): many more rows than unknowns
    assert blk.A.shape[0] >= 2 * blk.A.shape[1] > 0
    x, active = solve_ldp(blk.A, blk.b)
    x_ref, res = osqp_single(blk.A, blk.b, eps=1e-6)
    assert res.status == 'solved'
    assert np.min(blk.A @ x - blk.b) > -1e-9
    assert np.min(blk.A @ x_ref - blk.b) > -1e-4
    assert x @ x == pytest.approx(x_ref @ x_ref, rel=1e-3)
    assert active > 0


def test_per_goal_nnls_matches_osqp_on_real_safety_blocks(safety_blocks):
    blocks, S = safety_blocks
    exact = solve_per_goal(blocks, S, solver='nnls')
    ref = solve_per_goal(blocks, S, solver='osqp', eps=1e-6)
    assert ref.status == 'solved'

    def objective(W):
        return sum(float(np.sum((W.T @ s) ** 2)) for s in S)

    assert objective(exact.W_free) == pytest.approx(objective(ref.W_free), rel=1e-3)
    assert exact.worst_row_margin > -1e-9
    assert ref.worst_row_margin > -1e-4
    for blk, s in zip(blocks, S):
        assert np.min(blk.A @ (exact.W_free.T @ s) - blk.b) > -1e-9


def test_daqp_warm_started_matches_nnls_on_real_safety_blocks(safety_blocks):
    """Warm-started from the neighbouring goal's multipliers: same answers, fewer
    iterations (the active sets of neighbouring goals mostly agree)."""
    blocks, S = safety_blocks
    exact = solve_per_goal(blocks, S, solver='nnls')
    cold = [solve_ldp_daqp(blk.A, blk.b) for blk in blocks]
    warm = [cold[0]] + [solve_ldp_daqp(blk.A, blk.b, cold[j][1])
                        for j, blk in enumerate(blocks[1:])]
    for j, blk in enumerate(blocks):
        y_ref = exact.W_free.T @ S[j]
        for x, _, _ in (cold[j], warm[j]):
            np.testing.assert_allclose(x, y_ref, rtol=0, atol=1e-10 * np.linalg.norm(y_ref))
            assert np.min(blk.A @ x - blk.b) > -1e-10
    assert sum(w[2] for w in warm[1:]) < sum(c[2] for c in cold[1:])
    fast = solve_per_goal(blocks, S, solver='daqp')
    np.testing.assert_allclose(fast.W_free, exact.W_free, rtol=0,
                               atol=1e-10 * np.abs(exact.W_free).max())
    assert len(fast.duals) == len(blocks)


def test_initial_policy_with_the_osqp_solver_option(paper_workspace, paper_config,
                                                    paper_basis):
    """``training: {qp_solver: osqp}`` is a documented, validated choice: it must train
    the paper workspace's hardest region (waypoint 3, behind the wall) too."""
    panels, basis = paper_basis
    config = replace(paper_config, qp_solver='osqp')
    wp = paper_workspace.waypoint(3)
    policy, info = initial_policy(basis, panels, wp, config)
    assert dense_check(policy, panels, wp, config).passed
