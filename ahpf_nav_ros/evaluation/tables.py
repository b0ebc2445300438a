"""Pure table building for ``evaluate_policies``: cycles, ratios to V*, the paper's numbers.

Nothing here runs a rollout, a planner or fast marching: every function takes matrices
(row = start waypoint, column = goal waypoint, NaN on the diagonal and where a transition
failed) and returns plain numbers, lists and strings. The console layout of every table
lives here too (the markdown layout is in :mod:`ahpf_nav_ros.evaluation.report`).

The paper's published numbers (Tables I-VI of "Reinforcement Learning-Based Optimal
Multiple Waypoint Navigation", Section V) are hard-coded as reference data. They belong to
the paper's synthetic workspace only; :func:`is_paper_workspace` decides whether a
workspace is that one (same waypoint ids and centres, same cost weights — the obstacle
geometry in ``config/paper_workspace.yaml`` is our reconstruction of the paper's figure).
"""

import math

import numpy as np

from ahpf_nav_ros.core import tsp

NAN = math.nan

#: Waypoint centres of the paper's synthetic workspace (Table I headings), metres.
PAPER_CENTRES = {1: (4.0, 1.0), 2: (1.0, 1.0), 3: (1.0, 4.0), 4: (4.0, 4.0)}

#: Cost weights used in all of the paper's simulations.
PAPER_ALPHA = PAPER_BETA = 0.5


def _m(rows):
    return np.array([[NAN if v is None else float(v) for v in row] for row in rows])


# The paper's published numbers, row = start, column = goal, waypoint order 1..4.
_TABLE_I = (  # initial, final
    _m([[None, 7.25, 100.68, 7.65], [7.94, None, 153.51, 19.28],
        [31.31, 40.20, None, 9.71], [9.25, 22.13, 22.73, None]]),
    _m([[None, 6.38, 63.36, 6.07], [5.64, None, 112.91, 9.99],
        [12.94, 26.89, None, 5.97], [5.83, 13.22, 21.06, None]]))
_TABLE_III = (
    _m([[None, 9.04, 117.47, 6.49], [11.18, None, 283.69, 21.55],
        [47.61, 63.78, None, 11.89], [9.37, 27.0, 29.62, None]]),
    _m([[None, 8.19, 77.01, 5.41], [6.81, None, 195.0, 10.90],
        [15.44, 41.87, None, 7.03], [5.62, 15.83, 28.83, None]]))
_TABLE_V = (  # RRT* mean, std over 50 trials of 700 vertices
    _m([[None, 20.0, 40.0, 20.0], [22.3, None, 27.2, 44.94],
        [41.41, 26.63, None, 20.0], [18.23, 42.03, 18.49, None]]),
    _m([[None, 10.56, 22.35, 12.59], [14.83, None, 20.36, 28.76],
        [30.0, 15.70, None, 17.47], [9.44, 21.10, 9.0, None]]))
_TABLE_VI = (
    _m([[None, 23.75, 47.59, 17.70], [28.40, None, 32.41, 48.43],
        [48.96, 33.74, None, 23.18], [15.76, 45.74, 21.94, None]]),
    _m([[None, 14.08, 30.33, 11.29], [20.42, None, 14.85, 24.0],
        [30.53, 19.39, None, 16.27], [8.30, 23.75, 11.99, None]]))
# Cycle tables: (cycle as printed in the paper, initial, final, decrease %, RRT*).
_TABLE_II = [
    ((4, 3, 1, 2), 80.57, 50.37, 37.48, 124.84),
    ((4, 3, 2, 1), 78.52, 59.66, 24.02, 87.42),
    ((3, 4, 2, 1), 140.47, 88.19, 37.22, 124.33),
    ((1, 3, 2, 4), 169.41, 106.08, 37.38, 129.8),
    ((4, 1, 2, 3), 179.72, 131.09, 27.06, 85.43),
    ((2, 3, 1, 4), 214.60, 145.13, 32.37, 130.64),
]
_TABLE_IV = [
    ((4, 3, 1, 2), 107.82, 63.39, 41.21, 143.08),
    ((4, 3, 2, 1), 111.07, 82.92, 25.34, 101.78),
    ((3, 4, 2, 1), 167.54, 106.68, 36.33, 144.91),
    ((1, 3, 2, 4), 212.17, 135.40, 36.18, 145.52),
    ((4, 1, 2, 3), 313.99, 215.83, 31.26, 95.1),
    ((2, 3, 1, 4), 364.80, 231.68, 36.49, 144.81),
]

