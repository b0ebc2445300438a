"""Evaluate a policy directory against V* and RRT*, and write the markdown report.

:func:`evaluate_directory` computes every number ``evaluate_policies`` prints: for the
goals at the region centres (the paper's Tables I, II, V) and for disturbed goals
(Tables III, IV, VI) the initial and final transition costs, V* by fast marching
(:func:`~ahpf_nav_ros.core.optimum.optimal_cost_refined`), RRT* over seeded trials, the
ratio of every cost to V*, the cycle table, the ATSP best cycle and best open path; and
from the manifest the safety check, the timings and the optimiser history.
:func:`render_markdown` turns those results into ``docs/results.md``-style markdown.

The results are one plain dict (numpy arrays for matrices, row = start waypoint, column =
goal waypoint, NaN on the diagonal and for failures); :func:`to_jsonable` converts it
for ``--json`` (NaN becomes ``null``). Layout::

    {'schema', 'created', 'policy_dir', 'workspace': {...}, 'method', 'method_note',
     'paper_workspace', 'options': {...},
     'sets': {'centres': SET, 'disturbed': SET},
     'safety': {'passed', 'waypoints': [...]}, 'training': {...}, 'optimiser': {...},
     'timings': {...}, 'versions': {...}, 'commands': [...], 'git': str | None,
     'notes': [...], 'figures': [...]}

    SET = {'name', 'title', 'tables', 'points': {id: [x, y]}, 'points_source',
           'costs': {'initial', 'final', 'rrt' (or None), 'v_star'},
           'status': {'initial', 'final'}, 'v_star_rel_change',
           'rrt': None | {'mean', 'std', 'ompl_mean', 'time_mean', 'failures',
                          'trial_costs', 'trials', 'vertices', 'range', 'seed'},
           'ratios': {kind: tables.ratio_stats(...)}, 'cycles': tables.cycle_table(...),
           'atsp': {kind: tables.atsp_summary(...)}, 'paper': None | {...}}
"""

import datetime
import hashlib
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, fields
from importlib import metadata

import numpy as np

from ahpf_nav_ros.core import costs as cost_tables
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.errors import PolicyError, WorkspaceError
from ahpf_nav_ros.core.optimum import optimal_cost_refined
from ahpf_nav_ros.core.policy_set import PolicySet, atomic_write, load_policy_file
from ahpf_nav_ros.evaluation import tables

SCHEMA = 'ahpf_nav_ros.evaluate/1'

#: The paper protocol of Tables V-VI (the same numbers as
#: :data:`ahpf_nav_ros.evaluation.rrt_star.PAPER_TRIALS` / ``PAPER_VERTICES``, repeated
#: here so that nothing imports OMPL unless RRT* actually runs).
RRT_TRIALS = 50
RRT_VERTICES = 700

#: Packages whose versions go into the report.
VERSION_PACKAGES = ('numpy', 'scipy', 'osqp', 'shapely', 'ompl', 'scikit-fmm', 'numba',
                    'elkai', 'matplotlib')

METHOD_NOTES = {
    'initial': 'safe minimum-norm initial policies only (QP 13), no optimiser: the '
               '"final" policies are the initial ones',
    'qp': 'policy iteration, improvement step solved exactly as a constrained QP',
    'pgd': "policy iteration with the paper's projected gradient descent (Alg. 3)",
}

SET_TITLES = {'centres': 'goals at the region centres',
              'disturbed': 'disturbed goals'}


def _stderr(message):
    print(message, file=sys.stderr, flush=True)


@dataclass
class Evaluation:
    """Results plus what the figures need.

    Attributes
    ----------
    results : dict
        Every number (see the module docstring).
    policy_set : PolicySet
        The final policies.
    initial : dict of int -> FatasPolicy
        The initial policies.
    config : TrainingConfig
        The training settings (rollout settings for the figures).
    """

    results: dict
    policy_set: PolicySet
    initial: dict
    config: TrainingConfig


# --------------------------------------------------------------------------- loading


def load_initial_policies(directory, manifest):
    """Each waypoint's initial policy (``initial_file``), verified against its sha256.

    Parameters
    ----------
    directory : str
    manifest : dict

    Returns
    -------
    dict of int -> FatasPolicy

    Raises
    ------
    PolicyError
        A missing, modified or unreadable initial policy file.
    """
    out = {}
    for entry in manifest['waypoints']:
        name = entry.get('initial_file')
        if not name:
            raise PolicyError(f'{directory}: the manifest entry of waypoint {entry.get("id")} '
                              'has no initial_file (trained by an older train_policies?)')
        out[entry['id']] = load_policy_file(os.path.join(directory, str(name)),
                                            entry.get('initial_sha256'))
    return out


