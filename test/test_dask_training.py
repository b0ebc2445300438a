"""Training on a real Dask cluster: a scheduler and two worker processes on localhost.

The same seed gives the same policy files as a local run; a worker killed while it
trains a waypoint is replaced by the other one and the run still completes with the
same files; the policy directory is never half-written. A task whose workers all die is
reported lost, and the waypoints that finished are not trained again; one that raises
is not run again.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from ahpf_nav_ros.core.executors import DaskRunner, emit
from ahpf_nav_ros.core.policy_set import MANIFEST

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_YAML = os.path.join(ROOT, 'config', 'paper_workspace.yaml')


def free_port():
    with socket.socket() as sock:
        sock.bind(('127.0.0.1', 0))
        return sock.getsockname()[1]


def wait_for_workers(address, count, timeout=120):
    from distributed import Client

    with Client(address, timeout='60s') as client:
        client.wait_for_workers(count, timeout=timeout)
        return {info['name']: addr for addr, info in client.scheduler_info()['workers'].items()}


@pytest.fixture
def cluster(tmp_path):
    """``(address, worker processes)`` of a scheduler and two single-threaded workers."""
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    env = dict(os.environ, PYTHONPATH=ROOT, DASK_DISTRIBUTED__WORKER__DAEMON='False')
    logs = open(tmp_path / 'cluster.log', 'w')
    procs = [subprocess.Popen([sys.executable, '-m', 'distributed.cli.dask_scheduler',
                               '--host', '127.0.0.1', '--port', str(port),
                               '--dashboard-address', ':0'], env=env, stdout=logs,
                              stderr=subprocess.STDOUT)]
    workers = []
    for i in range(2):
        workers.append(subprocess.Popen(
            [sys.executable, '-m', 'distributed.cli.dask_worker', address, '--nthreads', '1',
             '--nworkers', '1', '--no-nanny', '--name', f'w{i}', '--dashboard-address', ':0',
             '--local-directory', str(tmp_path / f'w{i}')], env=env, stdout=logs,
            stderr=subprocess.STDOUT))
    procs += workers
    try:
        wait_for_workers(address, 2)
        yield address, workers
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
        logs.close()


def train(args, env=None):
    return subprocess.Popen([sys.executable, '-m', 'ahpf_nav_ros.cli.train', PAPER_YAML,
                             '--no-progress', *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env=dict(os.environ, PYTHONPATH=ROOT, **(env or {})))


def files_of(directory):
    manifest = json.loads((directory / MANIFEST).read_text())
    return {e['id']: (e['file'], e['sha256'], e['initial_file'], e['initial_sha256'])
            for e in manifest['waypoints']}, manifest


METHOD = ['--method', 'qp']


@pytest.fixture(scope='module')
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('local') / 'p'
    proc = train(['--out', str(out), *METHOD])
    text, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, text
    return files_of(out)


def test_dask_run_writes_the_same_files_as_a_local_run(cluster, local_run, tmp_path):
    address, _ = cluster
    out = tmp_path / 'dask'
    proc = train(['--out', str(out), '--scheduler', address, *METHOD])
    text, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, text
    assert 'dashboard http' in text and 'Dask: 2 workers' in text
    files, manifest = files_of(out)
    assert files == local_run[0]
    assert manifest['atsp'] == local_run[1]['atsp']


def test_a_worker_killed_mid_run_is_replaced(cluster, local_run, tmp_path):
    from distributed import Client

    address, workers = cluster
    out = tmp_path / 'killed'
    proc = train(['--out', str(out), '--scheduler', address, *METHOD])
    victim = None
    with Client(address, timeout='30s') as client:
        names = {info['name']: addr
                 for addr, info in client.scheduler_info()['workers'].items()}
        deadline = time.monotonic() + 300
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            busy = client.processing()
            for i, worker in enumerate(workers):
                addr = names.get(f'w{i}')
                if addr and any(key.startswith('waypoint-') for key in busy.get(addr, ())):
                    time.sleep(1.0)        # well inside the waypoint's training
                    victim = worker
                    break
            time.sleep(0.2)
        assert victim is not None, 'no worker was seen training a waypoint'
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=30)
        # the half-done run has not touched the policy directory
        assert not (out / MANIFEST).exists()
    text, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, text
    files, _ = files_of(out)
    assert files == local_run[0]
    assert sum(1 for w in workers if w.poll() is None) == 1


def _job(key, marker_dir):
    """Key 2 kills its worker after 5 s, each time it runs; the others answer at once.

    The 5 s leave the client time to fetch the others' results first, also on a
    loaded machine: a result not yet fetched is lost with its worker and rightly run
    again.
    """
    with open(os.path.join(marker_dir, f'ran-{key}'), 'a') as marker:
        marker.write('.')
    emit({'key': key})
    if key == 2:
        time.sleep(5.0)
        os.kill(os.getpid(), signal.SIGKILL)
    return 10 * key


def test_a_task_whose_workers_all_die_is_lost_and_no_finished_task_runs_again(
        tmp_path, capfd, caplog):
    results, lost, events, lines = {}, {}, [], []
    payloads = [(k, {'fn': _job, 'args': (k, str(tmp_path)), 'threads': 1})
                for k in (1, 2, 3)]
    # a LocalCluster with nannies, which restart a killed worker, as --jobs 2 --dask
    DaskRunner(None, workers=2, log=lines.append).run(
        payloads, events.append, results.__setitem__, on_lost=lost.__setitem__)
    assert results == {1: 10, 3: 30}
    assert list(lost) == [2] and 'died on every try' in lost[2]
    runs = {k: len((tmp_path / f'ran-{k}').read_text()) for k in (1, 2, 3)}
    # the scheduler tried key 2 on a fresh worker several times; each death took the
    # worker that held 1's or 3's result, and those were not computed again
    assert runs[2] >= 2 and runs[1] == 1 and runs[3] == 1
    assert {e['key'] for e in events} == {1, 2, 3}
    assert lines and 'Dask: 2 workers' in lines[0]
    # the progress queue is polled without timeouts the scheduler logs as errors
    said = capfd.readouterr().err + caplog.text
    assert 'Exception while handling op' not in said


def _raises(marker_dir):
    with open(os.path.join(marker_dir, 'ran'), 'a') as marker:
        marker.write('.')
    raise ValueError('a fault of the job itself')


def test_a_task_that_raises_is_not_run_again_and_its_error_reaches_the_caller(tmp_path):
    payloads = [(1, {'fn': _raises, 'args': (str(tmp_path),), 'threads': 1})]
    with pytest.raises(ValueError, match='a fault of the job itself'):
        DaskRunner(None, workers=1, log=lambda m: None).run(
            payloads, lambda e: None, lambda k, r: None)
    # training is deterministic: a rerun would raise the same after as long again
    assert (tmp_path / 'ran').read_text() == '.'
