"""Safety: boundary constraint rows, the safe initial policy (13), dense verification.

At boundary points ``z`` with inward normal ``n`` the field must point into the free
space, ``n . u(z; g) >= margin``. With ``u = -(z - g) - r^2 sum_k y_k grad phi_k(z)``
this is linear in the field weights ``y = w(g)``:

    a . y >= margin + n . (z - g),   a_k = -r^2 n . grad phi_k(z).

Safety only holds where it is sampled, so every policy is checked on a boundary sample
``dense_factor`` times denser and on a grid of goals over the whole region; the initial
policy adds the check's violations as cutting planes and re-solves.
"""

import time
from dataclasses import dataclass

import numpy as np

from ahpf_nav_ros.core.policy import FatasPolicy, RbfGoalFeatures
from ahpf_nav_ros.core.qp import GoalBlock, solve_policy_qp


def constraint_fractions(count):
    """Positions along a panel for ``count`` constraint points, close to both ends.

    Returns
    -------
    ndarray, shape (count,)
    """
    return 0.02 + 0.96 * np.linspace(0.0, 1.0, count)


def safety_rows(basis, points, normals, goal, margin):
    """Linear safety rows ``A y >= b`` for one goal.

    Parameters
    ----------
    basis : HarmonicBasis
    points : ndarray, shape (R, 2)
        Boundary points, metres.
    normals : ndarray, shape (R, 2)
        Inward unit normals.
    goal : ndarray, shape (2,)
    margin : float
        Required inward speed, m/s.

    Returns
    -------
    A : ndarray, shape (R, K)
    b : ndarray, shape (R,)
    """
    grad = basis.gradient(points)
    r2 = np.sum((points - goal) ** 2, axis=1)
    A = -r2[:, None] * np.einsum('rkd,rd->rk', grad, normals)
    b = margin + np.einsum('rd,rd->r', normals, points - goal)
    return A, b


def region_goal_grid(waypoint, count):
    """A ``count x count`` grid of goals over a region, edges included, (count^2, 2)."""
    xs = np.linspace(waypoint.lower[0], waypoint.upper[0], count)
    ys = np.linspace(waypoint.lower[1], waypoint.upper[1], count)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


@dataclass
class SafetyReport:
    """Result of a dense safety check.

    Attributes
    ----------
    worst_margin : float
        Smallest inward speed ``n . u`` over all checked points and goals, m/s.
    worst_point : ndarray, shape (2,)
    worst_normal : ndarray, shape (2,)
    worst_goal : ndarray, shape (2,)
    n_points, n_goals : int
    passed : bool
        ``worst_margin > 0``: the field points strictly inward everywhere checked.
    """

    worst_margin: float
    worst_point: np.ndarray
    worst_normal: np.ndarray
    worst_goal: np.ndarray
    n_points: int
    n_goals: int
    passed: bool

    def to_dict(self):
        """JSON-serialisable form."""
        return {'worst_margin': self.worst_margin, 'worst_point': self.worst_point.tolist(),
                'worst_normal': self.worst_normal.tolist(),
                'worst_goal': self.worst_goal.tolist(), 'n_points': self.n_points,
                'n_goals': self.n_goals, 'passed': self.passed}


def dense_margins(policy, points, normals, goals):
    """Inward speeds ``n . u(z; g)`` for every point and goal, shape (G, R), m/s."""
    weights = policy.weights(goals)
    n_p = len(points)
    out = np.empty((len(goals), n_p))
    for j in range(len(goals)):
        u = policy.velocity_for(points, np.full(n_p, j, dtype=np.int64), goals, weights)
        out[j] = np.einsum('rd,rd->r', u, normals)
    return out


def dense_check(policy, panels, waypoint, config):
    """Verify a policy on a dense boundary sample and a grid of goals over its region.

    Parameters
    ----------
    policy : FatasPolicy
    panels : Panels
        Boundary panels of the workspace.
    waypoint : Waypoint
    config : TrainingConfig

    Returns
    -------
    SafetyReport
    """
    count = config.safety_points_per_panel * config.dense_factor
    points, normals = panels.sample(np.linspace(0.0, 1.0, count))
    goals = region_goal_grid(waypoint, config.dense_goal_grid)
    margins = dense_margins(policy, points, normals, goals)
    j, i = np.unravel_index(np.argmin(margins), margins.shape)
    worst = float(margins[j, i])
    return SafetyReport(worst, points[i].copy(), normals[i].copy(), goals[j].copy(),
                        len(points), len(goals), worst > 0)


def _normalised_rows(basis, points, normals, goal, margin):
    A, b = safety_rows(basis, points, normals, goal, margin)
    # Rows scale with r^2 (up to ~50 on a 5 m map); unit rows keep OSQP well conditioned
    # without changing the feasible set.
    scale = np.maximum(np.linalg.norm(A, axis=1), 1e-12)
    return A / scale[:, None], b / scale


