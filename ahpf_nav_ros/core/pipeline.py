"""Train every waypoint of a workspace and write the policy directory.

Per waypoint: the safe minimum-norm policy (eq. 13), then (unless ``method='initial'``)
the optimiser, then the dense safety check of what is saved. Then the initial and final
transition-cost matrices and the ATSP visiting cycle go into the manifest.

Re-running with the same workspace, settings and seed reuses every waypoint whose
files are intact. New files are staged in ``.staging/`` and moved into place only when
all waypoints are done; the old manifest is removed first, so an interrupted run never
leaves a manifest that points at files it does not describe.
"""

import datetime
import hashlib
import json
import os
import shutil
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from ahpf_nav_ros.core import costs as cost_tables
from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.policy import FatasPolicy
from ahpf_nav_ros.core.policy_set import (MANIFEST, SCHEMA_VERSION, PolicySet, policy_bytes,
                                          load_policy_file, read_manifest, sha256_file,
                                          waypoint_file,
                                          write_manifest)
from ahpf_nav_ros.core.safety import dense_check, dense_sample, initial_policy
from ahpf_nav_ros.core.workspace import Workspace

STAGING = '.staging'


def _hash_json(value):
    text = json.dumps(value, sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()


def _print(message):
    print(message, flush=True)


def train_waypoint(workspace, wid, config, seed=0, log=_print):
    """Train one waypoint (BLAS single-threaded, see :func:`_train_waypoint`).

    Parameters
    ----------
    workspace : Workspace
    wid : int
    config : TrainingConfig
    seed : int
    log : callable

    Returns
    -------
    initial : FatasPolicy
    final : FatasPolicy
    info : dict
        Timings, QP statistics, optimiser history and the dense safety check of the
        saved (final) policy.
    """
    # The matrices here are small (K ~ 100-1000) and the parallel work is the compiled
    # rollouts' threads and the waypoint processes: a multi-threaded BLAS only competes
    # with them. Measured on 2 cores with another job running: B^T B for 4,600 x 118
    # took 96-137 ms with OpenBLAS's threads and 4 ms on one.
    with threadpool_limits(limits=1, user_api='blas'):
        return _train_waypoint(workspace, wid, config, seed, log)


def _train_waypoint(workspace, wid, config, seed, log):
    t0 = time.perf_counter()
    waypoint = workspace.waypoint(wid)
    panels, basis = build_basis(workspace, config)
    log(f'[waypoint {wid}] {len(basis)} basis functions, {len(panels)} panels')
    dense = dense_sample(basis, panels, config)
    initial, init_info = initial_policy(basis, panels, waypoint, config,
                                        log=lambda m: log(f'[waypoint {wid}]{m}'),
                                        dense=dense, speed_law=config.speed_law,
                                        gain=np.sqrt(workspace.alpha / workspace.beta))
    constraints = init_info.pop('constraints')
    info = {'initial': init_info, 'basis_size': len(basis), 'method': config.method}
    final = initial
    if config.method != 'initial':
        from ahpf_nav_ros.core.optimise import optimise_policy

        final, opt_info = optimise_policy(workspace, initial, panels, waypoint, config,
                                          seed=seed, log=lambda m: log(f'[waypoint {wid}] {m}'),
                                          constraints=constraints, dense=dense)
        info['optimiser'] = opt_info
    report = dense_check(final, panels, waypoint, config, sample=dense)
    if not report.passed:
        log(f'[waypoint {wid}] final policy failed the dense check '
            f'({report.worst_margin:+.4f} m/s); keeping the initial policy')
        final = initial
        report = dense_check(final, panels, waypoint, config, sample=dense)
        info['fell_back_to_initial'] = True
    info['safety'] = report.to_dict()
    info['time_s'] = time.perf_counter() - t0
    log(f'[waypoint {wid}] done in {info["time_s"]:.1f} s, dense worst margin '
        f'{report.worst_margin:+.4f} m/s ({"passed" if report.passed else "FAILED"})')
    return initial, final, info


def _train_job(args):
    ws_dict, wid, cfg_dict, seed = args
    workspace = Workspace.from_dict(ws_dict)
    initial, final, info = train_waypoint(workspace, wid, TrainingConfig(**cfg_dict), seed)
    return wid, initial.to_arrays(), final.to_arrays(), info


def _reusable(out_dir, manifest, settings_hash):
    """Waypoint entries of an existing manifest that can be reused as they are."""
    if not manifest or manifest.get('settings_hash') != settings_hash:
        return {}
    out = {}
    for entry in manifest.get('waypoints', []):
        ok = True
        for key in ('file', 'initial_file'):
            path = os.path.join(out_dir, str(entry.get(key)))
            sha = entry.get('sha256' if key == 'file' else 'initial_sha256')
            ok &= os.path.isfile(path) and sha256_file(path) == sha
        if ok:
            out[entry['id']] = entry
    return out


def train_workspace(workspace, out_dir, config=None, seed=0, jobs=1, waypoints=None,
                    log=_print):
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
        Waypoints trained in parallel (processes).
    waypoints : list of int, optional
        Ids to (re)train; the others are reused from an existing directory when
        possible and trained otherwise.
    log : callable

    Returns
    -------
    PolicySet
    """
    config = config or workspace.training_config
    out_dir = os.fspath(out_dir)
    os.makedirs(out_dir, exist_ok=True)
    ws_dict = workspace.to_dict()
    settings = {'workspace_hash': workspace.content_hash(), 'training': config.to_dict(),
                'seed': seed}
    settings_hash = _hash_json(settings)
    try:
        old = read_manifest(out_dir)
    except Exception:  # noqa: BLE001 - any unreadable old manifest just means retrain
        old = None
    reuse = _reusable(out_dir, old, settings_hash)
    ids = workspace.waypoint_ids
    todo = [wid for wid in ids if wid not in reuse or (waypoints and wid in waypoints)]
    for wid in ids:
        if wid not in todo:
            log(f'[waypoint {wid}] up to date, reused')
    t0 = time.perf_counter()
    results = {}
    if jobs > 1 and len(todo) > 1:
        args = [(ws_dict, wid, config.to_dict(), seed) for wid in todo]
        with ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as pool:
            for wid, init_arr, final_arr, info in pool.map(_train_job, args):
                results[wid] = (FatasPolicy.from_arrays(init_arr),
                                FatasPolicy.from_arrays(final_arr), info)
    else:
        for wid in todo:
            results[wid] = train_waypoint(workspace, wid, config, seed, log=log)
    train_time = time.perf_counter() - t0

    initial, final, entries = {}, {}, []
    staging = os.path.join(out_dir, STAGING)
    os.makedirs(staging, exist_ok=True)
    for wid in ids:
        if wid in results:
            init_pol, final_pol, info = results[wid]
            files = {}
            for tag, pol in (('', final_pol), ('_initial', init_pol)):
                name = waypoint_file(wid, initial=bool(tag))
                data = policy_bytes(pol)
                with open(os.path.join(staging, name), 'wb') as stream:
                    stream.write(data)
                files[tag] = (name, hashlib.sha256(data).hexdigest())
            entry = {'id': wid, 'file': files[''][0], 'sha256': files[''][1],
                     'initial_file': files['_initial'][0],
                     'initial_sha256': files['_initial'][1], 'safety': info['safety'],
                     'stats': info}
        else:
            entry = reuse[wid]
            init_pol = load_policy_file(os.path.join(out_dir, entry['initial_file']),
                                        entry['initial_sha256'])
            final_pol = load_policy_file(os.path.join(out_dir, entry['file']), entry['sha256'])
        initial[wid], final[wid] = init_pol, final_pol
        entries.append(entry)

    log('transition costs (initial and final policies) ...')
    _, c_init, s_init = cost_tables.transition_costs(workspace, initial, config)
    _, c_final, s_final = cost_tables.transition_costs(workspace, final, config)
    from ahpf_nav_ros.core.tsp import solve_atsp_cycle

    order, cycle_cost = solve_atsp_cycle(_penalised(c_final))
    manifest = {
        'schema_version': SCHEMA_VERSION,
        'created': datetime.datetime.now(datetime.timezone.utc).isoformat(),
        'workspace': ws_dict,
        'workspace_hash': workspace.content_hash(),
        'training': config.to_dict(),
        'seed': seed,
        'settings_hash': settings_hash,
        'method': config.method,
        'waypoints': entries,
        'transition_costs': {'ids': ids, 'initial': cost_tables.matrix_to_json(c_init),
                             'final': cost_tables.matrix_to_json(c_final),
                             'initial_status': s_init.tolist(),
                             'final_status': s_final.tolist()},
        'atsp': {'cycle': [ids[k] for k in order], 'cost': float(cycle_cost)},
        'timings': {'train_s': train_time, 'jobs': jobs,
                    'per_waypoint_s': {str(w): results[w][2]['time_s'] for w in results}},
        'safety_passed': all(e['safety']['passed'] for e in entries),
    }
    # Commit: drop the old manifest, move the new files in, write the new manifest.
    manifest_path = os.path.join(out_dir, MANIFEST)
    if os.path.exists(manifest_path) and results:
        os.unlink(manifest_path)
    for name in os.listdir(staging):
        os.replace(os.path.join(staging, name), os.path.join(out_dir, name))
    shutil.rmtree(staging, ignore_errors=True)
    write_manifest(out_dir, manifest)
    log(f'wrote {out_dir} ({len(ids)} waypoints, {train_time:.1f} s training)')
    return PolicySet.load(out_dir)


def _penalised(costs):
    """Replace failed (NaN) transitions by a large cost so the ATSP avoids them."""
    out = np.array(costs, dtype=float)
    off = ~np.eye(len(out), dtype=bool)
    finite = out[off & np.isfinite(out)]
    big = 10.0 * (finite.max() if finite.size else 1.0) * len(out)
    out[off & ~np.isfinite(out)] = big
    np.fill_diagonal(out, 0.0)
    return out
