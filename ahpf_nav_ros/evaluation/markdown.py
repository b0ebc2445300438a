"""The markdown report of an evaluation (``evaluate_policies --report``, docs/results.md)."""

import math
import os

import numpy as np

from ahpf_nav_ros.core.policy_set import atomic_write
from ahpf_nav_ros.evaluation import cycles, text


def md_table(headers, rows):
    """A GitHub markdown table; the first column left-aligned, the rest right-aligned."""
    def esc(cell):
        return str(cell).replace('|', '\\|')

    out = ['| ' + ' | '.join(esc(h) for h in headers) + ' |',
           '|' + '|'.join([':---'] + ['---:'] * (len(headers) - 1)) + '|']
    out.extend('| ' + ' | '.join(esc(c) for c in row) + ' |' for row in rows)
    return '\n'.join(out)


def _md_matrix(ids, a, b=None, digits=2, b_missing='fail'):
    rows = []
    for i, wid in enumerate(ids):
        cells = [f'**{wid}**']
        for j in range(len(ids)):
            if i == j:
                cells.append('-')
            elif b is None:
                cells.append(text.fnum(a[i, j], digits))
            else:
                second = text.fnum(b[i, j], digits, missing=b_missing)
                cells.append(f'{text.fnum(a[i, j], digits)} ({second})')
        rows.append(cells)
    return md_table(['start \\ goal'] + [str(w) for w in ids], rows)


def _fmt_cycle(cycle):
    return ' → '.join(str(w) for w in cycle)


def _md_set(res, set_name, figures):
    s = res['sets'][set_name]
    ids = res['workspace']['ids']
    t = s['tables']
    paper = s['paper']
    costs = s['costs']
    lines = [f'## {s["title"].capitalize()} (analogue of the paper\'s {t["costs"]}, '
             f'{t["cycles"]} and {t["rrt"]})', '']
    lines.append('Points: ' + ', '.join(f'{w} {text.coord_text(s["points"][w])}' for w in ids)
                 + f' — {s["points_source"]}.')
    lines.append('')
    lines += [f'### Transition costs, initial (final) — {t["costs"]} analogue', '',
              _md_matrix(ids, costs['initial'], costs['final']), '']
    if paper:
        lines += [f'Paper, {t["costs"]} (published numbers, their map and cost '
                  'computation): initial (final)', '',
                  _md_matrix(ids, paper['initial'], paper['final']), '']
    lines += [f'### V* (fast marching, refined from h = '
              f'{res["options"]["vstar_resolution"]:g} m to h/2 and extrapolated)', '',
              _md_matrix(ids, costs['v_star'], digits=3), '',
              f'Largest relative change h → h/2 (a conservative error bar): '
              f'{_nanmax(s["v_star_rel_change"]):.2e}.', '']
    headers, rows = text.transition_rows(s, ids)
    lines += ['### Every transition against V*', '', md_table(headers, rows), '']
    headers, rows = text.ratio_summary_rows(s)
    lines += ['Ratio to V* over the transitions'
              + (' (the paper\'s numbers divided by *our* V* on *our* reconstruction of '
                 'its map: indicative only)' if paper else '') + ':', '',
              md_table(headers, rows), '']
    headers, rows = text.cycle_rows(s)
    kind = ('every directed Hamiltonian cycle' if s['cycles']['kind'] == 'all'
            else 'the ATSP-best and file-order cycles')
    lines += [f'### Cycle sums — {t["cycles"]} analogue ({kind}, sorted by the final sum; '
              'decrease = 100 (initial − final) / initial)', '', md_table(headers, rows), '']
    if paper and paper.get('headline'):
        h = paper['headline']
        lines += [f'The paper\'s headline: initial route {cycles.cycle_label(h["initial_route"])}'
                  f' costs {h["initial_route_initial"]:.2f} initially, ATSP cycle '
                  f'{cycles.cycle_label(h["atsp_cycle"])} {h["atsp_final"]:.2f} finally, '
                  f'"a {h["decrease_pct"]:.2f}% decrease" (its own numbers give '
                  f'{paper["headline_recomputed_pct"]:.2f}%).', '']
    lines += ['### ATSP', '']
    rows = []
    for kind_name, a in s['atsp'].items():
        bp = a['best_path']
        rows.append([text.KIND_LABELS[kind_name] + ' costs', _fmt_cycle(a['cycle']),
                     text.fnum(a['cost'], 3), _fmt_cycle(bp['order']),
                     text.fnum(bp['cost'], 3)])
    lines += [md_table(['on', 'best cycle', 'cycle cost', 'best open path', 'path cost'],
                       rows), '']
    if s['rrt'] is not None:
        r = s['rrt']
        lines += [f'### RRT* — {t["rrt"]} analogue ({r["vertices"]} vertices, {r["trials"]} '
                  f'trials, range {r["range"]:g} m, seeds {r["seed"]}..'
                  f'{r["seed"] + r["trials"] - 1}): mean (std)', '',
                  _md_matrix(ids, r['mean'], r['std'], b_missing='-'), '',
                  f'Mean planning time per query {_nanmean(r["time_mean"]):.3f} s; '
                  f'runs without a solution: {int(np.sum(r["failures"]))}.', '']
        if paper:
            lines += [f'Paper, {t["rrt"]} (their RRT*, their cost computation): mean (std)',
                      '', _md_matrix(ids, paper['rrt_mean'], paper['rrt_std']), '']
    for fig in figures:
        if fig.get('set') == set_name:
            lines += [f'![{fig["caption"]}]({fig["link"]})', '', f'*{fig["caption"]}*', '']
    return lines