def training_config(directory, manifest):
    """The manifest's training settings as a :class:`TrainingConfig`.

    Settings this version does not know (a directory trained by another version) are
    left out; the evaluation only needs the rollout settings.

    Returns
    -------
    config : TrainingConfig
    ignored : list of str
        The unknown setting names.

    Raises
    ------
    PolicyError
        If a known setting has a bad value.
    """
    raw = manifest.get('training') or {}
    if not isinstance(raw, dict):
        raise PolicyError(f'{directory}: the manifest training settings are not a mapping')
    known = {f.name for f in fields(TrainingConfig)}
    ignored = sorted(k for k in raw if k not in known)
    try:
        config = TrainingConfig.from_dict({k: v for k, v in raw.items() if k in known})
    except WorkspaceError as exc:
        raise PolicyError(f'{directory}: the manifest training settings are invalid: '
                          f'{exc}') from None
    return config, ignored


def disturbed_points(workspace, seed):
    """The disturbed goal of every waypoint and where it comes from.

    The paper workspace uses the paper's own (Table III,
    :data:`~ahpf_nav_ros.core.costs.PAPER_DISTURBED_GOALS`); any other gets a seeded
    uniform random goal inside each region (and inside the free space).

    Returns
    -------
    points : dict of int -> ndarray, shape (2,)
    source : str
    """
    if tables.is_paper_workspace(workspace):
        goals = cost_tables.PAPER_DISTURBED_GOALS
        return ({w: np.array(p, dtype=float) for w, p in goals.items()},
                'the paper\'s disturbed goals (Table III), also used as the start points')
    rng = np.random.default_rng(seed)
    out = {}
    for wp in workspace.waypoints:
        for _ in range(1000):
            p = rng.uniform(wp.lower, wp.upper)
            if workspace.contains(p):
                break
        else:  # a region is inside the free space by validation; this is paranoia
            p = np.array(wp.center, dtype=float)
        out[wp.id] = p
    return out, (f'a seeded uniform random goal in each region (seed {seed}), also used as '
                 'the start points')


# --------------------------------------------------------------------------- computing


def v_star_matrix(workspace, ids, points, resolution, shifts, log=_stderr, label=''):
    """V* between every ordered pair of points, and its relative change h -> h/2.

    Returns
    -------
    value, change : ndarray, shape (n, n)
        NaN on the diagonal and where fast marching could not reach (with a note).
    notes : list of str
    """
    n = len(ids)
    value = np.full((n, n), np.nan)
    change = np.full((n, n), np.nan)
    notes = []
    for j, wid in enumerate(ids):
        rows = [i for i in range(n) if i != j]
        if not rows:
            continue
        starts = np.array([points[ids[i]] for i in rows])
        t0 = time.perf_counter()
        try:
            v, rel = optimal_cost_refined(workspace.free_space, starts, points[wid],
                                          workspace.alpha, workspace.beta, resolution,
                                          shifts=shifts)
        except ValueError as exc:
            notes.append(f'V* toward waypoint {wid} ({label}) failed: {exc}')
            log(f'[V*] {label}: goal {wid}: FAILED ({exc})')
            continue
        value[rows, j] = v
        change[rows, j] = rel
        log(f'[V*] {label}: goal {wid} ({j + 1}/{n}) done in {time.perf_counter() - t0:.1f} s')
    return value, change, notes


def _rrt_job(job):
    """One transition's RRT* trials (top level so a process pool can run it)."""
    from ahpf_nav_ros.evaluation.rrt_star import DEFAULT_RANGE, rrt_star_trials

    i, j, free_space, start, goal, alpha, beta, trials, vertices, seed, planner_range = job
    options = {'planner_range': DEFAULT_RANGE if planner_range is None else planner_range}
    t0 = time.perf_counter()
    stats = rrt_star_trials(free_space, start, goal, alpha, beta, trials=trials,
                            vertices=vertices, seed=seed, **options)
    stats['wall_s'] = time.perf_counter() - t0
    stats['range'] = options['planner_range']
    return i, j, stats


