"""Figures of an evaluation (matplotlib, Agg backend, PNG).

* ``trajectories_<set>.png``: the workspace, the waypoint regions and the initial (green)
  and final (blue) trajectories of the ATSP-best cycle, for the goals at the centres and
  for the disturbed goals (the paper's Fig. 1a / 1b);
* ``field_waypoint_<id>.png``: streamlines and speed of one waypoint's field toward the
  goal where its dense safety check found the smallest inward speed, that point marked;
* ``costs_<set>.png``: transition-cost heatmaps (initial, final, RRT*, V*) and the
  ratios to V*;
* ``training_curves.png``: cost per optimiser iteration per waypoint, when the manifest
  holds an optimiser history.

matplotlib is imported only when a figure is made, with the non-interactive Agg backend;
importing this module does not import it.
"""

import math
import os

import numpy as np

from ahpf_nav_ros.core.rollout import rollout_policy

GREEN = '#2ca02c'
BLUE = '#1f77b4'
DPI = 130


def _pyplot():
    import matplotlib

    matplotlib.use('Agg', force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    plt = _pyplot()
    tmp = path + '.tmp.png'
    fig.savefig(tmp, dpi=DPI, bbox_inches='tight')
    plt.close(fig)
    os.replace(tmp, path)


def _draw_workspace(ax, workspace, label_regions=True):
    """Boundary, obstacles (grey), inflated free space (dashed) and regions."""
    from matplotlib.patches import Polygon as MplPolygon
    from matplotlib.patches import Rectangle

    outer = np.asarray(workspace.boundary.exterior.coords)
    ax.add_patch(MplPolygon(outer, closed=True, facecolor='white', edgecolor='black', lw=1.2,
                            zorder=0))
    for obs in workspace.obstacles:
        ax.add_patch(MplPolygon(np.asarray(obs.exterior.coords), closed=True,
                                facecolor='0.55', edgecolor='black', lw=0.8, zorder=3))
    if workspace.robot_radius > 0:
        for ring in workspace.rings():
            closed = np.vstack([ring, ring[:1]])
            ax.plot(closed[:, 0], closed[:, 1], ls='--', color='0.35', lw=0.7, zorder=3)
    for wp in workspace.waypoints:
        ax.add_patch(Rectangle(wp.lower, wp.size[0], wp.size[1], facecolor='#ffdd88',
                               edgecolor='#b07000', lw=0.9, alpha=0.6, zorder=3.5))
        if label_regions:
            ax.annotate(str(wp.id), wp.upper, xytext=(3, 3), textcoords='offset points',
                        fontsize=10, fontweight='bold', color='#804000', zorder=6)
    xmin, ymin, xmax, ymax = workspace.boundary.bounds
    pad = 0.03 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect('equal')
    ax.set_xlabel('x (m)')
    ax.set_ylabel('y (m)')


def _leg_paths(evaluation, points, cycle):
    """Recorded initial and final trajectories of every leg of a cycle (ids)."""
    ps = evaluation.policy_set
    legs = []
    for a, b in zip(cycle, cycle[1:] + cycle[:1]):
        start = np.asarray(points[a], dtype=float)[None, :]
        goal = np.asarray(points[b], dtype=float)
        out = {'from': a, 'to': b}
        for kind, policy in (('initial', evaluation.initial[b]), ('final', ps.policy(b))):
            res = rollout_policy(policy, ps.workspace, start, goal, evaluation.config,
                                 record=True)
            out[kind] = (res.paths[0], float(res.cost[0]), int(res.status[0]))
        legs.append(out)
    return legs


def trajectories_figure(evaluation, set_name, path):
    """The best cycle's initial (green) and final (blue) trajectories (Fig. 1a / 1b).

    Returns
    -------
    str
        Caption.
    """
    plt = _pyplot()
    res = evaluation.results
    s = res['sets'][set_name]
    ids = res['workspace']['ids']
    points = {int(k): v for k, v in s['points'].items()}
    cycle = s['atsp']['final']['cycle']
    legs = _leg_paths(evaluation, points, cycle)
    fig, ax = plt.subplots(figsize=(6.2, 6.2))
    _draw_workspace(ax, evaluation.policy_set.workspace)
    totals = {'initial': 0.0, 'final': 0.0}
    for leg in legs:
        for kind, color, lw, z in (('initial', GREEN, 3.2, 4), ('final', BLUE, 1.6, 5)):
            p, cost, _ = leg[kind]
            totals[kind] += cost
            ax.plot(p[:, 0], p[:, 1], color=color, lw=lw, zorder=z, solid_capstyle='round')
            k = len(p) // 2
            if k + 1 < len(p):
                ax.annotate('', xy=p[k + 1], xytext=p[k], zorder=z,
                            arrowprops={'arrowstyle': '-|>', 'color': color, 'lw': lw * 0.6})
    pts = np.array([points[w] for w in ids])
    ax.plot(pts[:, 0], pts[:, 1], 'k.', ms=7, zorder=7)
    ax.plot([], [], color=GREEN, lw=3.2, label=f'initial policies, cycle {totals["initial"]:.2f}')
    ax.plot([], [], color=BLUE, lw=1.6, label=f'final policies, cycle {totals["final"]:.2f}')
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.1), ncol=1, fontsize=9,
              frameon=False)
    what = 'without' if set_name == 'centres' else 'with'
    order = ' → '.join(map(str, cycle + cycle[:1]))
    ax.set_title(f'ATSP cycle {order}, {what} goal disturbance', fontsize=10)
    _save(fig, path)
    return (f'Initial (green) and final (blue) trajectories of the ATSP-best cycle '
            f'{order}, {s["title"]} (paper Fig. {s["tables"]["figure"]}); legend: the '
            'rolled-out cycle cost.')


