#!/usr/bin/env python3
"""How late does odometry arrive, and why: DDS, the executor, or a stalled process?

Usage::

    benchmarks/bench_odom_delivery.py [--seconds 60] [--rate 100]

The question (docs/ros.md, "Late odometry"): now and then an odometry sample seemed to
reach the planner ~2 s after its stamp. Three set-ups, each ``--seconds`` long, print the
age of every sample at its callback (callback time minus header stamp) as p50 / p99 /
max and the count over 0.5 s, with the largest gap between consecutive callbacks and the
garbage collector's longest pause in the receiving process:

``processes``  a publisher process -> a subscriber process (SingleThreadedExecutor,
               best-effort reader, as sim_node -> planner_node): DDS between processes.
``in-process`` publisher and subscriber nodes on one context and one
               MultiThreadedExecutor (two threads), as the tests' harness runs the
               planner; a second node's callback busies one thread for 50 ms every
               200 ms, as a goal callback computing a path did.
``starved``    ``processes`` again while two busy loops load both cores.
``starved-niced``  the same with the busy loops at nice 19 (the nodes keep nice 0): if
               the stalls go away, they are CPU scheduling, not DDS.

Prints figures only; nothing is asserted.
"""

import argparse
import gc
import json
import os
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from ahpf_nav_ros.ros import processes  # noqa: E402


def _gc_probe():
    pauses = []
    start = {}

    def callback(phase, info):
        if phase == 'start':
            start['t'] = time.perf_counter()
        elif 't' in start:
            pauses.append(time.perf_counter() - start['t'])
    gc.callbacks.append(callback)
    return pauses


class Recorder:
    """Age at the callback and callback time of every sample on ``bench_odom``."""

    def __init__(self, node):
        from nav_msgs.msg import Odometry

        from ahpf_nav_ros.ros import qos

        self.ages, self.calls = [], []
        node.create_subscription(Odometry, 'bench_odom', self._on_odom, qos.SENSOR_QOS)

    def _on_odom(self, msg):
        now = time.time()
        self.ages.append(now - (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec))
        self.calls.append(now)


def subscriber(seconds):
    """Receive ``bench_odom`` for ``seconds``; return the figures (this process)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    pauses = _gc_probe()
    rclpy.init()
    node = rclpy.create_node('bench_sub')
    recorder = Recorder(node)
    nodes = [node]
    executor = SingleThreadedExecutor()
    for n in nodes:
        executor.add_node(n)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    time.sleep(seconds)
    executor.shutdown()
    thread.join(5.0)
    for n in nodes:
        n.destroy_node()
    rclpy.try_shutdown()
    return figures(recorder.ages, recorder.calls, pauses)


def _spin_cpu(seconds):
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def publisher(seconds, rate):
    import rclpy
    from nav_msgs.msg import Odometry

    from ahpf_nav_ros.ros import qos

    rclpy.init()
    node = rclpy.create_node('bench_pub')
    pub = node.create_publisher(Odometry, 'bench_odom', qos.DEFAULT_QOS)
    end = time.monotonic() + seconds
    msg = Odometry()
    msg.header.frame_id = 'odom'
    while time.monotonic() < end:
        msg.header.stamp = node.get_clock().now().to_msg()
        pub.publish(msg)
        time.sleep(1.0 / rate)
    node.destroy_node()
    rclpy.try_shutdown()


def figures(ages, calls, pauses):
    import numpy as np

    ages = np.array(ages)
    gaps = np.diff(np.array(calls)) if len(calls) > 1 else np.zeros(1)
    if not ages.size:
        return {'samples': 0}
    return {'samples': int(ages.size), 'p50_ms': float(np.percentile(ages, 50) * 1e3),
            'p99_ms': float(np.percentile(ages, 99) * 1e3), 'max_ms': float(ages.max() * 1e3),
            'over_0_5_s': int(np.sum(ages > 0.5)), 'max_gap_ms': float(gaps.max() * 1e3),
            'gc_max_ms': float(max(pauses, default=0.0) * 1e3)}


def run_case(name, seconds, rate, env):
    py = [sys.executable, os.path.abspath(__file__)]
    burners = []
    if name.startswith('starved'):
        nice = ['nice', '-n', '19'] if name == 'starved-niced' else []
        burners = [subprocess.Popen(nice + [sys.executable, '-c', 'while True: pass'])
                   for _ in range(2)]
    try:
        if name == 'in-process':
            sub = subprocess.Popen(py + ['--role', 'both', '--seconds', str(seconds),
                                         '--rate', str(rate)], env=env,
                                   stdout=subprocess.PIPE, text=True)
        else:
            sub = subprocess.Popen(py + ['--role', 'sub', '--seconds', str(seconds + 4)],
                                   env=env, stdout=subprocess.PIPE, text=True)
            time.sleep(2.0)
            subprocess.run(py + ['--role', 'pub', '--seconds', str(seconds), '--rate',
                                 str(rate)], env=env, check=True)
        out, _ = sub.communicate(timeout=seconds + 60)
    finally:
        for b in burners:
            b.kill()
            b.wait()
    return json.loads(out.strip().splitlines()[-1])


def both(seconds, rate):
    """Publisher and subscriber in one process (one context, the harness's executor)."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import MultiThreadedExecutor

    from ahpf_nav_ros.ros import qos

    pauses = _gc_probe()
    rclpy.init()
    sub_node = rclpy.create_node('bench_sub')
    pub_node = rclpy.create_node('bench_pub')
    busy = rclpy.create_node('bench_busy')
    recorder = Recorder(sub_node)
    pub = pub_node.create_publisher(Odometry, 'bench_odom', qos.DEFAULT_QOS)
    busy.create_timer(0.2, lambda: _spin_cpu(0.05))
    executor = MultiThreadedExecutor(num_threads=2)
    for n in (sub_node, pub_node, busy):
        executor.add_node(n)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    time.sleep(1.0)
    msg = Odometry()
    msg.header.frame_id = 'odom'
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg.header.stamp = pub_node.get_clock().now().to_msg()
        pub.publish(msg)
        time.sleep(1.0 / rate)
    time.sleep(0.5)
    executor.shutdown()
    thread.join(5.0)
    for n in (sub_node, pub_node, busy):
        n.destroy_node()
    rclpy.try_shutdown()
    return figures(recorder.ages, recorder.calls, pauses)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--rate', type=float, default=100.0)
    parser.add_argument('--role', choices=('bench', 'pub', 'sub', 'both'), default='bench')
    parser.add_argument('--cases', default='processes,in-process,starved,starved-niced')
    args = parser.parse_args(argv)
    if args.role == 'pub':
        publisher(args.seconds, args.rate)
        return 0
    if args.role == 'sub':
        print(json.dumps(subscriber(args.seconds)))
        return 0
    if args.role == 'both':
        print(json.dumps(both(args.seconds, args.rate)))
        return 0
    env = processes.ros_environment(processes.default_domain_id())
    print(f'odometry at {args.rate:g} Hz for {args.seconds:g} s per case; load average '
          f'{os.getloadavg()[0]:.1f}')
    for name in args.cases.split(','):
        f = run_case(name, args.seconds, args.rate, env)
        print(f'{name:11s} {f["samples"]:6d} samples: age p50 {f["p50_ms"]:7.2f} ms, p99 '
              f'{f["p99_ms"]:7.2f} ms, max {f["max_ms"]:8.1f} ms, {f["over_0_5_s"]} over '
              f'0.5 s; longest gap between callbacks {f["max_gap_ms"]:7.1f} ms; longest GC '
              f'pause {f["gc_max_ms"]:6.1f} ms', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
