"""One training run per policy directory at a time.

Two runs writing one directory lose each other's work: each rewrites ``checkpoint.json``
with only the waypoints it has finished, and the one that commits first deletes the
other's policy files as stale. :func:`hold` takes an advisory lock on the directory
itself (``flock`` on its descriptor), so it leaves no file behind, and the kernel drops
it when the process ends, however it ends: a killed run never leaves the directory
locked. A process forked while the lock is held (the local worker pool) would share the
lock through the inherited descriptor and keep it past a killed parent, so the
descriptor is closed in every forked child.

Without ``fcntl`` (not POSIX), or on a file system that refuses ``flock``, runs are not
guarded; :func:`hold` then logs that once and goes on.
"""

import os
from contextlib import contextmanager

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: runs are not guarded
    fcntl = None


#: Descriptors this process holds a lock through (closed in forked children).
_HELD = set()


def _close_in_child():
    for fd in list(_HELD):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


if hasattr(os, 'register_at_fork'):
    os.register_at_fork(after_in_child=_close_in_child)


class DirectoryBusyError(RuntimeError):
    """Another training run is writing the policy directory."""

    def __init__(self, directory):
        self.directory = directory
        super().__init__(
            f'{directory}: another training run is writing this directory; wait for it to '
            'end or train into another directory (two runs would drop each other\'s '
            'finished waypoints)')


@contextmanager
def hold(directory, log=None):
    """Hold the training lock of ``directory`` for the ``with`` block.

    Parameters
    ----------
    directory : str
        An existing directory.
    log : callable, optional
        Told when the directory cannot be locked here (no ``flock``), so runs into it
        are not guarded.

    Raises
    ------
    DirectoryBusyError
        At once, if another run (another process, or another call in this one) holds it.
    """
    if fcntl is None:
        if log:
            log(f'{directory}: not locked (no fcntl here): make sure no other run trains '
                'into it')
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DirectoryBusyError(directory) from None
        except OSError as exc:
            # some network file systems refuse flock: train unguarded rather than not
            if log:
                log(f'{directory}: not locked ({exc.strerror}): make sure no other run '
                    'trains into it')
        else:
            _HELD.add(fd)
        yield
    finally:
        _HELD.discard(fd)
        # closing the descriptor releases the lock
        os.close(fd)
