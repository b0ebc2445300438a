"""The starts of the optimiser, on final cost and training time.

(a) the paper's PGD from the minimum-norm policy, (b) the exact QP step from the
minimum-norm policy (the default), (c) the eikonal fit then the exact QP step, (d) the
exact QP step after the route-aware circulation search (``circulation: true``: one
vortex per hole, its weight searched globally). For each waypoint: training time,
evaluated mean cost before / after, and the transition costs into that waypoint divided
by V*.

    .venv/bin/python benchmarks/bench_optimiser.py [--waypoints 1,2,3,4] [--iterations 6]
        [--variants "qp / min-norm,qp / circulation"] [--speed-law optimal]
"""

import argparse
import time
from dataclasses import replace

import numpy as np

from ahpf_nav_ros.core.optimum import optimal_cost
from ahpf_nav_ros.core.pipeline import train_waypoint
from ahpf_nav_ros.core.rollout import rollout_policy
from ahpf_nav_ros.core.workspace import Workspace

VARIANTS = (('pgd / min-norm', dict(method='pgd', warm_start='min_norm')),
            ('qp / min-norm', dict(method='qp', warm_start='min_norm')),
            ('qp / eikonal', dict(method='qp', warm_start='eikonal')),
            ('qp / circulation', dict(method='qp', warm_start='min_norm', circulation=True)))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--config', default='config/paper_workspace.yaml')
    parser.add_argument('--waypoints', default=None)
    parser.add_argument('--iterations', type=int, default=None)
    parser.add_argument('--variants', default=None,
                        help='comma-separated variant names (default: all)')
    parser.add_argument('--speed-law', choices=('paper', 'optimal'), default=None)
    args = parser.parse_args(argv)
    ws = Workspace.from_yaml(args.config)
    base = ws.training_config
    if args.iterations is not None:
        base = replace(base, iterations=args.iterations)
    if args.speed_law is not None:
        base = replace(base, speed_law=args.speed_law)
    variants = VARIANTS
    if args.variants:
        wanted = [v.strip() for v in args.variants.split(',')]
        variants = [v for v in VARIANTS if v[0] in wanted]
        if len(variants) != len(wanted):
            parser.error(f'--variants: known are {[v[0] for v in VARIANTS]}')
    ids = [int(t) for t in args.waypoints.split(',')] if args.waypoints else ws.waypoint_ids
    quiet = dict(log=lambda message: None)
    train_waypoint(ws, ids[0], replace(base, method='initial'), **quiet)  # compile kernels
    print(f'{"waypoint":>8} {"variant":>15} {"time s":>7} {"mean cost":>19} '
          f'{"cost/V* into it (mean, worst)":>30}')
    for wid in ids:
        goal = ws.waypoint(wid).center
        starts = np.array([wp.center for wp in ws.waypoints if wp.id != wid])
        vstar = np.array([optimal_cost(ws.free_space, s, goal, ws.alpha, ws.beta)
                          for s in starts])
        for name, change in variants:
            cfg = replace(base, **change)
            t0 = time.perf_counter()
            _, final, info = train_waypoint(ws, wid, cfg, **quiet)
            elapsed = time.perf_counter() - t0
            opt = info['optimiser']
            ratio = rollout_policy(final, ws, starts, goal, cfg).cost / vstar
            print(f'{wid:>8} {name:>15} {elapsed:>7.1f} '
                  f'{opt["initial_mean_cost"]:>8.3f} -> {opt["best_mean_cost"]:>7.3f} '
                  f'{np.mean(ratio):>15.3f} {np.max(ratio):>14.3f}', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
