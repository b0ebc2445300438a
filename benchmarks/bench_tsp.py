#!/usr/bin/env python3
"""Time the ATSP solvers and measure LKH's gap to the exact optimum.

Random asymmetric matrices with costs uniform in [0, 10). For each size it prints the time
per solve of Held-Karp (where it is feasible) and of LKH-3 (elkai, default runs and seed),
LKH's gap to the Held-Karp optimum, and, for every size, the gap to the assignment-problem
lower bound (each node one successor, subtours allowed), which bounds LKH's gap from above
where the optimum is unknown. Figures, not a test: run

    .venv/bin/python benchmarks/bench_tsp.py [--sizes 4 10 15 50 200] [--instances 3]
"""

import argparse
import time

import numpy as np
from scipy.optimize import linear_sum_assignment

from ahpf_nav_ros.core import tsp


def timed(fn, repeat):
    """Best wall time over ``repeat`` calls (s) and the last result."""
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def assignment_bound(c):
    rows, cols = linear_sum_assignment(np.where(np.eye(len(c), dtype=bool), 1e12, c))
    return c[rows, cols].sum()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--sizes', type=int, nargs='+', default=[4, 10, 15, 16, 18, 50, 200])
    parser.add_argument('--instances', type=int, default=3)
    parser.add_argument('--exact-max', type=int, default=18,
                        help='largest n to run Held-Karp on (1 s at 20, doubling per node)')
    args = parser.parse_args(argv)
    print(f'auto uses Held-Karp up to n = {tsp.EXACT_MAX_N}, LKH-3 (elkai) beyond')
    print(f"{'n':>4} {'inst':>4} {'exact ms':>9} {'elkai ms':>9} {'path ms':>9} "
          f"{'elkai/exact-1':>14} {'path/exact-1':>13} {'elkai/AP-1':>11}")
    rng = np.random.default_rng(2024)
    for n in args.sizes:
        for k in range(args.instances):
            c = rng.uniform(0.0, 10.0, size=(n, n))
            np.fill_diagonal(c, np.nan)
            repeat = 3 if n <= 50 else 1
            t_lkh, (_, lkh) = timed(lambda: tsp.solve_atsp_cycle(c, method='elkai'), repeat)
            t_path, (_, lkh_path) = timed(
                lambda: tsp.solve_atsp_path(c, 0, method='elkai'), repeat)
            if n <= args.exact_max:
                t_ex, (_, exact) = timed(lambda: tsp.solve_atsp_cycle(c, method='exact'),
                                         repeat)
                _, exact_path = tsp.solve_atsp_path(c, 0, method='exact')
                ex = f'{t_ex * 1e3:9.1f}'
                gap = f'{lkh / exact - 1:14.2e}'
                gap_path = f'{lkh_path / exact_path - 1:13.2e}'
            else:
                ex, gap, gap_path = f"{'-':>9}", f"{'-':>14}", f"{'-':>13}"
            ap = assignment_bound(c)
            print(f'{n:4d} {k:4d} {ex} {t_lkh * 1e3:9.1f} {t_path * 1e3:9.1f} '
                  f'{gap} {gap_path} {lkh / ap - 1:11.3f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
