"""The ``main()`` shared by the nodes, and policy loading with start-up error reporting."""

import gc
import signal

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ahpf_nav_ros.core.errors import PolicyError, WorkspaceError
from ahpf_nav_ros.ros.parameters import StartupError

#: Exceptions a node constructor raises for a bad configuration. They are reported as one
#: log line and exit status 1, never as a traceback: the message says what to fix.
CONFIGURATION_ERRORS = (StartupError, PolicyError, WorkspaceError, ParameterException)

#: Longest wait of the spin loop before it looks for a stop request, seconds.
SIGNAL_POLL_S = 0.1


def load_policy_set(policy_dir):
    """Load a trained policy directory for a node.

    Parameters
    ----------
    policy_dir : str
        Output directory of ``train_policies``.

    Returns
    -------
    ahpf_nav_ros.core.policy_set.PolicySet

    Raises
    ------
    StartupError
        If the parameter is empty or the directory is missing, corrupt, or does not match
        its manifest; the message names the directory and the reason.
    """
    if not policy_dir:
        raise StartupError('parameter policy_dir is empty: set it to a directory written '
                           'by train_policies')
    # Imported here, not at the top, so a node that fails on its parameters does not pay
    # for (or fail on) importing the numerical core.
    from ahpf_nav_ros.core.policy_set import PolicySet
    try:
        return PolicySet.load(policy_dir)
    except PolicyError as exc:
        raise StartupError(f'policy_dir {policy_dir}: {exc}') from exc
    except (OSError, ValueError, KeyError, TypeError) as exc:
        # The core maps the expected failures to PolicyError; anything else that escapes
        # is still a broken directory from the user's point of view, so say which one.
        raise StartupError(f'policy_dir {policy_dir}: cannot load '
                           f'({type(exc).__name__}: {exc})') from exc


def run_node(node_class, args=None):
    """Create a node, spin it until SIGINT / SIGTERM, and return the process exit status.

    rclpy's own signal handlers shut the context down at once, after which a node can no
    longer publish; these handlers only ask the loop to stop, so that the node's
    ``on_shutdown()`` (if it has one) still runs with a live context — the planner sends
    its final zero twist there.

    Parameters
    ----------
    node_class : type
        A ``rclpy.node.Node`` subclass whose constructor takes no required argument and
        raises one of :data:`CONFIGURATION_ERRORS` when it cannot start.
    args : list of str, optional
        Command-line arguments (``--ros-args ...``); ``None`` uses ``sys.argv``.

    Returns
    -------
    int
        0 after a clean shutdown (SIGINT / SIGTERM), 1 if the node could not start.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    previous = {signum: signal.signal(signum, lambda number, frame: stop.append(number))
                for signum in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    try:
        try:
            node = node_class()
        except CONFIGURATION_ERRORS as exc:
            name = getattr(node_class, 'DEFAULT_NAME', node_class.__name__)
            rclpy.logging.get_logger(name).fatal(f'cannot start: {exc}')
            return 1
        # Everything built so far (the policy, the workspace, numba's kernels) lives as
        # long as the process: out of the collector's sight, a full collection has only
        # the few objects made since to scan, so its pauses stay short.
        gc.freeze()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # Python runs signal handlers between bytecodes only, never inside rcl_wait: the
        # timeout bounds how long a stop request waits (events still wake it at once).
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=SIGNAL_POLL_S)
        hook = getattr(node, 'on_shutdown', None)
        if hook is not None and rclpy.ok():
            hook()
        return 0
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
