"""Evaluate a policy directory against V* and RRT*: the results dict, and its JSON.

:func:`evaluate_directory` computes every number ``evaluate_policies`` prints: for the
goals at the region centres (the paper's Tables I, II, V) and for disturbed goals
(Tables III, IV, VI) the initial and final transition costs, V* by fast marching
(:func:`~ahpf_nav_ros.core.optimum.optimal_cost_refined`), RRT* over seeded trials, the
ratio of every cost to V*, the cycle table, the ATSP best cycle and best open path; and
from the manifest the safety check, the timings and the optimiser history.
:func:`ahpf_nav_ros.evaluation.markdown.render_markdown` turns those results into
``docs/results.md``-style markdown.

The results are one plain dict (numpy arrays for matrices, row = start waypoint, column =
goal waypoint, NaN on the diagonal and for failures); :func:`to_jsonable` converts it
for ``--json`` (NaN becomes ``null``). Layout::

    {'schema', 'created', 'policy_dir', 'unavailable': {id: reason}, 'workspace': {...},
     'method', 'method_note', 'speed_law',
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
           'ratios': {kind: cycles.ratio_stats(...)}, 'cycles': cycles.cycle_table(...),
           'atsp': {kind: cycles.atsp_summary(...)}, 'paper': None | {...}}
"""

import datetime
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass, fields

import numpy as np

from ahpf_nav_ros.core import costs as cost_tables
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.errors import PolicyError, WorkspaceError
from ahpf_nav_ros.core.policy_set import atomic_write, FAILED, load_policy_file, PolicySet
from ahpf_nav_ros.core.workspace import Workspace
from ahpf_nav_ros.evaluation import cycles as cycle_tables, paper as paper_tables
from ahpf_nav_ros.evaluation.baselines import (_stderr, RRT_TRIALS, RRT_VERTICES,
                                               rrt_matrix, v_star_matrix)
from ahpf_nav_ros.evaluation.provenance import git_description, package_versions

SCHEMA = 'ahpf_nav_ros.evaluate/1'

METHOD_NOTES = {
    'initial': 'safe minimum-norm initial policies only (QP 13), no optimiser: the '
               '"final" policies are the initial ones',
    'qp': 'policy iteration, improvement step solved exactly as a constrained QP',
    'pgd': "policy iteration with the paper's projected gradient descent (Alg. 3)",
}

SET_TITLES = {'centres': 'goals at the region centres',
              'disturbed': 'disturbed goals'}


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


def trained_only(workspace, ids):
    """``workspace`` with only the waypoints ``ids`` (the same geometry and weights).

    Returns
    -------
    Workspace
        ``workspace`` itself when it has no other waypoint.
    """
    if workspace.waypoint_ids == list(ids):
        return workspace
    data = workspace.to_dict()
    data['waypoints'] = [w for w in data['waypoints'] if w['id'] in ids]
    return Workspace.from_dict(data)


def load_initial_policies(directory, manifest):
    """Each waypoint's initial policy (``initial_file``), verified against its sha256.

    Parameters
    ----------
    directory : str
    manifest : dict

    Returns
    -------
    dict of int -> FatasPolicy
        Trained waypoints only (a waypoint that failed training has no files).

    Raises
    ------
    PolicyError
        A missing, modified or unreadable initial policy file.
    """
    out = {}
    for entry in manifest['waypoints']:
        if entry.get('status') == FAILED:
            continue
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
    if paper_tables.is_paper_workspace(workspace):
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


