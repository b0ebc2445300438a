#!/usr/bin/env python3
"""Latency from an odometry message to the cmd_vel it causes, and planner_node CPU use.

planner_node runs as its own process; this script is a second process that publishes
``odom`` and records ``cmd_vel``, both through Fast DDS on a domain of their own
(localhost discovery). Figures, not a test: run

    .venv/bin/python benchmarks/bench_ros_latency.py [POLICY_DIR] [--samples 2000]
        [--cpu-seconds 10]

Without POLICY_DIR the paper workspace is trained first (``method='initial'``).

* Latency, ping-pong: one odometry message is published, the next ``cmd_vel`` is awaited
  and timed (send just before ``publish``, receive at the start of the subscription
  callback), then the next pose is sent. This is two DDS hops plus the planner's work
  plus the receiving executor, i.e. what a base controller subscribing to ``cmd_vel``
  would see. First with ``publish_on_odom: true`` (the default: every odometry message is
  answered at once), then timer-only (``publish_on_odom: false``), where a command waits
  for the next tick of the 20 Hz timer.
* In-process cost of the command itself (field + saturation + frame change), without DDS.
* CPU: odometry streamed at the control rate (20 Hz and 200 Hz) for ``--cpu-seconds``
  with a goal active; the planner's user + system time from ``/proc/<pid>/stat`` over the
  wall time, in % of one core. Also idle (no goal, no odometry).
"""

import argparse
import math
import os
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from ahpf_nav_ros.ros import processes  # noqa: E402

PAPER_WORKSPACE = os.path.join(ROOT, 'config', 'paper_workspace.yaml')
GOAL = (4.0, 4.0)          # waypoint 4 of the paper map
CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid):
    """User + system CPU time of a process so far, seconds."""
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class Bench:
    """The probe node: odometry publisher, cmd_vel recorder, spun in a thread."""

    def __init__(self):
        import rclpy
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Bool

        self.Odometry = Odometry
        self.PoseStamped = PoseStamped
        rclpy.init()
        self.node = rclpy.create_node('latency_bench')
        self.odom_pub = self.node.create_publisher(Odometry, 'odom', 10)
        self.goal_pub = self.node.create_publisher(PoseStamped, 'goal_pose', 10)
        self.received = threading.Event()
        self.t_recv = None
        self.count = 0
        self.node.create_subscription(Twist, 'cmd_vel', self._on_cmd, 10)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.accepted = threading.Event()
        self.node.create_subscription(Bool, 'planner_node/goal_reached',
                                      lambda m: None if m.data else self.accepted.set(),
                                      latched)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_cmd(self, msg):
        self.t_recv = time.perf_counter()
        self.count += 1
        self.received.set()

    def odom(self, x, y, yaw):
        from ahpf_nav_ros.ros import conversions as cv

        msg = self.Odometry()
        msg.header.frame_id = 'odom'
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.child_frame_id = 'base_link'
        msg.pose.pose.position.x = x
        msg.pose.pose.position.y = y
        msg.pose.pose.orientation = cv.quaternion_from_yaw(yaw)
        return msg

    def connect(self, timeout=30.0):
        """Wait until a planner is matched on every topic (and a previous one is gone)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.odom_pub.get_subscription_count() > 1:
            time.sleep(0.01)
        while time.monotonic() < deadline:
            if (self.odom_pub.get_subscription_count() and self.goal_pub.get_subscription_count()
                    and self.node.count_publishers('cmd_vel')):
                return
            time.sleep(0.01)
        raise RuntimeError('planner_node not discovered')

    def send_goal(self, timeout=30.0):
        from ahpf_nav_ros.ros import conversions as cv

        self.accepted.clear()
        self.goal_pub.publish(cv.pose_stamped(GOAL[0], GOAL[1], 0.0, 'map',
                                              self.node.get_clock().now().to_msg()))
        if not self.accepted.wait(timeout):
            raise RuntimeError('goal not accepted')

    def ping(self, x, y, yaw, timeout=2.0):
        msg = self.odom(x, y, yaw)
        self.received.clear()
        t_send = time.perf_counter()
        self.odom_pub.publish(msg)
        if not self.received.wait(timeout):
            return None
        return self.t_recv - t_send

    def close(self):
        import rclpy

        self.executor.shutdown()
        self.thread.join(timeout=10.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def poses(n, seed=0):
    """Free-space poses of the paper map, away from the goal (random headings)."""
    from ahpf_nav_ros.core.workspace import Workspace

    ws = Workspace.from_yaml(PAPER_WORKSPACE)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = rng.uniform(0.2, 4.8, size=2)
        if ws.contains(p) and math.hypot(p[0] - GOAL[0], p[1] - GOAL[1]) > 0.5:
            out.append((float(p[0]), float(p[1]), float(rng.uniform(-math.pi, math.pi))))
    return out


def start_planner(policy_dir, env, log_dir, name, **params):
    values = {'policy_dir': policy_dir, 'max_linear_speed': 0.5, 'odom_timeout_s': 1.0}
    values.update(params)
    return processes.NodeProcess('ahpf_nav_ros.ros.planner_node', env,
                                 os.path.join(log_dir, f'{name}.log'), values)


def latency_run(bench, n, warmup, pose_list, jitter=0.0, seed=1):
    """``n`` timed pings after ``warmup`` untimed ones; latencies in ms.

    ``jitter``: a random pause of up to this many seconds before each ping, so that in
    timer-only mode the pings do not lock onto the timer's phase.
    """
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n + warmup):
        if jitter:
            time.sleep(rng.uniform(0.0, jitter))
        dt = bench.ping(*pose_list[k % len(pose_list)])
        if dt is None:
            raise RuntimeError('no cmd_vel within 2 s')
        if k >= warmup:
            out.append(dt)
    return np.array(out) * 1e3


def summary(ms):
    return (f'median {np.median(ms):6.3f} ms  p95 {np.percentile(ms, 95):6.3f} ms  '
            f'p99 {np.percentile(ms, 99):6.3f} ms  max {ms.max():7.3f} ms  (n={len(ms)})')


def cpu_run(bench, proc, rate, seconds, pose_list, active=True):
    """Stream odometry at ``rate`` Hz for ``seconds``; the planner's CPU share in %."""
    start_count = bench.count
    c0, t0 = cpu_seconds(proc.pid), time.perf_counter()
    period = 1.0 / rate
    k = 0
    next_t = t0
    while time.perf_counter() - t0 < seconds:
        if active:
            bench.odom_pub.publish(bench.odom(*pose_list[k % len(pose_list)]))
            k += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.perf_counter()))
    c1, t1 = cpu_seconds(proc.pid), time.perf_counter()
    return 100.0 * (c1 - c0) / (t1 - t0), (bench.count - start_count) / (t1 - t0), k / (t1 - t0)


