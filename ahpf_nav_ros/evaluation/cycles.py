"""Cycle sums, ratios to V* and ATSP summaries of cost matrices (pure numbers).

Nothing here runs a rollout, a planner or fast marching: every function takes matrices
(row = start waypoint, column = goal waypoint, NaN on the diagonal and where a transition
failed) and returns plain numbers and lists. The console layout is in
:mod:`ahpf_nav_ros.evaluation.text`, the markdown layout in
:mod:`ahpf_nav_ros.evaluation.markdown`.
"""

import math

import numpy as np

from ahpf_nav_ros.core import tsp
from ahpf_nav_ros.core.tsp import penalised

NAN = math.nan

#: Largest number of waypoints for which every directed Hamiltonian cycle is listed
#: (24 cycles at five; the 120 of six waypoints would fill pages of the report).
ENUMERATE_MAX_N = 5

#: The cost matrices of our own that are compared with V*.
COST_KINDS = ('initial', 'final', 'rrt')


def decrease_pct(initial, final):
    """Percentage decrease ``100 (initial - final) / initial`` (NaN if undefined)."""
    initial, final = float(initial), float(final)
    if not (math.isfinite(initial) and math.isfinite(final)) or initial == 0:
        return NAN
    return 100.0 * (initial - final) / initial


def off_diagonal(n):
    """Every ordered pair ``(i, j)``, ``i != j``, row-major."""
    return [(i, j) for i in range(n) for j in range(n) if i != j]


def cycle_sum(costs, order):
    """Sum of ``costs`` along the closed cycle ``order`` (indices); NaN if a leg failed."""
    idx = np.asarray(order, dtype=int)
    if len(idx) < 2:
        return 0.0
    return float(np.asarray(costs, dtype=float)[idx, np.roll(idx, -1)].sum())


def path_sum(costs, order):
    """Sum of ``costs`` along the open path ``order`` (indices); NaN if a leg failed."""
    idx = np.asarray(order, dtype=int)
    return float(np.asarray(costs, dtype=float)[idx[:-1], idx[1:]].sum())


def canonical_cycle(cycle, first):
    """A cycle of ids rotated to start at ``first`` (direction kept), as a tuple."""
    cycle = list(cycle)
    k = cycle.index(first)
    return tuple(cycle[k:] + cycle[:k])


def cycle_label(cycle):
    """The paper's notation: ``(4 3 1 2)``."""
    return '(' + ' '.join(str(w) for w in cycle) + ')'


def ratio_stats(ids, costs, v_star):
    """Every transition's cost divided by V*, with its mean and worst.

    Parameters
    ----------
    ids : list of int
    costs, v_star : array_like, shape (n, n)

    Returns
    -------
    dict
        ``matrix`` (n, n) ndarray of ratios (NaN on the diagonal and where either is NaN);
        ``mean``, ``worst`` over the finite ratios (NaN if none); ``worst_transition``
        ``[start id, goal id]`` or None; ``n`` finite ratios; ``failed`` transitions whose
        cost is NaN while V* is known.
    """
    c = np.asarray(costs, dtype=float)
    v = np.asarray(v_star, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        ratio = np.where(np.isfinite(c) & np.isfinite(v) & (v > 0), c / v, NAN)
    np.fill_diagonal(ratio, NAN)
    ok = np.isfinite(ratio)
    off = ~np.eye(len(c), dtype=bool)
    out = {'matrix': ratio, 'n': int(ok.sum()),
           'failed': int(np.sum(off & ~np.isfinite(c) & np.isfinite(v))),
           'mean': NAN, 'worst': NAN, 'worst_transition': None}
    if ok.any():
        i, j = np.unravel_index(np.nanargmax(np.where(ok, ratio, -np.inf)), ratio.shape)
        out.update(mean=float(np.mean(ratio[ok])), worst=float(ratio[i, j]),
                   worst_transition=[ids[i], ids[j]])
    return out


def cycle_table(ids, matrices, max_enumerate=ENUMERATE_MAX_N):
    """The cycle table (the paper's Tables II / IV), sorted by the final cycle sum.

    For ``n <= max_enumerate`` every directed Hamiltonian cycle (``(n - 1)!``, rotations
    counted once, a cycle and its reverse both listed); beyond, the ATSP-best cycle of the
    final costs, that of the initial costs when it differs, and the cycle in file order.

    Parameters
    ----------
    ids : list of int
    matrices : dict of str -> ndarray, shape (n, n)
        Must hold ``'initial'`` and ``'final'``; any others (``'rrt'``, ``'v_star'``) get
        a column too. NaN entries make the sums NaN.
    max_enumerate : int

    Returns
    -------
    dict
        ``kind`` (``'all'`` or ``'selected'``) and ``rows``: list of dicts with ``cycle``
        (ids, starting at ``ids[0]``), ``label`` (why it is listed, for ``'selected'``),
        ``sums`` (kind -> cycle sum) and ``decrease_pct`` (initial -> final).
    """
    n = len(ids)
    final = np.asarray(matrices['final'], dtype=float)
    if n <= max_enumerate:
        kind = 'all'
        every = tsp.enumerate_cycles(penalised(final), max_n=max_enumerate)
        listed = [(order, '') for order, _ in every]
    else:
        kind = 'selected'
        listed = [(tsp.solve_atsp_cycle(penalised(final))[0], 'ATSP best (final costs)')]
        init_best = tsp.solve_atsp_cycle(penalised(matrices['initial']))[0]
        if init_best != listed[0][0]:
            listed.append((init_best, 'ATSP best (initial costs)'))
        listed.append((list(range(n)), 'file order'))
    rows = []
    for order, label in listed:
        sums = {k: cycle_sum(m, order) for k, m in matrices.items() if m is not None}
        rows.append({'cycle': [ids[k] for k in order], 'label': label, 'sums': sums,
                     'decrease_pct': decrease_pct(sums['initial'], sums['final'])})
    return {'kind': kind, 'rows': rows}


def atsp_summary(ids, costs, all_starts_max_n=tsp.EXACT_MAX_N):
    """The ATSP best cycle and best open paths of one cost matrix.

    Parameters
    ----------
    ids : list of int
    costs : array_like, shape (n, n)
        Failed transitions (NaN) are penalised, never chosen unless unavoidable.
    all_starts_max_n : int
        Best open path from every start up to this ``n``; beyond, from ``ids[0]`` only.

    Returns
    -------
    dict
        ``cycle`` (ids), ``cost`` (sum on the unpenalised matrix, NaN if it uses a
        failed transition), ``paths``: per start ``{'start', 'order', 'cost'}``, and
        ``best_path``: the cheapest of those.
    """
    c = np.asarray(costs, dtype=float)
    pen = penalised(c)
    order, _ = tsp.solve_atsp_cycle(pen)
    starts = range(len(ids)) if len(ids) <= all_starts_max_n else [0]
    paths = []
    for s in starts:
        p_order, _ = tsp.solve_atsp_path(pen, s)
        paths.append({'start': ids[s], 'order': [ids[k] for k in p_order],
                      'cost': path_sum(c, p_order)})
    finite = [p for p in paths if math.isfinite(p['cost'])]
    best = min(finite or paths, key=lambda p: p['cost'] if math.isfinite(p['cost'])
               else math.inf)
    return {'cycle': [ids[k] for k in order], 'cost': cycle_sum(c, order), 'paths': paths,
            'best_path': best}
