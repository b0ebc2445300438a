"""``evaluate_policies``: the paper's Tables I-VI for a trained policy directory.

Prints, for goals at the region centres and for disturbed goals, the initial and final
transition costs, V* (the exact optimum, by fast marching), the ratio of every cost to
V*, the cycle table, the ATSP best cycle and open path, and the RRT* baseline (paper
protocol: 700 vertices, 50 trials), with the paper's published numbers beside ours for
the paper workspace; then the safety check and timings from the manifest.

Example::

    evaluate_policies policies/paper --json out/eval.json --plots docs/figures \\
        --report docs/results.md

Progress goes to stderr, tables to stdout. Exit code 0 on success, 2 on bad arguments or
a directory that is not a valid policy directory.
"""

import argparse
import shlex
import sys

from ahpf_nav_ros.core.errors import PolicyError
from ahpf_nav_ros.evaluation import markdown, text
from ahpf_nav_ros.evaluation.baselines import RRT_TRIALS, RRT_VERTICES
from ahpf_nav_ros.evaluation.results import evaluate_directory, write_json


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be a positive integer, got {text}')
    return value


def _positive_float(text):
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f'must be a positive number, got {text}')
    return value


def _without_train_command(argv):
    """``argv`` minus ``--train-command TEXT`` (recorded separately)."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == '--train-command':
            skip = True
        elif not arg.startswith('--train-command='):
            out.append(arg)
    return out


def build_parser():
    """The argument parser of ``evaluate_policies``."""
    parser = argparse.ArgumentParser(
        prog='evaluate_policies',
        description='Evaluate a policy directory written by train_policies: transition '
                    'costs, V*, RRT*, cycles and ATSP (the paper\'s Tables I-VI).')
    parser.add_argument('directory', help='policy directory (manifest.json + npz files)')
    parser.add_argument('--json', metavar='FILE', help='write every number to FILE (JSON)')
    parser.add_argument('--plots', metavar='DIR', help='write PNG figures into DIR')
    parser.add_argument('--report', metavar='FILE.md', help='write a markdown report')
    parser.add_argument('--append-report', action='store_true',
                        help='add the report to the end of an existing FILE.md (after a '
                             'rule) instead of replacing it: one results page for several '
                             'workspaces')
    parser.add_argument('--rrt-trials', type=_positive_int, default=RRT_TRIALS,
                        help=f'RRT* trials per transition (default {RRT_TRIALS}, the paper)')
    parser.add_argument('--rrt-vertices', type=int, default=RRT_VERTICES,
                        help=f'RRT* tree size (default {RRT_VERTICES}, the paper)')
    parser.add_argument('--rrt-range', type=_positive_float,
                        help='RRT* maximum edge length, m (default 0.4)')
    parser.add_argument('--no-rrt', action='store_true', help='skip the RRT* baseline')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the first RRT* trial and of the random disturbed goals '
                             'of a non-paper workspace (default 0)')
    parser.add_argument('--vstar-resolution', type=_positive_float,
                        help='coarse fast-marching grid for V*, m (default: the training '
                             'setting vstar_resolution, 0.02)')
    parser.add_argument('--vstar-shifts', type=_positive_int, default=4,
                        help='shifted grids per resolution for V* (default 4)')
    parser.add_argument('--jobs', type=_positive_int, default=1,
                        help='processes for the RRT* trials (default 1)')
    parser.add_argument('--train-command', metavar='TEXT',
                        help='the command that trained DIRECTORY, recorded in the report')
    return parser


def main(argv=None):
    """Entry point; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.rrt_vertices < 2:
        print('evaluate_policies: --rrt-vertices must be at least 2', file=sys.stderr)
        return 2
    if args.seed < 0:
        print('evaluate_policies: --seed must be non-negative', file=sys.stderr)
        return 2
    if args.append_report and not args.report:
        print('evaluate_policies: --append-report needs --report FILE.md', file=sys.stderr)
        return 2
    try:
        evaluation = evaluate_directory(
            args.directory, rrt=not args.no_rrt, rrt_trials=args.rrt_trials,
            rrt_vertices=args.rrt_vertices, rrt_range=args.rrt_range, seed=args.seed,
            vstar_resolution=args.vstar_resolution, vstar_shifts=args.vstar_shifts,
            jobs=args.jobs)
    except PolicyError as exc:
        message = ' '.join(str(exc).split())
        print(f'evaluate_policies: {message}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('evaluate_policies: interrupted', file=sys.stderr)
        return 130
    results = evaluation.results
    argv_list = _without_train_command(sys.argv[1:] if argv is None else list(argv))
    train = args.train_command or (
        f'train_policies CONFIG.yaml --out {shlex.quote(args.directory)} --method '
        f'{results["method"]} --seed {results["training_seed"]} --jobs '
        f'{results["training"]["jobs"]}   # CONFIG: the workspace file')
    results['commands'] = [train, shlex.join(['evaluate_policies'] + argv_list)]
    print(text.results_text(results), flush=True)
    try:
        if args.plots:
            # matplotlib is imported only here, and only with the Agg backend
            from ahpf_nav_ros.evaluation import plots

            results['figures'], notes = plots.make_figures(evaluation, args.plots)
            results['notes'] += notes
            for fig in results['figures']:
                print(f'figure: {fig["path"]}')
            for note in notes:
                print(f'note: {note}')
        if args.json:
            write_json(results, args.json)
            print(f'results: {args.json}')
        if args.report:
            markdown.write_report(results, args.report, append=args.append_report)
            print(f'report: {args.report}')
    except OSError as exc:
        print(f'evaluate_policies: cannot write output: {exc}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
