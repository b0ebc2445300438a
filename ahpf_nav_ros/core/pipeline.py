"""Train every waypoint of a workspace and write the policy directory.

Per waypoint: the safe minimum-norm policy (eq. 13), then (unless ``method='initial'``)
the optimiser, then the dense safety check of what is saved. Then the initial and final
transition-cost matrices and the ATSP visiting cycle go into the manifest. A waypoint
for which no safe field exists (:class:`~ahpf_nav_ros.core.safety.UnsafeWaypointError`)
does not stop the run: it is recorded as failed, with the reason, and the others are
trained and written.

Waypoints train in this process, in local worker processes or on a Dask cluster
(:mod:`.executors`); the files are the same wherever they trained.

Re-running with the same workspace, settings and seed reuses every waypoint whose files
are intact. The directory is always a complete policy set: new policy files get names
of their own (``waypoint_<id>-<sha>.npz``, so they never overwrite a file the current
manifest names), the new manifest replaces the old one atomically, and only then are
the files nobody names any more removed. An interrupted or killed run leaves the old
set (and perhaps some unreferenced new files, removed by the next run).
"""

import datetime
import hashlib
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

from ahpf_nav_ros.core import costs as cost_tables
from ahpf_nav_ros.core import run_lock, waypoint_state
from ahpf_nav_ros.core.basis import build_basis, build_panels
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.executors import emit, make_runner
from ahpf_nav_ros.core.policy import FatasPolicy, goal_features_for
from ahpf_nav_ros.core.policy_set import (FAILED, SCHEMA_VERSION, PolicySet,
                                          atomic_write, json_digest, load_policy_file,
                                          policy_bytes, read_manifest, sha256_file,
                                          waypoint_file,
                                          write_json, write_manifest)
from ahpf_nav_ros.core.safety import (UnsafeWaypointError, dense_check, dense_sample,
                                      initial_policy)
from ahpf_nav_ros.core.workspace import Workspace


def peak_memory_gb():
    """The peak resident memory of this process so far, GB (None where unknown).

    A worker process trains or checks one waypoint after another, so after a waypoint
    this is at least what that waypoint needed: what each of ``--jobs N`` must have.
    """
    try:
        import resource
    except ImportError:     # not on this platform
        return None
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # kilobytes on Linux, bytes on macOS
    return peak / (1e9 if sys.platform == 'darwin' else 1e6)


def _print(message):
    print(message, flush=True)


def stages(config):
    """Progress stages of one waypoint: the initial QP, then each optimiser round."""
    if config.method == 'initial':
        return 1
    return 1 + config.iterations + (1 if config.warm_start == 'eikonal' else 0)


def train_waypoint(workspace, wid, config, seed=0, log=_print, progress=None, state=None):
    """Train one waypoint (BLAS single-threaded, see :func:`_train_waypoint`).

    Parameters
    ----------
    workspace : Workspace
    wid : int
    config : TrainingConfig
    seed : int
    log : callable
    progress : callable, optional
        ``progress(done, total, text)`` after each stage (:func:`stages`).
    state : str or os.PathLike, optional
        A file for the waypoint's state after each finished stage
        (:mod:`.waypoint_state`): if it holds the state of a run with the same
        workspace, settings, seed and waypoint, training continues from there, with
        the same result as if it had never stopped. Left in place when the waypoint is
        done: the caller removes it once the result is stored (a stop in between must
        not lose the waypoint).

    Returns
    -------
    initial : FatasPolicy
    final : FatasPolicy
    info : dict
        Timings, QP statistics, optimiser history and the dense safety check of the
        saved (final) policy.

    Raises
    ------
    UnsafeWaypointError
        If no safe field exists for some goal of the waypoint.
    """
    # The matrices here are small (K ~ 100-1000) and the parallel work is the compiled
    # rollouts' threads and the waypoint processes: a multi-threaded BLAS only competes
    # with them. Measured on 2 cores with another job running: B^T B for 4,600 x 118
    # took 96-137 ms with OpenBLAS's threads and 4 ms on one.
    with threadpool_limits(limits=1, user_api='blas'):
        return _train_waypoint(workspace, wid, config, seed, log, progress, state)


