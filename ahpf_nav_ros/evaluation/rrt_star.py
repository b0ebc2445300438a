"""RRT* baseline (OMPL's ``og.RRTstar``) on the same free space and the same cost.

The cost of a tree edge is the exact cost of following the straight segment at optimal
timing toward the goal, ``2 sqrt(alpha beta) int ||p(s) - p_d|| ds``
(:mod:`ahpf_nav_ros.core.path_cost`), supplied through a Python subclass of
``ob.OptimizationObjective`` overriding ``motionCost``. With OMPL 2.0.1's bindings that is
the override that takes effect: an override of ``StateCostIntegralObjective.stateCost``
is silently never called (the C++ default, cost 1 per unit length, is used instead, so the
planner optimises path length). With the default RRT* settings ``stateCost`` and
``motionCostHeuristic`` are never called; informed sampling and sample rejection do call
the latter, so it is overridden with an admissible bound, the obstacle-free optimum.
``costToGo`` is not overridable from Python in 2.0.1 (it is not in the binding's
trampoline, and ``setCostToGoHeuristic`` takes no Python callable). The objective counts
its calls so tests can check all this.

Do not switch on RRT*'s tree pruning or new-state rejection with this objective: with
OMPL's default "admissible cost-to-come" they take ``motionCost(start, x)`` as a lower
bound of the cost to come, which holds for path length but not for ``int r ds`` (a bent
path that swings toward the goal can be cheaper than the straight one).

Collision checking is exact: a state is valid when it lies in the (open) free space, and
a motion when the whole segment lies in the free space (a shapely ``contains`` on the
segment), so no wall is thin enough to be jumped and no corner is cut, whatever the
range.

Two stopping rules: the paper protocol, a given number of tree vertices (checked with
``getPlannerData``, but only when enough iterations have passed for the count to have
reached the target, since each iteration adds at most one vertex), and a wall-clock
budget; either or both.
"""

import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import shapely
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from ..core.path_cost import free_space_integral_xy, polyline_cost, segment_integral_xy

DEFAULT_RANGE = 0.4
"""Maximum edge length of the tree, metres (that of the paper-map figures, docs/results.md)."""

PAPER_VERTICES = 700
"""Tree size of the paper's protocol (Tables V-VI)."""

PAPER_TRIALS = 50
"""Number of trials of the paper's protocol."""

_MAX_SEED = 2**32 - 2


@contextmanager
def _ompl_log_level(level):
    """Temporarily set OMPL's global log level, restoring the previous one."""
    previous = ou.getLogLevel()
    ou.setLogLevel(level)
    try:
        yield
    finally:
        ou.setLogLevel(previous)


def _seed_ompl(seed):
    """Reseed OMPL's generator of per-instance seeds.

    Every ``ompl::RNG`` takes its seed from one global generator when it is constructed;
    ``setSeed`` resets that generator, so objects built afterwards (the planner, its
    sampler and nearest-neighbour structure) are reproducible. OMPL logs an error when
    this happens after the first RNG exists (its claim is about RNGs built earlier, which
    this module does not reuse) and ignores a zero seed, hence the shift by one.
    """
    with _ompl_log_level(ou.LOG_NONE):
        ou.RNG.setSeed(int(seed) + 1)


