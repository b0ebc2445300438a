"""Is a waypoint's margin limited by the map or by the basis? Flux bound against the LP.

For each waypoint's centre as the goal: the flux bound ``2 pi / oint ds / r^2`` (what
any harmonic field could reach, a property of the geometry) and the largest uniform
margin the default basis reaches at the constraint points (an LP). A ratio near 1 means
the geometry sets the margin; a ratio far below 1 means the basis does, and the
``dual`` column names where the rows that cap it lie (the three boundary points with
the most LP multiplier, and the share of the multiplier within 3 m of the first).

    .venv/bin/python benchmarks/bench_margin_bound.py --maps paper,gen-16 [--waypoints 1,4]
        [--set panel_length=0.125]
"""

import argparse
import tempfile
import time
from dataclasses import replace

import numpy as np

from ahpf_nav_ros.core import map_suite
from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.margin_bound import attainable_margin, flux_bound
from ahpf_nav_ros.core.safety import BoundarySample, constraint_points


def rows_for(name, cache, waypoints, settings):
    """One dict per waypoint of a suite map (see the module docstring)."""
    ws = map_suite.load(name, cache).workspace
    config = replace(ws.training_config, **settings)
    panels, basis = build_basis(ws, config)
    sample = BoundarySample.on(basis, *constraint_points(panels, config))
    out = []
    for wp in ws.waypoints:
        if waypoints and wp.id not in waypoints:
            continue
        goal = np.asarray(wp.center, dtype=float)
        t0 = time.perf_counter()
        res = attainable_margin(sample, goal)
        row = {'map': name, 'waypoint': wp.id, 'goal': goal.tolist(), 'panels': len(panels),
               'flux_bound': flux_bound(panels, goal), 'lp_margin': res['margin'],
               'at_bound': res['at_bound'], 'lp_s': time.perf_counter() - t0}
        if res['dual'] is not None:
            top = np.argsort(-res['dual'])[:3]
            near = np.linalg.norm(sample.points - sample.points[top[0]], axis=1) < 3.0
            row['dual_points'] = sample.points[top].round(2).tolist()
            row['dual_share_3m'] = float(res['dual'][near].sum())
        out.append(row)
        print(format_row(row), flush=True)
    return out


def format_row(row):
    lp = row['lp_margin']
    ratio = '-' if lp is None else f'{lp / row["flux_bound"]:.4f}'
    where = ' '.join(f'({x:.2f},{y:.2f})' for x, y in row.get('dual_points', []))
    share = row.get('dual_share_3m')
    return (f'{row["map"]:<10} {row["waypoint"]:>3} ({row["goal"][0]:6.2f},{row["goal"][1]:6.2f})'
            f' {row["panels"]:>6} {row["flux_bound"]:>9.4f} '
            f'{"-" if lp is None else format(lp, ".5f"):>10}{"*" if row["at_bound"] else " "}'
            f' {ratio:>7} {row["lp_s"]:>6.1f}  {where}'
            f'{"" if share is None else f"  {share:.0%} within 3 m"}')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--maps', default='paper', help='comma-separated suite names')
    parser.add_argument('--waypoints', default=None, help='comma-separated ids (default all)')
    parser.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                        help='a training setting (repeatable), e.g. panel_length=0.125')
    args = parser.parse_args(argv)
    from bench_maps import parse_settings

    settings = parse_settings(args.set)
    waypoints = {int(w) for w in args.waypoints.split(',')} if args.waypoints else None
    print(f'{"map":<10} {"wp":>3} {"goal (m)":>15} {"panels":>6} {"flux m/s":>9} '
          f'{"LP m/s":>10}  {"ratio":>7} {"LP s":>6}  where the LP multipliers lie')
    with tempfile.TemporaryDirectory(prefix='bench_margin_bound_') as cache:
        for name in args.maps.split(','):
            rows_for(name, cache, waypoints, settings)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
