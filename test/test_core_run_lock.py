"""One training run per policy directory: the lock of ``core.run_lock``.

The other holder is a real second process (``flock`` between processes), and the
guarded call is the real ``train_workspace`` on the paper map.
"""

import os
import signal
import subprocess
import sys

import pytest

from ahpf_nav_ros.core import pipeline, run_lock
from ahpf_nav_ros.core.run_lock import DirectoryBusyError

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