def _field_waypoint(res):
    """The waypoint whose dense safety check has the smallest margin."""
    entries = [s for s in res['safety']['waypoints'] if s.get('worst_point') is not None]
    if not entries:
        return None
    return min(entries, key=lambda s: s.get('worst_margin', math.inf))


def field_figure(evaluation, safety, path, grid=220):
    """Streamlines and speed of one waypoint's field, the dense check's worst point marked.

    Parameters
    ----------
    evaluation : Evaluation
    safety : dict
        The waypoint's manifest safety entry (``id``, ``worst_point``, ``worst_goal``,
        ``worst_normal``, ``worst_margin``).
    path : str
    grid : int
        Grid nodes per axis.

    Returns
    -------
    str
        Caption.
    """
    plt = _pyplot()
    from matplotlib.colors import LogNorm

    ps = evaluation.policy_set
    ws = ps.workspace
    wid = safety['id']
    goal = np.asarray(safety['worst_goal'], dtype=float)
    xmin, ymin, xmax, ymax = ws.bounds
    x = np.linspace(xmin, xmax, grid)
    y = np.linspace(ymin, ymax, grid)
    gx, gy = np.meshgrid(x, y)
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    inside = ws.contains(pts)
    u = np.full(pts.shape, np.nan)
    u[inside] = ps.policy(wid).velocity(pts[inside], goal)
    ux = np.ma.masked_invalid(u[:, 0].reshape(gx.shape))
    uy = np.ma.masked_invalid(u[:, 1].reshape(gx.shape))
    speed = np.ma.masked_invalid(np.hypot(u[:, 0], u[:, 1]).reshape(gx.shape))
    fig, ax = plt.subplots(figsize=(7.0, 6.0))
    _draw_workspace(ax, ws)
    positive = speed.compressed()[speed.compressed() > 0]
    norm = LogNorm(vmin=max(float(positive.min()), 1e-3), vmax=float(positive.max())) \
        if positive.size else None
    mesh = ax.pcolormesh(gx, gy, speed, cmap='viridis', norm=norm, shading='auto', zorder=1,
                         alpha=0.85)
    fig.colorbar(mesh, ax=ax, label='speed |u| (m/s)', shrink=0.85)
    ax.streamplot(x, y, ux, uy, color='white', density=1.6, linewidth=0.6, arrowsize=0.7,
                  zorder=2)
    wp = np.asarray(safety['worst_point'], dtype=float)
    normal = np.asarray(safety.get('worst_normal') or (0.0, 0.0), dtype=float)
    ax.plot(*goal, marker='*', color='red', ms=14, mec='black', zorder=8, ls='none',
            label=f'goal ({goal[0]:.3f}, {goal[1]:.3f})')
    ax.plot(*wp, marker='X', color='#ff3030', ms=11, mec='black', zorder=8, ls='none',
            label=f'worst point ({wp[0]:.3f}, {wp[1]:.3f}): n·u = '
                  f'{safety["worst_margin"]:+.4f} m/s')
    scale = 0.06 * max(xmax - xmin, ymax - ymin)
    if np.any(normal):
        ax.annotate('', xy=wp + scale * normal, xytext=wp, zorder=8,
                    arrowprops={'arrowstyle': '-|>', 'color': '#ff3030', 'lw': 1.5})
    ax.legend(loc='upper center', bbox_to_anchor=(0.5, -0.1), fontsize=9, frameon=False)
    ax.set_title(f'Field of waypoint {wid} toward the dense check\'s worst goal', fontsize=10)
    _save(fig, path)
    return (f'Field of waypoint {wid} (final policy) toward goal ({goal[0]:.3f}, '
            f'{goal[1]:.3f}), the goal of its dense safety check\'s smallest inward speed: '
            f'streamlines over the speed; the cross marks the worst boundary point '
            f'({wp[0]:.3f}, {wp[1]:.3f}), n·u = {safety["worst_margin"]:+.4f} m/s, the arrow '
            'its inward normal.')


