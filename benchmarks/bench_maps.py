"""Does every map of the suite train with the defaults? One table row per map.

For each map of :mod:`ahpf_nav_ros.core.map_suite` (no ``training:`` overrides):
free-space boundary length, holes, panels of the default basis; whether
``train_workspace`` succeeds with the defaults (a failure is recorded with its error
line, never ends the table); the worst dense safety margin and the training time per
waypoint from the manifest; cost / V* (fast marching on the same free space) mean and
worst over the transitions between waypoint centres; and how many of ``--trials``
random trajectories (starts uniform in the free space, goals uniform in a random
waypoint's region) touch a blocked cell of the map (map-based workspaces) or a raw
obstacle or the raw boundary, with the robot's radius (polygon workspaces).

    .venv/bin/python benchmarks/bench_maps.py --check              # feasibility step only
    .venv/bin/python benchmarks/bench_maps.py --maps paper,pillars --jobs 2
    .venv/bin/python benchmarks/bench_maps.py --count 20 --jobs 2 --json maps.json

Two more columns say what may make the trainer fail: ``gap m``, the narrowest gap of
the inflated free space (doors, corridors, behind shelves, between pillars), and
``wall m``, its thinnest wall or obstacle (with ``robot_radius: 0`` a 0.1 m partition is
0.1 m, thinner than the default source offset, 0.4 x 0.25 m). The JSON rows also give
the source clearance (how close a panel's source copy comes to the free space).
Progress goes to stderr, the table to stdout. ``--method initial`` trains the safe
initial policies only (the feasibility question, minutes faster); ``--vstar-resolution``
and ``--trials`` trade accuracy for time. ``--keep DIR`` keeps each map's policies in
``DIR/<map>``, so a map that trains for hours can be measured over several runs: each
reuses what the runs before it finished. Ctrl-C ends a run with one line (exit status
130) saying what was kept; no ``--json`` file is written for it.

``--waypoints 1,2`` trains (or reuses from ``--keep``) those waypoints only and judges
what depends on them alone: the transitions into them (each column of the cost matrix
is its goal's policy's), and of the ``--trials`` random pairs those whose goal lies in
their regions (the pairs are drawn for the whole map first, so they are the same pairs
as in a whole run). The JSON row gives cost / V* per goal waypoint (``mean``, ``worst``,
``n``) and the trajectories per goal waypoint, so parts measured in different sittings
add up to the whole map's row:

    .venv/bin/python benchmarks/bench_maps.py --maps gen-04 --waypoints 1,2 --jobs 2

``--combine A.json B.json ...`` puts the parts in those files together into each map's
row, as a whole run would give it (the cost / V* mean weighted by each column's count),
and trains nothing.
"""

import argparse
import contextlib
import math
import os
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np
import shapely

from ahpf_nav_ros.cli.common import parse_ids
from ahpf_nav_ros.core import map_suite, pipeline
from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.costs import transition_costs
from ahpf_nav_ros.core.rollout import LEFT_WORKSPACE, TIMED_OUT, policy_field, rollout
from ahpf_nav_ros.evaluation.baselines import v_star_matrix
from ahpf_nav_ros.evaluation.cycles import ratio_stats
from ahpf_nav_ros.evaluation.results import write_json

COLUMNS = [('map', 10, 's'), ('kind', 7, 's'), ('size m', 9, 's'), ('r m', 4, '.2f'),
           ('bound m', 7, '.1f'), ('holes', 5, 'd'), ('panels', 6, 'd'),
           ('feasible', 8, 's'), ('margin', 7, '+.4f'), ('s/wp', 6, '.1f'),
           ('c/V* mean', 9, '.2f'), ('worst', 6, '.2f'), ('left', 9, 's'),
           ('gap m', 5, '.2f'), ('wall m', 6, '.2f')]


#: Fixed RK4 steps of the judged trajectories, m and s (the numpy reference's defaults:
#: the trainer's adaptive steps may be 0.25 m long, too coarse to judge a touch).
JUDGE_STEP = 0.02
JUDGE_DT = 0.05


def log(message):
    print(message, file=sys.stderr, flush=True)


def counted(count, noun):
    """``'1 part'``, ``'2 parts'``: a count and its noun (plural with an ``s``)."""
    return f'{count} {noun}{"" if count == 1 else "s"}'


