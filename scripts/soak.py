#!/usr/bin/env python3
"""Soak test: missions on sim_node for N minutes with faults injected, then a verdict.

Usage::

    scripts/soak.py --minutes N [--policy-dir DIR] [--json FILE] [--log-dir DIR]

sim_node, planner_node and mission_node (``loop: true``) run as separate processes on a
domain of their own (localhost discovery only). The simulator's odometry goes through a
relay in this process (``odom_raw`` -> ``odom``), which injects the odometry faults.
Faults, one every ``--fault-period`` seconds in rotation:

``drop``      no odometry for 1.5 s (the planner's watchdog must stop the robot)
``late``      odometry delivered 1 s late for 2 s, stamps unchanged (stale: stop), and
              reordered behind fresh samples once it ends
``nan``       NaN poses for 0.5 s
``spam``      goals at 50 Hz for 2 s: the mission's current goal, NaN goals, goals in the
              region of a waypoint that failed training and in no region; last the
              current goal again
and, ``--restarts`` times each, spread over the run: ``planner_restart`` (SIGINT while
the robot is moving, a new planner started; the mission re-sends its goal) and
``mission_restart`` (SIGINT just after a waypoint was reached, a new mission started).

The policies are optimised ones (``method: qp``; trained into ``--train-dir`` unless
``--policy-dir`` is given), and the soak flies a copy in which waypoint 3 failed training
and the legs 2->4 and 4->2 have null costs: the mission leaves 3 out and has to skip a
leg every round.

Afterwards: 0 collisions, every leg completed (``~/reached_count``) or cleanly refused
(``~/skipped_count``) with no leg stuck for ``--leg-timeout`` seconds, no node died (every
deliberate stop exits 0, nothing else exits), no traceback in any log, and memory flat:
each node process's resident set grows by at most ``--rss-growth-mb`` between its first
sample after ``--rss-warmup`` seconds and its last. Exit status 0 when all hold, 1
otherwise, 2 for bad arguments. ``--json`` writes every figure.
"""

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, 'test'))

from ahpf_nav_ros.ros import processes  # noqa: E402

FAULTS = ('drop', 'late', 'nan', 'spam')
RESTARTS = ('planner_restart', 'mission_restart')
FAILED_WAYPOINT = 3
NULL_LEGS = ((2, 4), (4, 2))


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, required=True,
                        help='how long faults are injected (longer, up to twice, until '
                        'every kind was injected once; the last leg then finishes)')
    parser.add_argument('--policy-dir', help='an optimised policy directory of the paper '
                        'workspace (default: train one into --train-dir)')
    parser.add_argument('--train-dir', default=os.path.join(ROOT, 'out', 'soak_policies'),
                        help='where to train (or reuse) the policies (default %(default)s)')
    parser.add_argument('--json', help='write the figures to this file')
    parser.add_argument('--log-dir', help='keep the node logs here (default: a temporary '
                        'directory, removed on success)')
    parser.add_argument('--fault-period', type=float, default=8.0,
                        help='seconds between two faults (default %(default)s)')
    parser.add_argument('--restarts', type=int, default=3,
                        help='planner and mission restarts each (default %(default)s)')
    parser.add_argument('--max-speed', type=float, default=1.5,
                        help='planner max_linear_speed, m/s (default %(default)s)')
    parser.add_argument('--leg-timeout', type=float, default=90.0,
                        help='a leg neither completed nor refused after this long is '
                        'stuck, s (default %(default)s)')
    parser.add_argument('--rss-warmup', type=float, default=30.0,
                        help='seconds after a process starts before its memory baseline '
                        '(default %(default)s)')
    parser.add_argument('--rss-growth-mb', type=float, default=10.0,
                        help='largest RSS growth of a process that counts as flat, MiB '
                        '(default %(default)s)')
    args = parser.parse_args(argv)
    if not args.minutes > 0 or args.restarts < 0 or not args.fault_period > 0:
        parser.error('--minutes and --fault-period must be positive, --restarts >= 0')
    return args


def optimised_policies(args):
    """The optimised policy directory: given, or trained once into --train-dir."""
    if args.policy_dir:
        return args.policy_dir
    if os.path.isfile(os.path.join(args.train_dir, 'manifest.json')):
        return args.train_dir
    import dataclasses

    from ahpf_nav_ros.core.pipeline import train_workspace
    from ahpf_nav_ros.core.workspace import Workspace

    ws = Workspace.from_yaml(os.path.join(ROOT, 'config', 'paper_workspace.yaml'))
    config = dataclasses.replace(ws.training_config, method='qp', iterations=1)
    print(f'training optimised policies into {args.train_dir} (once) ...', flush=True)
    train_workspace(ws, args.train_dir, config=config, jobs=2, log=lambda message: None)
    return args.train_dir