#: The paper's published numbers per goal set, keyed like the evaluator's sets.
PAPER = {
    'centres': {
        'cost_table': 'Table I', 'cycle_table': 'Table II', 'rrt_table': 'Table V',
        'initial': _TABLE_I[0], 'final': _TABLE_I[1],
        'rrt_mean': _TABLE_V[0], 'rrt_std': _TABLE_V[1], 'cycles': _TABLE_II,
        # Section V: "initial route (2 3 1 4) ... 214.6 ... ATSP ... (4 3 1 2) ... 50.37,
        # leading to a 76.64% decrease of the total cost".
        'headline': {'initial_route': (2, 3, 1, 4), 'initial_route_initial': 214.60,
                     'initial_route_final': 145.13, 'atsp_cycle': (4, 3, 1, 2),
                     'atsp_final': 50.37, 'decrease_pct': 76.64},
    },
    'disturbed': {
        'cost_table': 'Table III', 'cycle_table': 'Table IV', 'rrt_table': 'Table VI',
        'initial': _TABLE_III[0], 'final': _TABLE_III[1],
        'rrt_mean': _TABLE_VI[0], 'rrt_std': _TABLE_VI[1], 'cycles': _TABLE_IV,
        'headline': None,
    },
}

#: Table and figure numbers of the paper that each goal set is the analogue of.
SET_TABLES = {
    'centres': {'costs': 'Table I', 'cycles': 'Table II', 'rrt': 'Table V', 'figure': '1a'},
    'disturbed': {'costs': 'Table III', 'cycles': 'Table IV', 'rrt': 'Table VI',
                  'figure': '1b'},
}

#: Largest number of waypoints for which every directed Hamiltonian cycle is listed
#: (24 cycles at five; the 120 of six waypoints would fill pages of the report).
ENUMERATE_MAX_N = 5

COST_KINDS = ('initial', 'final', 'rrt')
KIND_LABELS = {'initial': 'initial', 'final': 'final', 'rrt': 'RRT*', 'v_star': 'V*',
               'paper_initial': 'paper initial', 'paper_final': 'paper final',
               'paper_rrt': 'paper RRT*'}


# --------------------------------------------------------------------------- helpers


def is_paper_workspace(workspace):
    """Whether ``workspace`` is the paper's synthetic workspace (ids, centres, weights).

    Parameters
    ----------
    workspace : Workspace

    Returns
    -------
    bool
    """
    if workspace.waypoint_ids != list(PAPER_CENTRES):
        return False
    if not (math.isclose(workspace.alpha, PAPER_ALPHA)
            and math.isclose(workspace.beta, PAPER_BETA)):
        return False
    return all(np.allclose(workspace.waypoint(w).center, c, atol=1e-9)
               for w, c in PAPER_CENTRES.items())


def decrease_pct(initial, final):
    """Percentage decrease ``100 (initial - final) / initial`` (NaN if undefined)."""
    initial, final = float(initial), float(final)
    if not (math.isfinite(initial) and math.isfinite(final)) or initial == 0:
        return NAN
    return 100.0 * (initial - final) / initial


def off_diagonal(n):
    """Every ordered pair ``(i, j)``, ``i != j``, row-major."""
    return [(i, j) for i in range(n) for j in range(n) if i != j]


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


# --------------------------------------------------------------------------- tables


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


def paper_cycle_rows(set_name, first=1):
    """The paper's cycle table for a set, each cycle also rotated to start at ``first``.

    Returns
    -------
    list of dict
        ``{'cycle': [ids from first], 'printed': [ids as in the paper], 'initial',
        'final', 'decrease_pct', 'rrt'}`` in the paper's row order.
    """
    return [{'cycle': list(canonical_cycle(printed, first)), 'printed': list(printed),
             'initial': ini, 'final': fin, 'decrease_pct': dec, 'rrt': rrt}
            for printed, ini, fin, dec, rrt in PAPER[set_name]['cycles']]


# --------------------------------------------------------------------------- text


def fnum(value, digits=2, width=0, missing='fail'):
    """A number, or ``missing`` for NaN / None, right-aligned to ``width``."""
    if value is None or not math.isfinite(float(value)):
        text = missing
    else:
        text = f'{float(value):.{digits}f}'
    return text.rjust(width)


def pct(value):
    """A percentage with two decimals, ``-`` when undefined."""
    if value is None or not math.isfinite(float(value)):
        return '-'
    return f'{float(value):.2f}%'