def interrupted_message(args, rows):
    """The line Ctrl-C ends a run with: what was measured and what a rerun reuses.

    Parameters
    ----------
    args : argparse.Namespace
        The run's arguments (``keep`` and ``json`` are read).
    rows : list of dict
        The rows finished before the interrupt.

    Returns
    -------
    str
        One line; no JSON is written for an interrupted run.
    """
    done = f'{counted(len(rows), "map")} finished'
    if args.keep:
        kept = (f'the waypoints finished, and the rounds finished of any in training, are kept '
                f'in {args.keep}: the same command resumes them')
    else:
        kept = 'nothing is kept (no --keep)'
    json_note = f', {args.json} not written' if args.json else ''
    return f'bench_maps.py: interrupted ({done}{json_note}); {kept}'


def narrowest_features(workspace, spacing=0.02, reach=1.0):
    """Narrowest gap and thinnest wall of the inflated free space, metres.

    Points ``spacing`` apart along every boundary ring are paired when closer than
    ``reach`` and far apart along the boundary (another ring, or more than 1.5 times
    their distance along the same ring, which leaves out corners); a pair whose
    midpoint is free spans a gap (a door, a corridor, behind a shelf), one whose
    midpoint is blocked spans a wall or an obstacle.

    Returns
    -------
    gap, wall : float
        The smallest of each (inf when there is none within ``reach``).
    """
    from scipy.spatial import cKDTree

    free = workspace.free_space
    points, ring_of, arc, ring_len = [], [], [], []
    for k, ring in enumerate([free.exterior] + list(free.interiors)):
        s = np.arange(0.0, ring.length, spacing)
        points.append(shapely.get_coordinates(shapely.line_interpolate_point(ring, s)))
        ring_of.append(np.full(len(s), k))
        arc.append(s)
        ring_len.append(np.full(len(s), ring.length))
    points, ring_of = np.vstack(points), np.concatenate(ring_of)
    arc, ring_len = np.concatenate(arc), np.concatenate(ring_len)
    pairs = cKDTree(points).query_pairs(reach, output_type='ndarray')
    if not len(pairs):
        return math.inf, math.inf
    i, j = pairs[:, 0], pairs[:, 1]
    dist = np.hypot(*(points[i] - points[j]).T)
    along = np.abs(arc[i] - arc[j])
    along = np.minimum(along, ring_len[i] - along)
    apart = (ring_of[i] != ring_of[j]) | (along > 1.5 * dist + 2 * spacing)
    mid = 0.5 * (points[i] + points[j])
    inside = shapely.contains_xy(free, mid[:, 0], mid[:, 1])
    gaps, walls = dist[apart & inside], dist[apart & ~inside]
    return (float(gaps.min()) if len(gaps) else math.inf,
            float(walls.min()) if len(walls) else math.inf)


def source_clearance(workspace, basis):
    """How far the basis' sources stay from the free space (m): minimum and a count.

    A source copy is meant to sit outside its own panel, inside the obstacle; behind a
    wall thinner than the offset it ends up near (or in) the free space on the far side.

    Returns
    -------
    minimum : float
        Smallest distance of a source segment from the free space.
    close : int
        Sources nearer the free space than half the offset.
    """
    src = basis.sources
    segments = shapely.linestrings(np.stack([src.starts, src.ends], axis=1))
    dist = shapely.distance(segments, workspace.free_space)
    offset = workspace.training_config.panel_offset * workspace.training_config.panel_length
    return float(dist.min()), int(np.sum(dist < offset / 2))


def uniform_in(polygon, count, rng):
    """``count`` points uniform in a shapely polygon (rejection from its bounds)."""
    xmin, ymin, xmax, ymax = polygon.bounds
    out = np.zeros((0, 2))
    while len(out) < count:
        cand = rng.uniform([xmin, ymin], [xmax, ymax], size=(2 * count, 2))
        out = np.vstack([out, cand[shapely.contains_xy(polygon, cand[:, 0], cand[:, 1])]])
    return out[:count]