def rrt_matrix(workspace, ids, points, trials, vertices, seed, planner_range=None, jobs=1,
               log=_stderr, label=''):
    """RRT* mean (std) over seeded trials for every transition.

    Returns
    -------
    dict
        ``mean``, ``std``, ``ompl_mean``, ``time_mean``, ``first_solution_time_mean``
        (n, n); ``failures`` (n, n) int; ``trial_costs`` (n, n, trials); ``trials``,
        ``vertices``, ``range``, ``seed``, ``wall_s``.
    """
    n = len(ids)
    pairs = tables.off_diagonal(n)
    jobs_list = [(i, j, workspace.free_space, points[ids[i]], points[ids[j]],
                  workspace.alpha, workspace.beta, trials, vertices, seed, planner_range)
                 for i, j in pairs]
    out = {k: np.full((n, n), np.nan) for k in ('mean', 'std', 'ompl_mean', 'time_mean',
                                                'first_solution_time_mean')}
    out['failures'] = np.zeros((n, n), dtype=int)
    out['trial_costs'] = np.full((n, n, trials), np.nan)
    out.update(trials=int(trials), vertices=int(vertices), seed=int(seed), range=None)
    t0 = time.perf_counter()

    def store(done, i, j, stats):
        for key, src in (('mean', 'mean'), ('std', 'std')):
            out[key][i, j] = stats[src]
        ompl = stats['ompl_costs']
        out['ompl_mean'][i, j] = float(np.mean(ompl[np.isfinite(ompl)])) \
            if np.isfinite(ompl).any() else np.nan
        out['time_mean'][i, j] = float(np.mean(stats['times']))
        first = stats['first_solution_times']
        out['first_solution_time_mean'][i, j] = float(np.nanmean(first)) \
            if np.isfinite(first).any() else np.nan
        out['failures'][i, j] = stats['failures']
        out['trial_costs'][i, j] = stats['costs']
        out['range'] = stats['range']
        log(f'[RRT*] {label}: {ids[i]}->{ids[j]} ({done}/{len(pairs)}): '
            f'{stats["mean"]:.3f} ({stats["std"]:.3f}) over {trials} trials, '
            f'{np.mean(stats["times"]):.2f} s per query, {stats["failures"]} failed')

    if jobs > 1 and len(jobs_list) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn: the parent has run numba kernels and may hold threads; OMPL is imported
        # only inside the workers
        ctx = multiprocessing.get_context('spawn')
        with ProcessPoolExecutor(max_workers=min(jobs, len(jobs_list)), mp_context=ctx) as pool:
            futures = [pool.submit(_rrt_job, job) for job in jobs_list]
            for done, fut in enumerate(as_completed(futures), 1):
                store(done, *fut.result())
    else:
        for done, job in enumerate(jobs_list, 1):
            store(done, *_rrt_job(job))
    out['wall_s'] = time.perf_counter() - t0
    return out


def _paper_set(set_name, ids):
    ref = tables.PAPER[set_name]
    paper = {'tables': {'costs': ref['cost_table'], 'cycles': ref['cycle_table'],
                        'rrt': ref['rrt_table']},
             'initial': ref['initial'], 'final': ref['final'], 'rrt_mean': ref['rrt_mean'],
             'rrt_std': ref['rrt_std'], 'cycles': tables.paper_cycle_rows(set_name, ids[0]),
             'headline': ref['headline']}
    if ref['headline']:
        h = ref['headline']
        # the paper's 76.64 % from its own numbers (214.60 -> 50.37) is 76.53 %
        paper['headline_recomputed_pct'] = tables.decrease_pct(h['initial_route_initial'],
                                                               h['atsp_final'])
    return paper


def evaluate_set(name, workspace, ids, points, points_source, matrices, status, options,
                 paper, log=_stderr):
    """Every number of one goal set (centres or disturbed) given its cost matrices."""
    t0 = time.perf_counter()
    v_star, v_change, notes = v_star_matrix(workspace, ids, points, options['vstar_resolution'],
                                            options['vstar_shifts'], log=log, label=name)
    t_vstar = time.perf_counter() - t0
    rrt = None
    if options['rrt']:
        rrt = rrt_matrix(workspace, ids, points, options['rrt_trials'],
                         options['rrt_vertices'], options['seed'], options['rrt_range'],
                         options['jobs'], log=log, label=name)
    costs = {'initial': matrices['initial'], 'final': matrices['final'],
             'rrt': None if rrt is None else rrt['mean'], 'v_star': v_star}
    ratios = {k: tables.ratio_stats(ids, costs[k], v_star) for k in tables.COST_KINDS
              if costs[k] is not None}
    paper_set = _paper_set(name, ids) if paper else None
    if paper_set is not None:
        for k, key in (('paper_initial', 'initial'), ('paper_final', 'final'),
                       ('paper_rrt', 'rrt_mean')):
            ratios[k] = tables.ratio_stats(ids, paper_set[key], v_star)
    cycles = tables.cycle_table(ids, {k: v for k, v in costs.items() if v is not None})
    atsp = {k: tables.atsp_summary(ids, costs[k]) for k in ('final', 'initial', 'rrt', 'v_star')
            if costs[k] is not None and np.isfinite(costs[k][~np.eye(len(ids), dtype=bool)]).any()}
    return {
        'name': name, 'title': SET_TITLES[name], 'tables': tables.SET_TABLES[name],
        'points': {w: [float(v) for v in points[w]] for w in ids},
        'points_source': points_source, 'costs': costs, 'status': status,
        'v_star_rel_change': v_change, 'v_star_time_s': t_vstar, 'rrt': rrt,
        'ratios': ratios, 'cycles': cycles, 'atsp': atsp, 'paper': paper_set,
        'notes': notes,
    }


