"""Closed-loop rollouts of ``p' = u(p; p_d)`` with the cost of eq. 24.

Two integrators with the same contract. :func:`rollout_policy` (used by training and
evaluation) runs the compiled kernel :func:`~ahpf_nav_ros.core.kernels.rollout_kernel`:
adaptive Dormand-Prince 5(4) steps with the cost as a third state, trajectories in
parallel threads. :func:`rollout` is the plain-numpy reference for any field function:
all trajectories advance together in fixed-distance RK4 steps
``dt = min(max_dt, max_step / |u|)``; the tests compare the two.

A trajectory stops when ``r < tolerance`` and the exact tail of the goal term is added
(``(alpha + beta) r^2 / 2`` for ``u = -(p - p_d)``, ``sqrt(alpha beta) r^2`` under the
optimal speed law), when it leaves the workspace, or when its time runs out.
"""

from dataclasses import dataclass

import numpy as np

from ahpf_nav_ros.core import kernels
from ahpf_nav_ros.core.kernels import CONVERGED, LEFT_WORKSPACE, TIMED_OUT
STATUS_NAMES = {CONVERGED: 'converged', LEFT_WORKSPACE: 'left_workspace',
                TIMED_OUT: 'timed_out'}


@dataclass
class RolloutResult:
    """Outcome of a batch of rollouts.

    Attributes
    ----------
    cost : ndarray, shape (M,)
        Accumulated cost including the tail (NaN unless converged).
    status : ndarray of int, shape (M,)
        ``CONVERGED``, ``LEFT_WORKSPACE`` or ``TIMED_OUT``.
    final : ndarray, shape (M, 2)
        Last position, metres.
    time : ndarray, shape (M,)
        Simulated time, s.
    steps : ndarray of int, shape (M,)
        Integration steps taken.
    paths : list of ndarray, optional
        Per trajectory the visited positions, shape (S_m, 2), start included.
    cost_to_go : list of ndarray, optional
        Per trajectory the remaining cost at each visited position, shape (S_m,).
    """

    cost: np.ndarray
    status: np.ndarray
    final: np.ndarray
    time: np.ndarray
    steps: np.ndarray
    paths: list = None
    cost_to_go: list = None

    @property
    def converged(self):
        """Boolean mask of converged trajectories, shape (M,)."""
        return self.status == CONVERGED

    def counts(self):
        """Number of trajectories per status name."""
        return {name: int(np.sum(self.status == code)) for code, name in STATUS_NAMES.items()}


def policy_field(policy, goals):
    """A batch field function for :func:`rollout` from a FATAS policy.

    Parameters
    ----------
    policy : FatasPolicy
    goals : ndarray, shape (M, 2)
        One goal per trajectory.

    Returns
    -------
    callable
        ``field(points (n, 2), index (n,)) -> (n, 2)``, ``index`` into ``goals``.
    """
    goals = np.ascontiguousarray(goals, dtype=float)
    weights = np.ascontiguousarray(policy.weights(goals))

    def field(points, index):
        return policy.velocity_for(points, index, goals, weights)

    return field


