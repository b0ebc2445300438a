#!/usr/bin/env python3
"""Run one ATSP mission round on the kinematic simulator and compare costs with the manifest.

Usage::

    scripts/run_mission_demo.py POLICY_DIR [--max-speed 20] [--sim-rate 100] [--timeout 180]

Starts ``sim_node``, ``planner_node`` and ``mission_node`` as three processes on a domain
of their own (localhost discovery only), with the robot on the centre of the start
waypoint. The mission visits every waypoint once in the order of the ATSP cycle of the
manifest's final transition costs and returns to the start. From the odometry stream
this script measures, per leg, the time and the cost ``int alpha r^2 + beta |u|^2 dt``
(``r`` the distance to the leg's goal, ``u`` the velocity the simulator applied), and
prints them next to the manifest's predicted transition cost, with the collision count.

Legs are cut where the mission advances: when the odometry pose comes within the
mission's ``goal_tolerance`` of the leg's goal. Samples at the start of a leg where the
robot has not moved yet (the nodes still starting up, or the first command not yet
arrived) are not counted: that waiting is not the policy's doing. The manifest's costs run on to
``r < 1e-3`` and add the exact tail ``(alpha + beta) r^2 / 2``; the same tail is added
to each measured leg at its cut, so the two are comparable. The manifest's costs are
unsaturated, so the default speed limit is high enough that the planner rarely
saturates; with ``--max-speed 0.5`` the measured costs are those of a slower robot.

Exit status: 0 when the round completed without collision within ``--timeout`` seconds,
1 otherwise (a node failed, a collision, or the time ran out), 2 for bad arguments.
"""

import argparse
import os
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from ahpf_nav_ros.ros import processes  # noqa: E402


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('policy_dir', help='directory written by train_policies')
    parser.add_argument('--max-speed', type=float, default=20.0,
                        help='planner max_linear_speed, m/s (default %(default)s: the '
                        'field is then hardly ever saturated)')
    parser.add_argument('--sim-rate', type=float, default=100.0,
                        help='simulator / odometry rate, Hz (default %(default)s)')
    parser.add_argument('--planner-tolerance', type=float, default=0.05,
                        help='planner goal_tolerance, m (default %(default)s)')
    parser.add_argument('--mission-tolerance', type=float, default=0.1,
                        help='mission goal_tolerance, m (default %(default)s)')
    parser.add_argument('--start', type=int, default=None,
                        help='start waypoint id (default: the first of the workspace)')
    parser.add_argument('--timeout', type=float, default=180.0,
                        help='give up after this many seconds (default %(default)s)')
    parser.add_argument('--log-dir', default=None,
                        help='keep the nodes\' logs here (default: a temporary directory, '
                        'printed on failure)')
    return parser.parse_args(argv)


class Observer:
    """Records odometry, the mission path and counters from a probe node."""

    def __init__(self, node):
        from nav_msgs.msg import Odometry, Path
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import UInt32

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.lock = threading.Lock()
        self.odometry = []          # (t, x, y, vx_world, vy_world)
        self.path = None
        self.collisions = 0
        self.reached = 0
        node.create_subscription(Odometry, 'odom', self._on_odom, 100)
        node.create_subscription(Path, 'mission/waypoints', self._on_path, latched)
        node.create_subscription(UInt32, 'sim_node/collisions', self._on_collisions,
                                 latched)
        node.create_subscription(UInt32, 'mission_node/reached_count', self._on_reached,
                                 latched)

    def _on_odom(self, msg):
        from ahpf_nav_ros.ros import conversions

        x, y, yaw = conversions.pose_from_odometry(msg)
        tw = msg.twist.twist
        # Odometry twist is in the base frame (REP 105); the cost needs its magnitude
        # only, but keep the world-frame vector for plots or checks.
        vx, vy = conversions.rotate((tw.linear.x, tw.linear.y), yaw)
        t = conversions.time_to_seconds(msg.header.stamp)
        with self.lock:
            self.odometry.append((t, x, y, vx, vy))

    def _on_path(self, msg):
        from ahpf_nav_ros.ros import conversions

        with self.lock:
            self.path = conversions.points_from_path(msg)

    def _on_collisions(self, msg):
        with self.lock:
            self.collisions = msg.data

    def _on_reached(self, msg):
        with self.lock:
            self.reached = msg.data