def costs_figure(evaluation, set_name, path):
    """Heatmaps of the transition costs (initial, final, RRT*, V*) and ratios to V*.

    Returns
    -------
    str
        Caption.
    """
    plt = _pyplot()
    from matplotlib.colors import LogNorm, Normalize

    res = evaluation.results
    s = res['sets'][set_name]
    ids = res['workspace']['ids']
    n = len(ids)
    kinds = [k for k in ('initial', 'final', 'rrt', 'v_star') if s['costs'].get(k) is not None]
    ratio_kinds = [k for k in ('initial', 'final', 'rrt') if k in s['ratios']]
    ncol = len(kinds)
    fig, axes = plt.subplots(2, ncol, figsize=(3.2 * ncol + 1.0, 6.4), squeeze=False)
    values = np.concatenate([np.asarray(s['costs'][k], float).ravel() for k in kinds])
    values = values[np.isfinite(values) & (values > 0)]
    cnorm = LogNorm(vmin=values.min(), vmax=values.max()) if values.size else Normalize()
    ratios = np.concatenate([s['ratios'][k]['matrix'].ravel() for k in ratio_kinds])
    ratios = ratios[np.isfinite(ratios)]
    rnorm = Normalize(vmin=min(1.0, ratios.min()) if ratios.size else 1.0,
                      vmax=max(ratios.max(), 1.05) if ratios.size else 2.0)
    digits = 1 if n > 6 else 2
    fontsize = max(5, 9 - n // 3)

    def panel(ax, matrix, title, norm, cmap):
        m = np.ma.masked_invalid(np.asarray(matrix, dtype=float))
        image = ax.imshow(m, norm=norm, cmap=cmap)
        for i in range(n):
            for j in range(n):
                if i == j:
                    continue
                v = matrix[i, j]
                ax.text(j, i, f'{v:.{digits}f}' if np.isfinite(v) else 'fail', ha='center',
                        va='center', fontsize=fontsize, color='black',
                        bbox={'facecolor': 'white', 'alpha': 0.55, 'lw': 0, 'pad': 0.5})
        ax.set_xticks(range(n), [str(w) for w in ids])
        ax.set_yticks(range(n), [str(w) for w in ids])
        ax.set_xlabel('goal')
        if ax in axes[:, 0]:
            ax.set_ylabel('start')
        ax.set_title(title, fontsize=10)
        return image

    labels = {'initial': 'initial', 'final': 'final', 'rrt': 'RRT* (mean)', 'v_star': 'V*'}
    image = None
    for col, k in enumerate(kinds):
        image = panel(axes[0, col], s['costs'][k], labels[k], cnorm, 'magma_r')
    fig.colorbar(image, ax=list(axes[0]), label='cost J', shrink=0.9)
    rimage = None
    for col in range(ncol):
        ax = axes[1, col]
        if col < len(ratio_kinds):
            k = ratio_kinds[col]
            rimage = panel(ax, s['ratios'][k]['matrix'], f'{labels[k]} / V*', rnorm,
                           'RdYlGn_r')
        else:
            ax.axis('off')
    if rimage is not None:
        fig.colorbar(rimage, ax=list(axes[1]), label='cost / V*', shrink=0.9)
    fig.suptitle(f'Transition costs, {s["title"]} (row = start, column = goal)', fontsize=11)
    _save(fig, path)
    return (f'Transition-cost heatmaps, {s["title"]}: ' + ', '.join(labels[k] for k in kinds)
            + ' (top, log colour scale) and their ratios to V* (bottom).')


def training_figure(evaluation, path):
    """Cost per optimiser iteration per waypoint; None when there is no history."""
    history = evaluation.results['optimiser']['history']
    if not history:
        return None
    plt = _pyplot()
    labels = evaluation.results['optimiser'].get('labels', {})
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    longest = []
    for wid, costs in history.items():
        ax.plot(range(len(costs)), costs, marker='o', ms=3, label=f'waypoint {wid}')
        names = labels.get(wid) or [str(k) for k in range(len(costs))]
        longest = names if len(names) > len(longest) else longest
    ax.set_xticks(range(len(longest)), longest, rotation=30, ha='right', fontsize=8)
    ax.set_xlabel('evaluation (iteration)')
    ax.set_ylabel('mean evaluated cost')
    ax.set_yscale('log')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=9)
    ax.set_title(f'Training curves (method {evaluation.results["method"]})', fontsize=10)
    _save(fig, path)
    return ('Optimiser cost per iteration, per waypoint (from the manifest\'s '
            '`stats.optimiser.history`).')


