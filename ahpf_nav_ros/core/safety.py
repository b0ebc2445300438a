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

from ahpf_nav_ros.core.kernels import anchors_of, normal_derivative_kernel
from ahpf_nav_ros.core.margin_bound import flux_bound
from ahpf_nav_ros.core.policy import FatasPolicy, goal_features_for, region_grid
from ahpf_nav_ros.core.qp import (GoalBlock, InfeasibleError, solve_ldp, solve_per_goal,
                                  solve_policy_qp)


#: A first field whose dense check falls this many base margins short is taken as a
#: margin at the edge of what the basis admits (see :func:`solve_with_cuts`).
EDGE_DIP_RATIO = 10.0
#: A cutting round with raised margins whose dense dip is this many times the previous
#: round's is solved again at the base margins (see :func:`solve_with_cuts`).
SWING_RATIO = 2.0
#: Goals of the initial policy's QPs slower than this are logged one by one, s.
SLOW_GOAL_S = 30.0
#: A minimum-norm goal at raised margins may take this many active-set iterations per
#: basis function before it counts as stalled, so as infeasible there (see
#: :func:`solve_with_cuts`).
RAISED_ITERATIONS_PER_COLUMN = 2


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
    """Linear safety rows ``A y >= b`` for one goal (plain-numpy reference).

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


def normal_derivatives(basis, points, normals):
    """``D[i, k] = n_i . grad phi_k(z_i)``, shape (R, K + H), 1/m (compiled).

    Columns: the ``K`` sources, then the ``H`` vortices of the basis.
    """
    points = np.ascontiguousarray(points, dtype=float)
    out = np.empty((len(points), len(basis)))
    anchors = anchors_of(basis)
    src = basis.sources
    normal_derivative_kernel(points, np.ascontiguousarray(normals, dtype=float), anchors,
                             np.ascontiguousarray(src.tangents),
                             np.ascontiguousarray(src.normals),
                             np.ascontiguousarray(src.lengths), basis.kind_code,
                             np.ascontiguousarray(basis.vortices), out)
    return out


def basis_gradients(basis, points):
    """Basis gradients ``grad phi_k(p)``, shape (N, K + H, 2), 1/m (compiled).

    :func:`normal_derivatives` along x and along y: the same numbers as
    ``basis.gradient`` (the numpy reference), about six times faster on gen-12's grid,
    and without its several (N, K) temporaries, which on a large map's grid take
    gigabytes.
    """
    points = np.ascontiguousarray(points, dtype=float)
    out = np.empty((len(points), len(basis), 2))
    for axis in range(2):
        direction = np.zeros((len(points), 2))
        direction[:, axis] = 1.0
        out[:, :, axis] = normal_derivatives(basis, points, direction)
    return out


class BoundarySample:
    """Boundary points with inward normals and the basis' normal derivatives there.

    The inward speed of the field at a boundary point ``z`` for goal ``g`` is linear in
    the field weights: ``n . u = n . (g - z) - |z - g|^2 (D w)``, with ``D`` the row of
    ``n . grad phi_k(z)`` (:func:`normal_derivatives`). ``D`` does not change while a
    waypoint trains, so it is computed once and every margin evaluation (dense check,
    safe step, cutting planes, safety rows) is a matrix product.

    Parameters
    ----------
    points, normals : ndarray, shape (R, 2)
        Metres; inward unit normals.
    D : ndarray, shape (R, K)
        Normal derivatives at the points, 1/m.
    """

    def __init__(self, points, normals, D):
        self.points = np.ascontiguousarray(points, dtype=float)
        self.normals = np.ascontiguousarray(normals, dtype=float)
        self.D = np.ascontiguousarray(D, dtype=float)
        # computed at the first rows() call: the dense check's sample never needs them,
        # and np.linalg.norm makes a temporary as large as D (3.4 GB on gen-04)
        self._row_norms = None
        self._unit_rows = None

    @classmethod
    def on(cls, basis, points, normals):
        """Sample ``basis`` at the given boundary points."""
        return cls(points, normals, normal_derivatives(basis, points, normals))

    def __len__(self):
        return len(self.points)

    def take(self, index):
        """The sample restricted to rows ``index``."""
        return BoundarySample(self.points[index], self.normals[index], self.D[index])

    def extend(self, other):
        """This sample followed by ``other``'s rows."""
        return BoundarySample(np.concatenate([self.points, other.points]),
                              np.concatenate([self.normals, other.normals]),
                              np.concatenate([self.D, other.D]))

    def margins(self, goals, weights):
        """Inward speeds ``n . u(z; g)`` of the paper-law field, shape (G, R), m/s.

        Parameters
        ----------
        goals : ndarray, shape (G, 2)
        weights : ndarray, shape (G, K)
            Field weights ``w(g)`` per goal.
        """
        goals = np.atleast_2d(goals)
        toward = np.einsum('rd,rd->r', self.normals, self.points)
        rel = goals @ self.normals.T - toward[None, :]            # n . (g - z)
        r2 = (np.sum(self.points ** 2, axis=1)[None, :] - 2 * goals @ self.points.T
              + np.sum(goals ** 2, axis=1)[:, None])
        return rel - r2 * (np.asarray(weights) @ self.D.T)

    def rows(self, goal, margin):
        """Safety rows ``A y >= b`` for one goal, scaled to unit row norm.

        Rows scale with ``r^2`` (up to hundreds on a large map); unit rows keep the
        solvers well conditioned and do not change the feasible set. Scaled, ``A`` is
        the same for every goal.

        Parameters
        ----------
        goal : ndarray, shape (2,)
        margin : float or ndarray, shape (R,)
            Required inward speed, m/s.
        """
        r2 = np.sum((self.points - goal) ** 2, axis=1)
        if self._row_norms is None:
            self._row_norms = np.maximum(np.linalg.norm(self.D, axis=1), 1e-300)
        scale = r2 * self._row_norms
        if self._unit_rows is None:
            # one array for every goal: a DAQP workspace keyed on it carries the working
            # set from goal to goal (qp.DaqpWorkspace), and nine goals share its memory
            self._unit_rows = -self.D / self._row_norms[:, None]
        b = (margin + np.einsum('rd,rd->r', self.normals, self.points - goal)) / scale
        return self._unit_rows, b