def in_process_cost(policy_dir, pose_list, n=20000):
    """Time of PlannerNode.compute_command (no DDS): field, saturation, frame change."""
    import rclpy
    from rclpy.parameter import Parameter

    from ahpf_nav_ros.ros.planner_node import field_for_goal, PlannerNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = PlannerNode(context=ctx, parameter_overrides=[
            Parameter('policy_dir', value=policy_dir)])
        field = field_for_goal(node._policy, node._policy.waypoint_for(np.array(GOAL)),
                               np.array(GOAL))
        arr = [np.array(p) for p in pose_list]
        for p in arr[:100]:
            node.compute_command(p, field)
        t0 = time.perf_counter()
        for k in range(n):
            node.compute_command(arr[k % len(arr)], field)
        per_cmd = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for k in range(n):
            field(arr[k % len(arr)][:2])
        per_field = (time.perf_counter() - t0) / n
        node.destroy_node()
    finally:
        ctx.try_shutdown()
    return per_cmd * 1e6, per_field * 1e6


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('policy_dir', nargs='?', help='trained policy directory')
    parser.add_argument('--samples', type=int, default=2000)
    parser.add_argument('--timer-samples', type=int, default=200)
    parser.add_argument('--cpu-seconds', type=float, default=10.0)
    args = parser.parse_args(argv)

    tmp = tempfile.mkdtemp(prefix='bench_ros_latency_')
    policy_dir = args.policy_dir
    if policy_dir is None:
        import dataclasses

        from ahpf_nav_ros.core.pipeline import train_workspace
        from ahpf_nav_ros.core.workspace import Workspace

        policy_dir = os.path.join(tmp, 'policy')
        print(f'training the paper workspace (initial policies) into {policy_dir}',
              flush=True)
        ws = Workspace.from_yaml(PAPER_WORKSPACE)
        train_workspace(ws, policy_dir,
                        config=dataclasses.replace(ws.training_config, method='initial'))

    domain = processes.default_domain_id()
    processes.configure_this_process(domain)
    env = processes.ros_environment(domain)
    pose_list = poses(500)
    print(f'domain {domain}, logs in {tmp}; {os.cpu_count()} CPUs, '
          f'RMW {os.environ.get("RMW_IMPLEMENTATION")}', flush=True)

    per_cmd, per_field = in_process_cost(policy_dir, pose_list)
    print(f'in-process: compute_command {per_cmd:.1f} us, field evaluation '
          f'{per_field:.1f} us (per call)', flush=True)

    bench = Bench()
    try:
        results = {}
        for name, params, n, jitter in [
                ('publish_on_odom', {'control_rate_hz': 20.0}, args.samples, 0.0),
                ('timer_only_20Hz', {'control_rate_hz': 20.0, 'publish_on_odom': False},
                 args.timer_samples, 0.05)]:
            with start_planner(policy_dir, env, tmp, name, **params):
                bench.connect()
                bench.send_goal()
                results[name] = latency_run(bench, n, 50, pose_list, jitter)
                print(f'odom -> cmd_vel, {name:16s}: {summary(results[name])}', flush=True)

        for rate in (20.0, 200.0):
            with start_planner(policy_dir, env, tmp, f'cpu_{rate:g}',
                               control_rate_hz=rate) as proc:
                bench.connect()
                idle, _, _ = cpu_run(bench, proc, rate, min(args.cpu_seconds, 5.0),
                                     pose_list, active=False)
                bench.send_goal()
                # Warm-up outside the window: the first commands compile the field kernel
                # (numba) and trace the predicted path.
                cpu_run(bench, proc, rate, 2.0, pose_list)
                busy, cmd_rate, odom_rate = cpu_run(bench, proc, rate, args.cpu_seconds,
                                                    pose_list)
                print(f'CPU planner_node, control_rate_hz {rate:5g}: {busy:5.1f} % of one '
                      f'core with odometry at {odom_rate:5.1f} Hz (cmd_vel {cmd_rate:5.1f} '
                      f'Hz); idle {idle:4.1f} %', flush=True)
    finally:
        bench.close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
