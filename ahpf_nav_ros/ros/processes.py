"""Start the package's nodes as separate processes, for scripts, benchmarks and tests.

ROS 2 ``launch`` is not on this package index, so this is the small part of it we need:
an environment that keeps DDS discovery on this machine and on one domain, a node
command line with parameters, stdout/stderr to a log file, and a clean stop (SIGINT,
which rclpy turns into a shutdown) with SIGKILL only as the fallback.
"""

import os
import signal
import subprocess
import sys

#: The package's source root (the directory holding ``ahpf_nav_ros/``).
PACKAGE_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def fastdds_profile():
    """Path of the shipped Fast DDS profile (more initial announcements), or None.

    Looked up in the source tree first, then in the installed share directory.
    """
    source = os.path.join(PACKAGE_ROOT, 'config', 'fastdds_localhost.xml')
    if os.path.isfile(source):
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = os.path.join(get_package_share_directory('ahpf_nav_ros'), 'config',
                                 'fastdds_localhost.xml')
    except (ImportError, LookupError, OSError, ValueError):
        # Not installed, or no AMENT_PREFIX_PATH: run with Fast DDS's defaults.
        return None
    return installed if os.path.isfile(installed) else None


def default_domain_id():
    """``ROS_DOMAIN_ID`` if set, else one derived from the pid (1..100)."""
    value = os.environ.get('ROS_DOMAIN_ID', '')
    return int(value) if value.isdigit() else os.getpid() % 100 + 1


def ros_environment(domain_id, base=None):
    """Environment for node processes on ``domain_id`` with localhost-only discovery.

    Parameters
    ----------
    domain_id : int
    base : dict, optional
        Starting environment (default ``os.environ``).

    Returns
    -------
    dict
        Also puts the package root first on ``PYTHONPATH``, so ``python -m
        ahpf_nav_ros...`` runs this source tree whether or not it is installed.
    """
    env = dict(os.environ if base is None else base)
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    profile = fastdds_profile()
    if profile and 'FASTRTPS_DEFAULT_PROFILES_FILE' not in env:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    paths = [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p]
    env['PYTHONPATH'] = os.pathsep.join([PACKAGE_ROOT] + paths)
    return env


def configure_this_process(domain_id):
    """Apply :func:`ros_environment` to ``os.environ`` (call before ``rclpy.init``)."""
    os.environ.update(ros_environment(domain_id))


def param_value(value):
    """Render a Python value for ``-p name:=value`` (rcl parses it as YAML)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(param_value(v) for v in value) + ']'
    if isinstance(value, float):
        return repr(value)
    return str(value)


class NodeProcess:
    """One node of this package in its own process (``python -m module``).

    Parameters
    ----------
    module : str
        E.g. ``'ahpf_nav_ros.ros.sim_node'``.
    env : dict
        From :func:`ros_environment`.
    log_path : str
        stdout and stderr go to this file.
    params : dict, optional
        ``-p name:=value`` arguments.
    args : sequence of str, optional
        Further ``--ros-args`` arguments (``--params-file F``, remaps), placed before the
        ``-p`` arguments so those win.
    """

    def __init__(self, module, env, log_path, params=None, args=()):
        self.name = module.rsplit('.', 1)[-1]
        self.cmd = [sys.executable, '-m', module, '--ros-args', *args]
        for name, value in (params or {}).items():
            self.cmd += ['-p', f'{name}:={param_value(value)}']
        self.log_path = log_path
        self._log = open(log_path, 'wb')
        self.proc = subprocess.Popen(self.cmd, env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, cwd=PACKAGE_ROOT)

    @property
    def pid(self):
        return self.proc.pid

    def running(self):
        """True while the process has not exited."""
        return self.proc.poll() is None

    def output(self):
        """Everything the process wrote so far."""
        if not self._log.closed:
            self._log.flush()
        with open(self.log_path, encoding='utf-8', errors='replace') as f:
            return f.read()

    def wait(self, timeout):
        """Wait for the process to exit; its status. Stops it and re-raises on timeout."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.stop()
            raise

    def stop(self, timeout=10.0):
        """SIGINT, then SIGKILL after ``timeout`` seconds; returns the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