def dense_check_goals(waypoint, config):
    """The dense check's goals over a region, shape (G, 2), metres.

    A ``dense_goal_grid`` square grid, finer when the goal features are: at least
    ``2 * rbf_grid - 1`` per side, so that the check also sees every goal half-way
    between neighbouring training goals, where an interpolated field is least safe.
    """
    return region_goal_grid(waypoint, max(config.dense_goal_grid, 2 * config.rbf_grid - 1))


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
    """Inward speeds ``n . u(z; g)`` for every point and goal, shape (G, R), m/s.

    Evaluates the field itself (compiled kernel): the reference that
    :meth:`BoundarySample.margins` is tested against.
    """
    weights = policy.weights(goals)
    n_p = len(points)
    out = np.empty((len(goals), n_p))
    raw = FatasPolicy(policy.basis, policy.features, policy.W)    # the paper law: n . u
    for j in range(len(goals)):
        u = raw.velocity_for(points, np.full(n_p, j, dtype=np.int64), goals, weights)
        out[j] = np.einsum('rd,rd->r', u, normals)
    return out


def dense_points(panels, config):
    """The dense check's boundary points and inward normals, shape (R, 2) each."""
    count = config.safety_points_per_panel * config.dense_factor
    return panels.sample(np.linspace(0.0, 1.0, count))


def dense_sample(basis, panels, config):
    """:class:`BoundarySample` of the dense check."""
    return BoundarySample.on(basis, *dense_points(panels, config))


def dense_check(policy, panels, waypoint, config, sample=None):
    """Verify a policy on a dense boundary sample and a grid of goals over its region.

    Parameters
    ----------
    policy : FatasPolicy
    panels : Panels
        Boundary panels of the workspace.
    waypoint : Waypoint
    config : TrainingConfig
    sample : BoundarySample, optional
        The dense sample (:func:`dense_sample`), when already computed.

    Returns
    -------
    SafetyReport
    """
    if sample is None:
        sample = dense_sample(policy.basis, panels, config)
    goals = dense_check_goals(waypoint, config)
    margins = sample.margins(goals, policy.weights(goals))
    j, i = np.unravel_index(np.argmin(margins), margins.shape)
    worst = float(margins[j, i])
    return SafetyReport(worst, sample.points[i].copy(), sample.normals[i].copy(),
                        goals[j].copy(), len(sample), len(goals), worst > 0)


def normalised_rows(basis, points, normals, goal, margin):
    """:func:`safety_rows` scaled to unit row norm (same feasible set).

    Rows scale with ``r^2`` (up to ~50 on a 5 m map); unit rows keep OSQP well
    conditioned.
    """
    A, b = safety_rows(basis, points, normals, goal, margin)
    scale = np.maximum(np.linalg.norm(A, axis=1), 1e-12)
    return A / scale[:, None], b / scale


