"""Asymmetric travelling-salesman problems on a waypoint transition-cost matrix.

A mission visits every waypoint once per round, so its order is the Hamiltonian cycle (or,
from a given start, the open Hamiltonian path) of least total transition cost. The cost
matrix is asymmetric: going downhill in the cost field differs from going uphill.

Two solvers:

* ``'exact'``: the Held-Karp dynamic programme, ``O(2^n n^2)`` time and ``O(2^n n)``
  memory, vectorised over all subsets of one size at a time. On this 2-core machine it
  takes about 2 ms at ``n = 12``, 25 ms at ``n = 16`` and 1 s at ``n = 20``
  (``benchmarks/bench_tsp.py`` prints the figures), so ``'auto'`` uses it up to
  :data:`EXACT_MAX_N`.
* ``'elkai'``: LKH-3 through the ``elkai`` package, for larger ``n``. LKH works on integer
  costs, so the matrix is scaled so that its largest entry becomes
  :data:`ELKAI_MAX_EDGE` and rounded; the returned cost is always re-evaluated on the
  original floating-point matrix. LKH is seeded (``seed``), so results are reproducible.

An open path from ``start`` reduces to a cycle by making every edge *into* ``start``
free: the cycle's closing edge then costs nothing, and what remains is the path. This is
the usual dummy-node transform with the dummy merged into ``start``, so no artificial
large cost is needed.

Orders are lists of matrix indices; cycles are rotated to start at index 0 and the
closing edge ``order[-1] -> order[0]`` is implied (and counted in the cost).
"""

import itertools

import numpy as np

#: Largest ``n`` for which ``method='auto'`` runs Held-Karp rather than LKH.
EXACT_MAX_N = 16

#: Hard ceiling for ``method='exact'``: the DP table holds ``2^(n-1) (n-1)`` doubles
#: (80 MB and about 1 s at ``n = 20``, doubling with every further node).
EXACT_HARD_MAX_N = 20

#: Integer value of the largest edge handed to LKH. LKH-3 multiplies costs by its
#: PRECISION (100) and uses ``INT_MAX / 2 / PRECISION`` (about 1.07e7) as its ATSP
#: "infinity"; edges near that abort the whole process (an assertion in LinKernighan.c,
#: observed at 1e8), so we stay a factor 10 below it. The rounding then changes any tour
#: cost by at most ``n * max(C) / (2 * ELKAI_MAX_EDGE)``.
ELKAI_MAX_EDGE = 1_000_000

_METHODS = ('auto', 'exact', 'elkai')


def _validated(costs):
    """Return ``costs`` as a float array with a zero diagonal, or raise ValueError.

    Parameters
    ----------
    costs : array_like, shape (n, n)
        Transition costs, ``costs[i, j]`` from ``i`` to ``j``; the diagonal is ignored and
        may hold NaN or inf.

    Returns
    -------
    ndarray, shape (n, n), float64
        A copy with the diagonal set to 0.
    """
    try:
        c = np.array(costs, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'costs: not a numeric matrix ({exc})') from None
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f'costs: must be a square (n, n) matrix, got shape {c.shape}')
    n = c.shape[0]
    off = ~np.eye(n, dtype=bool)
    if not np.all(np.isfinite(c[off])):
        i, j = np.argwhere(~np.isfinite(c) & off)[0]
        raise ValueError(f'costs[{i}, {j}]: off-diagonal cost must be finite, got {c[i, j]}')
    if np.any(c[off] < 0):
        i, j = np.argwhere((c < 0) & off)[0]
        raise ValueError(f'costs[{i}, {j}]: cost must be non-negative, got {c[i, j]}')
    np.fill_diagonal(c, 0.0)
    return c


def _check_order(n, order, what):
    order = [int(k) for k in order]
    if sorted(order) != list(range(n)):
        raise ValueError(f'{what}: must list each of the {n} indices exactly once, got {order}')
    return order


def penalised(costs):
    """Failed (NaN) transitions replaced by a large cost, zero diagonal, for the ATSP.

    Parameters
    ----------
    costs : array_like, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
    """
    out = np.array(costs, dtype=float)
    off = ~np.eye(len(out), dtype=bool)
    finite = out[off & np.isfinite(out)]
    big = 10.0 * (finite.max() if finite.size else 1.0) * max(len(out), 1)
    out[off & ~np.isfinite(out)] = big
    np.fill_diagonal(out, 0.0)
    return out


