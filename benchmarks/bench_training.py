"""Training time per waypoint against the number of panels and of RBF centres.

Shows how the cost of the initial (safe) policy and of one optimiser round grows with
the map (panels ~ boundary length / panel_length) and with the goal parametrisation.

    .venv/bin/python benchmarks/bench_training.py [--waypoint 4] [--method initial|qp]
"""

import argparse
import time

from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.pipeline import train_waypoint
from ahpf_nav_ros.core.workspace import Workspace


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--config', default='config/paper_workspace.yaml')
    parser.add_argument('--waypoint', type=int, default=4)
    parser.add_argument('--method', default='initial', choices=('initial', 'qp', 'pgd'))
    args = parser.parse_args(argv)
    ws = Workspace.from_yaml(args.config)
    quiet = dict(log=lambda message: None)
    train_waypoint(ws, args.waypoint, TrainingConfig(method='initial'), **quiet)  # compile
    print(f'{"panel_length":>12} {"rbf_grid":>8} {"K":>5} {"time s":>8} {"margin":>8}')
    for panel_length, grid in ((0.5, 3), (0.35, 3), (0.25, 3), (0.18, 3), (0.25, 2),
                               (0.25, 4)):
        cfg = TrainingConfig(panel_length=panel_length, rbf_grid=grid, method=args.method,
                             iterations=1)
        t0 = time.perf_counter()
        _, _, info = train_waypoint(ws, args.waypoint, cfg, **quiet)
        print(f'{panel_length:>12.2f} {grid:>8} {info["basis_size"]:>5} '
              f'{time.perf_counter() - t0:>8.2f} {info["safety"]["worst_margin"]:>+8.4f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