@dataclass
class SafetyConstraints:
    """The safety constraints a waypoint's QPs are solved with (cuts included).

    Attributes
    ----------
    sample : BoundarySample
        Constraint points: the configured ones, then every cutting plane added.
    margins : ndarray, shape (M,)
        Required inward speed per training goal, m/s (raised by cutting planes).
    base : ndarray, shape (M,)
        The margins the raised ones fall back to: ``safety_margin``, or less for a goal
        where that was infeasible (see :func:`solve_with_cuts`), m/s.
    duals : list of ndarray
        Per training goal, the multipliers of the last solve (DAQP warm start).
    row_scale : ndarray, shape (R,)
        The fraction of its goal's margin each point requires: 1 for the configured
        points, :data:`CUT_SCALE` for cutting planes.
    ceiling : ndarray, shape (M,)
        Per training goal, the lowest margin at which DAQP found its rows infeasible
        (inf: none), m/s. Points are only ever added, so the goal's rows stay
        infeasible at that margin and above.
    """

    sample: BoundarySample
    margins: np.ndarray
    base: np.ndarray = None
    duals: list = None
    row_scale: np.ndarray = None
    memo: dict = None
    ceiling: np.ndarray = None

    def __post_init__(self):
        self.memo = {}
        # the fit the memo's fit entries were solved for (held, so that its id, in the
        # keys, cannot pass to a later fit)
        self.memo_fit = None
        self.margins = np.array(self.margins, dtype=float)
        self.base = self.margins.copy() if self.base is None else np.array(self.base, float)
        if self.row_scale is None:
            self.row_scale = np.ones(len(self.sample))
        self.ceiling = np.full(len(self.margins), np.inf) if self.ceiling is None \
            else np.array(self.ceiling, dtype=float)

    def rows(self, goal, margin):
        """Unit-norm safety rows ``A y >= b`` of one goal whose margin is ``margin``."""
        return self.sample.rows(goal, margin * self.row_scale)

    def halve_base(self):
        """Halve every goal's base margin and reset the margins to it.

        All goals together: see :func:`solve_with_cuts`.
        """
        self.base *= 0.5
        self.margins[:] = self.base

    def add_cuts(self, cuts):
        """Append cutting-plane points (a :class:`BoundarySample`)."""
        self.sample = self.sample.extend(cuts)
        self.row_scale = np.concatenate([self.row_scale, np.full(len(cuts), CUT_SCALE)])

    def copy(self):
        """An independent copy (solves update the margins and multipliers in place)."""
        duals = None if self.duals is None else [None if d is None else d.copy()
                                                 for d in self.duals]
        return SafetyConstraints(self.sample, self.margins.copy(), self.base.copy(), duals,
                                 self.row_scale.copy(), ceiling=self.ceiling.copy())

    def raised(self):
        """Which goals' margins a cutting round raised above their base ones.

        Returns
        -------
        ndarray of bool, shape (M,)
        """
        return ~np.isclose(self.margins, self.base)

    def known_infeasible(self):
        """The goals whose raised margin is at or above their :attr:`ceiling`.

        Returns
        -------
        ndarray of int
            Goal indices, in their own order.
        """
        return np.flatnonzero(self.raised() & (self.margins >= self.ceiling))


#: Cutting-plane points require this fraction of the goal's margin: the dense check
#: asks for half the base margin, and a cut that asks for more than the check needs can
#: make the rows infeasible where the check's requirement is not.
CUT_SCALE = 0.5