def cycle_cost(costs, order):
    """Cost of the closed tour visiting ``order`` and returning to ``order[0]``.

    Parameters
    ----------
    costs : array_like, shape (n, n)
        Transition costs (any units; the result has the same units).
    order : sequence of int, length n
        Each index ``0 .. n-1`` exactly once.

    Returns
    -------
    float
        ``sum_k costs[order[k], order[k+1]]`` including the closing edge; 0 for n <= 1.
    """
    c = _validated(costs)
    order = _check_order(c.shape[0], order, 'order')
    if len(order) < 2:
        return 0.0
    idx = np.asarray(order)
    return float(c[idx, np.roll(idx, -1)].sum())


def path_cost(costs, order):
    """Cost of the open path visiting ``order`` (no return edge).

    Parameters
    ----------
    costs : array_like, shape (n, n)
        Transition costs.
    order : sequence of int, length n
        Each index ``0 .. n-1`` exactly once.

    Returns
    -------
    float
        ``sum_k costs[order[k], order[k+1]]`` for ``k < n-1``; 0 for n <= 1.
    """
    c = _validated(costs)
    order = _check_order(c.shape[0], order, 'order')
    idx = np.asarray(order, dtype=int)
    return float(c[idx[:-1], idx[1:]].sum())


def _rotate_to(order, first):
    k = order.index(first)
    return order[k:] + order[:k]


def _held_karp_cycle(c):
    """Optimal cycle by Held-Karp, for a validated matrix with n >= 3.

    Node 0 is the fixed start; ``dp[S, j]`` is the least cost of a path from 0 through
    exactly the nodes of subset ``S`` of ``{1..n-1}`` (bit ``j`` = node ``j + 1``) ending
    at ``j + 1``. Subsets are processed one size at a time, so every predecessor entry is
    final when read and each size is a handful of whole-array operations.
    """
    n = c.shape[0]
    m = n - 1
    sub = c[1:, 1:].copy()
    # i == j must never be a predecessor; dp[S - j, j] is already inf, this is belt and braces
    np.fill_diagonal(sub, np.inf)
    n_sets = 1 << m
    dp = np.full((n_sets, m), np.inf)
    parent = np.full((n_sets, m), -1, dtype=np.int8)
    singles = 1 << np.arange(m)
    dp[singles, np.arange(m)] = c[0, 1:]
    sizes = np.bitwise_count(np.arange(n_sets, dtype=np.uint32))
    for size in range(2, m + 1):
        sets = np.nonzero(sizes == size)[0]
        for j in range(m):
            with_j = sets[(sets >> j) & 1 == 1]
            prev = with_j ^ (1 << j)
            cand = dp[prev] + sub[:, j]
            best = np.argmin(cand, axis=1)
            dp[with_j, j] = cand[np.arange(len(with_j)), best]
            parent[with_j, j] = best
    full = n_sets - 1
    closing = dp[full] + c[1:, 0]
    j = int(np.argmin(closing))
    order = []
    s = full
    while j >= 0:
        order.append(j + 1)
        j, s = int(parent[s, j]), s ^ (1 << j)
    order.append(0)
    order.reverse()
    return order


def _elkai_cycle(c, runs, seed):
    """Cycle by LKH-3 (elkai) on the integer-scaled matrix, for validated c with n >= 3."""
    # elkai's public DistanceMatrix does not pass a SEED to LKH and checks types with
    # Python loops over every entry; its solve_problem takes LKH parameters directly.
    from elkai import _elkai

    n = c.shape[0]
    top = c.max()
    scale = ELKAI_MAX_EDGE / top if top > 0 else 1.0
    ci = np.rint(c * scale).astype(np.int64)
    np.fill_diagonal(ci, 0)
    params = f'RUNS = {int(runs)}\nSEED = {int(seed)}\nPROBLEM_FILE = :stdin:\n'
    rows = '\n'.join(' '.join(map(str, row)) for row in ci.tolist())
    problem = ('TYPE : ATSP\n'
               f'DIMENSION : {n}\n'
               'EDGE_WEIGHT_TYPE : EXPLICIT\n'
               'EDGE_WEIGHT_FORMAT : FULL_MATRIX\n'
               'EDGE_WEIGHT_SECTION\n'
               f'{rows}\nEOF\n')
    tour = [int(k) - 1 for k in _elkai.solve_problem(params, problem)]
    if sorted(tour) != list(range(n)):
        raise RuntimeError(f'elkai returned an invalid tour for n = {n}: {tour}')
    return _rotate_to(tour, 0)


