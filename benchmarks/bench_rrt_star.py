#!/usr/bin/env python3
"""RRT* (OMPL, exact segment cost) on the paper map: the protocol of Tables V-VI and more.

The 12 transitions between the 4 waypoint centres (Table V) and between the disturbed
goals of Table III (Table VI). Paper protocol: a tree of 700 vertices, 50 seeded trials,
mean (std) of the cost; then a longer time budget per query to show how the cost
approaches V*. Costs are divided by V* (fast marching, ``ahpf_nav_ros.core.optimum``)
when that module is available, else printed in absolute terms only. Prints per-query
planning times and the time to the first solution. Figures, not a test: run

    .venv/bin/python benchmarks/bench_rrt_star.py [--trials 50] [--vertices 700]
        [--long-time 5] [--long-trials 3] [--resolution 0.01] [--sets centres disturbed]
"""

import argparse
import os
import time

import numpy as np

from ahpf_nav_ros.core.path_cost import free_space_cost
from ahpf_nav_ros.core.workspace import Workspace
from ahpf_nav_ros.evaluation.rrt_star import (
    DEFAULT_RANGE, PAPER_TRIALS, PAPER_VERTICES, plan_rrt_star, rrt_star_trials)

try:
    from ahpf_nav_ros.core import optimum
except ImportError:  # written by another part of the project; absolute costs without it
    optimum = None

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_WORKSPACE = os.path.join(ROOT, 'config', 'paper_workspace.yaml')

# Table III's disturbed goals, in waypoint order 1..4.
DISTURBED = [(4.14, 1.14), (0.86, 0.86), (0.87, 4.14), (4.12, 3.89)]

# The paper's RRT* results, mean (std); NaN on the diagonal.
PAPER_TABLES = {
    'centres': ('Table V', [
        [None, (20.0, 10.56), (40.0, 22.35), (20.0, 12.59)],
        [(22.3, 14.83), None, (27.2, 20.36), (44.94, 28.76)],
        [(41.41, 30.0), (26.63, 15.70), None, (20.0, 17.47)],
        [(18.23, 9.44), (42.03, 21.10), (18.49, 9.0), None]]),
    'disturbed': ('Table VI', [
        [None, (23.75, 14.08), (47.59, 30.33), (17.70, 11.29)],
        [(28.40, 20.42), None, (32.41, 14.85), (48.43, 24.0)],
        [(48.96, 30.53), (33.74, 19.39), None, (23.18, 16.27)],
        [(15.76, 8.30), (45.74, 23.75), (21.94, 11.99), None]]),
}


def v_star_matrix(free_space, points, alpha, beta, resolution):
    """V* between every ordered pair of ``points`` (n, 2), NaN diagonal, and its error.

    Returns ``(V, change)``; ``change`` is the relative change from ``resolution`` to
    half of it where ``optimal_cost_refined`` exists (a conservative error estimate),
    else None. Both None without the optimum module.
    """
    if optimum is None:
        return None, None
    n = len(points)
    v = np.full((n, n), np.nan)
    change = np.full((n, n), np.nan) if hasattr(optimum, 'optimal_cost_refined') else None
    for j in range(n):
        starts = np.array([points[i] for i in range(n) if i != j])
        rows = [i for i in range(n) if i != j]
        if change is not None:
            val, rel = optimum.optimal_cost_refined(free_space, starts, points[j], alpha,
                                                    beta, resolution)
            change[rows, j] = rel
        else:
            val = optimum.optimal_cost(free_space, starts, points[j], alpha, beta,
                                       resolution)
        v[rows, j] = val
    return v, change


def print_matrix(title, labels, cells):
    """Rows = start, columns = goal; ``cells[i][j]`` is a string."""
    width = max(len(c) for c in list(labels) + [c for row in cells for c in row]) + 2
    head = max(len(lab) for lab in labels + ['start\\goal']) + 1
    print(f'\n{title}')
    print('start\\goal'.ljust(head) + ''.join(lab.rjust(width) for lab in labels))
    for lab, row in zip(labels, cells):
        print(lab.ljust(head) + ''.join(c.rjust(width) for c in row))