def _safe_initial(workspace, wid, config, log):
    """The safe initial policy of a waypoint, refining the panels where it fails.

    Returns
    -------
    panels, basis, dense, initial, init_info, refinements, refine
        ``refine``: the refinements ``build_basis`` was given, to build the basis again.
    """
    waypoint = workspace.waypoint(wid)
    refine = []
    goal_steps = 0
    panels = None
    while True:
        if panels is None:
            # a finer goal grid keeps the basis and its dense sample; refined panels don't
            panels, basis = build_basis(workspace, config, refine)
            log(f'[waypoint {wid}] {len(basis)} basis functions, {len(panels)} panels')
            dense = dense_sample(basis, panels, config)
        try:
            initial, init_info = initial_policy(
                basis, panels, waypoint, config, log=lambda m: log(f'[waypoint {wid}]{m}'),
                dense=dense, speed_law=config.speed_law,
                gain=np.sqrt(workspace.alpha / workspace.beta))
            init_info['rbf_grid'] = config.rbf_grid
            return (panels, basis, dense, initial, init_info, len(refine) + goal_steps,
                    refine)
        except UnsafeWaypointError as exc:
            if len(refine) + goal_steps >= config.refine_rounds:
                raise
            if exc.kind == 'dense' and _between_training_goals(waypoint, config, exc.goal):
                # the fields at the training goals are safe, their blend between them
                # is not: the rows depend on the goal (through r^2), the weights only
                # bilinearly; closer training goals make the blend's error smaller
                goal_steps += 1
                config = replace(config, rbf_grid=config.rbf_grid + 1)
                log(f'[waypoint {wid}] not safe yet (dense, between the training goals, '
                    f'at ({exc.goal[0]:.2f}, {exc.goal[1]:.2f})); '
                    f'{config.rbf_grid} x {config.rbf_grid} training goals')
                continue
            # finer panels where it failed: the field there must change faster than
            # the sources behind the panels let it
            refine.append((np.array([c[:2] for c in exc.conflicts]).reshape(-1, 2),
                           config.refine_radius))
            panels = None
            where = ', '.join(f'({x:.2f}, {y:.2f})' for x, y, _ in exc.conflicts[:3])
            log(f'[waypoint {wid}] not safe yet ({exc.kind}, near {where}); refining the '
                f'panels within {config.refine_radius:g} m of {len(exc.conflicts)} points')


def _between_training_goals(waypoint, config, goal):
    """Is ``goal`` (shape (2,), m) none of the waypoint's training goals?"""
    centres = goal_features_for(waypoint, config).centers
    return bool(np.min(np.linalg.norm(centres - np.asarray(goal)[None], axis=1)) > 1e-9)


def _stored(state_file, key, log, wid):
    """The state of an interrupted run of this waypoint, or None."""
    if state_file is None:
        return None
    found, why = waypoint_state.load_state(state_file, key)
    if found is None and why:
        log(f'[waypoint {wid}] {state_file} not used: {why}; training from the start')
    return found