def text_table(headers, rows, title=None):
    """A plain-text table: first column left-aligned, the rest right-aligned.

    Parameters
    ----------
    headers : list of str
    rows : list of list of str
    title : str, optional

    Returns
    -------
    str
    """
    cols = list(zip(*([headers] + rows))) if rows else [[h] for h in headers]
    widths = [max(len(str(c)) for c in col) for col in cols]

    def line(cells):
        first = str(cells[0]).ljust(widths[0])
        rest = [str(c).rjust(w) for c, w in zip(cells[1:], widths[1:])]
        return '  '.join([first] + rest).rstrip()

    out = [title] if title else []
    out.append(line(headers))
    out.extend(line(r) for r in rows)
    return '\n'.join(out)


def pair_matrix_text(ids, a, b, title, digits=2, b_missing='fail'):
    """A matrix printed ``a (b)`` per cell, the paper's style; rows = start.

    ``b_missing`` stands for a NaN in ``b`` (``'-'`` for an undefined deviation).
    """
    rows = []
    for i, wid in enumerate(ids):
        cells = [str(wid)]
        for j in range(len(ids)):
            if i == j:
                cells.append('-')
            elif b is None:
                cells.append(fnum(a[i, j], digits))
            else:
                cells.append(f'{fnum(a[i, j], digits)} '
                             f'({fnum(b[i, j], digits, missing=b_missing)})')
        rows.append(cells)
    return text_table(['start\\goal'] + [str(w) for w in ids], rows, title)


def transition_rows(result_set, ids, digits=3):
    """Per transition: our costs, V*, ratios, RRT* and (if any) the paper's numbers.

    Returns
    -------
    headers : list of str
    rows : list of list of str
    """
    costs = result_set['costs']
    ratios = result_set['ratios']
    rrt = result_set.get('rrt')
    paper = result_set.get('paper')
    headers = ['i->j', 'initial', 'final', 'V*', 'init/V*', 'final/V*']
    if rrt is not None:
        headers += ['RRT* mean (std)', 'RRT*/V*']
    if paper is not None:
        headers += ['paper init', 'paper final', 'paper RRT* (std)']
    rows = []
    for i, j in off_diagonal(len(ids)):
        row = [f'{ids[i]}->{ids[j]}', fnum(costs['initial'][i, j], digits),
               fnum(costs['final'][i, j], digits), fnum(costs['v_star'][i, j], digits),
               fnum(ratios['initial']['matrix'][i, j], 3),
               fnum(ratios['final']['matrix'][i, j], 3)]
        if rrt is not None:
            std = fnum(rrt['std'][i, j], digits, missing='-')
            row += [f'{fnum(rrt["mean"][i, j], digits)} ({std})',
                    fnum(ratios['rrt']['matrix'][i, j], 3)]
        if paper is not None:
            row += [fnum(paper['initial'][i, j]), fnum(paper['final'][i, j]),
                    f'{fnum(paper["rrt_mean"][i, j])} ({fnum(paper["rrt_std"][i, j])})']
        rows.append(row)
    return headers, rows


def ratio_summary_rows(result_set):
    """Rows ``kind, mean, worst (transition), failed`` of the ratios to V*."""
    rows = []
    for kind, stats in result_set['ratios'].items():
        where = stats['worst_transition']
        where = f' ({where[0]}->{where[1]})' if where else ''
        label = KIND_LABELS.get(kind, kind)
        if kind.startswith('paper_'):
            label += ' / our V*'
        rows.append([label, fnum(stats['mean'], 3), fnum(stats['worst'], 3) + where,
                     str(stats['n']), str(stats['failed'])])
    return ['cost / V*', 'mean', 'worst (i->j)', 'n', 'failed'], rows