def measure_legs(odometry, goals, tolerance, alpha, beta):
    """Cut the odometry stream into legs and integrate the cost of each.

    Parameters
    ----------
    odometry : ndarray, shape (N, 5)
        Rows ``(t s, x m, y m, vx m/s, vy m/s)`` in stamp order.
    goals : ndarray, shape (M, 2)
        Goal of each leg in visiting order (the first is the start waypoint).
    tolerance : float
        Distance at which a goal counts as reached, m (the mission's).
    alpha, beta : float
        Cost weights.

    Returns
    -------
    list of dict
        Per goal reached: ``time_s``, ``cost`` (to the cut, plus the exact tail),
        ``end_distance`` (m); stops at the first goal not reached.
    """
    import numpy as np

    legs = []
    k = 0                          # odometry sample where the current leg started
    for goal in goals:
        r = np.hypot(odometry[k:, 1] - goal[0], odometry[k:, 2] - goal[1])
        hit = np.flatnonzero(r <= tolerance)
        if len(hit) == 0:
            break
        end = k + int(hit[0])
        # Skip the samples before the robot first moves (keep the last one at rest).
        moving = np.flatnonzero(np.hypot(odometry[k + 1:end + 1, 3],
                                         odometry[k + 1:end + 1, 4]) > 0.0)
        first = k + int(moving[0]) if len(moving) else end
        seg = odometry[first:end + 1]
        rs = r[first - k:end - k + 1]
        dt = np.diff(seg[:, 0])
        # Sample j holds the pose after the step (t_{j-1}, t_j] and the velocity applied
        # during it: trapezoid in r^2, the step's own velocity for |u|^2.
        running = alpha * 0.5 * (rs[1:] ** 2 + rs[:-1] ** 2) + beta * (
            seg[1:, 3] ** 2 + seg[1:, 4] ** 2)
        cost = float(np.sum(running * dt)) + 0.5 * (alpha + beta) * float(rs[-1]) ** 2
        legs.append({'time_s': float(seg[-1, 0] - seg[0, 0]), 'cost': cost,
                     'end_distance': float(rs[-1])})
        k = end
    return legs


def main(argv=None):
    args = parse_args(argv)
    from ahpf_nav_ros.core.errors import PolicyError
    from ahpf_nav_ros.core.policy_set import PolicySet

    try:
        policy = PolicySet.load(args.policy_dir)
    except (PolicyError, OSError) as exc:
        print(f'error: policy_dir {args.policy_dir}: {exc}', file=sys.stderr)
        return 2
    ws = policy.workspace
    start = args.start if args.start is not None else ws.waypoints[0].id
    if start not in ws.waypoint_ids:
        print(f'error: --start {start} is not a waypoint id ({ws.waypoint_ids})',
              file=sys.stderr)
        return 2
    ids, costs = policy.transition_costs('final')
    ids = [int(i) for i in ids]

    domain = processes.default_domain_id()
    processes.configure_this_process(domain)
    log_dir = args.log_dir or tempfile.mkdtemp(prefix='ahpf_demo_')
    os.makedirs(log_dir, exist_ok=True)
    status = run(args, policy, ws, start, ids, costs, domain, log_dir)
    if status != 0:
        print(f'node logs: {log_dir}', file=sys.stderr)
    return status


