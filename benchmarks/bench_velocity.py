"""Velocity evaluation per call for K ~ 50, 110, 200, 400 basis functions.

Compiled field kernel (what the planner calls, weights cached per goal) against the plain
numpy reference, in the same run. Prints microseconds per single-point call.

    .venv/bin/python benchmarks/bench_velocity.py [--calls 20000]
"""

import argparse
import time

import numpy as np

from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.policy import FatasPolicy, RbfGoalFeatures
from ahpf_nav_ros.core.workspace import Workspace


def per_call(fn, calls):
    fn()
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls * 1e6


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--config', default='config/paper_workspace.yaml')
    parser.add_argument('--calls', type=int, default=20000)
    args = parser.parse_args(argv)
    ws = Workspace.from_yaml(args.config)
    perimeter = ws.free_space.exterior.length + sum(r.length for r in ws.free_space.interiors)
    rng = np.random.default_rng(0)
    wp = ws.waypoints[0]
    print(f'{"K":>5} {"compiled us":>12} {"numpy us":>10} {"ratio":>7}')
    for target in (50, 110, 200, 400):
        cfg = TrainingConfig.from_dict({'panel_length': perimeter / target})
        _, basis = build_basis(ws, cfg)
        features = RbfGoalFeatures.for_region(wp, 3, 0.6)
        W = rng.normal(scale=1e-2, size=(len(features), len(basis)))
        policy = FatasPolicy.from_free_weights(basis, features, W)
        goal = wp.center.reshape(1, 2)
        weights = policy.weights(goal)
        index = np.zeros(1, dtype=np.int64)
        p = np.array([[2.0, 4.0]])
        fast = per_call(lambda: policy.velocity_for(p, index, goal, weights), args.calls)
        ref = per_call(lambda: policy.velocity_reference(p[0], goal[0]), args.calls // 10)
        print(f'{len(basis):>5} {fast:>12.2f} {ref:>10.2f} {ref / fast:>7.1f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