def random_trajectories(entry, policy_set, trials, seed, max_time=None):
    """Roll out ``trials`` random start/goal pairs; count those touching blocked space.

    The pairs are drawn for every waypoint of the workspace; those whose goal waypoint
    has no policy in ``policy_set`` are drawn but not rolled out, so a part of a map
    (``--waypoints``) judges the same pairs as the whole map.

    Parameters
    ----------
    max_time : float, optional
        Seconds of robot time before a trajectory counts as timed out (default: the
        workspace's ``rollout_max_time``).

    Returns
    -------
    dict
        ``trials``, ``left`` (touching blocked), ``timed_out``, ``examples`` (up to five
        ``[start, goal]`` pairs that left), ``judged`` (pairs rolled out), and per
        waypoint id rolled out (string keys, as in the JSON) ``trials_by_waypoint``,
        ``left_by_waypoint`` and ``timed_out_by_waypoint``, with
        ``timed_out_examples`` (up to five ``[start, goal, id]``): a field that stalls
        trajectories shows up under its own waypoint.
    """
    ws = entry.workspace
    config = ws.training_config
    rng = np.random.default_rng(seed)
    ids = ws.waypoint_ids
    starts = uniform_in(ws.free_space, trials, rng)
    which = rng.integers(len(ids), size=trials)
    collides = entry.collision_test()
    if max_time is None:
        max_time = config.rollout_max_time
    left = timed_out = 0
    examples, stalled = [], []
    by_wp, left_by_wp, stalled_by_wp = {}, {}, {}
    for k, wid in enumerate(ids):
        rows = np.flatnonzero(which == k)
        if not len(rows):
            continue
        wp = ws.waypoint(wid)
        goals = rng.uniform(wp.lower, wp.upper, size=(len(rows), 2))
        if not policy_set.available(wid):
            continue
        # the numpy reference integrator in 2 cm steps, independent of the trainer's
        # adaptive kernel, judged on the map's cells at every step
        policy = policy_set.policy(wid)
        res = rollout(policy_field(policy, goals), starts[rows], goals,
                      ws.alpha, ws.beta, contains=lambda p: ~collides(p),
                      max_time=max_time, max_step=JUDGE_STEP,
                      max_dt=JUDGE_DT, tolerance=config.rollout_tolerance,
                      tail=policy.speed_law)
        out = np.flatnonzero(res.status == LEFT_WORKSPACE)
        left += len(out)
        late = np.flatnonzero(res.status == TIMED_OUT)
        timed_out += len(late)
        by_wp[str(wid)] = len(rows)
        left_by_wp[str(wid)] = len(out)
        stalled_by_wp[str(wid)] = len(late)
        examples += [[starts[rows[i]].tolist(), goals[i].tolist()] for i in out[:5]]
        stalled += [[starts[rows[i]].tolist(), goals[i].tolist(), wid] for i in late[:5]]
    return {'trials': trials, 'judged': sum(by_wp.values()), 'left': left,
            'timed_out': timed_out, 'examples': examples[:5], 'trials_by_waypoint': by_wp,
            'left_by_waypoint': left_by_wp, 'timed_out_by_waypoint': stalled_by_wp,
            'timed_out_examples': stalled[:5]}


def bench_config(workspace, args):
    """The workspace's training settings with ``--method`` and ``--set`` applied."""
    config = workspace.training_config
    if args.method:
        config = replace(config, method=args.method)
    if args.set:
        config = replace(config, **parse_settings(args.set))
    return config


def policy_dir(entry, args):
    """Where a map's policies are trained: ``--keep DIR/<map>``, or a temporary directory.

    A kept directory outlives the run, so a later run with the same settings reuses the
    waypoints it finished, also those of a run that was interrupted (the trainer's
    checkpoint): a large map can be measured over several sittings.
    """
    if not args.keep:
        return tempfile.TemporaryDirectory(prefix=f'bench_maps_{entry.name}_')
    out = os.path.join(args.keep, entry.name)
    os.makedirs(out, exist_ok=True)
    return contextlib.nullcontext(out)


def ratios_by_goal(ids, ratio):
    """Per goal waypoint (string keys) ``mean``, ``worst`` and ``n`` of its column's
    finite cost / V* ratios (``ratio``: (n, n), NaN where unknown); columns with none are
    left out. The whole matrix's mean is ``sum(mean * n) / sum(n)`` over the columns."""
    out = {}
    for j, wid in enumerate(ids):
        col = ratio[:, j][np.isfinite(ratio[:, j])]
        if len(col):
            out[str(wid)] = {'mean': float(col.mean()), 'worst': float(col.max()),
                             'n': int(len(col))}
    return out