class SegmentCostObjective(ob.OptimizationObjective):
    """OMPL objective: the exact straight-segment cost toward a fixed goal.

    Parameters
    ----------
    si : ob.SpaceInformation
        A 2-D real-vector space.
    goal : array_like, shape (2,)
        Goal p_d, metres.
    alpha, beta : float
        Cost weights of ``J = int alpha r^2 + beta |u|^2 dt``.

    Attributes
    ----------
    calls : dict[str, int]
        How often OMPL called each override.
    """

    def __init__(self, si, goal, alpha, beta):
        super().__init__(si)
        self._gx = float(goal[0])
        self._gy = float(goal[1])
        self._weight = 2.0 * math.sqrt(float(alpha) * float(beta))
        self.calls = {'motionCost': 0, 'stateCost': 0, 'motionCostHeuristic': 0}

    def motionCost(self, s1, s2):  # noqa: N802 (OMPL's name)
        """Exact cost of the straight motion ``s1 -> s2``."""
        self.calls['motionCost'] += 1
        return ob.Cost(self._weight * segment_integral_xy(
            s1[0], s1[1], s2[0], s2[1], self._gx, self._gy))

    def stateCost(self, state):  # noqa: N802 (OMPL's name)
        """Zero: the whole cost is in the motions."""
        self.calls['stateCost'] += 1
        return self.identityCost()

    def motionCostHeuristic(self, s1, s2):  # noqa: N802 (OMPL's name)
        """Admissible lower bound: the obstacle-free optimum between the two states."""
        self.calls['motionCostHeuristic'] += 1
        return ob.Cost(self._weight * free_space_integral_xy(
            s1[0], s1[1], s2[0], s2[1], self._gx, self._gy))


class FreeSpaceMotionValidator(ob.MotionValidator):
    """Exact motion check: the whole segment lies in the free space.

    Parameters
    ----------
    si : ob.SpaceInformation
    region : shapely Polygon or MultiPolygon
        Free space, already prepared (``shapely.prepare``).
    """

    def __init__(self, si, region):
        super().__init__(si)
        self._region = region

    def checkMotion(self, s1, s2):  # noqa: N802 (OMPL's name)
        """True when the segment ``s1 -> s2`` is inside the free space."""
        x1, y1, x2, y2 = s1[0], s1[1], s2[0], s2[1]
        if x1 == x2 and y1 == y2:
            # A zero-length LineString is not a valid geometry for GEOS predicates.
            return bool(shapely.contains_xy(self._region, x1, y1))
        return self._region.contains(shapely.LineString([(x1, y1), (x2, y2)]))


@dataclass(frozen=True)
class RrtStarResult:
    """Outcome of one RRT* query.

    Attributes
    ----------
    path : ndarray, shape (M, 2)
        Solution path from start to goal, metres (the closest approach if not exact).
    exact : bool
        Whether the path reaches the goal.
    ompl_cost : float
        The planner's best cost (built from our ``motionCost`` during planning); inf
        without an exact solution.
    path_cost : float
        :func:`~ahpf_nav_ros.core.path_cost.polyline_cost` of ``path``, computed here
        independently of OMPL; NaN without an exact solution.
    planning_time : float
        Wall-clock time of ``solve``, seconds.
    vertices : int
        Tree vertices when planning stopped.
    iterations : int
        RRT* iterations (samples drawn).
    first_solution_time : float or None
        Seconds from the start of ``solve`` to the first exact solution (resolution:
        one iteration), None if none was found.
    first_solution_iterations : int or None
        Iterations done when the first exact solution was found.
    seed : int or None
        Seed the query was run with.
    objective_calls : dict[str, int]
        How often OMPL called each objective override.
    """

    path: np.ndarray
    exact: bool
    ompl_cost: float
    path_cost: float
    planning_time: float
    vertices: int
    iterations: int
    first_solution_time: float = None
    first_solution_iterations: int = None
    seed: int = None
    objective_calls: dict = field(default_factory=dict)


def _point(name, value):
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f'{name}: expected 2 finite coordinates, got {value!r}')
    return arr


def _prepared_region(free_space):
    """A prepared copy of the free space (the caller's geometry is left untouched)."""
    if free_space.is_empty or free_space.geom_type not in ('Polygon', 'MultiPolygon'):
        raise ValueError('free_space: expected a non-empty shapely Polygon or MultiPolygon, '
                         f'got {free_space.geom_type}')
    if not free_space.is_valid:
        # GEOS predicates on invalid geometry give arbitrary answers.
        raise ValueError(f'free_space: invalid geometry ({shapely.is_valid_reason(free_space)})')
    region = shapely.from_wkb(shapely.to_wkb(free_space))
    shapely.prepare(region)
    return region