class UnsafeWaypointError(RuntimeError):
    """No safe field was found for a waypoint.

    Attributes
    ----------
    waypoint : int
        Waypoint id.
    goal : ndarray, shape (2,)
        The goal whose field is unsafe, metres.
    margin : float
        ``kind='infeasible'``: the smallest required inward speed tried, m/s;
        ``kind='dense'``: the dense check's worst inward speed (negative), m/s.
    conflicts : list of (x, y, weight)
        Where: the boundary points carrying the infeasibility certificate (the rows that
        cannot hold together) or the dense check's worst points, heaviest first, metres.
    kind : str
        ``'infeasible'`` (the safety rows of a training goal have no common solution)
        or ``'dense'`` (every round of cutting planes left the dense check failing).
    goals : ndarray, shape (G, 2)
        Every training goal found infeasible (``goal`` is the first), metres.
    flux_bound : float or None
        The largest uniform inward speed any harmonic field can give at ``goal``
        (:func:`.margin_bound.flux_bound`), m/s: a margin above it is the map's limit,
        one below it the basis'.
    doublets : bool
        Whether the basis had wall doublets (``training.wall_doublets``).
    """

    def __init__(self, waypoint, goal, margin, conflicts, kind='infeasible', goals=None,
                 flux_bound=None, doublets=True):
        self.waypoint = int(waypoint)
        self.goal = np.asarray(goal, dtype=float)
        self.goals = (self.goal[None] if goals is None
                      else np.asarray(goals, dtype=float).reshape(-1, 2))
        self.margin = float(margin)
        self.conflicts = list(conflicts)
        self.kind = kind
        self.flux_bound = None if flux_bound is None else float(flux_bound)
        self.doublets = bool(doublets)
        super().__init__(self.summary())

    def summary(self):
        """The one-line report: waypoint, goal, where the rows conflict, what helps."""
        where = ', '.join(f'({x:.2f}, {y:.2f})' for x, y, _ in self.conflicts[:4]) or 'unknown'
        goal = f'({self.goal[0]:.2f}, {self.goal[1]:.2f})'
        if len(self.goals) > 1:
            goal = ('s ' + ', '.join(f'({x:.2f}, {y:.2f})' for x, y in self.goals[:4])
                    + (f' and {len(self.goals) - 4} more' if len(self.goals) > 4 else ''))
        if self.kind == 'dense':
            what = (f'no safe field for goal {goal}: the dense check still finds '
                    f'n.u = {self.margin:+.4f} m/s at boundary points {where}')
        else:
            what = (f'no safe field for goal {goal} even at an inward margin of '
                    f'{self.margin:.4f} m/s; the safety rows conflict at boundary points '
                    f'{where}')
        return f'waypoint {self.waypoint}: {what}. What helps: {self.advice()}'

    def advice(self):
        """What would help, from where the margin is capped (map or basis)."""
        fb = self.flux_bound
        if self.kind == 'infeasible' and fb is not None and self.margin >= fb:
            return (f'nothing in the basis: no harmonic field gives more than {fb:.4f} m/s '
                    'inward at this goal (the flux bound of the walls around it), so a '
                    'training.safety_margin below that (or training.margin_backoff > 0), '
                    'or moving the waypoint region away from the walls near it')
        limit = f' (the map allows up to {fb:.4f} m/s here)' if fb is not None else ''
        # finer panels lowered the attainable margin where thin walls cap it (gen-16,
        # docs/defaults.md), so they are not suggested
        steps = [] if self.doublets else ['training.wall_doublets: true']
        steps += ['a larger corner_radius (rounder corners) near those points',
                  'moving the waypoint region away from them']
        return f'the basis caps the margin{limit}; ' + ', or '.join(steps)

    def to_dict(self):
        """JSON-serialisable form for the manifest."""
        return {'kind': self.kind, 'goal': self.goal.tolist(), 'goals': self.goals.tolist(),
                'margin': self.margin, 'flux_bound': self.flux_bound,
                'conflicts': [[float(x), float(y), float(w)] for x, y, w in self.conflicts]}


def worst_points(sample, margins, count=8, spacing=0.25):
    """The sample's points with the lowest inward speeds, ``spacing`` apart, (x, y, m)."""
    low = margins.min(axis=0)
    out = []
    for i in np.argsort(low):
        if low[i] > 0 or len(out) >= count:
            break
        p = sample.points[i]
        if all(np.hypot(p[0] - x, p[1] - y) >= spacing for x, y, _ in out):
            out.append((float(p[0]), float(p[1]), float(low[i])))
    return out


def conflict_points(sample, certificate, count=8):
    """The boundary points an infeasibility certificate weighs most, (x, y, weight)."""
    if certificate is None:
        return []
    order = np.argsort(certificate)[::-1][:count]
    return [(float(sample.points[i, 0]), float(sample.points[i, 1]), float(certificate[i]))
            for i in order if certificate[i] > 1e-9]