def waypoint_totals(per):
    """A row's ``worst_margin``, ``s_per_waypoint`` (mean), ``s_per_waypoint_max`` and
    ``peak_memory_gb`` from per-waypoint dicts (``worst_margin`` m/s, ``time_s`` s,
    ``peak_memory_gb``; None where unknown), NaN where no waypoint has one."""
    per = list(per)
    margins = [p['worst_margin'] for p in per if p['worst_margin'] is not None]
    times = [p['time_s'] for p in per if p['time_s'] is not None]
    peaks = [p['peak_memory_gb'] for p in per if p['peak_memory_gb']]
    return {'worst_margin': min(margins) if margins else math.nan,
            's_per_waypoint': float(np.mean(times)) if times else math.nan,
            's_per_waypoint_max': float(np.max(times)) if times else math.nan,
            'peak_memory_gb': max(peaks) if peaks else math.nan}


def header():
    """The table's title line."""
    return ' '.join(f'{t:<{w}}' if t == 'map' else f'{t:>{w}}' for t, w, _ in COLUMNS)


def train_and_judge(entry, args, row, config):
    """Train with ``config`` (into :func:`policy_dir`) and fill in ``row``.

    With ``args.waypoints`` only those waypoints are trained and judged (a part).
    """
    ws = entry.workspace
    part = args.waypoints
    if part:
        # also on a row whose training fails: it is still that part's row
        row['part'] = [w for w in ws.waypoint_ids if w in part]
    with policy_dir(entry, args) as out:
        t0 = time.perf_counter()
        try:
            # the directory as loaded and verified, or with ``only`` the part trained
            policy_set = pipeline.train_workspace(ws, out, config=config, seed=args.seed,
                                                  jobs=args.jobs, only=part,
                                                  log=lambda m: log(f'  [{entry.name}] {m}'))
        except Exception as exc:  # noqa: BLE001 - any failure is a row, not a crash
            text = f'{type(exc).__name__}: {exc}'.strip().splitlines()
            row.update(feasible=False, error=text[0] if text else type(exc).__name__,
                       train_s=time.perf_counter() - t0)
            log(f'[{entry.name}] training failed: {row["error"]}')
            return
        row['train_s'] = time.perf_counter() - t0
        manifest = policy_set.manifest
    entries = manifest.get('waypoints', [])
    failed = sorted(policy_set.failed)
    passed = all(e.get('safety', {}).get('passed', False) for e in entries
                 if e['id'] not in policy_set.failed)
    row['feasible'] = bool(not failed and passed)
    if failed:
        row['error'] = f'waypoints {failed} failed: ' + '; '.join(
            str(policy_set.failed[w]) for w in failed)[:300]
    # each entry's own training time, so waypoints reused from a kept directory count
    # too; per waypoint also for --combine, to put parts together counting each once
    row['per_waypoint'] = {str(e['id']): {
        'time_s': e.get('stats', {}).get('time_s'),
        'worst_margin': e['safety']['worst_margin'] if e.get('safety') else None,
        'peak_memory_gb': e.get('stats', {}).get('peak_memory_gb'),
        'failed': e['id'] in policy_set.failed} for e in entries}
    row.update(waypoint_totals(row['per_waypoint'].values()))

    if part:
        # the columns of the waypoints trained, from every other waypoint's centre
        ids, costs, _ = transition_costs(ws, policy_set.policies, config, all_starts=True)
    else:
        ids, costs = policy_set.transition_costs('final')
    # a whole run's V* has every column, also those of failed waypoints (counted as
    # failed transitions); a part's only its own
    goals = row.get('part')
    centres = {wp.id: np.asarray(wp.center, dtype=float) for wp in ws.waypoints}
    log(f'[{entry.name}] V* by fast marching ({len(goals or ids)} goals) ...')
    v_star, _, notes = v_star_matrix(ws, ids, centres, args.vstar_resolution,
                                     args.vstar_shifts, log=log, label=entry.name,
                                     goals=goals)
    stats = ratio_stats(ids, costs, v_star)
    row.update(cost_ratio_mean=stats['mean'], cost_ratio_worst=stats['worst'],
               worst_transition=stats['worst_transition'], failed_transitions=stats['failed'],
               cost_ratio_by_goal=ratios_by_goal(ids, stats['matrix']), vstar_notes=notes)
    if policy_set.waypoint_ids:
        log(f'[{entry.name}] {args.trials} random trajectories ...')
        traj = random_trajectories(entry, policy_set, args.trials, args.seed)
        row['trajectories'] = traj
        per = ', '.join(f'{wid}: {n}/{traj["trials_by_waypoint"][wid]}'
                        for wid, n in traj['timed_out_by_waypoint'].items())
        log(f'[{entry.name}] {traj["left"]} left, {traj["timed_out"]} timed out '
            f'(per goal waypoint {per})')