def _train_waypoint(workspace, wid, config, seed, log, progress, state_file=None):
    t0 = time.perf_counter()
    total = stages(config)
    if progress:
        progress(0, total, 'started')
    waypoint = workspace.waypoint(wid)
    key = waypoint_state.state_key(workspace, config, seed, wid)
    # the safe initial policy alone is one stage: there is nothing to keep or resume
    keep = state_file is not None and config.method != 'initial'
    stored = _stored(state_file, key, log, wid) if keep else None
    resume = None
    if stored is None:
        panels, basis, dense, initial, init_info, refinements, refine = _safe_initial(
            workspace, wid, config, log)
        constraints = init_info.pop('constraints')
    else:
        # the panels and the dense sample are built again as the first run built them
        t0 -= stored.elapsed_s
        refine, refinements = stored.refine, stored.refinements
        panels, _ = build_panels(workspace, config, refine)
        initial, init_info, constraints = stored.initial, stored.init_info, stored.constraints
        dense = dense_sample(initial.basis, panels, config)
        if stored.optimiser is not None:
            resume = dict(stored.optimiser, constraints=constraints)
        log(f'[waypoint {wid}] resumed from {state_file}: the initial policy'
            + ('' if resume is None else f' and {resume["round"]} improvement rounds')
            + ' of an interrupted run')

    def save(constraints, optimiser=None):
        if keep:
            waypoint_state.save_state(state_file, waypoint_state.WaypointState(
                key, refine, refinements, init_info, initial, constraints, optimiser,
                elapsed_s=time.perf_counter() - t0))

    if stored is None:
        save(constraints)
    # the dense check and the optimiser use the goal grid the initial policy needed
    config = replace(config, rbf_grid=init_info['rbf_grid'])
    if progress:
        progress(1, total, 'initial policy')
    info = {'initial': init_info, 'basis_size': len(initial.basis), 'panels': len(panels),
            'method': config.method,
            'refinements': refinements}
    final = initial
    if config.method != 'initial':
        from ahpf_nav_ros.core.optimise import optimise_policy

        def step(done, text):
            if progress:
                progress(min(1 + done, total), total, text)

        def on_round(opt_state):
            opt_state = dict(opt_state)
            save(opt_state.pop('constraints'), opt_state)

        final, opt_info = optimise_policy(
            workspace, initial, panels, waypoint, config, seed=seed,
            log=lambda m: log(f'[waypoint {wid}] {m}'), constraints=constraints, dense=dense,
            progress=step, resume=resume, on_round=on_round)
        info['optimiser'] = opt_info
    if stored is not None:
        # what this run did not do itself (the manifest's record of the resumption)
        info['resumed_after_round'] = None if resume is None else resume['round']
    report = dense_check(final, panels, waypoint, config, sample=dense)
    if not report.passed:
        log(f'[waypoint {wid}] final policy failed the dense check '
            f'({report.worst_margin:+.4f} m/s); keeping the initial policy')
        final = initial
        report = dense_check(final, panels, waypoint, config, sample=dense)
        info['fell_back_to_initial'] = True
    info['safety'] = report.to_dict()
    info['time_s'] = time.perf_counter() - t0
    info['peak_memory_gb'] = peak_memory_gb()
    log(f'[waypoint {wid}] done in {info["time_s"]:.1f} s, dense worst margin '
        f'{report.worst_margin:+.4f} m/s ({"passed" if report.passed else "FAILED"})'
        + memory_text(info['peak_memory_gb']))
    if progress:
        progress(total, total, 'done')
    return initial, final, info


def check_waypoint(workspace, wid, config, log=_print):
    """The feasibility step of one waypoint: its safe initial policy, no optimiser.

    The same basis, QP, cutting planes, margin backoff and panel refinement as
    :func:`train_waypoint`, so a waypoint that passes here trains (the optimiser falls
    back to the initial policy rather than fail); seconds to a minute per waypoint,
    so a map can be fixed before a long training run.

    Returns
    -------
    dict
        ``id``, ``feasible``, ``panels``, ``margins`` (per training goal, m/s, after any
        backoff), ``dense_worst_margin`` (m/s), ``refinements``, ``time_s``,
        ``peak_memory_gb`` (:func:`peak_memory_gb`), and
        ``error`` / ``details`` when infeasible.
    """
    with threadpool_limits(limits=1, user_api='blas'):
        t0 = time.perf_counter()
        out = {'id': wid}
        try:
            panels, _, _, _, info, refinements, _ = _safe_initial(workspace, wid, config,
                                                                  log)
        except UnsafeWaypointError as exc:
            out.update(feasible=False, error=exc.summary(), details=exc.to_dict())
        else:
            out.update(feasible=True, panels=len(panels), margins=info['margins'],
                       dense_worst_margin=info['safety']['worst_margin'],
                       refinements=refinements)
        out['time_s'] = time.perf_counter() - t0
        out['peak_memory_gb'] = peak_memory_gb()
        return out


