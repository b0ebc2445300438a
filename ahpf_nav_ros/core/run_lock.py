"""One training run per policy directory at a time.

Two runs writing one directory lose each other's work: each rewrites ``checkpoint.json``
with only the waypoints it has finished, and the one that commits first deletes the
other's policy files as stale. :func:`hold` takes an advisory lock on the directory
itself (``flock`` on its descriptor), so it leaves no file behind, and the kernel drops
it when the process ends, however it ends: a killed run never leaves the directory
locked.
"""

import os
from contextlib import contextmanager

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: runs are not guarded
    fcntl = None


class DirectoryBusyError(RuntimeError):
    """Another training run is writing the policy directory."""

    def __init__(self, directory):
        self.directory = directory
        super().__init__(
            f'{directory}: another training run is writing this directory; wait for it to '
            'end or train into another directory (two runs would drop each other\'s '
            'finished waypoints)')


@contextmanager
def hold(directory):
    """Hold the training lock of ``directory`` for the ``with`` block.

    Parameters
    ----------
    directory : str
        An existing directory.

    Raises
    ------
    DirectoryBusyError
        At once, if another run (another process, or another call in this one) holds it.
    """
    if fcntl is None:
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise DirectoryBusyError(directory) from None
        yield
    finally:
        # closing the descriptor releases the lock
        os.close(fd)