def fmt_pair(mean, std, digits=2):
    return f'{mean:.{digits}f} ({std:.{digits}f})'


def sample_std(values):
    """Sample standard deviation (ddof=1) ignoring NaN; 0 for a single value."""
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.std(values, ddof=1)) if len(values) > 1 else 0.0


def off_diagonal(n):
    return [(i, j) for i in range(n) for j in range(n) if i != j]


def run_set(name, free_space, points, alpha, beta, args):
    n = len(points)
    labels = [f'{k + 1} ({p[0]:g},{p[1]:g})' for k, p in enumerate(points)]
    dash = [['-' if i == j else '' for j in range(n)] for i in range(n)]
    pairs = off_diagonal(n)
    print(f'\n======== {name}: {PAPER_TABLES[name][0]} transitions ========')

    t0 = time.perf_counter()
    v_star, v_change = v_star_matrix(free_space, points, alpha, beta, args.resolution)
    lower = np.full((n, n), np.nan)
    for i, j in pairs:
        lower[i, j] = float(free_space_cost(points[i], points[j], points[j], alpha, beta))
    if v_star is None:
        print('ahpf_nav_ros.core.optimum is not available: costs are absolute; the '
              'obstacle-free optimum sqrt(alpha beta) r^2 (a lower bound) is shown instead')
        print_matrix('free-space lower bound sqrt(alpha beta) r^2', labels, [
            [dash[i][j] or f'{lower[i, j]:.3f}' for j in range(n)] for i in range(n)])
    else:
        print(f'V* by fast marching (resolution {args.resolution:g} m'
              + (', refined to half of it' if v_change is not None else '')
              + f'), {time.perf_counter() - t0:.1f} s')
        print_matrix('V*', labels, [
            [dash[i][j] or f'{v_star[i, j]:.3f}' for j in range(n)] for i in range(n)])
        if v_change is not None:
            print(f'V* relative change h -> h/2: max {np.nanmax(v_change):.2e}')

    # Paper protocol.
    stats = {}
    for i, j in pairs:
        stats[i, j] = rrt_star_trials(free_space, points[i], points[j], alpha, beta,
                                      trials=args.trials, vertices=args.vertices,
                                      seed=args.seed, planner_range=args.range)
    title = (f'RRT* cost, {args.vertices} vertices, {args.trials} trials '
             f'(range {args.range:g} m): mean (std)')
    print_matrix(title, labels, [
        [dash[i][j] or fmt_pair(stats[i, j]['mean'], stats[i, j]['std'])
         for j in range(n)] for i in range(n)])
    failures = sum(s['failures'] for s in stats.values())
    if failures:
        print(f'runs without an exact solution (left out of the means): {failures}')
    table = PAPER_TABLES[name]
    print_matrix(f'paper {table[0]} (their RRT*, their cost computation)', labels, [
        [dash[i][j] or fmt_pair(*table[1][i][j]) for j in range(n)] for i in range(n)])
    if v_star is not None:
        ratio = {(i, j): stats[i, j]['costs'] / v_star[i, j] for i, j in pairs}
        print_matrix('RRT* cost / V*: mean (std) over trials', labels, [
            [dash[i][j] or fmt_pair(np.nanmean(ratio[i, j]), sample_std(ratio[i, j]), 3)
             for j in range(n)] for i in range(n)])
        means = np.array([np.nanmean(ratio[p]) for p in pairs])
        print(f'cost / V* over the {len(pairs)} transitions: mean {means.mean():.3f}, '
              f'best {means.min():.3f}, worst {means.max():.3f}')
        paper = np.array([table[1][i][j][0] / v_star[i, j] for i, j in pairs])
        print(f'paper {table[0]} / our V*: mean {paper.mean():.2f}, '
              f'min {paper.min():.2f}, max {paper.max():.2f}')
    print_matrix('planning time per query, s: mean (std)', labels, [
        [dash[i][j] or fmt_pair(np.mean(stats[i, j]['times']),
                                sample_std(stats[i, j]['times']), 3)
         for j in range(n)] for i in range(n)])
    print_matrix('time to first solution, ms: mean (max)', labels, [
        [dash[i][j] or '{:.1f} ({:.1f})'.format(
            1e3 * np.nanmean(stats[i, j]['first_solution_times']),
            1e3 * np.nanmax(stats[i, j]['first_solution_times']))
         for j in range(n)] for i in range(n)])
    all_times = np.concatenate([s['times'] for s in stats.values()])
    print(f'planning time over all {len(all_times)} runs: mean {all_times.mean():.3f} s, '
          f'median {np.median(all_times):.3f} s, max {all_times.max():.3f} s')

    # Longer budget.
    if args.long_time > 0 and args.long_trials > 0:
        long = {}
        for i, j in pairs:
            runs = [plan_rrt_star(free_space, points[i], points[j], alpha, beta,
                                  time_limit=args.long_time, seed=args.seed + k,
                                  planner_range=args.range)
                    for k in range(args.long_trials)]
            long[i, j] = runs
        print_matrix(f'RRT* cost, {args.long_time:g} s budget, {args.long_trials} trials: '
                     'mean (std)', labels, [
                         [dash[i][j] or fmt_pair(
                             np.mean([r.path_cost for r in long[i, j]]),
                             sample_std([r.path_cost for r in long[i, j]]), 3)
                          for j in range(n)] for i in range(n)])
        verts = [r.vertices for runs in long.values() for r in runs]
        print(f'tree vertices after {args.long_time:g} s: mean {np.mean(verts):.0f}, '
              f'min {min(verts)}, max {max(verts)}')
        if v_star is not None:
            ratio = {p: np.array([r.path_cost for r in long[p]]) / v_star[p] for p in pairs}
            print_matrix(f'RRT* cost / V*, {args.long_time:g} s budget: mean', labels, [
                [dash[i][j] or f'{np.mean(ratio[i, j]):.4f}' for j in range(n)]
                for i in range(n)])
            means = np.array([np.mean(ratio[p]) for p in pairs])
            print(f'cost / V* over the {len(pairs)} transitions, {args.long_time:g} s: '
                  f'mean {means.mean():.4f}, best {means.min():.4f}, '
                  f'worst {means.max():.4f}')
            below = [(p, ratio[p].min()) for p in pairs if ratio[p].min() < 1.0]
            if below:
                # RRT* costs are costs of real paths, so these bound V* from above: the
                # fast-marching value is too high there (grid error around obstacles).
                print('RRT* below the fast-marching V* (grid error): ' + ', '.join(
                    f'{i + 1}->{j + 1}: {r:.4f}' for (i, j), r in below))
    gaps = np.concatenate([np.abs(s['ompl_costs'] - s['costs']) / s['costs']
                           for s in stats.values()])
    print(f'check: max |OMPL cost - our polyline cost| / cost, paper protocol runs: '
          f'{np.nanmax(gaps):.1e}')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--workspace', default=PAPER_WORKSPACE)
    parser.add_argument('--trials', type=int, default=PAPER_TRIALS)
    parser.add_argument('--vertices', type=int, default=PAPER_VERTICES)
    parser.add_argument('--range', type=float, default=DEFAULT_RANGE, help='metres')
    parser.add_argument('--long-time', type=float, default=5.0, help='seconds per query')
    parser.add_argument('--long-trials', type=int, default=3)
    parser.add_argument('--resolution', type=float, default=0.01,
                        help='fast-marching grid for V*, metres')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--sets', nargs='+', choices=['centres', 'disturbed'],
                        default=['centres', 'disturbed'])
    args = parser.parse_args(argv)

    ws = Workspace.from_yaml(args.workspace)
    centres = [tuple(float(v) for v in w.center) for w in ws.waypoints]
    print(f'workspace {ws.name}: alpha {ws.alpha:g}, beta {ws.beta:g}, '
          f'robot radius {ws.robot_radius:g} m; seeds from {args.seed}')
    for name in args.sets:
        points = centres if name == 'centres' else DISTURBED
        run_set(name, ws.free_space, [np.array(p) for p in points], ws.alpha, ws.beta, args)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