def solve_safe(features, goals, constraints, fit=None, ridge=0.0, warm_start=None,
               solver='daqp', margins=None, confirm=True, stop_at_first=False,
               stalled_is_infeasible=False, on_goal=None, order=None, iter_limit=None):
    """Solve a policy QP whose fields are safe at every (goal, constraint point) pair.

    Per goal when there are no more goals than goal features (the usual case: the
    goals are the feature nodes), otherwise in the lifted form (OSQP).

    Parameters
    ----------
    features : GoalFeatures
    goals : ndarray, shape (M, 2)
        Goals whose fields must be safe, metres.
    constraints : SafetyConstraints
        Points (with their normal derivatives) and warm-start multipliers.
    fit : list of (B, c, weight[, cache]), optional
        Per-goal fit terms (see :class:`GoalBlock`: ``B`` and ``c`` may be None when
        ``cache['gram']`` holds their Gram matrix); None for the minimum-norm QP.
    ridge : float
    warm_start : ndarray, shape (F, K), optional
        OSQP warm start.
    solver : str
        ``'daqp'``, ``'nnls'`` or ``'osqp'`` for the per-goal split; the lifted form
        always uses OSQP.
    margins : ndarray, shape (M,), optional
        Required inward speed per goal (default ``constraints.margins``), m/s.
    confirm : bool
        Have an infeasibility confirmed and certified by NNLS (see :mod:`.qp`).
    stop_at_first : bool
        Per-goal split: raise at the first infeasible goal (see :func:`.solve_per_goal`).
    stalled_is_infeasible : bool
        Per-goal split: a goal DAQP stalls on counts as infeasible (see
        :func:`.solve_per_goal`).
    on_goal : callable, optional
        Per-goal split: called after each goal (see :func:`.solve_per_goal`).
    order : sequence of int, optional
        Per-goal split: the order the goals are solved in (see :func:`.solve_per_goal`).
    iter_limit : int, optional
        Per-goal split, minimum norm: the active-set iterations a goal may take (see
        :func:`.solve_per_goal`).

    Returns
    -------
    QpResult
    """
    margins = constraints.margins if margins is None else margins
    s_goals = features(goals)
    blocks = []
    for j, g in enumerate(goals):
        A, b = constraints.rows(g, margins[j])
        blk = GoalBlock(s_goals[j], A, b)
        if fit is not None:
            blk.B, blk.c, blk.weight = fit[j][:3]
            # a fourth item: the term's cache (Gram matrix, factors) across solves
            blk.cache = fit[j][3] if len(fit[j]) > 3 else None
        blocks.append(blk)
    if len(goals) <= len(features):
        # OSQP needs 20-40k ADMM iterations on the harder waypoints' blocks.
        kwargs = {'eps': 1e-4, 'max_iter': 200000} if solver == 'osqp' else {}
        # a goal is solved again only when its rows, margin or fit changed
        if fit is not None and constraints.memo_fit is not fit:
            # another fit's entries cannot serve this one (other targets); dropped, as
            # a freed fit's id can come back as a new fit's
            constraints.memo = {j: e for j, e in constraints.memo.items() if e[0][2] is None}
            constraints.memo_fit = fit
        keys = [(float(margins[j]), len(constraints.sample), None if fit is None
                 else id(fit)) for j in range(len(goals))]
        return solve_per_goal(blocks, s_goals, ridge=ridge, min_norm=fit is None,
                              warm_start=warm_start, solver=solver,
                              duals=constraints.duals, confirm=confirm,
                              memo=constraints.memo, keys=keys,
                              stop_at_first=stop_at_first,
                              stalled_is_infeasible=stalled_is_infeasible,
                              on_goal=on_goal, order=order, iter_limit=iter_limit,
                              **kwargs)
    return solve_policy_qp(blocks, ridge=ridge, min_norm=fit is None, warm_start=warm_start)


def slow_goal_log(log, round_index, goals):
    """An ``on_goal`` callback that logs every goal slower than :data:`SLOW_GOAL_S`.

    On 2,000-panel maps one goal of the initial policy can take ten minutes or more
    and its QP nine such goals, so the QP's own line would leave a long silence.

    Parameters
    ----------
    log : callable or None
    round_index : int
        The cutting-plane round, for the message.
    goals : ndarray, shape (M, 2)
        The training goals, metres.

    Returns
    -------
    callable or None
        None when ``log`` is None.
    """
    if log is None:
        return None

    def on_goal(j, outcome, seconds, iterations):
        if seconds < SLOW_GOAL_S:
            return
        done = f'solved in {seconds:.1f} s ({iterations:,} iterations)' \
            if outcome == 'solved' else f'{outcome} after {seconds:.1f} s'
        log(f'  QP {round_index}, goal {j + 1} of {len(goals)} at '
            f'({goals[j][0]:.2f}, {goals[j][1]:.2f}): {done}')
    return on_goal


def raised_first(constraints):
    """The order a round with raised margins solves its goals in: the likeliest to fail first.

    One goal infeasible at its raised margin sends every goal back to its base margin,
    so the goals solved before it were solved for nothing: on gen-05 waypoint 1 six goals,
    one of them 242 s, before goal 7 was found infeasible after 208 s. The raised goals
    come first, the one whose last solution (the memo's) is largest first, then the
    others in their own order: the minimum-norm field grows without bound as the
    margin nears what the basis admits (gen-00 waypoint 1: the goal that failed had the
    largest, 0.305 against 0.16-0.28). In a minimum-norm QP the goals are separate QPs,
    so the order does not change the field; a fit's goals share how far the ridge had to
    be raised (:func:`.qp._fit_exact`), so there it can.

    Parameters
    ----------
    constraints : SafetyConstraints

    Returns
    -------
    list of int
        Goal indices, shape (M,).
    """
    up = constraints.raised()
    size = [np.linalg.norm(constraints.memo[j][1]) if j in constraints.memo else 0.0
            for j in range(len(up))]
    raised = sorted(np.flatnonzero(up), key=lambda j: -size[j])
    return [int(j) for j in raised] + [int(j) for j in np.flatnonzero(~up)]


