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

from ahpf_nav_ros.core.policy import FatasPolicy, goal_features_for, region_grid
from ahpf_nav_ros.core.qp import GoalBlock, solve_per_goal, solve_policy_qp


def constraint_fractions(count, inset=0.02):
    """Positions along a panel for ``count`` constraint points, close to both ends.

    Parameters
    ----------
    count : int
    inset : float
        Fraction of the panel between either end and the nearest point.

    Returns
    -------
    ndarray, shape (count,)
    """
    return inset + (1.0 - 2.0 * inset) * np.linspace(0.0, 1.0, count)


def constraint_points(panels, config):
    """The constraint points of a training config on the boundary panels.

    Returns
    -------
    points, normals : ndarray, shape (R, 2)
        ``safety_points_per_panel`` per panel, ``safety_end_inset`` from the ends;
        inward normals.
    """
    return panels.sample(constraint_fractions(config.safety_points_per_panel,
                                              config.safety_end_inset))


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
    return region_grid(waypoint, count)[2]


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


def normalised_rows(basis, points, normals, goal, margin):
    """:func:`safety_rows` scaled to unit row norm (same feasible set).

    Rows scale with ``r^2`` (up to ~50 on a 5 m map); unit rows keep OSQP well
    conditioned.
    """
    A, b = safety_rows(basis, points, normals, goal, margin)
    scale = np.maximum(np.linalg.norm(A, axis=1), 1e-12)
    return A / scale[:, None], b / scale


def solve_safe(basis, features, goals, points, normals, margins, fit=None, ridge=0.0,
               warm_start=None, solver='nnls'):
    """Solve a policy QP whose fields are safe at every (goal, point) pair.

    Per goal when there are no more goals than RBF features (the usual case: the goals
    are the RBF centres), otherwise in the lifted form.

    Parameters
    ----------
    basis : HarmonicBasis
    features : GoalFeatures
    goals : ndarray, shape (M, 2)
        Goals whose fields must be safe, metres.
    points, normals : ndarray, shape (R, 2)
        Constraint points and inward normals.
    margins : ndarray, shape (M,)
        Required inward speed per goal, m/s.
    fit : list of (B, c, weight), optional
        Per-goal fit terms (see :class:`GoalBlock`); None for the minimum-norm QP.
    ridge : float
    warm_start : ndarray, shape (F, K), optional
    solver : str
        ``'nnls'`` (exact least-distance programme) or ``'osqp'``, for the per-goal
        split; the lifted form always uses OSQP.

    Returns
    -------
    QpResult
    """
    s_goals = features(goals)
    blocks = []
    for j, g in enumerate(goals):
        A, b = normalised_rows(basis, points, normals, g, margins[j])
        blk = GoalBlock(s_goals[j], A, b)
        if fit is not None:
            blk.B, blk.c, blk.weight = fit[j]
        blocks.append(blk)
    if len(goals) <= len(features):
        # OSQP needs 20-40k ADMM iterations on the harder waypoints' blocks.
        kwargs = {'eps': 1e-4, 'max_iter': 200000} if solver == 'osqp' else {}
        return solve_per_goal(blocks, s_goals, ridge=ridge, min_norm=fit is None,
                              warm_start=warm_start, solver=solver, **kwargs)
    return solve_policy_qp(blocks, ridge=ridge, min_norm=fit is None, warm_start=warm_start)