def _nanmax(a):
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else math.nan


def _nanmean(a):
    a = np.asarray(a, dtype=float)
    return float(np.nanmean(a)) if np.isfinite(a).any() else math.nan


def _summary_lines(res):
    lines = []
    for name in ('centres', 'disturbed'):
        s = res['sets'].get(name)
        if s is None:
            continue
        parts = []
        for kind in cycles.COST_KINDS:
            st = s['ratios'].get(kind)
            if st is not None:
                parts.append(f'{text.KIND_LABELS[kind]} {text.fnum(st["mean"], 3)} mean / '
                             f'{text.fnum(st["worst"], 3)} worst')
        decreases = [r['decrease_pct'] for r in s['cycles']['rows']
                     if math.isfinite(r['decrease_pct'])]
        dec = (f'; cycle decrease {min(decreases):.1f}–{max(decreases):.1f}%'
               if decreases else '')
        lines.append(f'- {s["title"].capitalize()}: cost / V* — ' + ', '.join(parts) + dec
                     + f'; ATSP cycle (final costs) {_fmt_cycle(s["atsp"]["final"]["cycle"])}'
                     f' = {text.fnum(s["atsp"]["final"]["cost"], 3)}.')
    if res['safety']['passed']:
        lines.append('- Dense safety check: passed for every waypoint.')
    else:
        lines.append('- Dense safety check: FAILED for at least one waypoint.')
    tr = res['training']
    lines.append('- Training: ' + text.training_text(tr) + '.')
    return lines


