"""Policy directories fabricated for tests (no ROS import): see :func:`fail_waypoint`."""

import json
import os
import shutil


def fail_waypoint(src, dst, wid, error='safety rows infeasible (fabricated by the test)',
                  null_legs=()):
    """Copy a policy directory, marking waypoint ``wid`` as failed in training.

    As ``train_policies`` records it: the manifest entry keeps only ``id``, ``status:
    failed`` and ``error``, the npz files go, and the transition costs into and out of
    the waypoint are null. ``null_legs``: further ``(a, b)`` transitions set to null in
    both cost matrices (transitions that did not converge).

    Returns
    -------
    str
        ``dst``.
    """
    shutil.copytree(src, dst)
    path = os.path.join(dst, 'manifest.json')
    with open(path) as f:
        manifest = json.load(f)
    entry = next(e for e in manifest['waypoints'] if e['id'] == wid)
    for key in ('file', 'sha256', 'initial_file', 'initial_sha256'):
        name = entry.pop(key)
        if key.endswith('file') and os.path.exists(os.path.join(dst, name)):
            os.unlink(os.path.join(dst, name))
    entry.update(status='failed', error=error)
    table = manifest['transition_costs']
    k = table['ids'].index(wid)
    for kind in ('initial', 'final'):
        m = table[kind]
        for i in range(len(m)):
            m[i][k] = m[k][i] = None
        for a, b in null_legs:
            m[table['ids'].index(a)][table['ids'].index(b)] = None
    with open(path, 'w') as f:
        json.dump(manifest, f)
    return str(dst)
