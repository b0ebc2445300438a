"""The baselines every cost is compared with: V* by fast marching and RRT* (OMPL).

Both return matrices with row = start waypoint, column = goal waypoint, NaN on the
diagonal and where a baseline could not be computed. OMPL is imported only inside the
RRT* job, so nothing imports it unless RRT* actually runs.
"""

import sys
import time

import numpy as np

from ahpf_nav_ros.core.optimum import optimal_cost_refined
from ahpf_nav_ros.evaluation import cycles

#: The paper protocol of Tables V-VI (the same numbers as
#: :data:`ahpf_nav_ros.evaluation.rrt_star.PAPER_TRIALS` / ``PAPER_VERTICES``, repeated
#: here so that nothing imports OMPL unless RRT* actually runs).
RRT_TRIALS = 50

RRT_VERTICES = 700


def _stderr(message):
    print(message, file=sys.stderr, flush=True)


def v_star_matrix(workspace, ids, points, resolution, shifts, log=_stderr, label='',
                  goals=None):
    """V* between every ordered pair of points, and its relative change h -> h/2.

    ``goals`` (ids, optional) limits it to those columns: the others stay NaN.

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
        if not rows or (goals is not None and wid not in goals):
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
    pairs = cycles.off_diagonal(n)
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