def memory_text(peak):
    """``', peak memory X GB'`` for a log line, or nothing when the peak is unknown."""
    return '' if peak is None else f', peak memory {peak:.1f} GB'


def _event_log(wid):
    """A ``log`` callable that sends each line to the runner as a log event."""
    return lambda message: emit({'kind': 'log', 'wid': wid, 'text': message})


def _train_job(ws_dict, wid, cfg_dict, seed, out_dir=None):
    """A waypoint's training as a worker runs it: events out, arrays back.

    With ``out_dir`` (a policy directory this worker can write) the waypoint keeps its
    state there between stages (:mod:`.waypoint_state`).
    """
    workspace = Workspace.from_dict(ws_dict)
    config = TrainingConfig(**cfg_dict)
    t0 = time.perf_counter()
    log = _event_log(wid)

    def progress(done, total, text):
        emit({'kind': 'progress', 'wid': wid, 'done': done, 'total': total, 'text': text})

    try:
        state = None if out_dir is None else waypoint_state.state_path(out_dir, wid)
        initial, final, info = train_waypoint(workspace, wid, config, seed, log=log,
                                              progress=progress, state=state)
    except UnsafeWaypointError as exc:
        log(f'[waypoint {wid}] FAILED: {exc.summary()}')
        progress(stages(config), stages(config), 'failed')
        return {'status': FAILED, 'error': exc.summary(), 'details': exc.to_dict(),
                'time_s': time.perf_counter() - t0}
    return {'status': 'trained', 'initial': initial.to_arrays(), 'final': final.to_arrays(),
            'info': info}


#: ``details['kind']`` of a waypoint whose worker process died (not a safety verdict).
WORKER_DIED = 'worker died'


def _lost_message(wid, why):
    """The error line of a waypoint whose worker died (see :mod:`.executors`)."""
    return (f'waypoint {wid}: {why}: killed by the system, most often for lack of '
            'memory (large maps hold gigabytes per job, docs/performance.md); the other '
            'waypoints are kept: train it again where it has more memory '
            '(--waypoints, fewer jobs beside it)')


def _lost_training(wid, why):
    return {'status': FAILED, 'error': _lost_message(wid, why),
            'details': {'kind': WORKER_DIED}, 'time_s': 0.0}


def _lost_check(wid, why):
    return {'id': wid, 'feasible': False, 'error': _lost_message(wid, why),
            'details': {'kind': WORKER_DIED}, 'time_s': 0.0}


def _check_job(ws_dict, wid, cfg_dict):
    """A waypoint's feasibility step as a worker runs it."""
    return check_waypoint(Workspace.from_dict(ws_dict), wid, TrainingConfig(**cfg_dict),
                          log=_event_log(wid))