def rss_mib(pid):
    """Resident set size of a process, MiB (None once it is gone)."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Incarnation:
    """One run of one node process, with its memory samples."""

    def __init__(self, name, proc):
        self.name = name
        self.proc = proc
        self.started = time.monotonic()
        self.samples = []            # (seconds since start, MiB)
        self.exit_code = None
        self.deliberate = False

    def sample(self):
        if self.proc.running():
            value = rss_mib(self.proc.pid)
            if value is not None:
                self.samples.append((time.monotonic() - self.started, value))

    def summary(self, warmup):
        after = [s for s in self.samples if s[0] >= warmup]
        base = after[0] if after else None
        last = self.samples[-1] if self.samples else None
        return {'name': self.name, 'lived_s': (last or (0.0, 0))[0],
                'rss_first_mib': self.samples[0][1] if self.samples else None,
                'rss_baseline_mib': base[1] if base else None,
                'rss_end_mib': last[1] if last else None,
                'rss_growth_mib': (last[1] - base[1]) if base and len(after) > 1 else None,
                'exit_code': self.exit_code, 'deliberate_stop': self.deliberate}


class Soak:
    """The relay, the monitors and the fault scheduler (a probe node in this process)."""

    def __init__(self, args, policy_dir, log_dir, domain):
        self.args = args
        self.policy_dir = policy_dir
        self.log_dir = log_dir
        self.env = processes.ros_environment(domain)
        self.lock = threading.Lock()
        self.mode = None              # current odometry fault, or None
        self.delayed = []             # (release time, msg) of late odometry
        self.own_stamps = set()       # stamps of the goals this script sent
        self.mission_goal = None      # last goal the mission sent (PoseStamped)
        self.counts = {'reached': 0, 'skipped': 0, 'collisions': 0}
        self.carried = {'reached': 0, 'skipped': 0}   # from earlier mission incarnations
        self.last_progress = time.monotonic()
        self.moving = False
        self.faults = {k: 0 for k in FAULTS + RESTARTS}
        self.failures = []
        self.incarnations = []
        self.nodes = {}
        self.counter = 0
        self.restarts_survived = 0    # deliberate stops that exited 0, then started again
        self.delays = []              # receipt - stamp of each odom_raw sample, s
        self.gaps = []                # stamp intervals of odom_raw, s
        self.last_stamp = None

    # ------------------------------------------------------------------ ROS side

    def start_ros(self):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Odometry
        from rclpy.executors import MultiThreadedExecutor
        from std_msgs.msg import UInt32

        from ahpf_nav_ros.ros import qos

        rclpy.init()
        self.node = rclpy.create_node('soak_observer')
        node = self.node
        self.odom_pub = node.create_publisher(Odometry, 'odom', qos.DEFAULT_QOS)
        self.goal_pub = node.create_publisher(PoseStamped, 'goal_pose', qos.DEFAULT_QOS)
        node.create_subscription(Odometry, 'odom_raw', self._on_odom, qos.DEFAULT_QOS)
        node.create_subscription(PoseStamped, 'goal_pose', self._on_goal, qos.DEFAULT_QOS)
        node.create_subscription(UInt32, 'mission_node/reached_count',
                                 lambda m: self._on_count('reached', m.data), qos.LATCHED_QOS)
        node.create_subscription(UInt32, 'mission_node/skipped_count',
                                 lambda m: self._on_count('skipped', m.data), qos.LATCHED_QOS)
        node.create_subscription(UInt32, 'sim_node/collisions', self._on_collisions,
                                 qos.LATCHED_QOS)
        node.create_timer(0.01, self._release_late)
        self.executor = MultiThreadedExecutor(num_threads=2)
        self.executor.add_node(node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()

    def stop_ros(self):
        import rclpy

        self.executor.shutdown()
        self.spinner.join(timeout=10.0)
        self.node.destroy_node()
        rclpy.try_shutdown()

    def _on_odom(self, msg):
        # Delivery figures for the late-odometry question: the age of each sample at
        # receipt (transport and this executor), and the gap between consecutive stamps
        # (the simulator's own timer: a stalled process shows here, not in the age).
        now = time.time()
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with self.lock:
            self.delays.append(now - stamp)
            if self.last_stamp is not None:
                self.gaps.append(stamp - self.last_stamp)
            self.last_stamp = stamp
        tw = msg.twist.twist
        self.moving = tw.linear.x != 0.0 or tw.linear.y != 0.0 or tw.angular.z != 0.0
        with self.lock:
            mode = self.mode
        if mode == 'drop':
            return
        if mode == 'nan':
            msg.pose.pose.position.x = math.nan
        if mode == 'late':
            with self.lock:
                self.delayed.append((time.monotonic() + 1.0, msg))
            return
        self.odom_pub.publish(msg)

    def _release_late(self):
        now = time.monotonic()
        with self.lock:
            due = [m for t, m in self.delayed if t <= now]
            self.delayed = [(t, m) for t, m in self.delayed if t > now]
        for msg in due:
            self.odom_pub.publish(msg)

    def _on_goal(self, msg):
        key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        with self.lock:
            if key not in self.own_stamps:
                self.mission_goal = msg

    def _on_count(self, kind, value):
        with self.lock:
            total = self.carried[kind] + value
            if total != self.counts[kind]:
                self.counts[kind] = total
                self.last_progress = time.monotonic()

    def _on_collisions(self, msg):
        with self.lock:
            self.counts['collisions'] = msg.data

    # ------------------------------------------------------------------ processes

    def start(self, name):
        centre = self.centres[1]
        params = {
            'sim_node': {'workspace_file': self.workspace_file, 'rate_hz': 50.0,
                         'initial_pose': [float(centre[0]), float(centre[1]), 0.0]},
            'planner_node': {'policy_dir': self.soak_dir,
                             'max_linear_speed': float(self.args.max_speed),
                             'goal_tolerance': 0.05, 'odom_timeout_s': 0.5},
            'mission_node': {'policy_dir': self.soak_dir, 'loop': True,
                             'goal_tolerance': 0.1},
        }[name]
        remap = ['-r', 'odom:=odom_raw'] if name == 'sim_node' else []
        self.counter += 1
        log = os.path.join(self.log_dir, f'{self.counter:02d}_{name}.log')
        proc = processes.NodeProcess(f'ahpf_nav_ros.ros.{name}', self.env, log, params, remap)
        inc = Incarnation(name, proc)
        self.incarnations.append(inc)
        self.nodes[name] = inc
        return inc

    def stop(self, name):
        """SIGINT; True if the node exited cleanly (status 0)."""
        inc = self.nodes[name]
        inc.deliberate = True
        inc.exit_code = inc.proc.stop(timeout=20.0)
        if inc.exit_code != 0:
            self.failures.append(f'{name} exited {inc.exit_code} on SIGINT')
        return inc.exit_code == 0

    def check_alive(self):
        for name, inc in self.nodes.items():
            if not inc.proc.running() and inc.exit_code is None:
                inc.exit_code = inc.proc.proc.returncode
                self.failures.append(f'{name} died (exit {inc.exit_code})')

    # ------------------------------------------------------------------ faults

    def set_mode(self, mode, seconds):
        with self.lock:
            self.mode = mode
        self.wait(seconds)
        with self.lock:
            self.mode = None

    def planner_listening(self, timeout=20.0):
        """Wait (bounded) until a ``planner_node`` subscribes to ``goal_pose``.

        A planner just restarted takes seconds to be discovered on a loaded machine; a
        spam sent before then reaches no planner (a CI run beside three heavy jobs
        counted no rejected goal).
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            infos = self.node.get_subscriptions_info_by_topic('/goal_pose')
            if any(info.node_name == 'planner_node' for info in infos):
                return True
            time.sleep(0.1)
        return False

    def spam(self, seconds=2.0):
        from ahpf_nav_ros.ros import conversions

        self.planner_listening()
        failed = self.centres[FAILED_WAYPOINT]
        bad = [(math.nan, 1.0), (failed[0] + 0.05, failed[1]), (2.5, 1.0)]
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            with self.lock:
                current = self.mission_goal
            if current is not None and k % 2 == 0:
                x, y = current.pose.position.x, current.pose.position.y
            else:
                x, y = bad[(k // 2) % len(bad)]
            self.send_goal(conversions, x, y)
            k += 1
            time.sleep(0.02)
        # Last the mission's goal, read again after a pause: one the mission sent while
        # the spam ran (the robot reached a waypoint) may have been overtaken by an older
        # one of ours.
        time.sleep(0.2)
        with self.lock:
            current = self.mission_goal
        if current is not None:
            self.send_goal(conversions, current.pose.position.x, current.pose.position.y)

    def send_goal(self, conversions, x, y):
        stamp = self.node.get_clock().now().to_msg()
        with self.lock:
            self.own_stamps.add((stamp.sec, stamp.nanosec))
        self.goal_pub.publish(conversions.pose_stamped(x, y, 0.0, 'map', stamp))

    def restart_planner(self):
        # Mid-leg: wait (bounded) until the robot moves.
        deadline = time.monotonic() + 30.0
        while not self.moving and time.monotonic() < deadline:
            time.sleep(0.05)
        clean = self.stop('planner_node')
        self.start('planner_node')
        self.restarts_survived += clean

    def restart_mission(self):
        # Between legs: just after a waypoint was reached.
        with self.lock:
            before = self.counts['reached']
        deadline = time.monotonic() + self.args.leg_timeout
        while time.monotonic() < deadline:
            with self.lock:
                if self.counts['reached'] != before:
                    break
            time.sleep(0.02)
        clean = self.stop('mission_node')
        with self.lock:
            self.carried = dict(self.counts)
            self.carried.pop('collisions')
            self.mission_goal = None
        self.start('mission_node')
        self.restarts_survived += clean

    def wait(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.tick()
            time.sleep(0.05)

    def tick(self):
        self.check_alive()
        now = time.monotonic()
        if now - getattr(self, '_last_sample', 0.0) >= 5.0:
            self._last_sample = now
            for inc in self.nodes.values():
                inc.sample()
        with self.lock:
            idle = now - self.last_progress
        if idle > self.args.leg_timeout and not getattr(self, '_stuck', False):
            self._stuck = True
            self.failures.append(f'no leg completed or refused for {idle:.0f} s')

    # ------------------------------------------------------------------ the run

    def prepare(self):
        import yaml

        from ahpf_nav_ros.core.policy_set import PolicySet
        from policy_testing import fail_waypoint

        self.soak_dir = os.path.join(self.log_dir, 'policies')
        if os.path.exists(self.soak_dir):
            shutil.rmtree(self.soak_dir)
        fail_waypoint(self.policy_dir, self.soak_dir, FAILED_WAYPOINT,
                      error='fabricated by the soak test', null_legs=NULL_LEGS)
        policy = PolicySet.load(self.soak_dir)
        ws = policy.workspace
        self.centres = {w.id: w.center for w in ws.waypoints}
        self.workspace_file = os.path.join(self.log_dir, 'workspace.yaml')
        with open(self.workspace_file, 'w') as f:
            yaml.safe_dump(ws.to_dict(), f)
        return policy

    def run(self):
        args = self.args
        policy = self.prepare()
        self.start_ros()
        t0 = time.monotonic()
        try:
            for name in ('sim_node', 'planner_node', 'mission_node'):
                self.start(name)
            self.last_progress = time.monotonic()
            duration = 60.0 * args.minutes
            # Restarts spread evenly over the run, the other faults in between.
            slots = [duration * (k + 0.5) / max(args.restarts, 1) for k in range(args.restarts)]
            restarts = sorted([(t, 'planner_restart') for t in slots]
                              + [(t + 0.25 * duration / max(args.restarts, 1),
                                  'mission_restart') for t in slots])
            self.wait(min(10.0, duration / 4))
            k = 0
            # Past the duration only until every kind of fault has been injected once
            # (at most as long again): on a loaded machine the restarts' waits for
            # discovery took so long that a 2-minute run ended before its first spam.
            # With no restarts asked for, only the other kinds can be waited for.
            kinds = FAULTS + (RESTARTS if restarts else ())
            while not self.failures and (
                    time.monotonic() - t0 < duration
                    or (min(self.faults[name] for name in kinds) == 0
                        and time.monotonic() - t0 < 2 * duration)):
                elapsed = time.monotonic() - t0
                if restarts and restarts[0][0] <= elapsed:
                    kind = restarts.pop(0)[1]
                    (self.restart_planner if kind == 'planner_restart'
                     else self.restart_mission)()
                else:
                    kind = FAULTS[k % len(FAULTS)]
                    k += 1
                    if kind == 'spam':
                        self.spam()
                    else:
                        self.set_mode(kind, {'drop': 1.5, 'late': 2.0, 'nan': 0.5}[kind])
                self.faults[kind] += 1
                self.wait(args.fault_period)
            # The leg under way finishes (or is refused) before the end.
            with self.lock:
                done = self.counts['reached'] + self.counts['skipped']
            deadline = time.monotonic() + args.leg_timeout
            while time.monotonic() < deadline and not self.failures:
                with self.lock:
                    if self.counts['reached'] + self.counts['skipped'] > done:
                        break
                self.wait(0.1)
            else:
                if not self.failures:
                    self.failures.append('the last leg did not finish')
            for inc in self.nodes.values():
                inc.sample()
            for name in ('mission_node', 'planner_node', 'sim_node'):
                self.stop(name)
        finally:
            for inc in self.incarnations:
                if inc.proc.running():
                    inc.exit_code = inc.proc.stop()
            self.stop_ros()
        return self.report(policy, time.monotonic() - t0)

    def report(self, policy, wall):
        args = self.args
        tracebacks = [inc.proc.log_path for inc in self.incarnations
                      if 'Traceback' in inc.proc.output()]
        if tracebacks:
            self.failures.append(f'traceback in {", ".join(tracebacks)}')
        rejected = sum(inc.proc.output().count('goal rejected') for inc in self.incarnations
                       if inc.name == 'planner_node')
        summaries = [inc.summary(args.rss_warmup) for inc in self.incarnations]
        for s in summaries:
            if s['rss_growth_mib'] is not None and s['rss_growth_mib'] > args.rss_growth_mb:
                self.failures.append(f'{s["name"]} grew {s["rss_growth_mib"]:.1f} MiB')
        if self.counts['collisions']:
            self.failures.append(f'{self.counts["collisions"]} collision(s)')
        import numpy as np

        delays, gaps = np.array(self.delays), np.array(self.gaps)
        delivery = {
            'samples': int(delays.size),
            'age_p50_ms': float(np.percentile(delays, 50) * 1e3) if delays.size else None,
            'age_p99_ms': float(np.percentile(delays, 99) * 1e3) if delays.size else None,
            'age_max_ms': float(delays.max() * 1e3) if delays.size else None,
            'age_over_0_5_s': int(np.sum(delays > 0.5)),
            'stamp_gap_max_ms': float(gaps.max() * 1e3) if gaps.size else None,
            'stamp_gaps_over_0_1_s': int(np.sum(gaps > 0.1)),
        }
        return {
            'minutes': args.minutes, 'wall_s': wall, 'policy_dir': self.policy_dir,
            'odom_delivery': delivery,
            'legs_completed': self.counts['reached'], 'legs_refused': self.counts['skipped'],
            'goals_rejected_by_planner': rejected, 'faults': self.faults,
            'collisions': self.counts['collisions'],
            'restarts_survived': self.restarts_survived,
            'processes': summaries, 'failures': self.failures, 'passed': not self.failures,
            'failed_waypoint': FAILED_WAYPOINT, 'null_legs': [list(x) for x in NULL_LEGS],
        }


def print_report(res):
    print(f'soak: {res["minutes"]:g} min of faults ({res["wall_s"]:.0f} s wall)')
    print(f'legs completed {res["legs_completed"]}, refused (null cost) '
          f'{res["legs_refused"]}; goals rejected by the planner '
          f'{res["goals_rejected_by_planner"]}; collisions {res["collisions"]}; restarts '
          f'survived {res["restarts_survived"]}')
    print('faults injected: ' + ', '.join(f'{k} {v}' for k, v in res['faults'].items()))
    d = res['odom_delivery']
    if d['samples']:
        print(f'odom_raw (sim_node -> this process): {d["samples"]} samples, age at receipt '
              f'p50 {d["age_p50_ms"]:.2f} / p99 {d["age_p99_ms"]:.2f} / max '
              f'{d["age_max_ms"]:.1f} ms, {d["age_over_0_5_s"]} over 0.5 s; stamp gaps max '
              f'{d["stamp_gap_max_ms"]:.1f} ms, {d["stamp_gaps_over_0_1_s"]} over 0.1 s')
    for s in res['processes']:
        growth = s['rss_growth_mib']
        print(f'  {s["name"]:13s} lived {s["lived_s"]:7.0f} s, RSS '
              f'{s["rss_first_mib"] or 0:.1f} -> baseline {s["rss_baseline_mib"] or 0:.1f}'
              f' -> end {s["rss_end_mib"] or 0:.1f} MiB'
              + (f' (growth {growth:+.1f})' if growth is not None else '')
              + f', exit {s["exit_code"]}')
    print('PASSED' if res['passed'] else 'FAILED: ' + '; '.join(res['failures']))


def main(argv=None):
    args = parse_args(argv)
    policy_dir = optimised_policies(args)
    domain = processes.default_domain_id()
    processes.configure_this_process(domain)
    log_dir = args.log_dir or tempfile.mkdtemp(prefix='ahpf_soak_')
    os.makedirs(log_dir, exist_ok=True)
    print(f'soak on domain {domain}, logs in {log_dir}', flush=True)
    res = Soak(args, policy_dir, log_dir, domain).run()
    res['log_dir'] = log_dir
    print_report(res)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(res, f, indent=1)
    if res['passed'] and not args.log_dir:
        shutil.rmtree(log_dir, ignore_errors=True)
    return 0 if res['passed'] else 1


if __name__ == '__main__':
    sys.exit(main())
