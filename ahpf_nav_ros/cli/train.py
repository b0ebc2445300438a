"""``train_policies``: train the waypoint policies of a workspace offline.

Example::

    train_policies config/paper_workspace.yaml --out policies/paper --jobs 2
"""

import argparse
import os
import sys

from ahpf_nav_ros.cli.common import format_matrix, parse_ids
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.errors import WorkspaceError
from ahpf_nav_ros.core.pipeline import train_workspace
from ahpf_nav_ros.core.workspace import Workspace


def build_parser():
    """The argument parser of ``train_policies``."""
    parser = argparse.ArgumentParser(
        prog='train_policies',
        description='Train safe, optimised harmonic-field policies for every waypoint of a '
                    'workspace and write a policy directory (manifest.json + one npz per '
                    'waypoint).')
    parser.add_argument('config', help='workspace YAML file (see config/paper_workspace.yaml)')
    parser.add_argument('--out', required=True, help='policy directory to write')
    parser.add_argument('--jobs', type=int, default=1,
                        help='waypoints trained in parallel (processes; default 1)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--method', choices=('qp', 'pgd', 'initial'),
                        help="policy improvement: exact constrained QP, the paper's PGD, or "
                             "'initial' (safe minimum-norm policy only); default: the "
                             "workspace file's training.method, else qp")
    parser.add_argument('--waypoints', type=parse_ids,
                        help='comma-separated ids to retrain even if up to date')
    return parser


def main(argv=None):
    """Entry point; returns the process exit code."""
    args = build_parser().parse_args(argv)
    if args.jobs < 1:
        print('train_policies: --jobs must be at least 1', file=sys.stderr)
        return 2
    try:
        workspace = Workspace.from_yaml(args.config)
        overrides = dict(workspace.training)
        if args.method:
            overrides['method'] = args.method
        config = TrainingConfig.from_dict(overrides)
    except WorkspaceError as exc:
        print(f'train_policies: {args.config}: {exc}', file=sys.stderr)
        return 2
    unknown = [w for w in (args.waypoints or []) if w not in workspace.waypoint_ids]
    if unknown:
        print(f'train_policies: unknown waypoint ids {unknown} '
              f'(known: {workspace.waypoint_ids})', file=sys.stderr)
        return 2
    print(f'training {workspace.name}: {len(workspace.waypoints)} waypoints, method '
          f'{config.method}, seed {args.seed}, {args.jobs} job(s)', flush=True)
    try:
        policy_set = train_workspace(workspace, args.out, config=config, seed=args.seed,
                                     jobs=args.jobs, waypoints=args.waypoints)
    except KeyboardInterrupt:
        print('train_policies: interrupted; the policy directory was left as it was',
              file=sys.stderr)
        return 130
    manifest = policy_set.manifest
    ids, initial = policy_set.transition_costs('initial')
    _, final = policy_set.transition_costs('final')
    print()
    print(format_matrix(ids, initial, 'Transition costs, initial (final) policies:',
                        paren=final if config.method != 'initial' else None))
    print()
    print('Dense safety check (worst inward speed n.u on the boundary, m/s):')
    for entry in manifest['waypoints']:
        s = entry['safety']
        print(f'  waypoint {entry["id"]}: {s["worst_margin"]:+.4f} at '
              f'({s["worst_point"][0]:.3f}, {s["worst_point"][1]:.3f}) for goal '
              f'({s["worst_goal"][0]:.3f}, {s["worst_goal"][1]:.3f}), '
              f'{s["n_points"]} points x {s["n_goals"]} goals: '
              f'{"passed" if s["passed"] else "FAILED"}')
    atsp = manifest['atsp']
    print(f'ATSP cycle (final costs): {" -> ".join(map(str, atsp["cycle"]))}, '
          f'cost {atsp["cost"]:.3f}')
    print(f'policy directory: {os.path.abspath(args.out)}')
    return 0 if manifest['safety_passed'] else 1


if __name__ == '__main__':
    sys.exit(main())
