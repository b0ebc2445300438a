"""One training run per policy directory: the lock of ``core.run_lock``.

The other holder is a real second process (``flock`` between processes), the guarded
call the real ``train_workspace`` on the paper map, and the workers those of the real
local process pool (``executors.ProcessRunner``).
"""

import multiprocessing
import os
import signal
import subprocess
import sys
import time

import pytest

from ahpf_nav_ros.core import pipeline, run_lock
from ahpf_nav_ros.core.run_lock import DirectoryBusyError

#: A run that holds the lock while two pool workers of its own write their pids, then wait.
POOL_HOLDER = '''
import os, sys, time
from ahpf_nav_ros.core import executors, run_lock

def job(path):
    with open(path, 'w') as stream:
        stream.write(str(os.getpid()))
    time.sleep(300)

out, pids = sys.argv[1], sys.argv[2]
with run_lock.hold(out):
    payloads = [(k, {'fn': job, 'args': (f'{pids}/{k}',), 'threads': 1}) for k in range(2)]
    executors.ProcessRunner(2).run(payloads, lambda e: None, lambda k, o: None)
'''

HOLDER = '''
import sys, time
from ahpf_nav_ros.core import run_lock
with run_lock.hold(sys.argv[1]):
    print('held', flush=True)
    time.sleep(120)
'''


@pytest.fixture
def holder(tmp_path):
    """A second process holding the lock of ``tmp_path / 'p'``."""
    out = tmp_path / 'p'
    out.mkdir()
    proc = subprocess.Popen([sys.executable, '-c', HOLDER, str(out)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == 'held'
        yield out, proc
    finally:
        proc.kill()
        proc.wait()


def test_a_second_hold_in_this_process_is_refused_until_the_first_ends(tmp_path):
    with run_lock.hold(str(tmp_path)):
        with pytest.raises(DirectoryBusyError, match='another training run'):
            with run_lock.hold(str(tmp_path)):
                pass
    with run_lock.hold(str(tmp_path)):
        pass
    # the lock is on the directory itself: nothing is left in it
    assert os.listdir(tmp_path) == []


def test_train_workspace_refuses_a_directory_another_process_writes(holder, paper_workspace):
    out, _ = holder
    checkpoint = out / pipeline.CHECKPOINT
    checkpoint.write_text('{"settings_hash": "theirs", "waypoints": []}')
    lines = []
    with pytest.raises(DirectoryBusyError) as err:
        pipeline.train_workspace(paper_workspace, out, log=lines.append)
    # refused before anything was trained, and the other run's files are as they were
    assert lines == []
    assert str(out) in str(err.value)
    assert checkpoint.read_text() == '{"settings_hash": "theirs", "waypoints": []}'
    assert sorted(os.listdir(out)) == [pipeline.CHECKPOINT]


def test_a_killed_holder_leaves_the_directory_free(holder):
    out, proc = holder
    with pytest.raises(DirectoryBusyError):
        with run_lock.hold(str(out)):
            pass
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with run_lock.hold(str(out)):
        pass


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _free(directory):
    try:
        with run_lock.hold(str(directory)):
            return True
    except DirectoryBusyError:
        return False


def _started(event):
    event.set()
    time.sleep(60)


def test_a_forked_child_does_not_keep_the_lock(tmp_path):
    context = multiprocessing.get_context('fork')
    running = context.Event()
    child = context.Process(target=_started, args=(running,))
    with run_lock.hold(str(tmp_path)):
        child.start()
        # the child closes its copy of the descriptor as it starts, before its target
        assert running.wait(60)
    try:
        # the parent let go; the child, which inherited the descriptor, holds nothing
        assert child.is_alive()
        assert _free(tmp_path)
    finally:
        child.kill()
        child.join()


def test_a_killed_parallel_run_frees_the_directory_and_leaves_no_workers(tmp_path):
    out, pids = tmp_path / 'p', tmp_path / 'pids'
    out.mkdir()
    pids.mkdir()
    run = subprocess.Popen([sys.executable, '-c', POOL_HOLDER, str(out), str(pids)])
    try:
        deadline = time.monotonic() + 120
        while len(os.listdir(pids)) < 2 or any(
                not (pids / name).read_text() for name in os.listdir(pids)):
            assert run.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
        workers = [int((pids / name).read_text()) for name in os.listdir(pids)]
        assert all(_alive(pid) for pid in workers) and not _free(out)
        # kill, as a user's `kill -9` would: no signal reaches the workers from it
        run.send_signal(signal.SIGKILL)
        run.wait()
        deadline = time.monotonic() + 60
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(pid) for pid in workers)
        assert _free(out)
    finally:
        run.kill()
        run.wait()
        # a failed run of this test must not leave its workers behind
        for name in os.listdir(pids):
            text = (pids / name).read_text()
            if text and _alive(int(text)):
                os.kill(int(text), signal.SIGKILL)