def _threads(jobs):
    return max(1, (os.cpu_count() or 1) // max(1, jobs))


def _run(workspace, job, ids, args, jobs, scheduler, log, progress, dask_local=False,
         lost=None, on_outcome=None):
    """Run ``job(ws_dict, wid, *args)`` for every id on the chosen runner.

    ``lost(wid, why)`` gives the outcome of a waypoint whose worker died (and logs it);
    ``on_outcome(wid, outcome)`` is called as each job's outcome arrives.
    """
    runner = make_runner(jobs, scheduler, dask_local=dask_local, log=log)
    ws_dict = workspace.to_dict()
    payloads = [(wid, {'fn': job, 'args': (ws_dict, wid) + tuple(args),
                       'threads': _threads(jobs) if jobs > 1 else None}) for wid in ids]
    results = {}

    def on_event(event):
        if event.get('kind') == 'log':
            log(event['text'])
        elif progress is not None:
            progress(event)

    def on_result(wid, outcome):
        results[wid] = outcome
        if on_outcome is not None:
            on_outcome(wid, outcome)

    def on_lost(wid, why):
        results[wid] = lost(wid, why)
        log(f'[waypoint {wid}] FAILED: {results[wid]["error"]}')

    runner.run(payloads, on_event, on_result, on_lost=on_lost)
    return results, runner.name


def _selected(workspace, ids):
    """The workspace's waypoint ids (workspace order) that are in ``ids``, all if None.

    Raises
    ------
    ValueError
        If ``ids`` names a waypoint the workspace does not have.
    """
    known = workspace.waypoint_ids
    unknown = sorted(set(ids or []) - set(known))
    if unknown:
        raise ValueError(f'no waypoint {unknown} in {workspace.name} (it has {known})')
    return [wid for wid in known if ids is None or wid in ids]


def check_workspace(workspace, config=None, jobs=1, scheduler=None, log=_print,
                    waypoints=None):
    """:func:`check_waypoint` for every waypoint (``train_policies --check``).

    ``waypoints`` (ids, optional) checks those only; an unknown id is a ValueError.

    Returns
    -------
    list of dict
        In workspace order.
    """
    config = config or workspace.training_config
    ids = _selected(workspace, waypoints)
    results, _ = _run(workspace, _check_job, ids, (config.to_dict(),),
                      jobs, scheduler, log, None, lost=_lost_check)
    return [results[wid] for wid in ids]


#: Waypoints a run has finished so far, for a later run if this one is interrupted
#: (killed, Ctrl-C): ``{'settings_hash', 'waypoints': [manifest entries]}``, their
#: policy files beside it. Removed once the manifest holds them.
CHECKPOINT = 'checkpoint.json'


def _read_checkpoint(out_dir):
    try:
        with open(os.path.join(out_dir, CHECKPOINT), encoding='utf-8') as stream:
            return json.load(stream)
    except (OSError, ValueError):
        return None


def _trained_entry(wid, outcome):
    """A trained waypoint's manifest entry, its two policies and their files' bytes."""
    init_pol = FatasPolicy.from_arrays(outcome['initial'])
    final_pol = FatasPolicy.from_arrays(outcome['final'])
    info = outcome['info']
    entry = {'id': wid, 'status': 'trained', 'safety': info['safety'], 'stats': info}
    blobs = {}
    for key, pol in (('', final_pol), ('initial_', init_pol)):
        data = policy_bytes(pol)
        sha = hashlib.sha256(data).hexdigest()
        name = waypoint_file(wid, initial=bool(key), digest=sha)
        blobs[name] = data
        entry[f'{key}file'] = name
        entry[f'{key}sha256'] = sha
    return entry, init_pol, final_pol, blobs


def _reusable(out_dir, manifest, settings_hash):
    """Waypoint entries of an existing manifest that can be reused as they are."""
    if not manifest or manifest.get('settings_hash') != settings_hash:
        return {}
    out = {}
    for entry in manifest.get('waypoints', []):
        if entry.get('status') == FAILED:
            continue          # a failure is tried again
        ok = True
        for key in ('file', 'initial_file'):
            path = os.path.join(out_dir, str(entry.get(key)))
            sha = entry.get('sha256' if key == 'file' else 'initial_sha256')
            ok &= os.path.isfile(path) and sha256_file(path) == sha
        if ok:
            out[entry['id']] = entry
    return out


def train_workspace(workspace, out_dir, config=None, seed=0, jobs=1, waypoints=None,
                    log=_print, scheduler=None, progress=None, dask_local=False, only=None):
    """Train a workspace's waypoints and write the policy directory.

    Parameters
    ----------
    workspace : Workspace
    out_dir : str or os.PathLike
        Policy directory (created if needed).
    config : TrainingConfig, optional
        Defaults to the workspace file's ``training:`` settings.
    seed : int
        Seed of every random choice of the optimiser.
    jobs : int
        Waypoints trained in parallel on this machine.
    waypoints : list of int, optional
        Ids to (re)train; the others are reused from an existing directory when
        possible and trained otherwise.
    log : callable
        Receives every log line (also those of workers).
    scheduler : str, optional
        Address of a running Dask scheduler to train on.
    progress : callable, optional
        ``progress(event)`` with ``wid``, ``done``, ``total``, ``text`` per stage.
    dask_local : bool
        With ``jobs > 1``: a Dask LocalCluster instead of a process pool.
    only : list of int, optional
        Train (or reuse) these waypoints and no others. A part of a directory is not a
        policy directory, so no manifest is written: the waypoints go to the checkpoint,
        which a later run with the same settings reuses, as it does an interrupted run's.
        For measuring a map that takes longer than a sitting a few waypoints at a time.

    Returns
    -------
    PolicySet
        Failed waypoints are in its ``failed``. With ``only``: those waypoints, and a
        ``manifest`` holding only their ``waypoints`` entries and ``partial: True``.

    Raises
    ------
    ValueError
        If ``only`` names a waypoint the workspace does not have.
    DirectoryBusyError
        At once, if another run is training into ``out_dir`` (:mod:`.run_lock`).
    """
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    with run_lock.hold(out_dir, log=log):
        return _train_into(workspace, out_dir, config or workspace.training_config, seed,
                           jobs, waypoints, log, scheduler, progress, dask_local, only)


def _train_into(workspace, out_dir, config, seed, jobs, waypoints, log, scheduler, progress,
                dask_local, only):
    """:func:`train_workspace` once it holds the directory's lock."""
    ws_dict = workspace.to_dict()
    settings = {'workspace_hash': workspace.content_hash(), 'training': config.to_dict(),
                'seed': seed}
    settings_hash = json_digest(settings)
    try:
        old = read_manifest(out_dir)
    except Exception:  # noqa: BLE001 - any unreadable old manifest just means retrain
        old = None
    reuse = _reusable(out_dir, old, settings_hash)
    # what an interrupted run with the same settings had finished
    resumed = {wid: entry for wid, entry in
               _reusable(out_dir, _read_checkpoint(out_dir), settings_hash).items()
               if wid not in reuse}
    reuse.update(resumed)
    ids = workspace.waypoint_ids
    wanted = _selected(workspace, only)
    todo = [wid for wid in wanted if wid not in reuse or (waypoints and wid in waypoints)]
    for wid in wanted:
        if wid not in todo:
            log(f'[waypoint {wid}] ' + ('finished by an interrupted run, reused'
                                        if wid in resumed else 'up to date, reused'))
    finished = {wid: e for wid, e in resumed.items() if wid not in todo}
    trained_now = {}

    def checkpoint(wid, outcome):
        # a long run (hours per waypoint on large maps) keeps what it has finished: the
        # policy files (named by their content, so no current file is overwritten)
        # and the checkpoint, written atomically; the manifest waits for the end
        if outcome['status'] == FAILED:
            return
        entry, init_pol, final_pol, blobs = _trained_entry(wid, outcome)
        for name, data in blobs.items():
            atomic_write(os.path.join(out_dir, name), data)
        finished[wid] = entry
        trained_now[wid] = (entry, init_pol, final_pol)
        write_json(os.path.join(out_dir, CHECKPOINT),
                   {'settings_hash': settings_hash, 'waypoints': list(finished.values())})
        waypoint_state.clear_states(out_dir, [wid])

    t0 = time.perf_counter()
    outcomes, where = {}, 'nothing to train'
    if todo:
        # a Dask scheduler's workers may be other machines, without this directory
        keep = os.path.abspath(out_dir) if scheduler is None else None
        outcomes, where = _run(workspace, _train_job, todo, (config.to_dict(), seed, keep),
                               jobs, scheduler, log, progress, dask_local,
                               lost=_lost_training, on_outcome=checkpoint)
    train_time = time.perf_counter() - t0

    initial, final, entries = {}, {}, []
    for wid in wanted:
        outcome = outcomes.get(wid)
        if outcome is not None and outcome['status'] == FAILED:
            entries.append({'id': wid, 'status': FAILED, 'error': outcome['error'],
                            'details': outcome['details'],
                            'stats': {'time_s': outcome['time_s']}})
            continue
        if outcome is not None:
            entry, init_pol, final_pol = trained_now[wid]
        else:
            entry = dict(reuse[wid], status='trained')
            init_pol = load_policy_file(os.path.join(out_dir, entry['initial_file']),
                                        entry['initial_sha256'])
            final_pol = load_policy_file(os.path.join(out_dir, entry['file']), entry['sha256'])
        initial[wid], final[wid] = init_pol, final_pol
        entries.append(entry)
    failures = {e['id']: e['error'] for e in entries if e.get('status') == FAILED}
    failed = list(failures)
    trained = [wid for wid in ids if wid in final]
    if only is not None:
        log(f'kept {len(trained)} of {len(ids)} waypoints in {out_dir} ({CHECKPOINT}, no '
            f'manifest: a part)' + (f', failed: {failed}' if failed else '')
            + f', {train_time:.1f} s training')
        return PolicySet(workspace, final, manifest={'partial': True, 'waypoints': entries},
                         failed=failures)

    log('transition costs (initial and final policies) ...')
    _, c_init, s_init = cost_tables.transition_costs(workspace, initial, config)
    _, c_final, s_final = cost_tables.transition_costs(workspace, final, config)
    atsp = {'cycle': [], 'cost': None}
    if len(trained) >= 2:
        from ahpf_nav_ros.core.tsp import penalised, solve_atsp_cycle

        rows = [ids.index(wid) for wid in trained]
        order, cycle_cost = solve_atsp_cycle(penalised(c_final[np.ix_(rows, rows)]))
        atsp = {'cycle': [trained[k] for k in order], 'cost': float(cycle_cost)}
    elif trained:
        atsp = {'cycle': list(trained), 'cost': 0.0}
    manifest = {
        'schema_version': SCHEMA_VERSION,
        'created': datetime.datetime.now(datetime.timezone.utc).isoformat(),
        'workspace': ws_dict,
        'workspace_hash': workspace.content_hash(),
        'training': config.to_dict(),
        'seed': seed,
        'settings_hash': settings_hash,
        'method': config.method,
        'speed_law': config.speed_law,
        'waypoints': entries,
        'failed_waypoints': failed,
        'transition_costs': {'ids': ids, 'initial': cost_tables.matrix_to_json(c_init),
                             'final': cost_tables.matrix_to_json(c_final),
                             'initial_status': s_init.tolist(),
                             'final_status': s_final.tolist()},
        'atsp': atsp,
        'timings': {'train_s': train_time, 'jobs': jobs, 'runner': where,
                    'per_waypoint_s': {str(w): (o['info']['time_s'] if 'info' in o
                                                else o['time_s'])
                                       for w, o in outcomes.items()}},
        'safety_passed': all(e['safety']['passed'] for e in entries if 'safety' in e),
    }
    _commit(out_dir, manifest)
    try:
        os.unlink(os.path.join(out_dir, CHECKPOINT))
    except FileNotFoundError:
        pass
    log(f'wrote {out_dir} ({len(trained)} of {len(ids)} waypoints trained'
        + (f', failed: {failed}' if failed else '') + f', {train_time:.1f} s training)')
    return PolicySet.load(out_dir)


def _commit(out_dir, manifest):
    """Write the manifest (the commit; the policy files it names are written already),
    then drop stale files."""
    write_manifest(out_dir, manifest)
    waypoint_state.clear_states(out_dir, [e['id'] for e in manifest['waypoints']
                                          if e.get('status') != FAILED], temporary=True)
    keep = {e.get(k) for e in manifest['waypoints'] for k in ('file', 'initial_file')}
    for name in os.listdir(out_dir):
        if name.startswith('waypoint_') and name.endswith('.npz') and name not in keep:
            try:
                os.unlink(os.path.join(out_dir, name))
            except OSError:
                pass
