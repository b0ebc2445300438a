"""Where waypoints train: in this process, in local worker processes, or on Dask.

Every runner takes the same job list (one picklable payload per waypoint) and returns the
same outcomes, so a run gives identical policy files wherever it ran: training is
deterministic for a workspace, settings and seed (the rollouts' threads integrate
independent trajectories; BLAS runs single-threaded).

Workers report progress as small event dicts (see :func:`emit`); a thread of the calling
process passes them on to its ``log`` and ``progress`` callbacks as they arrive.

* :class:`InProcessRunner`: one waypoint after another, here.
* :class:`ProcessRunner`: a ``ProcessPoolExecutor`` of ``jobs`` processes on this
  machine, events through a ``multiprocessing`` queue; the jobs a dead worker process
  took with it run again one at a time.
* :class:`DaskRunner`: a Dask ``distributed`` cluster, either a running scheduler
  (``address``) or a ``LocalCluster`` it starts; one task per waypoint, which the
  scheduler runs again elsewhere when its worker dies, events through a
  ``distributed.Queue``. Each
  task runs its kernels on one thread: a worker runs as many tasks at once as it has
  threads, so one worker process per core (``--nworkers <cores> --nthreads 1``) uses a
  machine fully.
"""

import multiprocessing
import os
import queue
import threading
import time
import uuid
from multiprocessing.managers import SyncManager

#: A worker's event channel, set while a job runs (None: events go nowhere).
_CHANNEL = None


class WorkerDiedError(RuntimeError):
    """Jobs whose worker process died, after every other job finished.

    Attributes
    ----------
    lost : dict
        Job key -> what happened to it (a short sentence).
    """

    def __init__(self, lost):
        super().__init__('; '.join(f'job {key}: {why}' for key, why in lost.items()))
        self.lost = lost


def _report_lost(lost, on_lost):
    """``on_lost(key, why)`` for each lost job, or raise :class:`WorkerDiedError`."""
    if not lost:
        return
    if on_lost is None:
        raise WorkerDiedError(lost)
    for key, why in lost.items():
        on_lost(key, why)


def emit(event):
    """Send a progress event (a small JSON-serialisable dict) from a running job."""
    if _CHANNEL is not None:
        _CHANNEL.put(event)


def run_payload(payload, channel=None):
    """Run one job payload ``{'fn': callable, 'args': tuple, 'threads': int}``.

    Sets the compiled kernels' thread count (several jobs per machine must not each
    take every core) and the event channel, then calls ``fn(*args)``.
    """
    global _CHANNEL
    threads = payload.get('threads')
    if threads:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    _CHANNEL = channel
    try:
        return payload['fn'](*payload['args'])
    finally:
        _CHANNEL = None


class _Pump:
    """Forward events from a queue to a callback in a daemon thread until stopped."""

    def __init__(self, source, sink, get):
        self._source = source
        self._sink = sink
        self._get = get
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while True:
            try:
                events = self._get(self._source, 0.1)
            except Exception:  # noqa: BLE001 - empty, timed out or closed: poll again
                events = []
            if not events and self._stop.is_set():
                return
            for event in events:
                self._sink(event)

    def stop(self):
        """Deliver what is still queued, then stop the thread."""
        self._stop.set()
        self._thread.join(timeout=5.0)


def _local_get(source, timeout):
    """The next event of a local queue as a list of one, waiting up to ``timeout`` s."""
    return [source.get(timeout=timeout)]


class InProcessRunner:
    """Run the jobs here, one after another."""

    name = 'in-process'

    def run(self, payloads, on_event, on_result, on_lost=None):
        """Run every payload; ``on_result(key, outcome)`` as each finishes.

        ``on_lost`` is never called: a job that dies here takes this process with it.
        """
        channel = queue.Queue()
        pump = _Pump(channel, on_event, _local_get)
        try:
            for key, payload in payloads:
                on_result(key, run_payload(payload, channel))
        finally:
            pump.stop()


def _process_job(payload, channel):
    return run_payload(payload, channel)


def _die_with_parent(parent):
    """End this forked process when its parent ``parent`` (a pid) dies (Linux).

    The pool's workers and the manager's server outlive a parent that is killed
    (``kill``, not Ctrl-C, which reaches the whole process group): they wait for work
    that never comes, or train on for hours. ``PR_SET_PDEATHSIG`` has the kernel send
    SIGKILL when the thread that forked them ends, the one that runs the pool and waits
    for it. Elsewhere this does nothing.
    """
    import ctypes
    import signal

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)     # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() != parent:
        # the parent died before the signal was asked for
        os._exit(1)