def _paper_set(set_name, ids):
    ref = paper_tables.PAPER[set_name]
    paper = {'tables': {'costs': ref['cost_table'], 'cycles': ref['cycle_table'],
                        'rrt': ref['rrt_table']},
             'initial': ref['initial'], 'final': ref['final'], 'rrt_mean': ref['rrt_mean'],
             'rrt_std': ref['rrt_std'],
             'cycles': paper_tables.paper_cycle_rows(set_name, ids[0]),
             'headline': ref['headline']}
    if ref['headline']:
        h = ref['headline']
        # the paper's 76.64 % from its own numbers (214.60 -> 50.37) is 76.53 %
        paper['headline_recomputed_pct'] = cycle_tables.decrease_pct(
            h['initial_route_initial'], h['atsp_final'])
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
    ratios = {k: cycle_tables.ratio_stats(ids, costs[k], v_star)
              for k in cycle_tables.COST_KINDS if costs[k] is not None}
    paper_set = _paper_set(name, ids) if paper else None
    if paper_set is not None:
        for k, key in (('paper_initial', 'initial'), ('paper_final', 'final'),
                       ('paper_rrt', 'rrt_mean')):
            ratios[k] = cycle_tables.ratio_stats(ids, paper_set[key], v_star)
    cycles = cycle_tables.cycle_table(ids, {k: v for k, v in costs.items() if v is not None})
    atsp = {k: cycle_tables.atsp_summary(ids, costs[k])
            for k in ('final', 'initial', 'rrt', 'v_star') if costs[k] is not None
            and np.isfinite(costs[k][~np.eye(len(ids), dtype=bool)]).any()}
    return {
        'name': name, 'title': SET_TITLES[name], 'tables': paper_tables.SET_TABLES[name],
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
    wp = policy_set.workspace.waypoint(policy_set.waypoint_ids[0])
    other = policy_set.workspace.waypoint(policy_set.waypoint_ids[-1])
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
    table = manifest.get('transition_costs') or {}
    if list(table.get('ids', [])) != workspace.waypoint_ids:
        raise PolicyError(f'{directory}: the manifest transition costs are for waypoints '
                          f'{table.get("ids")}, the workspace has {workspace.waypoint_ids}')
    unavailable = {w: policy_set.unavailable_reason(w) for w in workspace.waypoint_ids
                   if not policy_set.available(w)}
    if not policy_set.waypoint_ids:
        raise PolicyError(f'{directory}: no waypoint was trained, nothing to evaluate ('
                          + '; '.join(unavailable.values()) + ')')
    for reason in unavailable.values():
        log(f'{reason}: unavailable, left out of every table')
    # Every table is over the trained waypoints: rows and columns of the others go.
    keep = np.ix_(*[[workspace.waypoint_ids.index(w) for w in policy_set.waypoint_ids]] * 2)
    workspace = trained_only(workspace, policy_set.waypoint_ids)
    ids = workspace.waypoint_ids
    paper = paper_tables.is_paper_workspace(workspace)
    options = {'rrt': bool(rrt), 'rrt_trials': int(rrt_trials),
               'rrt_vertices': int(rrt_vertices), 'rrt_range': rrt_range, 'seed': int(seed),
               'vstar_resolution': float(vstar_resolution or config.vstar_resolution),
               'vstar_shifts': int(vstar_shifts), 'jobs': int(jobs)}
    log(f'evaluating {directory}: {workspace.name}, {len(ids)} waypoints, method '
        f'{manifest.get("method")!r}')

    sets = {}
    centres = cost_tables.waypoint_points(workspace)
    c_init = policy_set.transition_costs('initial')[1][keep]
    c_final = policy_set.transition_costs('final')[1][keep]
    full = (len(policy_set.workspace.waypoint_ids),) * 2
    status = {k: np.array(table.get(f'{k}_status', np.full(full, -1)))[keep]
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
        if entry['id'] in unavailable:
            continue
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
        'unavailable': unavailable,
        'workspace': {'name': workspace.name, 'ids': ids, 'alpha': workspace.alpha,
                      'beta': workspace.beta, 'robot_radius': workspace.robot_radius,
                      'bounds': list(workspace.bounds)},
        'method': manifest.get('method'),
        'method_note': METHOD_NOTES.get(manifest.get('method'), 'unknown method'),
        # files written before the law was recorded flew the paper's law
        'speed_law': manifest.get('speed_law', 'paper'),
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