def bench_map(name, args, cache):
    """One row of the table (a dict); never raises."""
    row = {'map': name}
    t0 = time.perf_counter()
    try:
        entry = map_suite.load(name, cache)
        ws = entry.workspace
        xmin, ymin, xmax, ymax = ws.boundary.bounds
        length, holes = map_suite.boundary_stats(ws)
        config = bench_config(ws, args)
        panels, basis = build_basis(ws, config)
        clearance, close = source_clearance(ws, basis)
        gap, wall = narrowest_features(ws)
        row.update(kind=entry.kind, source=entry.source, size=[xmax - xmin, ymax - ymin],
                   robot_radius=ws.robot_radius, boundary_m=length, holes=holes,
                   panels=len(panels), basis_columns=len(basis),
                   waypoints=len(ws.waypoints),
                   shortest_panel_m=float(panels.lengths.min()),
                   narrowest_gap_m=gap, thinnest_wall_m=wall,
                   source_clearance_m=clearance, sources_near_free_space=close)
    except Exception as exc:  # noqa: BLE001 - a map that does not build is a row too
        row.update(feasible=False, error=f'{type(exc).__name__}: {exc}'.splitlines()[0])
        log(f'[{name}] does not build: {row["error"]}')
        return row
    log(f'[{name}] {entry.kind}, {length:.1f} m of boundary, {holes} holes, '
        f'{len(panels)} panels, {len(ws.waypoints)} waypoints')
    unknown = sorted(set(args.waypoints or []) - set(ws.waypoint_ids))
    if unknown:
        row.update(feasible=False, error=f'--waypoints: no waypoint {unknown} in {name} '
                   f'(it has {ws.waypoint_ids})')
        log(f'[{name}] {row["error"]}')
        return row
    if args.check:
        # the trainer's feasibility step (train_policies --check), every waypoint
        check = pipeline.check_workspace(ws, config=config, jobs=args.jobs,
                                         log=lambda m: log(f'  [{name}] {m}'),
                                         waypoints=args.waypoints)
        if args.waypoints:
            row['part'] = [c['id'] for c in check]
        failed = [c for c in check if not c['feasible']]
        row['feasible'] = not failed
        margins = [c['dense_worst_margin'] for c in check if c['feasible']]
        row['worst_margin'] = min(margins) if margins and not failed else math.nan
        row['s_per_waypoint'] = float(np.mean([c['time_s'] for c in check]))
        peaks = [c['peak_memory_gb'] for c in check if c.get('peak_memory_gb')]
        row['peak_memory_gb'] = max(peaks) if peaks else math.nan
        for c in check:
            # a failure's error already starts with 'waypoint N:'
            log(f'[{name}] ' + (f'waypoint {c["id"]}: feasible, dense worst '
                                f'{c["dense_worst_margin"]:+.4f} m/s, {c["time_s"]:.1f} s'
                                if c['feasible'] else c['error']))
    else:
        try:
            train_and_judge(entry, args, row, config)
        except Exception as exc:  # noqa: BLE001 - e.g. an unreadable policy directory
            text = f'{type(exc).__name__}: {exc}'.strip().splitlines()
            row.setdefault('feasible', False)
            row['error'] = 'after training: ' + (text[0] if text else type(exc).__name__)
            log(f'[{name}] {row["error"]}')
    row['bench_s'] = time.perf_counter() - t0
    return row


