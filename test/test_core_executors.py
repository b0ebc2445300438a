"""Local worker processes that die: the other jobs finish, and nothing is lost.

Real processes killed with SIGKILL (what the out-of-memory killer sends), real
training of the paper map (safe initial policies only), real files.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from ahpf_nav_ros.core import pipeline
from ahpf_nav_ros.core.executors import ProcessRunner, WorkerDiedError
from ahpf_nav_ros.core.policy_set import PolicySet


def _job(key, marker_dir):
    """Key 2 dies every time it runs, key 3 the first time only; the others answer."""
    marker = os.path.join(marker_dir, f'ran-{key}')
    first = not os.path.exists(marker)
    open(marker, 'w').close()
    if key == 2 or (key == 3 and first):
        os.kill(os.getpid(), signal.SIGKILL)
    return 10 * key


def _payloads(keys, marker_dir):
    return [(k, {'fn': _job, 'args': (k, str(marker_dir)), 'threads': 1}) for k in keys]


def test_jobs_a_dead_worker_took_with_it_run_again_alone(tmp_path):
    results, lost, lines = {}, {}, []
    runner = ProcessRunner(2, log=lines.append)
    runner.run(_payloads([1, 2, 4], tmp_path), lambda e: None, results.__setitem__,
               on_lost=lost.__setitem__)
    # 2 died in the pool and again alone; 1 and 4 answered, in the pool or alone
    assert results == {1: 10, 4: 40}
    assert list(lost) == [2] and 'also when it ran alone' in lost[2]
    assert len(lines) == 1 and 'died' in lines[0]


def test_a_job_that_died_once_answers_when_it_runs_alone(tmp_path):
    results, lost = {}, {}
    ProcessRunner(2, log=lambda m: None).run(_payloads([1, 3], tmp_path), lambda e: None,
                                             results.__setitem__, on_lost=lost.__setitem__)
    assert results == {1: 10, 3: 30} and lost == {}


def test_without_a_handler_a_lost_job_raises_after_the_others_finish(tmp_path):
    results = {}
    with pytest.raises(WorkerDiedError) as info:
        ProcessRunner(2, log=lambda m: None).run(_payloads([2, 5], tmp_path), lambda e: None,
                                                 results.__setitem__)
    assert list(info.value.lost) == [2]
    assert results == {5: 50}


def _raising_job(key):
    if key == 2:
        raise ValueError('a bug in job 2')
    # the others end after it, as long waypoints do
    time.sleep(1.0)
    return 10 * key


def test_a_job_that_raises_lets_the_others_hand_on_their_results_then_raises():
    results = {}
    payloads = [(k, {'fn': _raising_job, 'args': (k,), 'threads': 1}) for k in (1, 2, 3, 4)]
    with pytest.raises(ValueError, match='a bug in job 2') as info:
        ProcessRunner(2, log=lambda m: None).run(payloads, lambda e: None,
                                                 results.__setitem__)
    # before, the error left the pool at once and the jobs after it were never handed on
    assert results == {1: 10, 3: 30, 4: 40}
    assert any('in job 2' in note for note in info.value.__notes__)


# Run in a process of its own: on a fault it hangs, and so would every later test here.
_HELD_NUMBA_LOCK = textwrap.dedent('''
    import json, os
    import numba
    from numba.np.ufunc import parallel
    from ahpf_nav_ros.core.executors import ProcessRunner

    numba.get_num_threads()  # numba makes its start-up lock, as any kernel run here does
    # taken here and never given back, as a worker ended inside set_num_threads leaves it
    parallel._backend_init_process_lock.acquire()
    results = {}
    payloads = [(k, {'fn': os.getpid, 'args': (), 'threads': 1}) for k in (1, 2, 3)]
    ProcessRunner(2, log=print).run(payloads, lambda e: None, results.__setitem__)
    print(json.dumps({'parent': os.getpid(), 'workers': list(results.values())}))
''')


def test_workers_start_numba_without_a_lock_another_process_holds():
    # Python's broken pool ends the surviving workers with SIGTERM, and one inside
    # numba.set_num_threads left numba's fork-shared start-up lock taken: every later
    # worker waited for it forever: the likely reason CI hung in this file for 90 minutes.
    proc = subprocess.Popen([sys.executable, '-c', _HELD_NUMBA_LOCK], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # its hung workers too
        proc.communicate()
        pytest.fail('the workers waited for the lock the parent holds')
    assert proc.returncode == 0, err
    pids = json.loads(out.strip().splitlines()[-1])
    assert len(pids['workers']) == 3 and pids['parent'] not in pids['workers']


def test_a_waypoint_whose_worker_dies_is_recorded_failed_and_the_others_written(
        paper_workspace, paper_config, tmp_path, monkeypatch):
    from dataclasses import replace

    config = replace(paper_config, method='initial')
    real = pipeline.train_waypoint

    def dies_on_2(workspace, wid, *args, **kwargs):
        if wid == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(workspace, wid, *args, **kwargs)

    # the workers are forked from this process, so they train with the patched function
    monkeypatch.setattr(pipeline, 'train_waypoint', dies_on_2)
    lines = []
    out = tmp_path / 'p'
    policy_set = pipeline.train_workspace(paper_workspace, out, config=config, jobs=2,
                                          log=lines.append)
    manifest = PolicySet.load(out).manifest
    assert manifest['failed_waypoints'] == [2]
    entry = next(e for e in manifest['waypoints'] if e['id'] == 2)
    assert entry['details']['kind'] == pipeline.WORKER_DIED
    assert 'worker process died' in entry['error'] and 'more memory' in entry['error']
    assert policy_set.waypoint_ids == [1, 3, 4] and 2 in policy_set.failed
    assert any('[waypoint 2] FAILED' in line for line in lines)
    # a run without the fault trains waypoint 2 only and reuses the others
    monkeypatch.setattr(pipeline, 'train_waypoint', real)
    lines.clear()
    again = pipeline.train_workspace(paper_workspace, out, config=config, jobs=2,
                                     log=lines.append)
    assert again.waypoint_ids == [1, 2, 3, 4]
    assert PolicySet.load(out).manifest['failed_waypoints'] == []
    assert sum('up to date, reused' in line for line in lines) == 3