def _solve_cycle(c, method, runs, seed):
    n = c.shape[0]
    if method not in _METHODS:
        raise ValueError(f'method: must be one of {_METHODS}, got {method!r}')
    if n == 0:
        return []
    if n <= 2:
        return list(range(n))
    if method == 'auto':
        method = 'exact' if n <= EXACT_MAX_N else 'elkai'
    if method == 'exact':
        if n > EXACT_HARD_MAX_N:
            raise ValueError(f'method: exact Held-Karp is limited to n <= {EXACT_HARD_MAX_N}'
                             f' (memory grows as 2^n), got n = {n}; use elkai')
        return _held_karp_cycle(c)
    return _elkai_cycle(c, runs, seed)


def solve_atsp_cycle(costs, *, method='auto', runs=10, seed=1):
    """Least-cost Hamiltonian cycle of an asymmetric cost matrix.

    Parameters
    ----------
    costs : array_like, shape (n, n)
        ``costs[i, j]`` is the cost from ``i`` to ``j``; finite and non-negative off the
        diagonal, which is ignored (NaN or inf allowed there).
    method : {'auto', 'exact', 'elkai'}
        ``'auto'`` is Held-Karp (exact) for ``n <= EXACT_MAX_N``, LKH-3 otherwise.
    runs : int
        LKH independent runs (``'elkai'`` only); more runs, better odds of the optimum.
    seed : int
        LKH random seed (``'elkai'`` only); the same seed gives the same tour.

    Returns
    -------
    order : list of int, length n
        Each index once, starting at 0; the closing edge back to 0 is implied.
    cost : float
        Cycle cost including the closing edge, evaluated on the original matrix
        (0 for n <= 1; ``costs[0, 1] + costs[1, 0]`` for n = 2).

    Raises
    ------
    ValueError
        If ``costs`` is not square, has a negative or non-finite off-diagonal entry, or
        ``method`` is unknown.
    """
    c = _validated(costs)
    order = _solve_cycle(c, method, runs, seed)
    return order, cycle_cost(c, order) if order else 0.0


def solve_atsp_path(costs, start, *, method='auto', runs=10, seed=1):
    """Least-cost open Hamiltonian path from ``start``, ending anywhere.

    Parameters
    ----------
    costs : array_like, shape (n, n)
        As for :func:`solve_atsp_cycle`.
    start : int
        Index of the first node, ``0 <= start < n``.
    method, runs, seed
        As for :func:`solve_atsp_cycle`.

    Returns
    -------
    order : list of int, length n
        Each index once, ``order[0] == start``.
    cost : float
        Sum of the ``n - 1`` path edges on the original matrix (no return edge).

    Raises
    ------
    ValueError
        On a malformed matrix (see :func:`solve_atsp_cycle`) or ``start`` out of range.
    """
    c = _validated(costs)
    n = c.shape[0]
    if isinstance(start, bool) or not isinstance(start, (int, np.integer)) \
            or not 0 <= start < n:
        raise ValueError(f'start: must be an index in [0, {n}), got {start!r}')
    start = int(start)
    # free return to start: the cycle's closing edge vanishes, leaving the path
    free_return = c.copy()
    free_return[:, start] = 0.0
    order = _rotate_to(_solve_cycle(free_return, method, runs, seed), start)
    return order, path_cost(c, order)


def enumerate_cycles(costs, *, max_n=10):
    """Every distinct directed Hamiltonian cycle with its cost, cheapest first.

    Rotations of a cycle are the same cycle, so each is listed once, starting at index 0;
    a cycle and its reverse are different (the matrix is asymmetric). There are
    ``(n - 1)!`` of them: 6 for n = 4 (the paper's Table II).

    Parameters
    ----------
    costs : array_like, shape (n, n)
        As for :func:`solve_atsp_cycle`.
    max_n : int
        Refuse larger ``n`` (9! = 362880 cycles at n = 10).

    Returns
    -------
    list of (list of int, float)
        ``(order, cycle_cost)`` pairs sorted by cost, ties by order; ``[]`` for n = 0.
    """
    c = _validated(costs)
    n = c.shape[0]
    if n > max_n:
        raise ValueError(f'costs: enumerate_cycles is limited to n <= {max_n}, got n = {n}')
    if n == 0:
        return []
    if n == 1:
        return [([0], 0.0)]
    tails = np.array(list(itertools.permutations(range(1, n))), dtype=int)
    orders = np.hstack([np.zeros((len(tails), 1), dtype=int), tails])
    totals = c[orders, np.roll(orders, -1, axis=1)].sum(axis=1)
    rank = np.lexsort(tuple(orders[:, k] for k in range(n - 1, -1, -1)) + (totals,))
    return [(orders[k].tolist(), float(totals[k])) for k in rank]