#: Row keys that describe the map, not a part's training: the parts of one map must agree.
MAP_KEYS = ('kind', 'source', 'size', 'robot_radius', 'boundary_m', 'holes', 'panels',
            'basis_columns', 'waypoints', 'shortest_panel_m', 'narrowest_gap_m',
            'thinnest_wall_m', 'source_clearance_m', 'sources_near_free_space')


#: ``--json`` arguments that change a part's figures: parts combine only if these agree.
SETTING_ARGS = ('seed', 'method', 'set', 'trials', 'vstar_resolution', 'vstar_shifts')


def _judged(figures):
    """The figures of a waypoint that a run with the same settings gives again (not its
    seconds or memory, which another machine or load changes)."""
    per, ratios, *counts = figures
    return (per['worst_margin'], per['failed'], ratios, *counts)


def _part_figures(row):
    """Per waypoint id (string) of a part's row: what the map's row is made of."""
    mine = row.get('per_waypoint')
    if mine is None:
        if len(row['part']) != 1:
            raise ValueError(f'{row["map"]}: the part of waypoints {row["part"]} was judged '
                             'before rows recorded per_waypoint; judge it again with --keep '
                             '(a kept part is not trained again)')
        mine = {str(row['part'][0]): {'time_s': row.get('s_per_waypoint'),
                                      'worst_margin': row.get('worst_margin'),
                                      'peak_memory_gb': row.get('peak_memory_gb'),
                                      'failed': not row.get('feasible')}}
    traj = row['trajectories']
    return {str(w): (mine[str(w)], row['cost_ratio_by_goal'].get(str(w)),
                     traj['trials_by_waypoint'].get(str(w), 0),
                     traj['left_by_waypoint'].get(str(w), 0),
                     traj['timed_out_by_waypoint'].get(str(w), 0)) for w in row['part']}