def cycle_rows(result_set):
    """Rows of the cycle table with the paper's numbers beside ours where they exist."""
    table = result_set['cycles']
    have_rrt = result_set.get('rrt') is not None
    paper = result_set.get('paper')
    paper_rows = None
    if paper is not None:
        paper_rows = {tuple(r['cycle']): r for r in paper['cycles']}
    headers = ['cycle'] + (['listed as'] if table['kind'] == 'selected' else [])
    headers += ['initial', 'final', 'decrease']
    if have_rrt:
        headers.append('RRT*')
    headers += ['V*', 'final/V*']
    if paper_rows is not None:
        headers += ['paper cycle', 'paper init', 'paper final', 'paper decr.', 'paper RRT*']
    rows = []
    for row in table['rows']:
        s = row['sums']
        cells = [cycle_label(row['cycle'])]
        if table['kind'] == 'selected':
            cells.append(row['label'])
        cells += [fnum(s['initial']), fnum(s['final']), pct(row['decrease_pct'])]
        if have_rrt:
            cells.append(fnum(s.get('rrt')))
        ratio = s['final'] / s['v_star'] if s.get('v_star') else NAN
        cells += [fnum(s.get('v_star')), fnum(ratio, 3)]
        if paper_rows is not None:
            ref = paper_rows.get(tuple(row['cycle']))
            if ref is None:
                cells += ['-'] * 5
            else:
                cells += [cycle_label(ref['printed']), fnum(ref['initial']),
                          fnum(ref['final']), pct(ref['decrease_pct']), fnum(ref['rrt'])]
        rows.append(cells)
    return headers, rows


def training_text(training):
    """One line on the training time: per-waypoint sum, and the last run's wall-clock."""
    n = len(training['per_waypoint'])
    text = f'{fnum(training.get("per_waypoint_sum_s"), 1)} s summed over the {n} waypoints'
    reused = training.get('reused') or []
    if len(reused) == n:
        text += ' (the last train_policies run reused every waypoint)'
    elif training.get('train_s') is not None:
        text += (f', {fnum(training["train_s"], 1)} s wall-clock with '
                 f'{training.get("jobs")} job(s)')
        if reused:
            text += f' (waypoints {reused} reused from an earlier run)'
    return text


def coord_text(p):
    """A point as ``(x, y)``, millimetre precision, trailing zeros dropped."""
    def short(v):
        return f'{float(v):.3f}'.rstrip('0').rstrip('.')

    return f'({short(p[0])}, {short(p[1])})'


def set_text(res, set_name):
    """The console tables of one goal set (see :func:`results_text`)."""
    s = res['sets'][set_name]
    ids = res['workspace']['ids']
    t = s['tables']
    paper = s['paper']
    costs = s['costs']
    out = [f'======== {s["title"]}: analogue of {t["costs"]}, {t["cycles"]}, {t["rrt"]} '
           '========',
           'points: ' + ', '.join(f'{w} {coord_text(s["points"][w])}' for w in ids)
           + f' ({s["points_source"]})', '']
    out.append(pair_matrix_text(ids, costs['initial'], costs['final'],
                                f'{t["costs"]} analogue: transition costs, initial (final):',
                                digits=3))
    if paper:
        out += ['', pair_matrix_text(ids, paper['initial'], paper['final'],
                                     f'paper {t["costs"]} (published): initial (final):')]
    out += ['', pair_matrix_text(
        ids, costs['v_star'], None, f'V* (fast marching, h = '
        f'{res["options"]["vstar_resolution"]:g} m refined to h/2):', digits=3)]
    change = np.asarray(s['v_star_rel_change'], dtype=float)
    if np.isfinite(change).any():
        out.append(f'V* relative change h -> h/2: max {np.nanmax(change):.2e}')
    headers, rows = transition_rows(s, ids)
    out += ['', text_table(headers, rows, 'every transition (costs, V*, ratios):')]
    headers, rows = ratio_summary_rows(s)
    note = ' (paper numbers / our V*: indicative, our map is a reconstruction)' \
        if paper else ''
    out += ['', text_table(headers, rows, 'ratio to V* over the transitions' + note + ':')]
    headers, rows = cycle_rows(s)
    kind = 'every directed Hamiltonian cycle' if s['cycles']['kind'] == 'all' else \
        'ATSP-best and file-order cycles'
    out += ['', text_table(headers, rows, f'{t["cycles"]} analogue: cycle sums ({kind}, '
                                          'decrease = 100 (initial - final) / initial):')]
    if paper and paper.get('headline'):
        h = paper['headline']
        out.append(f'paper headline: {cycle_label(h["initial_route"])} initial '
                   f'{h["initial_route_initial"]:.2f} -> ATSP {cycle_label(h["atsp_cycle"])} '
                   f'final {h["atsp_final"]:.2f}, "{h["decrease_pct"]:.2f}% decrease" (its own '
                   f'numbers give {paper["headline_recomputed_pct"]:.2f}%)')
    out.append('')
    for kind_name, a in s['atsp'].items():
        bp = a['best_path']
        out.append(f'ATSP on {KIND_LABELS[kind_name]} costs: best cycle '
                   f'{" -> ".join(map(str, a["cycle"]))} = {fnum(a["cost"], 3)}; best open '
                   f'path {" -> ".join(map(str, bp["order"]))} = {fnum(bp["cost"], 3)}')
    final_paths = s['atsp']['final']['paths']
    if len(final_paths) > 1 and len(ids) <= 8:
        out.append('best open path from each start (final costs): ' + '; '.join(
            f'{" -> ".join(map(str, p["order"]))} = {fnum(p["cost"], 3)}'
            for p in final_paths))
    rrt = s['rrt']
    if rrt is not None:
        out += ['', pair_matrix_text(
            ids, rrt['mean'], rrt['std'],
            f'{t["rrt"]} analogue: RRT* cost, {rrt["vertices"]} vertices, {rrt["trials"]} '
            f'trials, range {rrt["range"]:g} m: mean (std):', digits=3, b_missing='-')]
        out.append(f'RRT* mean planning time per query {np.nanmean(rrt["time_mean"]):.3f} s; '
                   f'runs without a solution: {int(np.sum(rrt["failures"]))}')
        if paper:
            out += ['', pair_matrix_text(ids, paper['rrt_mean'], paper['rrt_std'],
                                         f'paper {t["rrt"]} (published): mean (std):')]
    for note_text in s['notes']:
        out.append(f'note: {note_text}')
    return '\n'.join(out)