def rollout(field, starts, goals, alpha, beta, contains=None, max_time=60.0,
            max_step=0.02, max_dt=0.05, tolerance=1e-3, record=False, tail='paper'):
    """Integrate many trajectories at once and accumulate their cost.

    Parameters
    ----------
    field : callable
        ``field(points (n, 2), index (n,)) -> velocities (n, 2)``; ``index`` says which
        trajectory (row of ``starts``) each point belongs to.
    starts : array_like, shape (M, 2)
        Start positions, metres.
    goals : array_like, shape (M, 2) or (2,)
        Goal per trajectory, metres.
    alpha, beta : float
        Cost weights.
    contains : callable, optional
        ``contains(points (n, 2)) -> bool (n,)``; a trajectory outside stops as
        ``LEFT_WORKSPACE``. None disables the check.
    max_time : float
        Simulated time limit, s.
    max_step : float
        Largest distance moved in one step, metres.
    max_dt : float
        Largest time step, s.
    tolerance : float
        Stopping distance to the goal, metres.
    record : bool
        Keep every visited position and the cost-to-go there.
    tail : str
        Speed law of the field near the goal, for the exact tail: ``'paper'``
        (``u = -(p - p_d)``) or ``'optimal'`` (speed ``sqrt(alpha / beta) r``).

    Returns
    -------
    RolloutResult
    """
    tail_k = np.sqrt(alpha * beta) if tail == 'optimal' else 0.5 * (alpha + beta)
    pos = np.array(starts, dtype=float).reshape(-1, 2)
    n = len(pos)
    goals = np.broadcast_to(np.asarray(goals, dtype=float), (n, 2)).copy()
    cost = np.zeros(n)
    clock = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    status = np.full(n, -1)
    # Recorded per step as whole arrays (cheap), regrouped per trajectory at the end.
    rec_idx, rec_pos, rec_cost = [np.arange(n)], [pos.copy()], [np.zeros(n)]

    def rate(p, u, g):
        return alpha * np.sum((p - g) ** 2, axis=1) + beta * np.sum(u * u, axis=1)

    r0 = np.linalg.norm(pos - goals, axis=1)
    done = r0 < tolerance
    status[done] = CONVERGED
    cost[done] = tail_k * r0[done] ** 2
    if contains is not None:
        outside = ~done & ~contains(pos)
        status[outside] = LEFT_WORKSPACE
    active = np.flatnonzero(status < 0)
    while len(active):
        p = pos[active]
        g = goals[active]
        k1 = field(p, active)
        speed = np.linalg.norm(k1, axis=1)
        dt = np.minimum(max_dt, max_step / np.maximum(speed, 1e-12))[:, None]
        c1 = rate(p, k1, g)
        p2 = p + 0.5 * dt * k1
        k2 = field(p2, active)
        c2 = rate(p2, k2, g)
        p3 = p + 0.5 * dt * k2
        k3 = field(p3, active)
        c3 = rate(p3, k3, g)
        p4 = p + dt * k3
        k4 = field(p4, active)
        c4 = rate(p4, k4, g)
        new = p + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        cost[active] += dt[:, 0] / 6.0 * (c1 + 2 * c2 + 2 * c3 + c4)
        clock[active] += dt[:, 0]
        steps[active] += 1
        pos[active] = new
        if record:
            rec_idx.append(active)
            rec_pos.append(new)
            rec_cost.append(cost[active].copy())
        r = np.linalg.norm(new - g, axis=1)
        conv = r < tolerance
        cost[active[conv]] += tail_k * r[conv] ** 2
        status[active[conv]] = CONVERGED
        rest = ~conv
        if contains is not None:
            out = rest.copy()
            out[rest] = ~contains(new[rest])
            status[active[out]] = LEFT_WORKSPACE
            rest &= ~out
        late = rest & (clock[active] >= max_time)
        status[active[late]] = TIMED_OUT
        active = active[status[active] < 0]
    cost[status != CONVERGED] = np.nan
    paths = togo = None
    if record:
        idx = np.concatenate(rec_idx)
        order = np.argsort(idx, kind='stable')
        split = np.cumsum(np.bincount(idx, minlength=n))[:-1]
        paths = np.split(np.concatenate(rec_pos)[order], split)
        spent = np.split(np.concatenate(rec_cost)[order], split)
        togo = [cost[i] - c for i, c in enumerate(spent)]
    return RolloutResult(cost, status, pos, clock, steps, paths, togo)


def rollout_policy(policy, workspace, starts, goals, config, record=False,
                   record_spacing=None):
    """Roll out a FATAS policy inside a workspace with the trainer's settings (compiled).

    Parameters
    ----------
    policy : FatasPolicy
        Its speed law is used.
    workspace : Workspace
    starts : array_like, shape (M, 2)
        Metres.
    goals : array_like, shape (M, 2) or (2,)
        Metres.
    config : TrainingConfig
        ``rollout_*`` settings.
    record : bool
        Keep the visited positions and the cost-to-go there.
    record_spacing : float, optional
        Spacing of recorded points along a path, metres (default
        ``config.record_spacing``).

    Returns
    -------
    RolloutResult
    """
    starts = np.ascontiguousarray(np.asarray(starts, dtype=float).reshape(-1, 2))
    m = len(starts)
    goals = np.asarray(goals, dtype=float)
    if goals.shape == (2,):
        uniq, goal_of = goals[None, :], np.zeros(m, dtype=np.int64)
    else:
        goals = np.broadcast_to(goals, starts.shape)
        uniq, goal_of = np.unique(goals, axis=0, return_inverse=True)
        goal_of = goal_of.reshape(-1).astype(np.int64)
    uniq = np.ascontiguousarray(uniq)
    weights = np.ascontiguousarray(policy.weights(uniq))
    spacing = 0.0
    capacity = 0
    if record:
        spacing = config.record_spacing if record_spacing is None else record_spacing
        x0, y0, x1, y1 = workspace.bounds
        # room for a path three times the workspace diagonal and 30 s of approach;
        # beyond it, nothing more is recorded
        capacity = int(3 * np.hypot(x1 - x0, y1 - y0) / spacing
                       + 30.0 / config.record_dt) + 256
    rec_pos = np.zeros((m, capacity, 2))
    rec_spent = np.zeros((m, capacity))
    rec_count = np.zeros(m, dtype=np.int64)
    cost = np.zeros(m)
    status = np.zeros(m, dtype=np.int64)
    final = np.zeros((m, 2))
    clock = np.zeros(m)
    steps = np.zeros(m, dtype=np.int64)
    args = policy.kernel_args()
    kernels.rollout_kernel(
        starts, goal_of, uniq, weights, *args, policy.far_table, policy.law_code,
        workspace.alpha,
        workspace.beta, workspace.edges, True, config.rollout_tolerance,
        config.rollout_max_time, config.rollout_max_step, config.rollout_atol,
        config.rollout_rtol, config.rollout_max_steps, spacing, config.record_dt, rec_pos,
        rec_spent,
        rec_count, cost, status, final, clock, steps)
    cost[status != CONVERGED] = np.nan
    paths = togo = None
    if record:
        paths = [rec_pos[i, :rec_count[i]] for i in range(m)]
        togo = [cost[i] - rec_spent[i, :rec_count[i]] for i in range(m)]
    return RolloutResult(cost, status, final, clock, steps, paths, togo)