def solve_with_cuts(policy_template, waypoint, config, constraints, dense, fit=None,
                    warm_start=None, log=None, max_rounds=None, confirm=False,
                    backoff=0):
    """Solve a policy QP, then add cutting planes until the dense check passes.

    The dense check (a finer goal grid, a boundary sample ``dense_factor`` times
    denser) looks for inward speeds below half a goal's base margin. Points where it
    finds them join the constraints, and the margin of a training goal whose
    neighbouring goals fall short is raised by half the shortfall (the field between
    training goals is an interpolation); then the QP is solved again, up to
    ``cutting_plane_rounds`` times. If raised margins make the rows infeasible, the
    base margins are restored; the goals likeliest to fail are tried first
    (:func:`raised_first`).

    With ``backoff > 0`` (the initial policy), when some goal's rows are infeasible in
    the first round (or DAQP stalls on them: a margin at the edge of what the basis
    admits), every goal's base margin is halved, up to ``backoff`` times: the
    margin a map admits depends on how closely the basis can follow the flow around its
    obstacles (on the suite's maps linear programmes put it anywhere from 0.008 to over
    0.1 m/s), and only ``n . u > 0`` is required for safety. The goals of a region share
    one margin so that the halving can stop at the first infeasible goal: on a 1,000-panel
    map each infeasible verdict costs about a full solve (10 s), and trying all nine
    goals at every halving took minutes per waypoint.

    Parameters
    ----------
    policy_template : FatasPolicy
        Gives the basis, goal features and speed law (its weights are not used).
    waypoint : Waypoint
    config : TrainingConfig
    constraints : SafetyConstraints
        Updated in place: cuts, margins, multipliers.
    dense : BoundarySample
        The dense check's sample.
    fit : list of (B, c, weight[, cache]), optional
        Per-goal fit terms (see :func:`solve_safe`); None for the minimum-norm QP.
    warm_start : ndarray, shape (F, K), optional
    log : callable, optional
    max_rounds : int, optional
        Cutting-plane rounds (default ``config.cutting_plane_rounds``).
    confirm : bool
        Have an infeasibility of the first round confirmed and certified by NNLS (the
        later rounds' raised margins are only ever reset).
    backoff : int
        Margin halvings allowed in the first round (all goals together).

    Returns
    -------
    W_free : ndarray, shape (F, K)
    rounds : list of dict
        Per round: sizes, solver time and status, dense worst margin.

    Raises
    ------
    InfeasibleError
        If the rows are infeasible in the first round (after any backoff); ``goal`` is
        the index of the failing training goal.
    """
    features = policy_template.features
    goals = features.centers
    dense_goals = dense_check_goals(waypoint, config)
    nearest = np.argmin(np.sum((dense_goals[:, None] - goals[None]) ** 2, axis=2), axis=1)
    per_panel = config.safety_points_per_panel * config.dense_factor
    s_dense = features(dense_goals)
    rounds = []
    W = None
    halvings = 0
    dipped = False
    swung = False
    prev_worst = None
    if max_rounds is None:
        max_rounds = config.cutting_plane_rounds
    round_index = 0
    while round_index <= max_rounds:
        try:
            # DAQP's verdict is trusted while margins back off; only a final one is
            # confirmed (and certified) by NNLS, far slower on large maps, below
            lowering = W is None and halvings < backoff
            raised = bool(constraints.raised().any())
            known = constraints.known_infeasible()
            if len(known):
                # DAQP found this goal's rows infeasible at this margin or below, with
                # fewer points: the attempt would fail as that one did (gen-11
                # waypoint 1: four of its six fits raised goal 1 to the 0.075 m/s it
                # had failed at, 7-9 s a verdict)
                k = int(known[0])
                if log:
                    log(f'  QP {round_index}, goal {k + 1} of {len(goals)}: its raised '
                        f'margin {constraints.margins[k]:.4f} m/s was infeasible already: '
                        'every goal back to its base margin')
                constraints.margins[:] = constraints.base
                raised = False
            # After the first round, or at raised margins, one infeasible goal decides
            # (margins are reset, or the last field is kept), so the other goals'
            # verdicts (each about a full solve) are not needed. A goal DAQP stalls on
            # is at the edge of feasibility, where the minimum-norm field is huge
            # (gen-11 waypoint 1: -39,793 m/s between the constraint points, after
            # 335 s of DAQP and NNLS): while margins back off, or when they were
            # raised, that counts as infeasible; only at the base margins does NNLS
            # decide.
            # A raised margin near the edge of feasibility can keep an active-set
            # method going for many times a cold solve: gen-05 waypoint 2's first raised
            # goal took the compiled solver 26,179 iterations (1,645 s) from its own
            # multipliers, where its cold first goal had taken 5,090 and DAQP ended
            # inexact after 4,214; the field it gave was thrown away (its dip swung
            # deeper). Warm raised solves otherwise take tens to hundreds.
            limit = RAISED_ITERATIONS_PER_COLUMN * len(policy_template.basis) \
                if raised and fit is None else None
            result = solve_safe(features, goals, constraints, fit=fit, ridge=config.ridge,
                                warm_start=W if W is not None else warm_start,
                                solver=config.qp_solver, confirm=False,
                                stop_at_first=lowering or raised or W is not None,
                                stalled_is_infeasible=lowering or raised,
                                on_goal=slow_goal_log(log, round_index, goals),
                                order=raised_first(constraints) if raised else None,
                                iter_limit=limit)
        except InfeasibleError as exc:
            j = getattr(exc, 'goal', None)
            stalled = getattr(exc, 'stalled', False)
            if raised:
                # raised margins went too far (in this call's rounds, or in an earlier
                # fit's: the optimiser's constraints keep them): back to the base ones.
                # A stall is not a proof, so only a DAQP verdict sets the ceiling.
                if j is not None and not stalled:
                    constraints.ceiling[j] = min(constraints.ceiling[j],
                                                 constraints.margins[j])
                if log and j is not None:
                    verdict = 'stalled' if stalled else 'infeasible'
                    log(f'  QP {round_index}, goal {j + 1} of {len(goals)}: {verdict} at its '
                        f'raised margin {constraints.margins[j]:.4f} m/s: every goal back '
                        'to its base margin')
                constraints.margins[:] = constraints.base
                continue
            if lowering and j is not None:
                # the base margin (with the cuts so far) is too much for goal j
                halvings += 1
                constraints.halve_base()
                if getattr(exc, 'duals', None) is not None:
                    constraints.duals = exc.duals
                if log:
                    verdict = 'no clean solution (DAQP stalled)' if stalled \
                        else 'infeasible'
                    log(f'  {verdict} for ({goals[j][0]:.2f}, {goals[j][1]:.2f}) at '
                        f'{2 * constraints.base[j]:.4f} m/s: margins lowered to '
                        f'{constraints.base[j]:.4f} m/s')
                continue
            if W is not None:
                break
            if not confirm or j is None or exc.certificate is not None:
                raise
            result = _certified_or_exact(features, goals, constraints, fit, config, j)
        if result.status != 'solved' or not np.all(np.isfinite(result.W_free)):
            if W is None:
                raise RuntimeError(f'policy QP failed for waypoint {waypoint.id}: '
                                   f'{result.status}')
            break
        W = result.W_free
        if result.duals is not None:
            constraints.duals = result.duals
        margins = dense.margins(dense_goals, s_dense @ W)
        worst = float(margins.min())
        rounds.append({'round': round_index, 'goals': len(goals),
                       'points': len(constraints.sample), 'variables': result.n_variables,
                       'constraints': result.n_constraints, 'setup_s': result.setup_time,
                       'solve_s': result.solve_time, 'iterations': result.iterations,
                       'status': result.status, 'dense_worst_margin': worst})
        if log:
            log(f'  QP {round_index}: {len(goals)} goals x {len(constraints.sample)} points, '
                f'{result.solve_time + result.setup_time:.2f} s, '
                f'dense worst margin {worst:+.4f} m/s')
        if round_index == 0 and halvings < backoff and not dipped \
                and worst < -EDGE_DIP_RATIO * float(constraints.base.max()):
            # so far short between the constraint points that the margin is at the edge
            # of what the basis admits (its minimum-norm field is huge): halved once, as
            # for an infeasible goal, before any cutting round. Only once: below the
            # edge the dip shrinks in proportion to the margin (gen-17 waypoint 2:
            # -8.2 m/s at 0.1, -1.0 at 0.05, then -0.52, -0.32, -0.23, -0.13 down to
            # 0.0016), so further halvings only give the margin away.
            dipped = True
            halvings += 1
            constraints.halve_base()
            W = None
            if log:
                log(f'  the field dips to {worst:+.4f} m/s between the points: margins '
                    f'lowered to {float(constraints.base.max()):.4f} m/s')
            continue
        if worst > 0 or round_index == max_rounds:
            break
        if raised and prev_worst is not None and worst < SWING_RATIO * prev_worst:
            # The raised margins pushed the field to the edge of feasibility again: its
            # dip grew many-fold (gen-17 waypoint 2: -1.12 -> -8.19 m/s; gen-12
            # waypoint 1: -0.0078 -> -0.79). Solved again at the base margins with the
            # cuts so far; this field's points are not added, and the margins are not
            # raised again in this call: on gen-17 waypoint 2 every later raise swung
            # back to the edge (QPs 5 and 8, -8.19 and -10.5 m/s).
            constraints.margins[:] = constraints.base
            swung = True
            if log:
                log(f'  the raised margins made the dip {worst / prev_worst:.0f} x deeper: '
                    'back to the base margins')
            round_index += 1
            continue
        prev_worst = worst
        # per dense goal: half the base margin of its nearest training goal
        target = 0.5 * constraints.base[nearest]
        # The worst short point of each panel only: neighbours on the same panel are
        # nearly parallel rows and mostly slow the solver down.
        short_rows = margins < target[:, None]
        low = np.where(short_rows, margins, np.inf).min(axis=0).reshape(-1, per_panel)
        short = np.flatnonzero(np.isfinite(low.min(axis=1)))
        bad_points = short * per_panel + np.argmin(low[short], axis=1)
        constraints.add_cuts(dense.take(bad_points))
        # Half the shortfall, and at most half the base margin a round: the new points
        # already recover part of it, and a margin raised too far makes the QP
        # infeasible (a -4 m/s dip between points is not cured by asking for +2 m/s).
        shortfall = 0.5 * np.maximum(target - margins.min(axis=1), 0.0)
        if not swung:
            for j in range(len(goals)):
                mine = shortfall[nearest == j]
                if len(mine):
                    constraints.margins[j] += min(mine.max(), 0.5 * constraints.base[j])
        round_index += 1
    return W, rounds