def _history_costs(history):
    """Per-iteration costs from an optimiser history (numbers, or dicts with a cost)."""
    if not isinstance(history, list) or not history:
        return None
    out = []
    for item in history:
        if isinstance(item, (int, float)) and not isinstance(item, bool):
            out.append(float(item))
            continue
        if isinstance(item, dict):
            for key in ('cost', 'mean_cost', 'total_cost', 'J', 'value'):
                value = item.get(key)
                if isinstance(value, (int, float)) and not isinstance(value, bool):
                    out.append(float(value))
                    break
            else:
                return None
            continue
        return None
    return out


def _history_labels(history):
    """Short labels of the evaluations in an optimiser history (``initial``, ``1``, ...)."""
    out = []
    for k, item in enumerate(history):
        if isinstance(item, dict) and item.get('iteration') == 0 and item.get('label'):
            out.append(str(item['label']))
        elif isinstance(item, dict) and 'iteration' in item:
            out.append(str(item['iteration']))
        else:
            out.append(str(k))
    return out


def _velocity_timing(policy_set, calls=2000):
    """Median time of one single-point ``PolicySet.velocity`` call, microseconds."""
    wp = policy_set.workspace.waypoints[0]
    other = policy_set.workspace.waypoints[-1]
    p = np.array(other.center, dtype=float) + 0.05
    goal = np.array(wp.center, dtype=float)
    policy_set.velocity(p, goal)
    blocks = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(calls // 5):
            policy_set.velocity(p, goal)
        blocks.append((time.perf_counter() - t0) / (calls // 5))
    return float(np.median(blocks) * 1e6)


def package_versions():
    """Versions of the packages the numbers depend on, plus Python's."""
    out = {'python': platform.python_version()}
    for name in VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git(args, cwd):
    try:
        res = subprocess.run(['git'] + args, cwd=cwd, capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def git_description(path=None):
    """Commit of the source tree (``git describe --always``), ``-dirty`` if changed, or None.

    Changes under ``docs/`` do not count: ``scripts/make_results.sh`` regenerates the
    report and figures there while it runs, which would mark every report dirty.

    Parameters
    ----------
    path : str, optional
        A directory inside the checkout (default: this package's).
    """
    here = path or os.path.dirname(os.path.abspath(__file__))
    root = _git(['rev-parse', '--show-toplevel'], here)
    commit = _git(['describe', '--always'], here) if root else None
    if not commit:
        return None
    changed = _git(['status', '--porcelain', '--untracked-files=no', '--', '.',
                    ':(exclude)docs'], root)
    return commit + '-dirty' if changed else commit


def evaluate_directory(directory, *, rrt=True, rrt_trials=RRT_TRIALS,
                       rrt_vertices=RRT_VERTICES, rrt_range=None, seed=0,
                       vstar_resolution=None, vstar_shifts=4, jobs=1, log=_stderr):
    """Evaluate a policy directory.

    Parameters
    ----------
    directory : str or os.PathLike
        Output of ``train_policies``.
    rrt : bool
        Run the RRT* baseline.
    rrt_trials, rrt_vertices : int
        RRT* trials per transition and tree size (paper: 50, 700).
    rrt_range : float, optional
        RRT* maximum edge length, metres (default
        :data:`~ahpf_nav_ros.evaluation.rrt_star.DEFAULT_RANGE`).
    seed : int
        Seed of the first RRT* trial (trial ``k`` uses ``seed + k``) and of the random
        disturbed goals of a non-paper workspace.
    vstar_resolution : float, optional
        Coarse fast-marching grid, metres (default: the training ``vstar_resolution``).
    vstar_shifts : int
        Shifted grids per resolution in :func:`optimal_cost_refined`.
    jobs : int
        Processes for the RRT* trials.
    log : callable
        Progress lines.

    Returns
    -------
    Evaluation

    Raises
    ------
    PolicyError
        If the directory is not a valid policy directory.
    """
    t_start = time.perf_counter()
    directory = os.fspath(directory)
    policy_set = PolicySet.load(directory)
    manifest = policy_set.manifest
    config, ignored = training_config(directory, manifest)
    initial = load_initial_policies(directory, manifest)
    workspace = policy_set.workspace
    ids = workspace.waypoint_ids
    table = manifest.get('transition_costs') or {}
    if list(table.get('ids', [])) != ids:
        raise PolicyError(f'{directory}: the manifest transition costs are for waypoints '
                          f'{table.get("ids")}, the workspace has {ids}')
    paper = tables.is_paper_workspace(workspace)
    options = {'rrt': bool(rrt), 'rrt_trials': int(rrt_trials),
               'rrt_vertices': int(rrt_vertices), 'rrt_range': rrt_range, 'seed': int(seed),
               'vstar_resolution': float(vstar_resolution or config.vstar_resolution),
               'vstar_shifts': int(vstar_shifts), 'jobs': int(jobs)}
    log(f'evaluating {directory}: {workspace.name}, {len(ids)} waypoints, method '
        f'{manifest.get("method")!r}')

    sets = {}
    centres = cost_tables.waypoint_points(workspace)
    _, c_init = policy_set.transition_costs('initial')
    _, c_final = policy_set.transition_costs('final')
    status = {k: np.array(table.get(f'{k}_status', np.full((len(ids),) * 2, -1)))
              for k in ('initial', 'final')}
    sets['centres'] = evaluate_set(
        'centres', workspace, ids, centres, 'the region centres (costs from the manifest)',
        {'initial': c_init, 'final': c_final}, status, options, paper, log)

    points, source = disturbed_points(workspace, seed)
    t0 = time.perf_counter()
    log('[rollouts] disturbed goals: initial and final policies ...')
    _, d_init, s_init = cost_tables.transition_costs(workspace, initial, config, points)
    _, d_final, s_final = cost_tables.transition_costs(workspace, policy_set.policies,
                                                       config, points)
    t_roll = time.perf_counter() - t0
    sets['disturbed'] = evaluate_set(
        'disturbed', workspace, ids, points, source, {'initial': d_init, 'final': d_final},
        {'initial': s_init, 'final': s_final}, options, paper, log)

    entries = manifest['waypoints']
    safety = []
    history, labels = {}, {}
    per_waypoint = []
    for entry in entries:
        stats = entry.get('stats') or {}
        s = dict(entry.get('safety') or {})
        s['id'] = entry['id']
        s['fell_back_to_initial'] = bool(stats.get('fell_back_to_initial', False))
        safety.append(s)
        opt = stats.get('optimiser') if isinstance(stats.get('optimiser'), dict) else None
        costs = _history_costs(opt.get('history')) if opt else None
        if costs is not None:
            history[entry['id']] = costs
            labels[entry['id']] = _history_labels(opt['history'])
        per_waypoint.append({
            'id': entry['id'], 'time_s': stats.get('time_s'),
            'initial_qp_s': (stats.get('initial') or {}).get('time_s'),
            'optimiser_s': opt.get('time_s') if opt else None,
            'basis_size': stats.get('basis_size'),
            'unchanged': entry.get('sha256') == entry.get('initial_sha256')})
    timings = manifest.get('timings') or {}
    results = {
        'schema': SCHEMA,
        'created': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
        'policy_dir': os.path.abspath(directory),
        'manifest_created': manifest.get('created'),
        'manifest_sha256': hashlib.sha256(
            json.dumps(manifest, sort_keys=True).encode()).hexdigest(),
        'workspace': {'name': workspace.name, 'ids': ids, 'alpha': workspace.alpha,
                      'beta': workspace.beta, 'robot_radius': workspace.robot_radius,
                      'bounds': list(workspace.bounds)},
        'method': manifest.get('method'),
        'method_note': METHOD_NOTES.get(manifest.get('method'), 'unknown method'),
        'training_seed': manifest.get('seed'),
        'paper_workspace': paper,
        'options': options,
        'manifest_atsp': manifest.get('atsp'),
        'sets': sets,
        'safety': {'passed': bool(manifest.get('safety_passed')), 'waypoints': safety},
        'training': {'train_s': timings.get('train_s'), 'jobs': timings.get('jobs'),
                     'per_waypoint': per_waypoint,
                     'per_waypoint_sum_s': float(sum(p['time_s'] or 0.0
                                                     for p in per_waypoint)),
                     # waypoints the last train_policies run found up to date
                     'reused': [w for w in ids
                                if str(w) not in (timings.get('per_waypoint_s') or {})]},
        'optimiser': {'history': history, 'labels': labels,
                      'note': None if history else
                      'the manifest holds no optimiser history (method '
                      f'{manifest.get("method")!r})'},
        'timings': {},
        'versions': package_versions(),
        'git': git_description(),
        'commands': [],
        'notes': sets['centres']['notes'] + sets['disturbed']['notes'] + (
            [f'training settings unknown to this version, ignored: {", ".join(ignored)}']
            if ignored else []),
        'figures': [],
    }
    results['timings'] = {
        'v_star_s': sum(s['v_star_time_s'] for s in sets.values()),
        'rrt_s': sum(s['rrt']['wall_s'] for s in sets.values() if s['rrt']),
        'rrt_query_mean_s': (float(np.nanmean(np.concatenate(
            [s['rrt']['time_mean'][np.isfinite(s['rrt']['time_mean'])]
             for s in sets.values()]))) if rrt else None),
        'disturbed_rollouts_s': t_roll,
        'velocity_call_us': _velocity_timing(policy_set),
        'evaluation_s': time.perf_counter() - t_start,
    }
    return Evaluation(results, policy_set, initial, config)


# --------------------------------------------------------------------------- output


def to_jsonable(value):
    """``value`` with arrays as lists, NaN / inf as None, int keys as strings."""
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_json(results, path):
    """Write the results as JSON, atomically."""
    text = json.dumps(to_jsonable(results), indent=1, sort_keys=True, allow_nan=False)
    atomic_write(path, (text + '\n').encode())


def md_table(headers, rows):
    """A GitHub markdown table; the first column left-aligned, the rest right-aligned."""
    def esc(cell):
        return str(cell).replace('|', '\\|')

    out = ['| ' + ' | '.join(esc(h) for h in headers) + ' |',
           '|' + '|'.join([':---'] + ['---:'] * (len(headers) - 1)) + '|']
    out.extend('| ' + ' | '.join(esc(c) for c in row) + ' |' for row in rows)
    return '\n'.join(out)


def _md_matrix(ids, a, b=None, digits=2, b_missing='fail'):
    rows = []
    for i, wid in enumerate(ids):
        cells = [f'**{wid}**']
        for j in range(len(ids)):
            if i == j:
                cells.append('-')
            elif b is None:
                cells.append(tables.fnum(a[i, j], digits))
            else:
                second = tables.fnum(b[i, j], digits, missing=b_missing)
                cells.append(f'{tables.fnum(a[i, j], digits)} ({second})')
        rows.append(cells)
    return md_table(['start \\ goal'] + [str(w) for w in ids], rows)


def _fmt_cycle(cycle):
    return ' → '.join(str(w) for w in cycle)


def _md_set(res, set_name, figures):
    s = res['sets'][set_name]
    ids = res['workspace']['ids']
    t = s['tables']
    paper = s['paper']
    costs = s['costs']
    lines = [f'## {s["title"].capitalize()} (analogue of the paper\'s {t["costs"]}, '
             f'{t["cycles"]} and {t["rrt"]})', '']
    lines.append('Points: ' + ', '.join(f'{w} {tables.coord_text(s["points"][w])}' for w in ids)
                 + f' — {s["points_source"]}.')
    lines.append('')
    lines += [f'### Transition costs, initial (final) — {t["costs"]} analogue', '',
              _md_matrix(ids, costs['initial'], costs['final']), '']
    if paper:
        lines += [f'Paper, {t["costs"]} (published numbers, their map and cost '
                  'computation): initial (final)', '',
                  _md_matrix(ids, paper['initial'], paper['final']), '']
    lines += [f'### V* (fast marching, refined from h = '
              f'{res["options"]["vstar_resolution"]:g} m to h/2 and extrapolated)', '',
              _md_matrix(ids, costs['v_star'], digits=3), '',
              f'Largest relative change h → h/2 (a conservative error bar): '
              f'{_nanmax(s["v_star_rel_change"]):.2e}.', '']
    headers, rows = tables.transition_rows(s, ids)
    lines += ['### Every transition against V*', '', md_table(headers, rows), '']
    headers, rows = tables.ratio_summary_rows(s)
    lines += ['Ratio to V* over the transitions'
              + (' (the paper\'s numbers divided by *our* V* on *our* reconstruction of '
                 'its map: indicative only)' if paper else '') + ':', '',
              md_table(headers, rows), '']
    headers, rows = tables.cycle_rows(s)
    kind = ('every directed Hamiltonian cycle' if s['cycles']['kind'] == 'all'
            else 'the ATSP-best and file-order cycles')
    lines += [f'### Cycle sums — {t["cycles"]} analogue ({kind}, sorted by the final sum; '
              'decrease = 100 (initial − final) / initial)', '', md_table(headers, rows), '']
    if paper and paper.get('headline'):
        h = paper['headline']
        lines += [f'The paper\'s headline: initial route {tables.cycle_label(h["initial_route"])}'
                  f' costs {h["initial_route_initial"]:.2f} initially, ATSP cycle '
                  f'{tables.cycle_label(h["atsp_cycle"])} {h["atsp_final"]:.2f} finally, '
                  f'"a {h["decrease_pct"]:.2f}% decrease" (its own numbers give '
                  f'{paper["headline_recomputed_pct"]:.2f}%).', '']
    lines += ['### ATSP', '']
    rows = []
    for kind_name, a in s['atsp'].items():
        bp = a['best_path']
        rows.append([tables.KIND_LABELS[kind_name] + ' costs', _fmt_cycle(a['cycle']),
                     tables.fnum(a['cost'], 3), _fmt_cycle(bp['order']),
                     tables.fnum(bp['cost'], 3)])
    lines += [md_table(['on', 'best cycle', 'cycle cost', 'best open path', 'path cost'],
                       rows), '']
    if s['rrt'] is not None:
        r = s['rrt']
        lines += [f'### RRT* — {t["rrt"]} analogue ({r["vertices"]} vertices, {r["trials"]} '
                  f'trials, range {r["range"]:g} m, seeds {r["seed"]}..'
                  f'{r["seed"] + r["trials"] - 1}): mean (std)', '',
                  _md_matrix(ids, r['mean'], r['std'], b_missing='-'), '',
                  f'Mean planning time per query {_nanmean(r["time_mean"]):.3f} s; '
                  f'runs without a solution: {int(np.sum(r["failures"]))}.', '']
        if paper:
            lines += [f'Paper, {t["rrt"]} (their RRT*, their cost computation): mean (std)',
                      '', _md_matrix(ids, paper['rrt_mean'], paper['rrt_std']), '']
    for fig in figures:
        if fig.get('set') == set_name:
            lines += [f'![{fig["caption"]}]({fig["link"]})', '', f'*{fig["caption"]}*', '']
    return lines


def _nanmax(a):
    a = np.asarray(a, dtype=float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else math.nan


def _nanmean(a):
    a = np.asarray(a, dtype=float)
    return float(np.nanmean(a)) if np.isfinite(a).any() else math.nan


def _summary_lines(res):
    lines = []
    for name in ('centres', 'disturbed'):
        s = res['sets'].get(name)
        if s is None:
            continue
        parts = []
        for kind in tables.COST_KINDS:
            st = s['ratios'].get(kind)
            if st is not None:
                parts.append(f'{tables.KIND_LABELS[kind]} {tables.fnum(st["mean"], 3)} mean / '
                             f'{tables.fnum(st["worst"], 3)} worst')
        decreases = [r['decrease_pct'] for r in s['cycles']['rows']
                     if math.isfinite(r['decrease_pct'])]
        dec = (f'; cycle decrease {min(decreases):.1f}–{max(decreases):.1f}%'
               if decreases else '')
        lines.append(f'- {s["title"].capitalize()}: cost / V* — ' + ', '.join(parts) + dec
                     + f'; ATSP cycle (final costs) {_fmt_cycle(s["atsp"]["final"]["cycle"])}'
                     f' = {tables.fnum(s["atsp"]["final"]["cost"], 3)}.')
    if res['safety']['passed']:
        lines.append('- Dense safety check: passed for every waypoint.')
    else:
        lines.append('- Dense safety check: FAILED for at least one waypoint.')
    tr = res['training']
    lines.append('- Training: ' + tables.training_text(tr) + '.')
    return lines


def render_markdown(res, report_path=None):
    """The markdown report of a results dict.

    Parameters
    ----------
    res : dict
        From :func:`evaluate_directory` (``res['figures']`` filled in by the caller).
    report_path : str, optional
        Where the report goes; figure links are made relative to its directory.

    Returns
    -------
    str
    """
    base = os.path.dirname(os.path.abspath(report_path)) if report_path else os.getcwd()
    figures = []
    for fig in res.get('figures', []):
        fig = dict(fig)
        fig['link'] = os.path.relpath(fig['path'], base).replace(os.sep, '/')
        figures.append(fig)
    ws = res['workspace']
    lines = [f'# Evaluation: {ws["name"]}', '',
             f'Generated {res["created"]} by `evaluate_policies` from the policy directory '
             f'trained {res.get("manifest_created")} (training method **{res["method"]}**: '
             f'{res["method_note"]}).', '']
    if res['paper_workspace']:
        lines += ['This is the paper\'s synthetic workspace (same waypoint ids, centres and '
                  'cost weights; the obstacles are our reconstruction of its Fig. 1), so the '
                  'paper\'s published numbers (Tables I–VI) are shown beside ours. They are '
                  'quoted verbatim from the paper and were computed on its own map with its '
                  'own cost computation: compare orders of magnitude and trends, and use V* '
                  '(the exact optimum on our map) as the yardstick for ours.', '']
    lines += ['Every cost is `J = ∫ α r² + β |u|² dt` with '
              f'α = {ws["alpha"]:g}, β = {ws["beta"]:g}; a transition i → j starts at point i '
              'and follows policy j to point j (row = start, column = goal). V* is the exact '
              'optimal cost (eikonal equation by fast marching); RRT* is OMPL\'s RRT* with the '
              'exact straight-segment cost.', '', '## Summary', '']
    lines += _summary_lines(res)
    lines.append('')
    for name in ('centres', 'disturbed'):
        lines += _md_set(res, name, figures)
    lines += ['## Safety (dense check, from the manifest)', '',
              'Worst inward speed n·u over the dense boundary sample and a grid of goals '
              'over each region (must be > 0).', '']
    rows = []
    for s in res['safety']['waypoints']:
        wp, wg = s.get('worst_point') or [math.nan] * 2, s.get('worst_goal') or [math.nan] * 2
        rows.append([str(s['id']), f'{s.get("worst_margin", math.nan):+.4f}',
                     f'({wp[0]:.3f}, {wp[1]:.3f})', f'({wg[0]:.3f}, {wg[1]:.3f})',
                     f'{s.get("n_points")} × {s.get("n_goals")}',
                     'passed' if s.get('passed') else 'FAILED',
                     'yes' if s['fell_back_to_initial'] else 'no'])
    lines += [md_table(['waypoint', 'worst n·u (m/s)', 'at', 'for goal', 'points × goals',
                        'result', 'fell back to initial'], rows), '']
    for fig in figures:
        if fig.get('set') == 'field':
            lines += [f'![{fig["caption"]}]({fig["link"]})', '', f'*{fig["caption"]}*', '']
    lines += ['## Training', '']
    rows = [[str(p['id']), tables.fnum(p['time_s'], 1), tables.fnum(p['initial_qp_s'], 2),
             tables.fnum(p['optimiser_s'], 1) if p['optimiser_s'] is not None else '-',
             str(p['basis_size']), 'yes' if p['unchanged'] else 'no']
            for p in res['training']['per_waypoint']]
    lines += [md_table(['waypoint', 'total (s)', 'initial QP (s)', 'optimiser (s)',
                        'basis size', 'final == initial'], rows), '']
    hist = res['optimiser']['history']
    if hist:
        lines += ['Optimiser: mean evaluated cost over the waypoint\'s training starts and '
                  'goals, per evaluation (from the manifest; the best evaluated policy is '
                  'kept):', '']
        width = max(len(v) for v in hist.values())
        longest = max(res['optimiser']['labels'].values(), key=len)
        rows = [[str(w)] + [tables.fnum(c, 3) for c in v] + [''] * (width - len(v))
                for w, v in hist.items()]
        lines += [md_table(['waypoint'] + longest, rows), '']
    else:
        lines += [f'Training curves: {res["optimiser"]["note"]}.', '']
    for fig in figures:
        if fig.get('set') == 'training':
            lines += [f'![{fig["caption"]}]({fig["link"]})', '', f'*{fig["caption"]}*', '']
    tm = res['timings']
    tr = res['training']
    rows = [['training (manifest)', tables.training_text(tr)],
            ['V* (all transitions, both goal sets)', f'{tm["v_star_s"]:.1f} s'],
            ['disturbed-goal rollouts (initial + final)', f'{tm["disturbed_rollouts_s"]:.1f} s'],
            ['one field evaluation, `PolicySet.velocity`, one point',
             f'{tm["velocity_call_us"]:.1f} µs']]
    if tm.get('rrt_query_mean_s') is not None:
        rows += [['RRT*, all trials', f'{tm["rrt_s"]:.1f} s'],
                 ['RRT*, one query (mean)', f'{tm["rrt_query_mean_s"]:.3f} s']]
    rows.append(['this evaluation (numbers, before the figures)', f'{tm["evaluation_s"]:.1f} s'])
    lines += ['## Timings (this machine)', '', md_table(['what', 'time'], rows), '']
    if res['notes']:
        lines += ['## Notes', ''] + [f'- {n}' for n in res['notes']] + ['']
    lines += ['## Reproduce', '']
    cmds = res.get('commands') or []
    if cmds:
        lines += ['```sh'] + cmds + ['```', '']
    if res['paper_workspace']:
        lines += ['`scripts/make_results.sh` runs both for the paper workspace and '
                  'regenerates this report and its figures.', '']
    ver = res['versions']
    lines += ['Package versions: ' + ', '.join(f'{k} {v}' for k, v in ver.items()
                                               if v is not None) + '.']
    if res.get('git'):
        dirty = (' (`-dirty`: the working tree had uncommitted changes)'
                 if res['git'].endswith('-dirty') else '')
        lines.append(f'Source tree: git `{res["git"]}`{dirty}.')
    lines += [f'Policy directory manifest sha256 `{res["manifest_sha256"][:16]}…`, '
              f'training seed {res.get("training_seed")}, evaluation seed '
              f'{res["options"]["seed"]}.', '']
    return '\n'.join(lines)


def write_report(res, path, append=False):
    """Render the markdown report and write it atomically.

    With ``append`` and an existing ``path``, the report follows the file's text after a
    horizontal rule (the whole file is rewritten atomically).
    """
    text = render_markdown(res, path)
    if append and os.path.isfile(path):
        with open(path, encoding='utf-8') as stream:
            text = stream.read().rstrip('\n') + '\n\n---\n\n' + text
    atomic_write(path, text.encode())