def run(args, policy, ws, start, ids, costs, domain, log_dir):
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    import yaml

    # The simulator checks collisions against exactly the trained workspace.
    ws_file = os.path.join(log_dir, 'workspace.yaml')
    with open(ws_file, 'w') as f:
        yaml.safe_dump(ws.to_dict(), f)
    centre = ws.waypoint(start).center
    env = processes.ros_environment(domain)
    rclpy.init()
    node = rclpy.create_node('mission_demo_observer')
    observer = Observer(node)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    nodes = []
    t_start = time.monotonic()
    failure = None
    try:
        nodes.append(processes.NodeProcess(
            'ahpf_nav_ros.ros.sim_node', env, os.path.join(log_dir, 'sim_node.log'), {
                'workspace_file': ws_file, 'rate_hz': float(args.sim_rate),
                'initial_pose': [float(centre[0]), float(centre[1]), 0.0]}))
        nodes.append(processes.NodeProcess(
            'ahpf_nav_ros.ros.planner_node', env, os.path.join(log_dir, 'planner_node.log'),
            {'policy_dir': args.policy_dir, 'max_linear_speed': float(args.max_speed),
             'goal_tolerance': float(args.planner_tolerance)}))
        nodes.append(processes.NodeProcess(
            'ahpf_nav_ros.ros.mission_node', env, os.path.join(log_dir, 'mission_node.log'),
            {'policy_dir': args.policy_dir, 'start': str(start),
             'goal_tolerance': float(args.mission_tolerance)}))
        print(f'domain {domain}: sim_node, planner_node, mission_node started; robot at '
              f'waypoint {start} ({centre[0]:.2f}, {centre[1]:.2f})', flush=True)
        while True:
            time.sleep(0.05)
            with observer.lock:
                path, reached = observer.path, observer.reached
            dead = [n.name for n in nodes if not n.running()]
            if dead:
                failure = f'{", ".join(dead)} exited early'
                break
            if path is not None and reached >= len(path):
                break
            if time.monotonic() - t_start > args.timeout:
                failure = (f'timed out after {args.timeout:g} s ({reached} of '
                           f'{"?" if path is None else len(path)} waypoints reached)')
                break
    finally:
        for n in reversed(nodes):
            n.stop()
        executor.shutdown()
        spinner.join(timeout=10.0)
        node.destroy_node()
        rclpy.try_shutdown()
    if failure is not None:
        print(f'FAILED: {failure}', file=sys.stderr)
        for n in nodes:
            tail = n.output().strip().splitlines()[-5:]
            print(f'--- {n.name} (last lines)\n' + '\n'.join(tail), file=sys.stderr)
        return 1

    order = [_waypoint_at(ws, p) for p in path]
    odom = np.array(sorted(observer.odometry))
    legs = measure_legs(odom, path, args.mission_tolerance, ws.alpha, ws.beta)
    if len(legs) < len(path):
        print(f'FAILED: the recorded odometry reaches only {len(legs)} of the {len(path)} '
              'waypoints (odometry lost?)', file=sys.stderr)
        return 1
    index = {w: k for k, w in enumerate(ids)}
    print(f'visiting order: {" -> ".join(str(w) for w in order)} '
          f'(ATSP cycle on the manifest\'s final transition costs)')
    print(f'{"leg":>8} {"time [s]":>9} {"measured":>10} {"predicted":>10} {"ratio":>7}')
    total_m = total_p = total_t = 0.0
    for k in range(1, len(order)):
        a, b = order[k - 1], order[k]
        leg = legs[k]
        predicted = float(costs[index[a], index[b]])
        total_m += leg['cost']
        total_p += predicted
        total_t += leg['time_s']
        print(f'{f"{a}->{b}":>8} {leg["time_s"]:9.2f} {leg["cost"]:10.3f} {predicted:10.3f} '
              f'{leg["cost"] / predicted:7.3f}')
    print(f'{"total":>8} {total_t:9.2f} {total_m:10.3f} {total_p:10.3f} '
          f'{total_m / total_p:7.3f}')
    print(f'collisions: {observer.collisions}')
    print('(measured: int alpha r^2 + beta |u|^2 dt over the odometry until within '
          f'{args.mission_tolerance:g} m, plus the exact tail; predicted: manifest)')
    if observer.collisions:
        print('FAILED: the robot collided', file=sys.stderr)
        return 1
    return 0


def _waypoint_at(ws, point):
    wid = ws.waypoint_for(point)
    return wid if wid is not None else f'({point[0]:.2f}, {point[1]:.2f})'


if __name__ == '__main__':
    sys.exit(main())