def combine_parts(rows):
    """One map's row from the rows of its parts (``--waypoints`` runs of any sittings).

    The parts must come from the same map and settings (``settings``: the
    :data:`SETTING_ARGS` of the files they were read from, :func:`combine_files`). A part
    whose waypoints another part also holds with the same figures (judged twice, or
    trained again with the same settings; seconds and memory may differ) is used once;
    parts that share a waypoint otherwise are an error, as is a part that was not
    judged.

    Parameters
    ----------
    rows : list of dict
        Rows with ``part``, as ``--json`` writes them, all of one map.

    Returns
    -------
    dict
        A row as a whole run's: cost / V* over all columns judged (``mean`` weighted by
        each column's ``n``), the trajectories summed, the worst margin, the training
        time per waypoint and the peak memory over the waypoints, and ``part`` only if
        some waypoints are still missing. ``combined_from``: the parts used.

    Raises
    ------
    ValueError
        Naming the map and what does not fit.
    """
    name = rows[0]['map']
    for row in rows:
        if row['map'] != name:
            raise ValueError(f'parts of two maps: {name} and {row["map"]}')
        if not row.get('part'):
            raise ValueError(f'{name}: a row without "part" (a whole run) is no part')
        if 'cost_ratio_by_goal' not in row or 'trajectories' not in row:
            raise ValueError(f'{name}: the part of waypoints {row["part"]} was not judged: '
                             f'{row.get("error", "no cost ratios")}')
        for key in MAP_KEYS:
            if row.get(key) != rows[0].get(key):
                raise ValueError(f'{name}: the parts differ in {key} ({rows[0].get(key)} '
                                 f'and {row.get(key)}): not the same map')
        if row['trajectories']['trials'] != rows[0]['trajectories']['trials']:
            raise ValueError(f'{name}: the parts were judged with different --trials')
        if row.get('settings') != rows[0].get('settings'):
            raise ValueError(f'{name}: the parts were run with other settings '
                             f'({rows[0].get("settings")} and {row.get("settings")})')
    figures, used = {}, []
    # the largest parts first, so that a part judged again inside a larger one is skipped
    for row in sorted(rows, key=lambda r: -len(r['part'])):
        mine = _part_figures(row)
        shared = sorted(set(mine) & set(figures), key=int)
        if shared:
            if any(_judged(mine[w]) != _judged(figures[w]) for w in shared):
                raise ValueError(f'{name}: waypoints {", ".join(shared)} are in two parts '
                                 'with different figures (other settings or seed?)')
            if len(shared) < len(mine):
                raise ValueError(f'{name}: the parts of waypoints {row["part"]} and of '
                                 'others overlap in part only; combine parts that do not '
                                 'overlap')
            continue
        figures.update(mine)
        used.append(row)
    first = rows[0]
    out = {'map': name, **{k: first[k] for k in MAP_KEYS if k in first}}
    ids = sorted(figures, key=int)
    if len(ids) < first.get('waypoints', len(ids)):
        out['part'] = [int(w) for w in ids]
    out['combined_from'] = len(used)
    out['settings'] = first.get('settings')
    out['feasible'] = all(r.get('feasible') for r in used)
    out.update(waypoint_totals(figures[w][0] for w in ids))
    by_goal = {w: figures[w][1] for w in ids if figures[w][1]}
    n = sum(c['n'] for c in by_goal.values())
    out['cost_ratio_by_goal'] = by_goal
    out['cost_ratio_mean'] = sum(c['mean'] * c['n'] for c in by_goal.values()) / n \
        if n else math.nan
    out['cost_ratio_worst'] = max((c['worst'] for c in by_goal.values()), default=math.nan)
    # NaN is written to JSON as null
    worst_row = max(used, key=lambda r: r.get('cost_ratio_worst') or -math.inf)
    out['worst_transition'] = worst_row.get('worst_transition')
    out['failed_transitions'] = sum(r.get('failed_transitions', 0) for r in used)
    traj = {'trials': first['trajectories']['trials'],
            'trials_by_waypoint': {w: figures[w][2] for w in ids},
            'left_by_waypoint': {w: figures[w][3] for w in ids},
            'timed_out_by_waypoint': {w: figures[w][4] for w in ids},
            'examples': [e for r in used for e in r['trajectories']['examples']][:5],
            'timed_out_examples': [e for r in used
                                   for e in r['trajectories']['timed_out_examples']][:5]}
    traj['judged'] = sum(traj['trials_by_waypoint'].values())
    if 'part' not in out and traj['judged'] != traj['trials']:
        raise ValueError(f'{name}: every waypoint is in the parts, yet they judged '
                         f'{traj["judged"]} of the {traj["trials"]} random pairs')
    traj['left'] = sum(traj['left_by_waypoint'].values())
    traj['timed_out'] = sum(traj['timed_out_by_waypoint'].values())
    out['trajectories'] = traj
    errors = [r['error'] for r in used if r.get('error')]
    if errors:
        out['error'] = '; '.join(errors)
    return out


def combine_files(paths):
    """Per map, in the order first met, :func:`combine_parts` of the rows in ``paths``."""
    import json

    groups = {}
    for path in paths:
        with open(path, encoding='utf-8') as stream:
            data = json.load(stream)
        args = data.get('args', {})
        for row in data['rows']:
            row = dict(row, settings={k: args.get(k) for k in SETTING_ARGS})
            groups.setdefault(row['map'], []).append(row)
    return [combine_parts(group) for group in groups.values()]


def _cell(row, key, fmt):
    value = row.get(key)
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    return format(value, fmt)


def format_row(row):
    size = row.get('size')
    traj = row.get('trajectories')
    feasible = row.get('feasible')
    cells = {
        'map': row['map'], 'kind': row.get('kind', '-'),
        'size m': f'{size[0]:.1f}x{size[1]:.1f}' if size else '-',
        'feasible': '-' if feasible is None else ('yes' if feasible else 'NO'),
        'left': f'{traj["left"]}/{traj.get("judged", traj["trials"])}' if traj else '-',
    }
    keys = {'r m': 'robot_radius', 'bound m': 'boundary_m', 'holes': 'holes',
            'panels': 'panels', 'margin': 'worst_margin', 's/wp': 's_per_waypoint',
            'c/V* mean': 'cost_ratio_mean', 'worst': 'cost_ratio_worst',
            'gap m': 'narrowest_gap_m', 'wall m': 'thinnest_wall_m'}
    out = []
    for title, width, fmt in COLUMNS:
        text = cells[title] if title in cells else _cell(row, keys[title], fmt)
        out.append(f'{text:>{width}}' if title != 'map' else f'{text:<{width}}')
    line = ' '.join(out)
    if row.get('part'):
        line += f'  only waypoints {",".join(map(str, row["part"]))}'
    if row.get('error'):
        line += f'  {row["error"][:160]}'
    return line


