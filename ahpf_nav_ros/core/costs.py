"""Transition-cost matrices between waypoints.

The cost ``i -> j`` starts at the centre of ``S_i`` (or a given start), aims at the
centre of ``S_j`` (or a given goal), follows policy ``j`` unsaturated, and runs until
``r < tolerance`` plus the exact tail.
"""

import numpy as np

from ahpf_nav_ros.core.rollout import rollout_policy

# Table III of the paper: the disturbed goals of its synthetic workspace.
PAPER_DISTURBED_GOALS = {1: (4.14, 1.14), 2: (0.86, 0.86), 3: (0.87, 4.14), 4: (4.12, 3.89)}


def waypoint_points(workspace, points=None):
    """Per waypoint id its reference point (the region centre unless given), metres."""
    out = {wp.id: np.asarray(wp.center, dtype=float) for wp in workspace.waypoints}
    for wid, p in (points or {}).items():
        out[wid] = np.asarray(p, dtype=float)
    return out


def transition_costs(workspace, policies, config, points=None, all_starts=False):
    """Cost of every transition ``i -> j`` under the policy of ``j``.

    Parameters
    ----------
    workspace : Workspace
    policies : dict of int -> FatasPolicy
        Policy per waypoint id; a waypoint without one (failed training) gets NaN in
        its column and row.
    config : TrainingConfig
        Rollout settings.
    points : dict of int -> (2,), optional
        Start / goal point per waypoint (default: region centres), e.g.
        :data:`PAPER_DISTURBED_GOALS`.
    all_starts : bool
        Start also from the waypoints without a policy (their rows are NaN otherwise):
        the whole columns of the waypoints that have one, for a map measured a few
        waypoints at a time. A column depends on its own policy only.

    Returns
    -------
    ids : list of int
    costs : ndarray, shape (n, n)
        Row = start waypoint, column = goal waypoint; NaN on the diagonal and where a
        rollout did not converge.
    status : ndarray of int, shape (n, n)
        Rollout status per transition (-1 on the diagonal and where not computed).
    """
    ids = [wp.id for wp in workspace.waypoints]
    ref = waypoint_points(workspace, points)
    n = len(ids)
    costs = np.full((n, n), np.nan)
    status = np.full((n, n), -1)
    for j, wid in enumerate(ids):
        if wid not in policies:
            continue
        rows = [i for i in range(n) if i != j and (all_starts or ids[i] in policies)]
        if not rows:
            continue
        starts = np.array([ref[ids[i]] for i in rows])
        res = rollout_policy(policies[wid], workspace, starts, ref[wid], config)
        costs[rows, j] = res.cost
        status[rows, j] = res.status
    return ids, costs, status


def matrix_to_json(matrix):
    """A cost matrix as nested lists with ``None`` for NaN."""
    return [[None if not np.isfinite(v) else float(v) for v in row] for row in matrix]


def matrix_from_json(rows):
    """Inverse of :func:`matrix_to_json`, shape (n, n)."""
    return np.array([[np.nan if v is None else float(v) for v in row] for row in rows],
                    dtype=float).reshape(len(rows), len(rows))