def render_markdown(res, report_path=None):
    """The markdown report of a results dict.

    Parameters
    ----------
    res : dict
        From :func:`evaluate_directory` (``res['figures']`` filled in by the caller).
    report_path : str, optional
        Where the report goes; figure links are made relative to its directory.

    Returns
    -------
    str
    """
    base = os.path.dirname(os.path.abspath(report_path)) if report_path else os.getcwd()
    figures = []
    for fig in res.get('figures', []):
        fig = dict(fig)
        fig['link'] = os.path.relpath(fig['path'], base).replace(os.sep, '/')
        figures.append(fig)
    ws = res['workspace']
    lines = [f'# Evaluation: {ws["name"]}', '',
             f'Generated {res["created"]} by `evaluate_policies` from the policy directory '
             f'trained {res.get("manifest_created")} (training method **{res["method"]}**: '
             f'{res["method_note"]}; speed law **{res["speed_law"]}**).', '']
    if res['paper_workspace']:
        lines += ['This is the paper\'s synthetic workspace (same waypoint ids, centres and '
                  'cost weights; the obstacles are our reconstruction of its Fig. 1), so the '
                  'paper\'s published numbers (Tables I–VI) are shown beside ours. They are '
                  'quoted verbatim from the paper and were computed on its own map with its '
                  'own cost computation: compare orders of magnitude and trends, and use V* '
                  '(the exact optimum on our map) as the yardstick for ours.', '']
    for reason in (res.get('unavailable') or {}).values():
        lines += [f'**Unavailable**, left out of every table: {reason}.', '']
    lines += ['Every cost is `J = ∫ α r² + β |u|² dt` with '
              f'α = {ws["alpha"]:g}, β = {ws["beta"]:g}; a transition i → j starts at point i '
              'and follows policy j to point j (row = start, column = goal). V* is the exact '
              'optimal cost (eikonal equation by fast marching); RRT* is OMPL\'s RRT* with the '
              'exact straight-segment cost.', '', '## Summary', '']
    lines += _summary_lines(res)
    lines.append('')
    for name in ('centres', 'disturbed'):
        lines += _md_set(res, name, figures)
    lines += ['## Safety (dense check, from the manifest)', '',
              'Worst inward speed n·u over the dense boundary sample and a grid of goals '
              'over each region (must be > 0).', '']
    rows = []
    for s in res['safety']['waypoints']:
        wp, wg = s.get('worst_point') or [math.nan] * 2, s.get('worst_goal') or [math.nan] * 2
        rows.append([str(s['id']), f'{s.get("worst_margin", math.nan):+.4f}',
                     f'({wp[0]:.3f}, {wp[1]:.3f})', f'({wg[0]:.3f}, {wg[1]:.3f})',
                     f'{s.get("n_points")} × {s.get("n_goals")}',
                     'passed' if s.get('passed') else 'FAILED',
                     'yes' if s['fell_back_to_initial'] else 'no'])
    lines += [md_table(['waypoint', 'worst n·u (m/s)', 'at', 'for goal', 'points × goals',
                        'result', 'fell back to initial'], rows), '']
    for fig in figures:
        if fig.get('set') == 'field':
            lines += [f'![{fig["caption"]}]({fig["link"]})', '', f'*{fig["caption"]}*', '']
    lines += ['## Training', '']
    rows = [[str(p['id']), text.fnum(p['time_s'], 1), text.fnum(p['initial_qp_s'], 2),
             text.fnum(p['optimiser_s'], 1) if p['optimiser_s'] is not None else '-',
             str(p['basis_size']), 'yes' if p['unchanged'] else 'no']
            for p in res['training']['per_waypoint']]
    lines += [md_table(['waypoint', 'total (s)', 'initial QP (s)', 'optimiser (s)',
                        'basis size', 'final == initial'], rows), '']
    hist = res['optimiser']['history']
    if hist:
        lines += ['Optimiser: mean evaluated cost over the waypoint\'s training starts and '
                  'goals, per evaluation (from the manifest; the best evaluated policy is '
                  'kept):', '']
        width = max(len(v) for v in hist.values())
        longest = max(res['optimiser']['labels'].values(), key=len)
        rows = [[str(w)] + [text.fnum(c, 3) for c in v] + [''] * (width - len(v))
                for w, v in hist.items()]
        lines += [md_table(['waypoint'] + longest, rows), '']
    else:
        lines += [f'Training curves: {res["optimiser"]["note"]}.', '']
    for fig in figures:
        if fig.get('set') == 'training':
            lines += [f'![{fig["caption"]}]({fig["link"]})', '', f'*{fig["caption"]}*', '']
    tm = res['timings']
    tr = res['training']
    rows = [['training (manifest)', text.training_text(tr)],
            ['V* (all transitions, both goal sets)', f'{tm["v_star_s"]:.1f} s'],
            ['disturbed-goal rollouts (initial + final)', f'{tm["disturbed_rollouts_s"]:.1f} s'],
            ['one field evaluation, `PolicySet.velocity`, one point',
             f'{tm["velocity_call_us"]:.1f} µs']]
    if tm.get('rrt_query_mean_s') is not None:
        rows += [['RRT*, all trials', f'{tm["rrt_s"]:.1f} s'],
                 ['RRT*, one query (mean)', f'{tm["rrt_query_mean_s"]:.3f} s']]
    rows.append(['this evaluation (numbers, before the figures)', f'{tm["evaluation_s"]:.1f} s'])
    lines += ['## Timings (this machine)', '', md_table(['what', 'time'], rows), '']
    if res['notes']:
        lines += ['## Notes', ''] + [f'- {n}' for n in res['notes']] + ['']
    lines += ['## Reproduce', '']
    cmds = res.get('commands') or []
    if cmds:
        lines += ['```sh'] + cmds + ['```', '']
    if res['paper_workspace']:
        lines += ['`scripts/make_results.sh` runs both for the paper workspace and '
                  'regenerates this report and its figures.', '']
    ver = res['versions']
    lines += ['Package versions: ' + ', '.join(f'{k} {v}' for k, v in ver.items()
                                               if v is not None) + '.']
    if res.get('git'):
        dirty = (' (`-dirty`: the working tree had uncommitted changes)'
                 if res['git'].endswith('-dirty') else '')
        lines.append(f'Source tree: git `{res["git"]}`{dirty}.')
    lines += [f'Policy directory manifest sha256 `{res["manifest_sha256"][:16]}…`, '
              f'training seed {res.get("training_seed")}, evaluation seed '
              f'{res["options"]["seed"]}.', '']
    return '\n'.join(lines)


def write_report(res, path, append=False):
    """Render the markdown report and write it atomically.

    With ``append`` and an existing ``path``, the report follows the file's text after a
    horizontal rule (the whole file is rewritten atomically).
    """
    text = render_markdown(res, path)
    if append and os.path.isfile(path):
        with open(path, encoding='utf-8') as stream:
            text = stream.read().rstrip('\n') + '\n\n---\n\n' + text
    atomic_write(path, text.encode())
