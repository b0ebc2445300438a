"""The per-goal QP solvers side by side on a waypoint's real safety QPs.

For each map, the waypoint's training goals and safety rows are built with the
defaults, as the trainer builds its first QP (``safety.solve_safe``), and each solver
(``qp_solver``: ``daqp`` and ``goldfarb_idnani``) solves, in the same process:

* the first QP: the first goal from scratch, each later goal from the goal before it
  (the trainer's chained workspace);
* a second QP at margins 10 % higher, every goal from its own multipliers of the first
  (what a later cutting round does).

It prints the seconds and iterations of each, the ratio to DAQP, and how far the two
solvers' fields are apart (they solve the same strictly convex problems, so only
round-off should separate them)::

    .venv/bin/python benchmarks/bench_ldp.py                      # paper, small-00
    .venv/bin/python benchmarks/bench_ldp.py --maps gen-00 --waypoint 1
"""

import argparse
import sys
import tempfile
import time

import numpy as np
from threadpoolctl import threadpool_limits

from ahpf_nav_ros.core import dual_active_set, map_suite
from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.policy import goal_features_for
from ahpf_nav_ros.core.qp import InfeasibleError
from ahpf_nav_ros.core.safety import (BoundarySample, SafetyConstraints, constraint_points,
                                      solve_safe)

SOLVERS = ('daqp', 'goldfarb_idnani')


def waypoint_problem(name, wid, cache_dir):
    """``(features, goals, make_constraints, shape)`` of one suite map's waypoint."""
    entry = map_suite.load(name, cache_dir=cache_dir)
    ws = entry.workspace
    config = ws.training_config
    panels, basis = build_basis(ws, config)
    waypoint = ws.waypoint(wid)
    features = goal_features_for(waypoint, config)
    points, normals = constraint_points(panels, config)
    sample = BoundarySample.on(basis, points, normals)

    def make_constraints():
        return SafetyConstraints(sample, np.full(len(features.centers),
                                                 config.safety_margin))

    return features, features.centers, make_constraints, (len(points), len(basis))


def timed(features, goals, constraints, solver, margins=None):
    """One QP of every goal; returns ``(seconds, iterations, W or None)``."""
    t0 = time.perf_counter()
    try:
        res = solve_safe(features, goals, constraints, solver=solver, margins=margins,
                         confirm=False)
    except InfeasibleError:
        return time.perf_counter() - t0, None, None
    return time.perf_counter() - t0, res.iterations, res


def run_map(name, wid, cache_dir):
    """Rows of the table for one map."""
    features, goals, make_constraints, (rows, cols) = waypoint_problem(name, wid, cache_dir)
    out = {}
    for solver in SOLVERS:
        constraints = make_constraints()
        first = timed(features, goals, constraints, solver)
        if first[2] is None:
            out[solver] = (first, (0.0, None, None))
            continue
        constraints.duals = first[2].duals
        constraints.memo = {}
        second = timed(features, goals, constraints, solver, constraints.margins * 1.1)
        out[solver] = (first, second)
    lines = []
    for k, label in enumerate(('first QP (chained)', 'second QP (own multipliers)')):
        ref = out['daqp'][k]
        new = out['goldfarb_idnani'][k]
        if ref[2] is None or new[2] is None:
            lines.append(f'{name:10s} {wid:3d} {rows:6d} x {cols:5d}  {label:28s} '
                         'infeasible for a solver')
            continue
        W_ref, W_new = ref[2].W_free, new[2].W_free
        apart = float(np.abs(W_new - W_ref).max() / max(np.abs(W_ref).max(), 1e-300))
        lines.append(f'{name:10s} {wid:3d} {rows:6d} x {cols:5d}  {label:28s} '
                     f'{ref[0]:8.2f} {ref[1]:7d} {new[0]:8.2f} {new[1]:7d} '
                     f'{new[0] / ref[0]:6.2f}  {apart:8.1e}')
    return lines


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--maps', default='paper,small-00',
                        help='comma-separated suite names (default: paper,small-00)')
    parser.add_argument('--waypoint', type=int, default=1, help='waypoint id (default 1)')
    parser.add_argument('--cache', help='directory for generated Nav2 maps')
    args = parser.parse_args(argv)
    # the solvers' own speed, on one core as in training
    with threadpool_limits(limits=1, user_api='blas'), \
            tempfile.TemporaryDirectory() as tmp:
        # the numba kernels compile on first use (or load from numba's cache): not the
        # solver's time
        dual_active_set.solve(np.random.default_rng(0).normal(size=(40, 10)), np.ones(40))
        print(f'{"map":10s} {"wp":>3s} {"rows x cols":>14s}  {"QP":28s} '
              f'{"daqp s":>8s} {"iters":>7s} {"gi s":>8s} {"iters":>7s} {"ratio":>6s}  '
              f'{"W apart":>8s}')
        for name in args.maps.split(','):
            for line in run_map(name.strip(), args.waypoint, args.cache or tmp):
                print(line, flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
