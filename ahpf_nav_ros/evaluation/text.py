"""The console layout of ``evaluate_policies``: every printed table, as text.

The numbers come from :mod:`ahpf_nav_ros.evaluation.cycles` and the evaluation results
(:func:`ahpf_nav_ros.evaluation.compute.evaluate_directory`); the markdown layout of the
same tables is in :mod:`ahpf_nav_ros.evaluation.markdown`.
"""

import math

import numpy as np

from ahpf_nav_ros.evaluation.cycles import cycle_label, off_diagonal

NAN = math.nan

KIND_LABELS = {'initial': 'initial', 'final': 'final', 'rrt': 'RRT*', 'v_star': 'V*',
               'paper_initial': 'paper initial', 'paper_final': 'paper final',
               'paper_rrt': 'paper RRT*'}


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
        From :func:`ahpf_nav_ros.evaluation.results.evaluate_directory`.

    Returns
    -------
    str
    """
    ws = res['workspace']
    out = [f'policy directory {res["policy_dir"]}: workspace {ws["name"]}, waypoints '
           f'{ws["ids"]}, alpha {ws["alpha"]:g}, beta {ws["beta"]:g}',
           f'method {res["method"]!r}: {res["method_note"]}']
    for reason in (res.get('unavailable') or {}).values():
        out.append(f'unavailable, left out of every table: {reason}')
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
