"""The soak test, short: ``scripts/soak.py --minutes 2`` on the optimised policies.

Missions fly on sim_node while the script drops, delays and corrupts odometry, spams
goals at 50 Hz, restarts the planner mid-leg and the mission between legs (see the
script's docstring). Its verdict and figures are checked here; a 60-minute run is the
same command with ``--minutes 60``.
"""

import json
import os
import subprocess
import sys

from ros_testing import (allocate_domain_id, optimised_policy_dir, REPO,  # noqa: F401
                         ros_env)

SOAK = os.path.join(REPO, 'scripts', 'soak.py')


def test_two_minute_soak_no_collision_no_death_every_leg_concluded_memory_flat(
        optimised_policy_dir, tmp_path):  # noqa: F811
    out = tmp_path / 'soak.json'
    proc = subprocess.run(
        [sys.executable, SOAK, '--minutes', '2', '--policy-dir', optimised_policy_dir,
         '--json', str(out), '--log-dir', str(tmp_path / 'logs')],
        env=ros_env(allocate_domain_id()), capture_output=True, text=True, timeout=600)
    text = proc.stdout + proc.stderr
    assert out.exists(), text
    res = json.loads(out.read_text())
    assert res['failures'] == [] and res['passed'] and proc.returncode == 0, text
    assert res['collisions'] == 0
    # Every kind of fault was injected, the restarts included.
    assert all(n >= 1 for n in res['faults'].values()), res['faults']
    assert res['restarts_survived'] == res['faults']['planner_restart'] \
        + res['faults']['mission_restart'] >= 2
    # Legs were flown and the unavoidable null-cost leg refused; bad goals were rejected.
    assert res['legs_completed'] >= 5 and res['legs_refused'] >= 1
    assert res['goals_rejected_by_planner'] >= 1
    # No node died: every process was stopped on purpose and exited 0.
    assert all(p['deliberate_stop'] and p['exit_code'] == 0 for p in res['processes'])
    growth = [p['rss_growth_mib'] for p in res['processes'] if p['rss_growth_mib'] is not None]
    assert growth and max(growth) <= 10.0