def _init_worker(parent):
    """Pool initializer: :func:`_die_with_parent`, :func:`_own_numba_start_lock`."""
    _die_with_parent(parent)
    _own_numba_start_lock()


def _own_numba_start_lock():
    """Give a forked worker process a numba start-up lock of its own (pool initializer).

    Numba guards the start of its threading layer with a ``multiprocessing`` RLock that
    it makes once per process, so a forked worker inherits its parent's: one semaphore
    that the parent and every worker take on each ``numba.set_num_threads`` (which
    :func:`run_payload` calls). When a worker dies, Python's broken pool ends the other
    workers with SIGTERM; one that is inside ``set_num_threads`` then leaves the
    semaphore taken for good, and the jobs run again alone, like the parent, wait for
    it forever (the whole run hangs). Within one process a thread lock does the lock's
    work, and no other process can hold it.
    """
    try:
        from numba.np.ufunc import parallel
    except ImportError:  # pragma: no cover - numba is a dependency
        return
    if hasattr(parallel, '_backend_init_process_lock'):
        parallel._backend_init_process_lock = threading.RLock()


class ProcessRunner:
    """Run the jobs in ``jobs`` local worker processes.

    A worker process that dies (killed by the system: most often the out-of-memory
    killer, when several large maps' jobs run at once) breaks the whole pool, and every
    job still running or queued in it fails with it. Those jobs run again one at a
    time, each in a pool of its own, so the others finish, and a job that dies again
    alone is the one reported lost.
    """

    def __init__(self, jobs, log=print):
        self.jobs = int(jobs)
        self.log = log
        self.name = f'{self.jobs} local processes'

    def run(self, payloads, on_event, on_result, on_lost=None):
        """Run every payload; ``on_result(key, outcome)`` as each finishes.

        ``on_lost(key, why)`` for a job whose worker died also when it ran alone
        (default: raise :class:`WorkerDiedError` once the others have finished).
        """
        # fork (the Linux default): spawn would re-import the caller's main module, which
        # breaks scripts without an ``if __name__ == '__main__'`` guard. Numba's default
        # (workqueue) threading layer is fork-safe.
        context = multiprocessing.get_context('fork')
        lost = {}
        manager = SyncManager(ctx=context)
        manager.start(initializer=_die_with_parent, initargs=(os.getpid(),))
        with manager:
            channel = manager.Queue()
            pump = _Pump(channel, on_event, _local_get)
            try:
                broken = self._pool(context, payloads, self.jobs, channel, on_result)
                if broken:
                    self.log(f'a worker process died with job(s) {", ".join(map(str, broken))}'
                             ' running or queued: running them again one at a time')
                for key, payload in payloads:
                    if key in broken and self._pool(context, [(key, payload)], 1, channel,
                                                    on_result):
                        lost[key] = 'its worker process died, also when it ran alone'
            finally:
                pump.stop()
        _report_lost(lost, on_lost)

    @staticmethod
    def _pool(context, payloads, workers, channel, on_result):
        """Run the payloads in one pool; the keys of those its broken pool lost."""
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        broken = set()
        raised = []
        with ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                 initializer=_init_worker,
                                 initargs=(os.getpid(),)) as pool:
            futures = {pool.submit(_process_job, payload, channel): key
                       for key, payload in payloads}
            for future in as_completed(futures):
                try:
                    outcome = future.result()
                except BrokenProcessPool:
                    broken.add(futures[future])
                    continue
                except Exception as exc:  # noqa: BLE001 - raised again below
                    # a job's own error (a bug): the jobs still running are hours on a
                    # large map, and their results must still reach on_result
                    raised.append((futures[future], exc))
                    continue
                on_result(futures[future], outcome)
        if raised:
            key, exc = raised[0]
            exc.add_note(f'in job {key}, raised in its worker process; the other jobs '
                         'finished and were handed on first')
            raise exc
        return [key for key, _ in payloads if key in broken]


