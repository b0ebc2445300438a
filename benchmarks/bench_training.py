"""Training time per waypoint against the boundary length, 30 m to ~500 m.

Each site is a rectangular hall with rows of racks (0.8 m deep, aisles of 2 m), drawn
here so the boundary grows in steps: 8 x 6 m with 2 racks (~30 m of boundary) up to a
30 x 50 m warehouse with 16 racks (~500 m, 16 holes). One waypoint per site (the first,
in an aisle) is trained with the trainer's defaults; the table gives the panels, the
time of the safe initial policy (basis, QP, cutting planes), of the optimiser, the
improvement rounds it ran, the worst dense margin and the peak memory (the process's,
sites smallest first), so it says which part grows how.

    .venv/bin/python benchmarks/bench_training.py                     # every size
    .venv/bin/python benchmarks/bench_training.py --sizes 30,70 --method initial
    .venv/bin/python benchmarks/bench_training.py --sizes 500 --dask 2   # all waypoints
    .venv/bin/python benchmarks/bench_training.py --sizes 150 --profile /tmp/p150

``--profile PREFIX`` runs each site's waypoint under cProfile, writes the statistics to
``PREFIX_<size>.prof`` (for ``pstats`` or snakeviz) and prints the functions that took
the most time.

``--dask N`` trains every waypoint of the largest site on a local Dask cluster of N
single-threaded workers (``--jobs N``: N local processes; ``--scheduler ADDR``: a
running Dask cluster) and prints each waypoint's seconds, their sum (what one process
would take) and the run's wall time. ``--keep DIR`` trains them into DIR and keeps it,
so a site that trains for hours can be measured over several runs: each reuses the
waypoints finished before it (also by an interrupted run). ``--no-table`` skips the
first-waypoint table::

    .venv/bin/python benchmarks/bench_training.py --sizes 500 --no-table --dask 2 \
        --keep runs/site500
"""

import argparse
import contextlib
import cProfile
import functools
import os
import pstats
import sys
import tempfile
import time
from dataclasses import replace

from ahpf_nav_ros.core import map_suite
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.pipeline import train_waypoint, train_workspace
from ahpf_nav_ros.core.workspace import Workspace
from ahpf_nav_ros.evaluation.results import write_json

#: (nominal boundary m, hall width m, hall height m, racks per row, rows, rack length m)
SITES = {
    30: (6.0, 4.5, 1, 1, 3.0),
    70: (12.0, 8.0, 2, 2, 4.0),
    150: (20.0, 12.0, 3, 3, 5.0),
    300: (30.0, 30.0, 3, 4, 8.0),
    500: (30.0, 50.0, 2, 8, 10.0),
}