def solve_with_cuts(basis, features, panels, waypoint, config, points, normals, margins,
                    fit=None, warm_start=None, log=None, max_rounds=None):
    """Solve a policy QP, then add cutting planes until the dense check passes.

    The dense check (a finer goal grid, a boundary sample ``dense_factor`` times
    denser) looks for inward speeds below half the margin. Points where it finds them
    join the constraints, and the margin of a training goal whose neighbouring goals
    fall short is raised by half the shortfall (the field between training goals is an
    interpolation); then the QP is solved again, up to ``cutting_plane_rounds`` times.
    If raised margins make the rows infeasible, the base margin is restored.

    Parameters
    ----------
    basis : HarmonicBasis
    features : GoalFeatures
    panels : Panels
    waypoint : Waypoint
    config : TrainingConfig
    points, normals : ndarray, shape (R, 2)
        Constraint points and inward normals to start from.
    margins : ndarray, shape (M,)
        Margin per training goal (the RBF centres), m/s.
    fit : list of (B, c, weight), optional
        Per-goal fit terms; None for the minimum-norm QP.
    warm_start : ndarray, shape (F, K), optional
    log : callable, optional
    max_rounds : int, optional
        Cutting-plane rounds (default ``config.cutting_plane_rounds``).

    Returns
    -------
    W_free : ndarray, shape (F, K)
    constraints : tuple
        ``(points, normals, margins)`` finally imposed.
    rounds : list of dict
        Per round: sizes, solver time and status, dense worst margin.
    """
    goals = features.centers
    margins = np.array(margins, dtype=float)
    dense_count = config.safety_points_per_panel * config.dense_factor
    dense_pts, dense_nrm = panels.sample(np.linspace(0.0, 1.0, dense_count))
    dense_goals = region_goal_grid(waypoint, config.dense_goal_grid)
    nearest = np.argmin(np.sum((dense_goals[:, None] - goals[None]) ** 2, axis=2), axis=1)
    target = 0.5 * config.safety_margin
    rounds = []
    W = None
    if max_rounds is None:
        max_rounds = config.cutting_plane_rounds
    for round_index in range(max_rounds + 1):
        try:
            result = solve_safe(basis, features, goals, points, normals, margins, fit=fit,
                                ridge=config.ridge, warm_start=W if W is not None
                                else warm_start, solver=config.qp_solver)
        except RuntimeError:
            if W is None or np.allclose(margins, config.safety_margin):
                if W is None:
                    raise RuntimeError(f'policy QP infeasible for waypoint '
                                       f'{waypoint.id}') from None
                break
            margins[:] = config.safety_margin
            continue
        if result.status != 'solved' or not np.all(np.isfinite(result.W_free)):
            if W is None:
                raise RuntimeError(f'policy QP failed for waypoint {waypoint.id}: '
                                   f'{result.status}')
            break
        W = result.W_free
        policy = FatasPolicy.from_free_weights(basis, features, W)
        dense = dense_margins(policy, dense_pts, dense_nrm, dense_goals)
        worst = float(dense.min())
        rounds.append({'round': round_index, 'goals': len(goals), 'points': len(points),
                       'variables': result.n_variables, 'constraints': result.n_constraints,
                       'setup_s': result.setup_time, 'solve_s': result.solve_time,
                       'iterations': result.iterations, 'status': result.status,
                       'dense_worst_margin': worst})
        if log:
            log(f'  QP {round_index}: {len(goals)} goals x {len(points)} points, '
                f'{result.solve_time + result.setup_time:.2f} s, '
                f'dense worst margin {worst:+.4f} m/s')
        if worst > 0 or round_index == max_rounds:
            break
        # The worst short point of each panel only: neighbours on the same panel are
        # nearly parallel rows and mostly slow the solver down.
        low = dense.min(axis=0)
        panel_of = np.arange(len(dense_pts)) // dense_count
        bad_points = [idx[np.argmin(low[idx])] for idx in
                      np.split(np.arange(len(dense_pts)), np.cumsum(np.bincount(panel_of))[:-1])
                      if low[idx].min() < target]
        points = np.concatenate([points, dense_pts[bad_points]])
        normals = np.concatenate([normals, dense_nrm[bad_points]])
        # Half the shortfall: the new points already recover part of it, and a margin
        # raised too far makes the QP infeasible.
        shortfall = 0.5 * np.maximum(target - dense.min(axis=1), 0.0)
        for j in range(len(goals)):
            mine = shortfall[nearest == j]
            if len(mine):
                margins[j] += mine.max()
    return W, (points, normals, margins), rounds


def initial_policy(basis, panels, waypoint, config, log=None):
    """The safe, convergent minimum-norm policy of eq. 13, with cutting planes.

    The QP is posed for the RBF centres as goals (``p_G``) and the sampled constraint
    points, with margin ``safety_margin``; :func:`solve_with_cuts` then adds what the
    dense check finds.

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
        QP sizes and times per round, the final :class:`SafetyReport` (as a dict) and
        ``constraints``: the ``(points, normals, margins)`` arrays finally imposed.
    """
    t0 = time.perf_counter()
    features = goal_features_for(waypoint, config)
    points, normals = constraint_points(panels, config)
    margins = np.full(len(features.centers), config.safety_margin)
    W, constraints, rounds = solve_with_cuts(basis, features, panels, waypoint, config,
                                             points, normals, margins, log=log)
    policy = FatasPolicy.from_free_weights(basis, features, W)
    report = dense_check(policy, panels, waypoint, config)
    info = {'qp_rounds': rounds, 'time_s': time.perf_counter() - t0,
            'margins': constraints[2].tolist(), 'safety': report.to_dict(),
            'constraints': constraints}
    return policy, info
