"""ATSP solvers against brute force, LKH against Held-Karp, and input validation."""

import itertools
import math

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from ahpf_nav_ros.core import tsp


def random_costs(rng, n, diagonal=np.nan):
    c = rng.uniform(0.0, 10.0, size=(n, n))
    np.fill_diagonal(c, diagonal)
    return c


def brute_cycle(c):
    """(cost, set of optimal orders) over all (n-1)! cycles starting at 0."""
    n = len(c)
    if n <= 1:
        return 0.0, {(0,)} if n else {()}
    tails = np.array(list(itertools.permutations(range(1, n))))
    orders = np.hstack([np.zeros((len(tails), 1), dtype=int), tails])
    totals = c[orders, np.roll(orders, -1, axis=1)].sum(axis=1)
    best = totals.min()
    return best, {tuple(o) for o in orders[totals <= best + 1e-9]}


def brute_path(c, start):
    n = len(c)
    rest = [k for k in range(n) if k != start]
    if not rest:
        return 0.0
    orders = np.array([(start,) + p for p in itertools.permutations(rest)])
    return c[orders[:, :-1], orders[:, 1:]].sum(axis=1).min()


def assert_permutation(order, n):
    assert sorted(order) == list(range(n))


@pytest.mark.parametrize('n', range(1, 9))
def test_cycle_matches_brute_force(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(12):
        c = random_costs(rng, n)
        order, cost = tsp.solve_atsp_cycle(c)
        best, optimal_orders = brute_cycle(c)
        assert_permutation(order, n)
        assert order[0] == 0
        assert cost == pytest.approx(best, rel=1e-12, abs=1e-12)
        assert tuple(order) in optimal_orders
        assert tsp.cycle_cost(c, order) == pytest.approx(cost)


@pytest.mark.parametrize('n', range(1, 9))
def test_path_matches_brute_force(n):
    rng = np.random.default_rng(200 + n)
    for trial in range(12):
        c = random_costs(rng, n)
        start = trial % n
        order, cost = tsp.solve_atsp_path(c, start)
        assert_permutation(order, n)
        assert order[0] == start
        assert cost == pytest.approx(brute_path(c, start), rel=1e-12, abs=1e-12)
        assert tsp.path_cost(c, order) == pytest.approx(cost)


def test_integer_costs_with_ties():
    # many equal tours: the solver must still return an optimal one, and the same one twice
    rng = np.random.default_rng(7)
    for n in (4, 6, 8):
        c = rng.integers(0, 3, size=(n, n)).astype(float)
        order, cost = tsp.solve_atsp_cycle(c)
        best, optimal_orders = brute_cycle(c)
        assert cost == best
        assert tuple(order) in optimal_orders
        assert tsp.solve_atsp_cycle(c) == (order, cost)


def test_asymmetry_matters():
    # cheap only clockwise: 0->1->2->3->0 costs 4, the reverse direction 40
    c = np.full((4, 4), 10.0)
    for i in range(4):
        c[i, (i + 1) % 4] = 1.0
    assert tsp.solve_atsp_cycle(c) == ([0, 1, 2, 3], 4.0)
    assert tsp.solve_atsp_path(c, 2) == ([2, 3, 0, 1], 3.0)


def test_tiny_sizes():
    assert tsp.solve_atsp_cycle(np.zeros((0, 0))) == ([], 0.0)
    assert tsp.solve_atsp_cycle([[np.nan]]) == ([0], 0.0)
    assert tsp.solve_atsp_path([[np.inf]], 0) == ([0], 0.0)
    c = [[np.nan, 2.0], [5.0, np.nan]]
    assert tsp.solve_atsp_cycle(c) == ([0, 1], 7.0)
    assert tsp.solve_atsp_path(c, 1) == ([1, 0], 5.0)
    assert tsp.solve_atsp_cycle(c, method='elkai') == ([0, 1], 7.0)


@pytest.mark.parametrize('n', [10, 12, 13])
def test_elkai_matches_held_karp(n):
    rng = np.random.default_rng(300 + n)
    for trial in range(3):
        c = random_costs(rng, n)
        exact_order, exact = tsp.solve_atsp_cycle(c, method='exact')
        order, cost = tsp.solve_atsp_cycle(c, method='elkai')
        assert_permutation(order, n)
        assert order[0] == 0
        assert cost == pytest.approx(tsp.cycle_cost(c, order))
        # integer rounding can cost at most n * max / ELKAI_MAX_EDGE over the optimum
        slack = n * np.nanmax(c) / tsp.ELKAI_MAX_EDGE
        assert exact - 1e-9 <= cost <= exact + slack
        start = trial * 3
        _, exact_path = tsp.solve_atsp_path(c, start, method='exact')
        path, path_cost = tsp.solve_atsp_path(c, start, method='elkai')
        assert path[0] == start
        assert_permutation(path, n)
        assert exact_path - 1e-9 <= path_cost <= exact_path + slack


def test_auto_uses_exact_up_to_threshold_and_is_optimal():
    rng = np.random.default_rng(5)
    n = tsp.EXACT_MAX_N
    c = random_costs(rng, n)
    order, cost = tsp.solve_atsp_cycle(c)
    assert (order, cost) == tsp.solve_atsp_cycle(c, method='exact')
    # the assignment relaxation (each node one successor, subtours allowed) bounds it below
    rows, cols = linear_sum_assignment(np.where(np.isnan(c), 1e9, c))
    assert cost >= c[rows, cols].sum() - 1e-9


def test_elkai_path_on_18_nodes_matches_held_karp():
    rng = np.random.default_rng(18)
    c = random_costs(rng, 18)
    exact_order, exact = tsp.solve_atsp_path(c, 4, method='exact')
    order, cost = tsp.solve_atsp_path(c, 4)     # auto -> elkai at n = 18
    assert order[0] == 4
    assert_permutation(order, 18)
    assert exact - 1e-9 <= cost <= exact + 18 * np.nanmax(c) / tsp.ELKAI_MAX_EDGE


def planted(rng, n):
    """Costs 1 along a hidden cycle, >= 2 elsewhere: that cycle, cost n, is the optimum."""
    hidden = [0] + list(rng.permutation(np.arange(1, n)))
    c = rng.uniform(2.0, 10.0, size=(n, n))
    for a, b in zip(hidden, hidden[1:] + hidden[:1]):
        c[a, b] = 1.0
    np.fill_diagonal(c, np.nan)
    return c, hidden


@pytest.mark.parametrize('n', [20, 25, 30])
def test_elkai_finds_planted_optimum(n):
    rng = np.random.default_rng(400 + n)
    c, hidden = planted(rng, n)
    order, cost = tsp.solve_atsp_cycle(c)
    assert order == hidden
    assert cost == pytest.approx(n)
    # the path from the successor of 0 that drops the edge into it costs n - 1
    start = hidden[1]
    path, path_cost = tsp.solve_atsp_path(c, start)
    assert path == hidden[1:] + hidden[:1]
    assert path_cost == pytest.approx(n - 1)


def test_elkai_is_deterministic_and_seeded():
    rng = np.random.default_rng(9)
    c = random_costs(rng, 40)
    first = tsp.solve_atsp_cycle(c, seed=3, runs=2)
    assert tsp.solve_atsp_cycle(c, seed=3, runs=2) == first
    assert_permutation(first[0], 40)


def test_elkai_survives_extreme_scales():
    # LKH aborts the process on integer costs near 1e8; scaling must keep it clear of that
    rng = np.random.default_rng(11)
    for top in (1e-9, 1.0, 1e12):
        c = random_costs(rng, 11) * top
        _, exact = tsp.solve_atsp_cycle(c, method='exact')
        _, cost = tsp.solve_atsp_cycle(c, method='elkai')
        assert cost == pytest.approx(exact, rel=11 / tsp.ELKAI_MAX_EDGE)
    order, cost = tsp.solve_atsp_cycle(np.zeros((5, 5)), method='elkai')
    assert_permutation(order, 5)
    assert cost == 0.0


def test_enumerate_cycles_lists_every_cycle_once():
    rng = np.random.default_rng(4)
    for n in range(1, 7):
        c = random_costs(rng, n)
        cycles = tsp.enumerate_cycles(c)
        assert len(cycles) == math.factorial(n - 1)
        assert len({tuple(o) for o, _ in cycles}) == len(cycles)
        for order, cost in cycles:
            assert order[0] == 0
            assert cost == pytest.approx(tsp.cycle_cost(c, order))
        totals = [cost for _, cost in cycles]
        assert totals == sorted(totals)
        assert totals[0] == pytest.approx(tsp.solve_atsp_cycle(c)[1])
    assert tsp.enumerate_cycles(np.zeros((0, 0))) == []


def test_enumerate_cycles_paper_table_ii():
    # paper Table I final costs (rows: start, cols: end; waypoints 1..4 -> indices 0..3)
    c = np.array([[np.nan, 6.38, 63.36, 6.07],
                  [5.64, np.nan, 112.91, 9.99],
                  [12.94, 26.89, np.nan, 5.97],
                  [5.83, 13.22, 21.06, np.nan]])
    cycles = tsp.enumerate_cycles(c)
    assert len(cycles) == 6
    # Table II: (4 3 1 2) is the best at 50.37, (2 3 1 4) the worst at 145.13
    assert cycles[0] == ([0, 1, 3, 2], pytest.approx(50.37))
    assert cycles[-1][1] == pytest.approx(145.13, abs=0.015)  # the paper rounds
    assert tsp.solve_atsp_cycle(c) == ([0, 1, 3, 2], pytest.approx(50.37))


def test_enumerate_cycles_refuses_large_n():
    with pytest.raises(ValueError, match='n <= 10'):
        tsp.enumerate_cycles(np.zeros((11, 11)))


@pytest.mark.parametrize('bad, match', [
    (np.zeros((3, 4)), 'square'),
    (np.zeros(3), 'square'),
    (np.zeros((2, 2, 2)), 'square'),
    ([[0, 1], [np.nan, 0]], r'costs\[1, 0\].*finite'),
    ([[0, np.inf], [1, 0]], r'costs\[0, 1\].*finite'),
    ([[0, -1.0], [1, 0]], r'costs\[0, 1\].*non-negative'),
    ([['a', 'b'], ['c', 'd']], 'numeric'),
])
def test_bad_matrix_is_rejected(bad, match):
    for call in (lambda: tsp.solve_atsp_cycle(bad), lambda: tsp.solve_atsp_path(bad, 0),
                 lambda: tsp.cycle_cost(bad, [0, 1]), lambda: tsp.enumerate_cycles(bad)):
        with pytest.raises(ValueError, match=match):
            call()


def test_bad_arguments_are_rejected():
    c = np.ones((4, 4))
    for start in (-1, 4, 1.0, True, None):
        with pytest.raises(ValueError, match='start'):
            tsp.solve_atsp_path(c, start)
    with pytest.raises(ValueError, match='method'):
        tsp.solve_atsp_cycle(c, method='greedy')
    with pytest.raises(ValueError, match='exact'):
        tsp.solve_atsp_cycle(np.ones((tsp.EXACT_HARD_MAX_N + 1,) * 2), method='exact')
    with pytest.raises(ValueError, match='exactly once'):
        tsp.cycle_cost(c, [0, 1, 1, 2])
    with pytest.raises(ValueError, match='exactly once'):
        tsp.path_cost(c, [0, 1, 2])