def parse_settings(items):
    """``KEY=VALUE`` training overrides, typed and checked like a ``training:`` mapping."""
    import yaml

    from ahpf_nav_ros.core.config import TrainingConfig

    values = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep:
            raise SystemExit(f'--set expects KEY=VALUE, got {item!r}')
        values[key.strip()] = yaml.safe_load(value)
    checked = TrainingConfig.from_dict(values, key='--set')
    return {k: getattr(checked, k) for k in values}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--maps', help='comma-separated suite names (default: the fixed '
                        'maps and gen-00 .. gen-{count-1}; "ci" for the CI subset)')
    parser.add_argument('--count', type=int, default=map_suite.DEFAULT_COUNT,
                        help='generated maps in the default list (default %(default)s)')
    parser.add_argument('--check', action='store_true',
                        help='only build every workspace and basis and run the trainer\'s '
                        'feasibility step (train_policies --check), no training')
    parser.add_argument('--jobs', type=int, default=1, help='training processes')
    parser.add_argument('--seed', type=int, default=0, help='training and sampling seed')
    parser.add_argument('--method', choices=('qp', 'pgd', 'initial'),
                        help='override the default optimiser (e.g. initial: safe initial '
                        'policies only)')
    parser.add_argument('--trials', type=int, default=1000,
                        help='random start/goal pairs per map (default %(default)s)')
    parser.add_argument('--vstar-resolution', type=float, default=0.05,
                        help='coarse fast-marching grid for V*, m (default %(default)s)')
    parser.add_argument('--vstar-shifts', type=int, default=2,
                        help='shifted grids per resolution for V* (default %(default)s)')
    parser.add_argument('--cache', help='directory for the generated Nav2 maps '
                        '(default: a temporary one)')
    parser.add_argument('--json', help='write the rows to this file')
    parser.add_argument('--keep', metavar='DIR',
                        help='train each map into DIR/<map> and keep it: a later run with '
                        'the same settings reuses the waypoints finished there, also by an '
                        'interrupted run (default: a temporary directory per map)')
    parser.add_argument('--waypoints', type=parse_ids, metavar='IDS',
                        help='comma-separated waypoint ids: train (or reuse from --keep) and '
                        'judge these only, the columns of the cost matrix they are the goals '
                        'of (one map at a time)')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='a training setting for every map (repeatable), e.g. '
                        '--set circulation=true')
    parser.add_argument('--combine', nargs='+', metavar='JSON',
                        help='put the parts (--waypoints rows) in these --json files '
                        'together, one row per map, and train nothing')
    args = parser.parse_args(argv)
    if args.combine:
        try:
            rows = combine_files(args.combine)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f'bench_maps.py --combine: {exc}', file=sys.stderr)
            return 2
        print(header())
        for row in rows:
            print(format_row(row) + f'  ({counted(row["combined_from"], "part")})')
        if args.json:
            write_json({'args': vars(args), 'rows': rows}, args.json)
        return 0
    if args.maps == 'ci':
        names = list(map_suite.CI)
    elif args.maps:
        names = [n.strip() for n in args.maps.split(',') if n.strip()]
    else:
        names = map_suite.names(args.count)
    if args.waypoints and len(names) != 1:
        parser.error('--waypoints needs exactly one map in --maps')
    with tempfile.TemporaryDirectory(prefix='bench_maps_') as tmp:
        cache = args.cache or tmp
        print(header(), flush=True)
        rows = []
        try:
            for k, name in enumerate(names):
                log(f'--- {name} ({k + 1}/{len(names)})')
                row = bench_map(name, args, cache)
                rows.append(row)
                print(format_row(row), flush=True)
        except KeyboardInterrupt:
            log(interrupted_message(args, rows))
            return 130
    if not args.check:
        judged = [r for r in rows if r.get('feasible') is not None]
        ok = sum(bool(r.get('feasible')) for r in judged)
        print(f'feasible with the defaults: {ok} of {len(judged)}')
    if args.json:
        write_json({'args': vars(args), 'rows': rows}, args.json)
        log(f'wrote {os.path.abspath(args.json)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