def solve_safe_qp(basis, features, goals, points, normals, margin, fit=None, ridge=0.0,
                  warm_start=None, max_rounds=30, log=None):
    """Solve a policy QP with the safety rows of every (goal, point) pair.

    Rows are generated lazily: the QP starts with one row per panel and goal, and each
    round adds the rows that the current solution violates, until none is violated.
    Inactive rows do not change a convex QP's solution, so the result is that of the
    full problem at a fraction of the cost.

    Parameters
    ----------
    basis : HarmonicBasis
    features : RbfGoalFeatures
    goals : ndarray, shape (M, 2)
        Goals whose fields must be safe, metres.
    points, normals : ndarray, shape (R, 2)
        Constraint points and inward normals.
    margin : float
        Required inward speed, m/s.
    fit : list of (B, c, weight) or None
        Per-goal fit terms (see :class:`GoalBlock`); None for the minimum-norm QP.
    ridge : float
    warm_start : ndarray, shape (F, K), optional
    max_rounds : int
    log : callable, optional

    Returns
    -------
    W_free : ndarray, shape (F, K)
    stats : dict
    """
    all_rows = [_normalised_rows(basis, points, normals, g, margin) for g in goals]
    s_goals = features(goals)
    n_per = len(points)
    # Seed with every fourth row per goal (about one per panel).
    active = [np.arange(0, n_per, 4) for _ in goals]
    W = warm_start
    stats = {'rounds': 0, 'solve_s': 0.0, 'setup_s': 0.0, 'iterations': 0}
    for round_index in range(max_rounds):
        blocks = []
        for j, (A, b) in enumerate(all_rows):
            idx = active[j]
            blk = GoalBlock(s_goals[j], A[idx], b[idx])
            if fit is not None:
                blk.B, blk.c, blk.weight = fit[j]
            blocks.append(blk)
        result = solve_policy_qp(blocks, ridge=ridge, min_norm=fit is None, warm_start=W)
        W = result.W_free
        stats['rounds'] = round_index + 1
        stats['solve_s'] += result.solve_time
        stats['setup_s'] += result.setup_time
        stats['iterations'] += result.iterations
        stats['variables'] = result.n_variables
        stats['constraints'] = result.n_constraints
        stats['status'] = result.status
        added = 0
        for j, (A, b) in enumerate(all_rows):
            slack = A @ (W.T @ s_goals[j]) - b
            # Tolerance: OSQP's polished solutions sit on the active rows to ~1e-6.
            violated = np.flatnonzero(slack < -1e-4 * max(margin, 1e-3))
            violated = np.setdiff1d(violated, active[j])
            if len(violated):
                violated = violated[np.argsort(slack[violated])[:200]]
                active[j] = np.union1d(active[j], violated)
                added += len(violated)
        if log:
            log(f'    QP round {round_index}: {result.n_constraints} rows, '
                f'{result.solve_time:.2f} s, {added} rows added')
        if not added:
            break
    stats['active_rows'] = int(sum(len(a) for a in active))
    stats['candidate_rows'] = int(n_per * len(goals))
    return W, stats


def initial_policy(basis, panels, waypoint, config, log=None):
    """The safe, convergent minimum-norm policy of eq. 13, with cutting planes.

    The QP is posed for the RBF centres as goals and the sampled constraint points
    (margin ``safety_margin``). Where the dense check (a finer goal grid and a boundary
    sample ``dense_factor`` times denser) finds an inward speed below half the margin,
    those points and goals join the constraints and the QP is re-solved, up to
    ``cutting_plane_rounds`` times.

    Parameters
    ----------
    basis : HarmonicBasis
    panels : Panels
    waypoint : Waypoint
    config : TrainingConfig
    log : callable, optional
        Receives progress strings.

    Returns
    -------
    policy : FatasPolicy
    info : dict
        QP sizes and times per round, and the final :class:`SafetyReport`.
    """
    features = RbfGoalFeatures.for_region(waypoint, config.rbf_grid, config.rbf_overlap)
    points, normals = panels.sample(constraint_fractions(config.safety_points_per_panel))
    goals = features.centers.copy()
    dense_count = config.safety_points_per_panel * config.dense_factor
    dense_pts, dense_nrm = panels.sample(np.linspace(0.0, 1.0, dense_count))
    dense_goals = region_goal_grid(waypoint, config.dense_goal_grid)
    rounds = []
    W = None
    t0 = time.perf_counter()
    for round_index in range(config.cutting_plane_rounds + 1):
        W, stats = solve_safe_qp(basis, features, goals, points, normals,
                                 config.safety_margin, warm_start=W)
        policy = FatasPolicy.from_free_weights(basis, features, W)
        margins = dense_margins(policy, dense_pts, dense_nrm, dense_goals)
        worst = float(margins.min())
        stats.update({'round': round_index, 'goals': len(goals), 'points': len(points),
                      'dense_worst_margin': worst})
        rounds.append(stats)
        if log:
            log(f'  initial QP {round_index}: {len(goals)} goals x {len(points)} points, '
                f'{stats["active_rows"]} active rows, {stats["solve_s"]:.2f} s, '
                f'dense worst margin {worst:+.4f} m/s')
        if worst > 0.5 * config.safety_margin or round_index == config.cutting_plane_rounds:
            break
        bad = margins < 0.5 * config.safety_margin
        bad_points = np.flatnonzero(bad.any(axis=0))
        points = np.concatenate([points, dense_pts[bad_points]])
        normals = np.concatenate([normals, dense_nrm[bad_points]])
        for j in np.flatnonzero(bad.any(axis=1)):
            if not np.any(np.all(np.isclose(goals, dense_goals[j]), axis=1)):
                goals = np.concatenate([goals, dense_goals[j][None]])
    report = dense_check(policy, panels, waypoint, config)
    info = {'qp_rounds': rounds, 'time_s': time.perf_counter() - t0,
            'safety': report.to_dict()}
    return policy, info