def rack_site(width, height, per_row, rows, length, waypoints=4):
    """A hall with ``rows`` x ``per_row`` racks, as the polygon form of a workspace.

    Racks run along x, 0.8 m deep, with 2 m aisles between the rows; waypoints sit in
    the aisles, 0.4 x 0.4 m. Metres.
    """
    depth, aisle = 0.8, 2.0
    obstacles = []
    gap_x = (width - per_row * length) / (per_row + 1)
    pitch = (height - aisle) / rows
    for r in range(rows):
        y0 = aisle + r * pitch
        for c in range(per_row):
            x0 = gap_x + c * (length + gap_x)
            obstacles.append([[x0, y0], [x0 + length, y0], [x0 + length, y0 + depth],
                              [x0, y0 + depth]])
    centres = []
    for k in range(waypoints):
        r = k % (rows + 1)
        y = 1.0 if r == 0 else aisle + (r - 1) * pitch + depth + 0.5 * (pitch - depth)
        x = 1.0 if (k // (rows + 1)) % 2 == 0 else width - 1.0
        centres.append([round(x, 3), round(min(y, height - 0.6), 3)])
    return {'name': f'racks_{width:g}x{height:g}', 'robot_radius': 0.2,
            'boundary': [[0, 0], [width, 0], [width, height], [0, height]],
            'obstacles': obstacles,
            'waypoints': [{'id': i + 1, 'center': c, 'size': [0.4, 0.4]}
                          for i, c in enumerate(centres)]}


def site(size):
    """The workspace of a nominal boundary length (a key of :data:`SITES`)."""
    return Workspace.from_dict(rack_site(*SITES[size]))


def time_one(ws, config, profile=None):
    """Train the first waypoint; its info and seconds of the initial policy and in all.

    ``profile``: a ``cProfile.Profile`` to run the training under (its overhead is in
    the seconds).
    """
    run = train_waypoint if profile is None else functools.partial(profile.runcall,
                                                                   train_waypoint)
    t0 = time.perf_counter()
    _, _, info = run(ws, ws.waypoint_ids[0], config, log=lambda m: None)
    total = time.perf_counter() - t0
    initial = info['initial']['time_s']
    return info, initial, total


def row(size, ws, info, initial, total):
    """One table row: the site's size, panels, and where the seconds went."""
    length, holes = map_suite.boundary_stats(ws)
    parts = info.get('optimiser', {}).get('timings', {})
    history = info.get('optimiser', {}).get('history')
    return {'nominal_m': size, 'boundary_m': length, 'holes': holes,
            'panels': info.get('panels'),
            'basis': info['basis_size'], 'initial_s': initial,
            'rollouts_s': parts.get('rollouts_s'), 'fits_s': parts.get('fits_s'),
            'optimise_s': total - initial, 'total_s': total,
            # improvement rounds run (the stop rule decides how many)
            'rounds': None if history is None else sum(h['iteration'] > 0 for h in history),
            'margin': info['safety']['worst_margin'],
            # the process's peak so far (sites run smallest first: this site's)
            'peak_gb': info.get('peak_memory_gb')}


#: (row key, title, format spec); each column is as wide as its title
COLUMNS = (('nominal_m', 'nominal', 'd'), ('boundary_m', 'boundary m', '.1f'),
           ('holes', 'holes', 'd'), ('panels', 'panels', 'd'), ('basis', 'basis', 'd'),
           ('initial_s', 'initial s', '.1f'), ('rollouts_s', 'rollouts s', '.1f'),
           ('fits_s', 'fits s', '.1f'), ('optimise_s', 'optimise s', '.1f'),
           ('total_s', 'total s', '.1f'), ('rounds', 'rounds', 'd'),
           ('margin', 'margin m/s', '+.4f'), ('peak_gb', 'peak GB', '.2f'))


def format_row(values):
    """A row of :data:`COLUMNS`; '-' where the code measured did not report a part."""
    return ' '.join(('-' if values.get(key) is None else format(values[key], spec))
                    .rjust(len(title)) for key, title, spec in COLUMNS)


def every_waypoint(ws, config, args):
    """Train every waypoint of ``ws`` as the arguments say; one row per waypoint.

    Returns
    -------
    rows : list of dict
        ``id``, ``time_s`` (its own training time, also for one reused from ``--keep``),
        ``margin`` (m/s), ``peak_gb``, ``status``.
    wall : float
        Seconds of this run.
    where : str
        What ran them (the manifest's runner).
    """
    from ahpf_nav_ros.core.policy_set import PolicySet

    if args.keep:
        os.makedirs(args.keep, exist_ok=True)
        place = contextlib.nullcontext(args.keep)
    else:
        place = tempfile.TemporaryDirectory(prefix='bench_training_')
    with place as out:
        t0 = time.perf_counter()
        train_workspace(ws, out, config=config, jobs=max(args.dask, args.jobs),
                        scheduler=args.scheduler, dask_local=args.dask > 0,
                        log=lambda m: print(m, file=sys.stderr))
        wall = time.perf_counter() - t0
        manifest = PolicySet.load(out).manifest
    rows = [{'id': e['id'], 'time_s': e.get('stats', {}).get('time_s'),
             'margin': (e.get('safety') or {}).get('worst_margin'),
             'peak_gb': e.get('stats', {}).get('peak_memory_gb'),
             'status': e.get('status', 'trained')} for e in manifest['waypoints']]
    return rows, wall, manifest['timings']['runner']


def first_waypoint_table(sizes, config, args):
    """Train each site's first waypoint, printing its row as it ends; the rows."""
    # compile the kernels outside the timings, the rollouts' too (about 13 s, which an
    # initial-only warm-up left in the first site's optimiser time)
    train_waypoint(site(30), 1, replace(config, iterations=1, boundary_starts=8),
                   log=lambda m: None)
    print(f'method {config.method}, one waypoint per site, one process; rollouts and fits '
          'are parts of "optimise"')
    print(' '.join(title for _, title, _ in COLUMNS))
    rows = []
    for size in sizes:
        ws = site(size)
        profile = cProfile.Profile() if args.profile else None
        info, initial, total = time_one(ws, config, profile)
        rows.append(row(size, ws, info, initial, total))
        print(format_row(rows[-1]), flush=True)
        if profile is not None:
            profile.dump_stats(f'{args.profile}_{size}.prof')
            pstats.Stats(profile, stream=sys.stdout).sort_stats('tottime').print_stats(12)
        if args.json:
            # after every site, so a long run keeps what it measured
            write_json({'method': config.method, 'rows': rows}, args.json)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', default=','.join(map(str, SITES)),
                        help='nominal boundary lengths to run (of %s)' % list(SITES))
    parser.add_argument('--method', default=None, choices=('initial', 'qp', 'pgd'),
                        help='default: the trainer\'s default')
    parser.add_argument('--dask', type=int, default=0,
                        help='also train every waypoint of the largest size on a local '
                             'Dask cluster of this many workers')
    parser.add_argument('--jobs', type=int, default=1,
                        help='train every waypoint of the largest size in this many local '
                             'processes')
    parser.add_argument('--scheduler', metavar='ADDR',
                        help='train every waypoint of the largest size on this running '
                             'Dask scheduler')
    parser.add_argument('--keep', metavar='DIR',
                        help='train every waypoint of the largest size into DIR and keep '
                             'it; a later run reuses what it finished')
    parser.add_argument('--no-table', action='store_true',
                        help='skip the first-waypoint table (only the every-waypoint run)')
    parser.add_argument('--json', help='also write the rows to this file')
    parser.add_argument('--profile', metavar='PREFIX',
                        help='profile each site: statistics to PREFIX_<size>.prof, and the '
                             'costliest functions printed')
    args = parser.parse_args(argv)
    # smallest first: a row's peak memory is the process's so far, so the site's own
    sizes = sorted(int(s) for s in args.sizes.split(','))
    config = TrainingConfig() if args.method is None else TrainingConfig(method=args.method)
    rows = [] if args.no_table else first_waypoint_table(sizes, config, args)
    if args.dask or args.jobs > 1 or args.keep or args.scheduler or args.no_table:
        size = max(sizes)
        ws = site(size)
        per_wp, wall, where = every_waypoint(ws, config, args)
        print(f'every waypoint ({len(ws.waypoints)}) of the {size} m site, {where}:')
        print('waypoint  seconds  margin m/s  peak GB  status')
        for r in per_wp:
            print(f'{r["id"]:>8} ' + ' '.join(
                ('-' if r[k] is None else format(r[k], spec)).rjust(width) for k, spec, width
                in (('time_s', '.1f', 8), ('margin', '+.4f', 11), ('peak_gb', '.2f', 8)))
                + f'  {r["status"]}')
        done = [r['time_s'] for r in per_wp if r['time_s'] is not None]
        print(f'sum of the waypoints\' seconds (one process): {sum(done):.0f} s; '
              f'this run: {wall:.0f} s wall')
        if args.json:
            write_json({'method': config.method, 'rows': rows,
                        'every_waypoint': {'size': size, 'runner': where, 'wall_s': wall,
                                           'waypoints': per_wp}}, args.json)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