def make_figures(evaluation, out_dir, log=None):
    """Write every figure into ``out_dir``.

    Parameters
    ----------
    evaluation : Evaluation
    out_dir : str
    log : callable, optional
        Progress lines (default: stderr).

    Returns
    -------
    figures : list of dict
        ``{'key', 'set', 'path', 'caption'}`` per PNG written.
    notes : list of str
        Figures that could not be made, and why.
    """
    import sys

    if log is None:
        def log(message):
            print(message, file=sys.stderr, flush=True)

    os.makedirs(out_dir, exist_ok=True)
    res = evaluation.results
    figures, notes = [], []

    def add(key, set_name, maker, *args):
        path = os.path.join(out_dir, f'{key}.png')
        caption = maker(*args, path)
        if caption is not None:
            log(f'[plots] wrote {path}')
            figures.append({'key': key, 'set': set_name, 'path': os.path.abspath(path),
                            'caption': caption})
        return caption

    for name in ('centres', 'disturbed'):
        add(f'trajectories_{name}', name, trajectories_figure, evaluation, name)
        add(f'costs_{name}', name, costs_figure, evaluation, name)
    safety = _field_waypoint(res)
    if safety is not None:
        add(f'field_waypoint_{safety["id"]}', 'field', field_figure, evaluation, safety)
    else:
        notes.append('field figure: the manifest has no safety worst point')
    if add('training_curves', 'training', training_figure, evaluation) is None:
        notes.append(f'training curves: {res["optimiser"]["note"]}, no figure')
    return figures, notes