def _count_vertices(planner, si):
    data = ob.PlannerData(si)
    planner.getPlannerData(data)
    return data.numVertices()


def plan_rrt_star(free_space, start, goal, alpha, beta, *, vertices=None, time_limit=None,
                  planner_range=DEFAULT_RANGE, goal_bias=0.05, seed=None):
    """Run one RRT* query with the exact segment cost.

    Parameters
    ----------
    free_space : shapely Polygon or MultiPolygon
        Where the robot's centre may be (holes for obstacles), already inflated by the
        robot radius, metres.
    start, goal : array_like, shape (2,)
        Start and goal positions, metres; both must be inside ``free_space``.
    alpha, beta : float
        Cost weights of ``J = int alpha r^2 + beta |u|^2 dt``.
    vertices : int, optional
        Stop once the tree has this many vertices (the paper protocol uses 700).
    time_limit : float, optional
        Stop after this many seconds of planning. At least one of ``vertices`` and
        ``time_limit`` is required; with both, whichever comes first.
    planner_range : float
        Maximum edge length, metres.
    goal_bias : float
        Probability of sampling the goal.
    seed : int, optional
        Makes the query reproducible (for a vertex budget; a time budget depends on the
        machine's speed). None leaves OMPL's generator as it is.

    Returns
    -------
    RrtStarResult
    """
    start = _point('start', start)
    goal = _point('goal', goal)
    if vertices is None and time_limit is None:
        raise ValueError('vertices, time_limit: give at least one stopping rule')
    if vertices is not None and int(vertices) < 2:
        raise ValueError(f'vertices: must be >= 2, got {vertices!r}')
    if time_limit is not None and not float(time_limit) > 0:
        raise ValueError(f'time_limit: must be > 0 seconds, got {time_limit!r}')
    if not float(planner_range) > 0:
        raise ValueError(f'planner_range: must be > 0 metres, got {planner_range!r}')
    if seed is not None and not 0 <= int(seed) <= _MAX_SEED - 1:
        raise ValueError(f'seed: must be in [0, {_MAX_SEED - 1}], got {seed!r}')
    region = _prepared_region(free_space)
    for name, p in (('start', start), ('goal', goal)):
        if not shapely.contains_xy(region, p[0], p[1]):
            raise ValueError(f'{name}: {tuple(p)} is not inside the free space')

    with _ompl_log_level(ou.LOG_WARN):
        if seed is not None:
            _seed_ompl(seed)
        space = ob.RealVectorStateSpace(2)
        xmin, ymin, xmax, ymax = region.bounds
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, xmin)
        bounds.setHigh(0, xmax)
        bounds.setLow(1, ymin)
        bounds.setHigh(1, ymax)
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)
        si.setStateValidityChecker(
            lambda s: bool(shapely.contains_xy(region, s[0], s[1])))
        motion_validator = FreeSpaceMotionValidator(si, region)
        si.setMotionValidator(motion_validator)
        si.setup()

        pdef = ob.ProblemDefinition(si)
        s_start = space.allocState()
        s_goal = space.allocState()
        for s, p in ((s_start, start), (s_goal, goal)):
            s[0] = float(p[0])
            s[1] = float(p[1])
        pdef.setStartAndGoalStates(s_start, s_goal)
        objective = SegmentCostObjective(si, goal, alpha, beta)
        pdef.setOptimizationObjective(objective)

        planner = og.RRTstar(si)
        planner.setRange(float(planner_range))
        planner.setGoalBias(float(goal_bias))
        planner.setProblemDefinition(pdef)
        planner.setup()

        target = None if vertices is None else int(vertices)
        state = {'next_check': 0 if target is None else target - 1,
                 'first_time': None, 'first_iter': None, 'deadline': math.inf}

        def should_stop():
            # OMPL evaluates this once per iteration, before drawing the next sample.
            it = planner.numIterations()
            if state['first_time'] is None and math.isfinite(planner.bestCost().value()):
                state['first_time'] = time.perf_counter() - t0
                state['first_iter'] = it
            if time.perf_counter() >= state['deadline']:
                return True
            if target is not None and it >= state['next_check']:
                n = _count_vertices(planner, si)
                if n >= target:
                    return True
                # At most one vertex per iteration: no need to look again before this.
                state['next_check'] = it + (target - n)
            return False

        t0 = time.perf_counter()
        if time_limit is not None:
            state['deadline'] = t0 + float(time_limit)
        planner.solve(ob.PlannerTerminationCondition(should_stop))
        planning_time = time.perf_counter() - t0

        exact = bool(pdef.hasExactSolution())
        path_obj = pdef.getSolutionPath() if pdef.hasSolution() else None
        if path_obj is not None:
            path = np.array([[s[0], s[1]] for s in path_obj.getStates()], dtype=float)
        else:
            path = start[None, :].copy()
        n_vertices = _count_vertices(planner, si)
        ompl_cost = float(planner.bestCost().value()) if exact else math.inf

    return RrtStarResult(
        path=path,
        exact=exact,
        ompl_cost=ompl_cost,
        path_cost=polyline_cost(path, goal, alpha, beta) if exact else math.nan,
        planning_time=planning_time,
        vertices=int(n_vertices),
        iterations=int(planner.numIterations()),
        first_solution_time=state['first_time'],
        first_solution_iterations=state['first_iter'],
        seed=None if seed is None else int(seed),
        objective_calls=dict(objective.calls),
    )