def _dask_get(source, timeout):
    """Every event a ``distributed.Queue`` holds now; ``timeout`` s of sleep if none.

    A get that waits, when nothing comes in time, raises TimeoutError inside the
    scheduler, and the scheduler logs each one as an error with its traceback: a
    two-worker run of the paper map printed 44 of them, a thousand lines, to the
    user's terminal. Taking what is there never waits.
    """
    try:
        events = source.get(batch=True)
    except Exception:  # noqa: BLE001 - the cluster is closing or gone: wait, poll again
        events = []
    if not events:
        # the wait the get no longer does, so an empty or broken queue is not polled in
        # a busy loop
        time.sleep(timeout)
    return events


def _dask_job(payload, queue_name):
    from distributed import Queue

    return run_payload(payload, Queue(queue_name))


class DaskRunner:
    """Run the jobs as tasks on a Dask ``distributed`` cluster.

    Parameters
    ----------
    address : str, optional
        A running scheduler (``tcp://host:8786``); None starts a ``LocalCluster`` of
        ``workers`` single-threaded worker processes for the run.
    workers : int
        Workers of the local cluster.
    retries : int
        How often a task that raised an exception is run again (default never, as in
        the local runners: training is deterministic, so a rerun raises the same
        exception after as long again, hours on a large map). A task whose worker
        died is run again by the scheduler itself, up to its
        ``distributed.scheduler.allowed-failures`` times (3 by default), and then
        reported lost; the results already fetched are released at once, so a later
        worker death never runs a finished waypoint again.
    log : callable
        Receives the dashboard address and cluster size.
    """

    def __init__(self, address=None, workers=2, retries=0, log=print):
        self.address = address
        self.workers = int(workers)
        self.retries = int(retries)
        self.log = log
        self.name = f'Dask scheduler {address}' if address else \
            f'Dask LocalCluster of {self.workers} workers'

    def run(self, payloads, on_event, on_result, on_lost=None):
        """Run every payload; ``on_result(key, outcome)`` as each finishes.

        ``on_lost(key, why)`` for a task whose workers died on every try (Dask's
        ``KilledWorker``; default: raise :class:`WorkerDiedError` once the others have
        finished).
        """
        from distributed import Client, KilledWorker, LocalCluster, Queue, as_completed

        cluster = None
        lost = {}
        if self.address:
            client = Client(self.address, timeout='30s')
        else:
            cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                   processes=True, dashboard_address=':0')
            client = Client(cluster)
        try:
            self.log(f'Dask: {len(client.scheduler_info().get("workers", {}))} workers, '
                     f'dashboard {client.dashboard_link}')
            # A worker runs as many tasks at once as it has threads, so every task
            # keeps to one: start workers with --nthreads 1 --nworkers <cores>.
            threads = 1
            queue_name = f'ahpf-progress-{uuid.uuid4().hex}'
            channel = Queue(queue_name, client=client)
            pump = _Pump(channel, on_event, _dask_get)
            try:
                futures = {}
                for key, payload in payloads:
                    payload = dict(payload, threads=payload.get('threads') or threads)
                    future = client.submit(_dask_job, payload, queue_name, pure=False,
                                           retries=self.retries, key=f'waypoint-{key}-'
                                           f'{uuid.uuid4().hex[:8]}')
                    futures[future] = key
                for future in as_completed(futures):
                    key = futures.pop(future)
                    try:
                        outcome = future.result()
                    except KilledWorker:
                        lost[key] = 'its Dask worker died on every try'
                        continue
                    finally:
                        # A result the client still refers to is computed again when
                        # the worker that holds it dies: a finished waypoint would be
                        # trained again for every later worker death.
                        future.release()
                    on_result(key, outcome)
            finally:
                # let the last events arrive before the queue goes away
                time.sleep(0.2)
                pump.stop()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        _report_lost({key: lost[key] for key, _ in payloads if key in lost}, on_lost)


def make_runner(jobs=1, scheduler=None, dask_local=False, log=print):
    """The runner for ``--jobs`` / ``--scheduler``.

    Parameters
    ----------
    jobs : int
        Waypoints in parallel on this machine.
    scheduler : str, optional
        Address of a running Dask scheduler: run there instead.
    dask_local : bool
        With ``jobs > 1``, a Dask LocalCluster instead of a process pool.
    log : callable
    """
    if scheduler:
        return DaskRunner(scheduler, log=log)
    if jobs > 1 and dask_local:
        return DaskRunner(None, workers=jobs, log=log)
    if jobs > 1:
        return ProcessRunner(jobs, log=log)
    return InProcessRunner()
