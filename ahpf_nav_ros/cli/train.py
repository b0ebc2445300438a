"""``train_policies``: train the waypoint policies of a workspace offline.

Example::

    train_policies config/paper_workspace.yaml --out policies/paper --jobs 2
    train_policies config/office.yaml --check            # feasibility only, seconds
    train_policies site.yaml --out policies/site --scheduler tcp://10.0.0.5:8786
"""

import argparse
import os
import sys

from ahpf_nav_ros.cli.common import format_matrix, parse_ids
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.errors import WorkspaceError


def build_parser():
    """The argument parser of ``train_policies``."""
    parser = argparse.ArgumentParser(
        prog='train_policies',
        description='Train safe, optimised harmonic-field policies for every waypoint of a '
                    'workspace and write a policy directory (manifest.json + npz files per '
                    'waypoint).')
    parser.add_argument('config', help='workspace YAML file (see config/paper_workspace.yaml)')
    parser.add_argument('--out', help='policy directory to write (required unless --check)')
    parser.add_argument('--check', action='store_true',
                        help='only the feasibility step of every waypoint (its safe initial '
                             'policy, seconds each): says which waypoints can be made safe '
                             'and why not, writes nothing')
    parser.add_argument('--jobs', type=int, default=1,
                        help='waypoints trained in parallel on this machine (processes; '
                             'default 1)')
    parser.add_argument('--scheduler',
                        help='address of a running Dask scheduler (tcp://HOST:8786) to train '
                             'on instead of this machine')
    parser.add_argument('--dask', action='store_true',
                        help='with --jobs N: run a local Dask cluster of N workers instead of '
                             'a process pool')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default 0)')
    parser.add_argument('--method', choices=('qp', 'pgd', 'initial'),
                        help="policy improvement: exact constrained QP, the paper's PGD, or "
                             "'initial' (safe minimum-norm policy only); default: the "
                             "workspace file's training.method, else qp")
    parser.add_argument('--waypoints', type=parse_ids,
                        help='comma-separated ids to retrain even if up to date; with '
                             '--check, the waypoints to check (default: all)')
    parser.add_argument('--no-progress', action='store_true',
                        help='no progress bars or stage lines, only the log')
    return parser


def main(argv=None):
    """Entry point; returns the process exit code.

    0 ok, 1 a waypoint failed, 2 a usage error or an ``--out`` directory that another run
    is writing.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.jobs < 1:
        print('train_policies: --jobs must be at least 1', file=sys.stderr)
        return 2
    if not args.check and not args.out:
        print('train_policies: --out is required (or --check)', file=sys.stderr)
        return 2
    from ahpf_nav_ros.core.workspace import Workspace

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
    if args.check:
        return _check(workspace, config, args)
    return _train(workspace, config, args)


def _check(workspace, config, args):
    from ahpf_nav_ros.core.pipeline import check_workspace, memory_text

    count = len(args.waypoints) if args.waypoints else len(workspace.waypoints)
    print(f'checking {workspace.name}: {count} of {len(workspace.waypoints)} waypoints',
          flush=True)
    results = check_workspace(workspace, config, jobs=args.jobs, scheduler=args.scheduler,
                              log=lambda m: None, waypoints=args.waypoints)
    bad = 0
    for r in results:
        if r['feasible']:
            print(f'  waypoint {r["id"]}: feasible, margin '
                  f'{min(r["margins"]):.4f}-{max(r["margins"]):.4f} m/s, dense worst '
                  f'{r["dense_worst_margin"]:+.4f} m/s, {r["panels"]} panels'
                  + (f' after {r["refinements"]} refinement(s)' if r['refinements'] else '')
                  + f' ({r["time_s"]:.1f} s' + memory_text(r.get('peak_memory_gb')) + ')')
        else:
            bad += 1
            print(f'train_policies: {r["error"]}', file=sys.stderr)
    print(f'{len(results) - bad} of {len(results)} waypoints feasible', flush=True)
    return 1 if bad else 0


def _train(workspace, config, args):
    from ahpf_nav_ros.cli.progress import Progress
    from ahpf_nav_ros.core.pipeline import WORKER_DIED, train_workspace
    from ahpf_nav_ros.core.run_lock import DirectoryBusyError

    print(f'training {workspace.name}: {len(workspace.waypoints)} waypoints, method '
          f'{config.method}, seed {args.seed}, '
          + (f'Dask scheduler {args.scheduler}' if args.scheduler else f'{args.jobs} job(s)'),
          flush=True)
    progress = Progress(workspace.waypoint_ids, stream=sys.stdout,
                        bars=False if args.no_progress else None)
    try:
        policy_set = train_workspace(workspace, args.out, config=config, seed=args.seed,
                                     jobs=args.jobs, waypoints=args.waypoints,
                                     log=progress.log, scheduler=args.scheduler,
                                     progress=None if args.no_progress else progress.update,
                                     dask_local=args.dask)
    except DirectoryBusyError as exc:
        progress.close()
        print(f'train_policies: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        progress.close()
        print('train_policies: interrupted; the manifest was left as it was, and the '
              'waypoints finished are kept (checkpoint.json): a run with the same settings '
              'reuses them', file=sys.stderr)
        return 130
    progress.close()
    manifest = policy_set.manifest
    ids, initial = policy_set.transition_costs('initial')
    _, final = policy_set.transition_costs('final')
    print()
    print(format_matrix(ids, initial, 'Transition costs, initial (final) policies:',
                        paren=final if config.method != 'initial' else None))
    print()
    print('Dense safety check (worst inward speed n.u on the boundary, m/s):')
    for entry in manifest['waypoints']:
        if entry.get('status') == 'failed':
            died = entry.get('details', {}).get('kind') == WORKER_DIED
            print(f'  waypoint {entry["id"]}: FAILED, '
                  + ('its worker process died' if died else 'no safe policy') + ' (see below)')
            continue
        s = entry['safety']
        print(f'  waypoint {entry["id"]}: {s["worst_margin"]:+.4f} at '
              f'({s["worst_point"][0]:.3f}, {s["worst_point"][1]:.3f}) for goal '
              f'({s["worst_goal"][0]:.3f}, {s["worst_goal"][1]:.3f}), '
              f'{s["n_points"]} points x {s["n_goals"]} goals: '
              f'{"passed" if s["passed"] else "FAILED"}')
    atsp = manifest['atsp']
    if atsp['cycle']:
        print(f'ATSP cycle (final costs): {" -> ".join(map(str, atsp["cycle"]))}, '
              f'cost {atsp["cost"]:.3f}')
    print(f'policy directory: {os.path.abspath(args.out)}')
    for entry in manifest['waypoints']:
        if entry.get('status') == 'failed':
            print(f'train_policies: {entry["error"]}', file=sys.stderr)
    failed = manifest.get('failed_waypoints', [])
    return 0 if manifest['safety_passed'] and not failed else 1


if __name__ == '__main__':
    sys.exit(main())