def rrt_star_trials(free_space, start, goal, alpha, beta, trials=PAPER_TRIALS,
                    vertices=PAPER_VERTICES, seed=0, **options):
    """Repeat an RRT* query with seeds ``seed, seed + 1, ...`` (the paper's protocol).

    Parameters
    ----------
    free_space, start, goal, alpha, beta
        As for :func:`plan_rrt_star`.
    trials : int
        Number of independent runs.
    vertices : int or None
        Tree size per run (None to use only ``time_limit`` from ``options``).
    seed : int
        Seed of the first run.
    **options
        Passed to :func:`plan_rrt_star` (``time_limit``, ``planner_range``, ``goal_bias``).

    Returns
    -------
    dict
        ``mean``, ``std`` : float, cost over the runs that reached the goal (sample
        standard deviation, ``ddof=1``; NaN when undefined); ``costs`` : ndarray, shape
        (trials,), our polyline cost per run (NaN where the goal was not reached);
        ``ompl_costs`` : ndarray, shape (trials,), the planner's own cost (inf there);
        ``times`` : ndarray, shape (trials,), planning time per run, seconds;
        ``first_solution_times`` : ndarray, shape (trials,), seconds (NaN if none);
        ``vertices`` : ndarray of int, shape (trials,); ``failures`` : int, runs
        without an exact solution.
    """
    trials = int(trials)
    if trials < 1:
        raise ValueError(f'trials: must be >= 1, got {trials!r}')
    results = [plan_rrt_star(free_space, start, goal, alpha, beta, vertices=vertices,
                             seed=int(seed) + i, **options) for i in range(trials)]
    costs = np.array([r.path_cost for r in results])
    ok = costs[np.isfinite(costs)]
    return {
        'mean': float(np.mean(ok)) if len(ok) else math.nan,
        'std': float(np.std(ok, ddof=1)) if len(ok) > 1 else math.nan,
        'costs': costs,
        'ompl_costs': np.array([r.ompl_cost for r in results]),
        'times': np.array([r.planning_time for r in results]),
        'first_solution_times': np.array([
            math.nan if r.first_solution_time is None else r.first_solution_time
            for r in results]),
        'vertices': np.array([r.vertices for r in results], dtype=int),
        'failures': int(np.sum(~np.isfinite(costs))),
    }