def results_text(res):
    """Every console table of an evaluation (the output of ``evaluate_policies``).

    Parameters
    ----------
    res : dict
        From :func:`ahpf_nav_ros.evaluation.report.evaluate_directory`.

    Returns
    -------
    str
    """
    ws = res['workspace']
    out = [f'policy directory {res["policy_dir"]}: workspace {ws["name"]}, waypoints '
           f'{ws["ids"]}, alpha {ws["alpha"]:g}, beta {ws["beta"]:g}',
           f'method {res["method"]!r}: {res["method_note"]}']
    if res['paper_workspace']:
        out.append('paper workspace (same waypoint ids, centres and weights): the paper\'s '
                   'published numbers are printed beside ours; its map and cost computation '
                   'differ from ours (our obstacles are a reconstruction)')
    out.append('')
    for name in ('centres', 'disturbed'):
        out += [set_text(res, name), '']
    out.append('dense safety check (from the manifest): worst inward speed n.u, m/s')
    rows = []
    for s in res['safety']['waypoints']:
        wp, wg = s.get('worst_point') or [NAN] * 2, s.get('worst_goal') or [NAN] * 2
        rows.append([str(s['id']), f'{s.get("worst_margin", NAN):+.4f}',
                     f'({wp[0]:.3f}, {wp[1]:.3f})', f'({wg[0]:.3f}, {wg[1]:.3f})',
                     f'{s.get("n_points")} x {s.get("n_goals")}',
                     'passed' if s.get('passed') else 'FAILED',
                     'yes' if s['fell_back_to_initial'] else 'no'])
    out.append(text_table(['waypoint', 'worst n.u', 'at', 'for goal', 'points x goals',
                           'result', 'fell back'], rows))
    tr = res['training']
    out += ['', f'training (manifest): {training_text(tr)}; per waypoint: ' + ', '.join(
        f'{p["id"]}: {fnum(p["time_s"], 1)} s' for p in tr['per_waypoint'])]
    hist = res['optimiser']['history']
    if hist:
        labels = res['optimiser'].get('labels', {})
        for wid, values in hist.items():
            names = labels.get(wid) or [str(k) for k in range(len(values))]
            out.append(f'optimiser mean cost per evaluation, waypoint {wid}: ' + ', '.join(
                f'{name} {fnum(v, 3)}' for name, v in zip(names, values)))
    else:
        out.append(f'training curves: {res["optimiser"]["note"]}')
    tm = res['timings']
    line = (f'evaluation timings: V* {tm["v_star_s"]:.1f} s, disturbed rollouts '
            f'{tm["disturbed_rollouts_s"]:.1f} s')
    if tm.get('rrt_query_mean_s') is not None:
        line += f', RRT* {tm["rrt_s"]:.1f} s ({tm["rrt_query_mean_s"]:.3f} s per query)'
    line += (f', one field evaluation {tm["velocity_call_us"]:.1f} us; total '
             f'{tm["evaluation_s"]:.1f} s')
    out.append(line)
    return '\n'.join(out)
