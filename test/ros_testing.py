"""Shared helpers for the ROS tests (``test/test_ros_*.py``).

* Isolation: every test module gets its own ``ROS_DOMAIN_ID`` (locked with ``flock`` so
  that concurrent pytest runs on this machine never share one), and discovery stays on
  this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).
* :class:`RosHarness`: an rclpy context on that domain with a probe node spun by an
  executor thread; waits are on conditions with a generous timeout that only guards
  against hangs (nothing is timed).
* :func:`node_process`: a node started as a separate process (``python -m``), logs to a
  file, stopped with SIGINT and waited for (:class:`ahpf_nav_ros.ros.processes.NodeProcess`).
* :func:`trained_policy_dir`: the paper workspace trained once per session with the fast
  ``initial`` method; :func:`optimised_policy_dir`: the same through the optimiser
  (``method='qp'``, one policy iteration), the policies users deploy;
  :func:`fail_waypoint`: a copy of a directory in which one waypoint failed training.
* :class:`SimClock`: simulated time on ``/clock`` for nodes with ``use_sim_time``, so
  that staleness and timers depend on the time the test sets, never on how fast this
  machine runs (a late DDS sample or a starved thread cannot make a pose stale).
* :class:`RosoutLog`: the log lines of every node, from ``/rosout``.
"""

import fcntl
import json
import os
import threading
import time
import traceback

import pytest

from ahpf_nav_ros.ros.processes import NodeProcess, ros_environment
from policy_testing import fail_waypoint  # noqa: F401 (re-exported for the ROS tests)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_WORKSPACE = os.path.join(REPO, 'config', 'paper_workspace.yaml')
FASTDDS_PROFILE = os.path.join(REPO, 'config', 'fastdds_localhost.xml')

#: Upper bound for any wait in the tests: a guard against hangs, not a measurement.
WAIT_S = 30.0

# Before rclpy creates any participant in this process.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('FASTRTPS_DEFAULT_PROFILES_FILE', FASTDDS_PROFILE)

_held_locks = []