def _certified_or_exact(features, goals, constraints, fit, config, j):
    """After DAQP found goal ``j`` infeasible: NNLS certifies that, or solves exactly.

    Raises
    ------
    InfeasibleError
        With the certificate, if NNLS agrees.
    """
    A, b = constraints.rows(goals[j], constraints.margins[j])
    try:
        solve_ldp(A, b)
    except InfeasibleError as exact:
        exact.goal = j
        raise exact from None
    return solve_safe(features, goals, constraints, fit=fit, ridge=config.ridge,
                      solver='nnls')


def initial_policy(basis, panels, waypoint, config, log=None, dense=None, speed_law=None,
                   gain=1.0):
    """The safe, convergent minimum-norm policy of eq. 13, with cutting planes.

    The QP is posed for the goal-feature nodes as goals (``p_G``) and the sampled
    constraint points, with margin ``safety_margin``; :func:`solve_with_cuts` then adds
    what the dense check finds.

    Parameters
    ----------
    basis : HarmonicBasis
    panels : Panels
    waypoint : Waypoint
    config : TrainingConfig
    log : callable, optional
        Receives progress strings.
    dense : BoundarySample, optional
        The dense check's sample (computed if not given).
    speed_law : str, optional
        ``'paper'`` or ``'optimal'`` (default ``config.speed_law``).
    gain : float
        ``sqrt(alpha / beta)`` of the workspace, 1/s; passed to the policy
        (:class:`FatasPolicy`).

    Returns
    -------
    policy : FatasPolicy
    info : dict
        QP sizes and times per round, the final :class:`SafetyReport` (as a dict) and
        ``constraints``: the :class:`SafetyConstraints` finally imposed.

    Raises
    ------
    UnsafeWaypointError
        If no field of the basis satisfies the safety rows of some training goal, even
        with its margin lowered ``margin_backoff`` times, or the cutting planes did not
        make the dense check pass.
    """
    t0 = time.perf_counter()
    features = goal_features_for(waypoint, config)
    template = FatasPolicy.from_free_weights(basis, features,
                                             np.zeros((len(features), len(basis))),
                                             speed_law or config.speed_law, gain)
    if dense is None:
        dense = dense_sample(basis, panels, config)
    points, normals = constraint_points(panels, config)
    constraints = SafetyConstraints(BoundarySample.on(basis, points, normals),
                                    np.full(len(features.centers), config.safety_margin))
    try:
        W, rounds = solve_with_cuts(template, waypoint, config, constraints, dense, log=log,
                                    confirm=True, backoff=config.margin_backoff)
    except InfeasibleError as exc:
        j = getattr(exc, 'goal', 0)
        failed = getattr(exc, 'goals', [j])
        goal = features.centers[j]
        raise UnsafeWaypointError(waypoint.id, goal, constraints.base[j],
                                  conflict_points(constraints.sample, exc.certificate),
                                  goals=features.centers[failed],
                                  flux_bound=flux_bound(panels, goal),
                                  doublets=config.wall_doublets) from None
    policy = template.with_weights(W)
    report = dense_check(policy, panels, waypoint, config, sample=dense)
    if not report.passed:
        goals = dense_check_goals(waypoint, config)
        margins = dense.margins(goals, policy.weights(goals))
        raise UnsafeWaypointError(waypoint.id, report.worst_goal, report.worst_margin,
                                  worst_points(dense, margins), kind='dense',
                                  doublets=config.wall_doublets)
    info = {'qp_rounds': rounds, 'time_s': time.perf_counter() - t0,
            'margins': constraints.margins.tolist(), 'safety': report.to_dict(),
            'constraints': constraints}
    return policy, info
