"""Per new goal: AHPF time to the first command against RRT* time to a first solution
and to 700 vertices, on the same machine in the same run.

AHPF: ``PolicySet.velocity`` for a goal it has not seen (region lookup, the goal's
weights ``W^T s(p_d)`` and one field evaluation). RRT*: OMPL with the exact segment cost.

    .venv/bin/python benchmarks/bench_first_command.py POLICY_DIR [--trials 10]
"""

import argparse
import time

import numpy as np

from ahpf_nav_ros.core.policy_set import PolicySet
from ahpf_nav_ros.evaluation.rrt_star import plan_rrt_star


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('policy_dir')
    parser.add_argument('--trials', type=int, default=10, help='RRT* seeds per transition')
    parser.add_argument('--vertices', type=int, default=700)
    args = parser.parse_args(argv)
    ps = PolicySet.load(args.policy_dir)
    ws = ps.workspace
    rng = np.random.default_rng(0)
    ps.velocity(ws.waypoints[0].center, ws.waypoints[0].center)   # compile the kernel
    ahpf, first, full = [], [], []
    for a in ws.waypoints:
        for b in ws.waypoints:
            if a.id == b.id:
                continue
            for trial in range(args.trials):
                goal = rng.uniform(b.lower, b.upper)
                t0 = time.perf_counter()
                ps.velocity(a.center, goal)
                ahpf.append(time.perf_counter() - t0)
                res = plan_rrt_star(ws.free_space, a.center, goal, ws.alpha, ws.beta,
                                    vertices=args.vertices, seed=trial)
                first.append(res.first_solution_time)
                full.append(res.planning_time)
    ahpf, first, full = (np.array(v) for v in (ahpf, first, full))
    print(f'{len(ahpf)} new goals ({args.trials} per transition), times in ms:')
    print(f'{"":32} {"median":>9} {"p95":>9} {"max":>9}')
    for name, v in (('AHPF first command', ahpf), ('RRT* first solution', first),
                    (f'RRT* {args.vertices} vertices', full)):
        v = v[np.isfinite(v)] * 1e3
        print(f'{name:32} {np.median(v):>9.3f} {np.percentile(v, 95):>9.3f} '
              f'{v.max():>9.3f}')
    print(f'ratio of medians: RRT* first solution / AHPF = '
          f'{np.nanmedian(first) / np.median(ahpf):.0f}x, '
          f'{args.vertices} vertices / AHPF = {np.median(full) / np.median(ahpf):.0f}x')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