def allocate_domain_id():
    """Return a ROS domain id in 1..100 that no other process of this machine holds.

    The id is locked (``flock`` on a file in the temp directory) until this process
    exits; the first id tried depends on the pid so that parallel runs rarely probe the
    same ones.
    """
    lock_dir = os.path.join(os.environ.get('TMPDIR', '/tmp'), 'ahpf_nav_ros_domains')
    os.makedirs(lock_dir, exist_ok=True)
    first = (os.getpid() * 7 + len(_held_locks) * 13) % 100
    for k in range(100):
        domain = (first + k) % 100 + 1
        fd = os.open(os.path.join(lock_dir, f'{domain}.lock'), os.O_CREAT | os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            continue
        _held_locks.append(fd)
        return domain
    raise RuntimeError('no free ROS domain id in 1..100')


def ros_env(domain_id):
    """Environment for a node process on ``domain_id``: localhost discovery, our code."""
    return ros_environment(domain_id)


def wait_until(predicate, timeout=WAIT_S, interval=0.01):
    """Poll ``predicate()`` until it is truthy; return its last value (falsy on timeout)."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(interval)


class Collector:
    """Messages of one topic, recorded with their receipt time (``time.monotonic``)."""

    def __init__(self, node, msg_type, topic, qos=10):
        self.lock = threading.Lock()
        self.messages = []
        self.times = []
        self.subscription = node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg):
        with self.lock:
            self.messages.append(msg)
            self.times.append(time.monotonic())

    def snapshot(self):
        """A copy of the messages received so far."""
        with self.lock:
            return list(self.messages)

    def count(self):
        with self.lock:
            return len(self.messages)

    def last(self):
        with self.lock:
            return self.messages[-1] if self.messages else None

    def wait_for(self, predicate=lambda msg: True, start=0, timeout=WAIT_S):
        """Wait for a message with index >= ``start`` satisfying ``predicate``.

        Returns
        -------
        (int, msg) or (None, None)
            Its index and the message, or Nones on timeout.
        """
        found = [None, None]

        def check():
            with self.lock:
                for k in range(max(start, 0), len(self.messages)):
                    if predicate(self.messages[k]):
                        found[:] = [k, self.messages[k]]
                        return True
            return False

        wait_until(check, timeout)
        return tuple(found)


def _shutdown_race(error):
    """Whether ``error`` is one of the races of Jazzy's executor shutdown, not the test's.

    Two are known. A callback's task that ends after ``Executor.shutdown`` has destroyed
    the guard condition raises ``InvalidHandle`` ("cannot use Destroyable because
    destruction was requested"). A task the executor made after shutdown had set its guard
    to None raises ``AttributeError`` on ``None.trigger()`` inside rclpy's own handler (CI
    on 768f820 failed on it in test_ros_sim's teardown). The first is told by its message,
    which only rclpy's handles give; the second by the frame it was raised in, rclpy's
    ``executors.py``, so a test's own AttributeError still fails the test.
    """
    if 'destruction was requested' in str(error):
        return True
    if isinstance(error, AttributeError) and "'trigger'" in str(error):
        frames = traceback.extract_tb(error.__traceback__)
        return bool(frames) and frames[-1].filename.endswith(
            os.path.join('rclpy', 'executors.py'))
    return False


class RosHarness:
    """An rclpy context on its own domain, with a probe node spun in a thread.

    Parameters
    ----------
    domain_id : int
    name : str
        Name of the probe node.
    """

    def __init__(self, domain_id, name='probe'):
        import rclpy
        from rclpy.executors import MultiThreadedExecutor

        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self._nodes = [self.node]
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        from rclpy.executors import ExternalShutdownException
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        try:
            self.executor.spin()
        except (ExternalShutdownException, _rclpy.RCLError):
            # Raised when the context is shut down under the spinning executor.
            pass
        except Exception as error:
            if not _shutdown_race(error):
                raise

    def add_node(self, node):
        """Spin another node (created with ``context=harness.context``) in the thread."""
        self.executor.add_node(node)
        self._nodes.append(node)
        return node

    def collect(self, msg_type, topic, qos=10):
        """A :class:`Collector` on the probe node."""
        return Collector(self.node, msg_type, topic, qos)

    def publisher(self, msg_type, topic, qos=10):
        return self.node.create_publisher(msg_type, topic, qos)

    def close(self):
        """Stop the executor, wait for its callbacks, destroy the nodes, shut down."""
        self.executor.shutdown()
        self._thread.join(timeout=WAIT_S)
        # Jazzy's Executor.shutdown returns without waiting for the callbacks still running
        # in a MultiThreadedExecutor's thread pool (its wait sits behind a test of the flag
        # it has just set), and destroys the executor's guard condition. A node destroyed
        # under such a callback, or the guard it triggers when it ends, raises "cannot use
        # Destroyable because destruction was requested" in its task, printed at exit as
        # an exception never retrieved. So the pool is waited for (bounded like every wait
        # here, so a callback that never returns cannot hang CI), and the late tasks'
        # exceptions are fetched: that one is the shutdown's, any other is the test's. The
        # pool and the tasks are private attributes, hence getattr.
        pool = getattr(self.executor, '_executor', None)
        if pool is not None:
            waiter = threading.Thread(target=pool.shutdown, kwargs={'wait': True},
                                      daemon=True)
            waiter.start()
            waiter.join(timeout=WAIT_S)
        for task in list(getattr(self.executor, '_futures', ())):
            error = task.exception() if task.done() else None
            if error is not None and not _shutdown_race(error):
                raise error
        for node in self._nodes:
            node.destroy_node()
        self.context.try_shutdown()


class SimClock:
    """Simulated time published on ``/clock`` by the probe node.

    Parameters
    ----------
    harness : RosHarness
    start : float
        First time, seconds.
    """

    def __init__(self, harness, start=100.0):
        from rosgraph_msgs.msg import Clock

        self._msg_type = Clock
        self.harness = harness
        self.now = start
        self.pub = harness.node.create_publisher(Clock, '/clock', 10)

    def set(self, t, nodes=()):
        """Publish time ``t`` (seconds); wait until every in-process node in ``nodes`` has it."""
        from ahpf_nav_ros.ros import conversions

        self.now = t
        msg = self._msg_type(clock=conversions.seconds_to_time(t))

        def seen():
            self.pub.publish(msg)
            return all(abs(n.get_clock().now().nanoseconds * 1e-9 - t) < 1e-6 for n in nodes)
        assert wait_until(seen, interval=0.02), f'nodes did not receive /clock {t}'

    def advance(self, dt, nodes=()):
        self.set(self.now + dt, nodes)

    def stamp(self, age=0.0):
        from ahpf_nav_ros.ros import conversions

        return conversions.seconds_to_time(self.now - age)


class RosoutLog:
    """Log lines of every node on this domain, from ``/rosout``."""

    def __init__(self, harness):
        from rcl_interfaces.msg import Log
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.collector = harness.collect(Log, '/rosout', qos)

    def lines(self, node_name=None):
        return [m.msg for m in self.collector.snapshot()
                if node_name is None or m.name.endswith(node_name)]

    def wait_for(self, text, timeout=WAIT_S):
        """The first line containing ``text``, as a string (None on timeout)."""
        msg = self.collector.wait_for(lambda m: text in m.msg, timeout=timeout)[1]
        return None if msg is None else msg.msg


def node_process(module, domain_id, log_path, params=None, args=()):
    """Start ``python -m module`` on ``domain_id``; see :class:`NodeProcess`."""
    return NodeProcess(module, ros_env(domain_id), str(log_path), params, args)


_trained = {}


@pytest.fixture(scope='session')
def trained_policy_dir(tmp_path_factory):
    """The paper workspace trained once per session (``method='initial'``): its directory.

    Test modules import this fixture; pytest then makes one fixture definition per
    module, so the result is memoised here to train only once per session.
    """
    if 'dir' not in _trained:
        import dataclasses

        from ahpf_nav_ros.core.pipeline import train_workspace
        from ahpf_nav_ros.core.workspace import Workspace

        ws = Workspace.from_yaml(PAPER_WORKSPACE)
        config = dataclasses.replace(ws.training_config, method='initial')
        out = tmp_path_factory.mktemp('ros_policy')
        train_workspace(ws, str(out), config=config, log=lambda message: None)
        _trained['dir'] = str(out)
    return _trained['dir']


@pytest.fixture(scope='session')
def optimised_policy_dir(tmp_path_factory):
    """The paper workspace through the optimiser (``method='qp'``, one iteration).

    One policy iteration is what the tests need: the fields are the optimiser's output,
    as deployed, and at least one waypoint's final policy differs from its initial one
    (checked here). Trained once per session, two jobs.
    """
    if 'qp' not in _trained:
        import dataclasses

        from ahpf_nav_ros.core.pipeline import train_workspace
        from ahpf_nav_ros.core.workspace import Workspace

        ws = Workspace.from_yaml(PAPER_WORKSPACE)
        config = dataclasses.replace(ws.training_config, method='qp', iterations=1)
        out = tmp_path_factory.mktemp('ros_policy_qp')
        train_workspace(ws, str(out), config=config, jobs=2, log=lambda message: None)
        with open(os.path.join(out, 'manifest.json')) as f:
            manifest = json.load(f)
        assert manifest['method'] == 'qp'
        assert any(e['sha256'] != e['initial_sha256'] for e in manifest['waypoints'])
        _trained['qp'] = str(out)
    return _trained['qp']


@pytest.fixture(scope='module')
def domain_id():
    """A ROS domain id of this test module's own."""
    return allocate_domain_id()
