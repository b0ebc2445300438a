"""RRT* baseline with real OMPL: our edge cost is the one optimised, paths are safe."""

import math

import numpy as np
import pytest
import shapely
from ompl import base as ob
from shapely.geometry import Polygon, box

from ahpf_nav_ros.core.path_cost import polyline_cost, segment_cost
from ahpf_nav_ros.evaluation.rrt_star import (
    SegmentCostObjective, plan_rrt_star, rrt_star_trials)

ALPHA = BETA = 0.5
CENTRES = {1: (4.0, 1.0), 2: (1.0, 1.0), 3: (1.0, 4.0), 4: (4.0, 4.0)}
# Transitions that must go around the wall (2 <-> 3) or the central block (1 -> 3).
HARD = [(2, 3), (3, 2), (1, 3)]


def paper_free_space():
    """The paper map, robot radius 0: 5 m square minus a wall and a block."""
    wall = Polygon([(0.0, 2.35), (1.9, 2.35), (1.9, 2.65), (0.0, 2.65)])
    block = Polygon([(2.4, 1.6), (3.2, 1.6), (3.2, 2.9), (2.4, 2.9)])
    return box(0.0, 0.0, 5.0, 5.0).difference(shapely.union_all([wall, block]))


@pytest.fixture(scope='module')
def free_space():
    return paper_free_space()


@pytest.fixture(scope='module')
def hard_results(free_space):
    return {(i, j): plan_rrt_star(free_space, CENTRES[i], CENTRES[j], ALPHA, BETA,
                                  vertices=700, seed=7)
            for i, j in HARD}


def assert_path_in_free_space(path, free_space, step=1e-3):
    """Every point of every segment, 1 mm apart, in the closed free space."""
    for a, b in zip(path[:-1], path[1:]):
        n = max(2, int(math.ceil(np.linalg.norm(b - a) / step)) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        inside = shapely.intersects_xy(free_space, pts[:, 0], pts[:, 1])
        assert inside.all(), f'segment {a} -> {b} leaves the free space at {pts[~inside][0]}'


def test_ompl_optimises_our_motion_cost(hard_results):
    for (i, j), res in hard_results.items():
        assert res.exact
        assert res.objective_calls['motionCost'] > 1000
        # bestCost is accumulated inside OMPL from our motionCost along the tree; the
        # polyline cost is recomputed here with numpy from the returned vertices.
        assert res.ompl_cost == pytest.approx(res.path_cost, rel=1e-12)
        assert res.path_cost == pytest.approx(
            polyline_cost(res.path, CENTRES[j], ALPHA, BETA), rel=1e-15)
        # Not path length in disguise (the StateCostIntegralObjective pitfall).
        length = np.sum(np.linalg.norm(np.diff(res.path, axis=0), axis=1))
        assert abs(res.ompl_cost - length) > 0.1


def test_default_rrt_star_never_calls_state_cost_or_heuristic(hard_results):
    for res in hard_results.values():
        assert res.objective_calls['stateCost'] == 0
        assert res.objective_calls['motionCostHeuristic'] == 0


def test_paths_run_from_start_to_goal_inside_the_free_space(hard_results, free_space):
    for (i, j), res in hard_results.items():
        np.testing.assert_array_equal(res.path[0], CENTRES[i])
        np.testing.assert_array_equal(res.path[-1], CENTRES[j])
        assert res.path.shape[1] == 2 and len(res.path) >= 3  # it must bend
        assert_path_in_free_space(res.path, free_space)
        # The straight line would cross an obstacle, so the route costs more than V*
        # in free space.
        r = np.linalg.norm(np.subtract(CENTRES[i], CENTRES[j]))
        assert res.path_cost > math.sqrt(ALPHA * BETA) * r**2


def test_result_bookkeeping(hard_results):
    for res in hard_results.values():
        assert res.vertices == 700
        assert res.iterations >= res.vertices - 1
        assert res.planning_time > 0.0
        assert res.first_solution_time is not None
        assert 0.0 < res.first_solution_time <= res.planning_time
        assert 0 < res.first_solution_iterations <= res.iterations
        assert res.seed == 7


def test_a_thin_wall_is_not_jumped():
    # 1 cm wall across the square but for a gap at the top: any edge through the wall
    # would be 40 times shorter than the range, so only an exact check stops it.
    wall = box(2.495, 0.0, 2.505, 4.0)
    free = box(0.0, 0.0, 5.0, 5.0).difference(wall)
    res = plan_rrt_star(free, (1.0, 1.0), (4.0, 1.0), ALPHA, BETA, vertices=600, seed=3)
    assert res.exact
    assert_path_in_free_space(res.path, free, step=2e-4)
    assert res.path[:, 1].max() > 4.0


def test_free_space_cost_approaches_v_star_from_above():
    free = box(0.0, 0.0, 5.0, 5.0)
    start, goal = (1.0, 1.0), (4.0, 4.0)
    v_star = math.sqrt(ALPHA * BETA) * 18.0   # r^2 = 18
    short = plan_rrt_star(free, start, goal, ALPHA, BETA, vertices=700, seed=0)
    long = plan_rrt_star(free, start, goal, ALPHA, BETA, vertices=2000, seed=0)
    assert short.path_cost >= v_star
    assert long.path_cost >= v_star
    # Same seed: the longer run passes through the shorter one, and RRT* never worsens.
    assert long.path_cost <= short.path_cost
    assert short.path_cost <= 1.10 * v_star
    assert long.path_cost <= 1.03 * v_star


def test_seed_makes_runs_identical(free_space):
    runs = [plan_rrt_star(free_space, CENTRES[2], CENTRES[3], ALPHA, BETA, vertices=300,
                          seed=s) for s in (11, 11, 12)]
    np.testing.assert_array_equal(runs[0].path, runs[1].path)
    assert runs[0].ompl_cost == runs[1].ompl_cost
    assert runs[0].iterations == runs[1].iterations
    assert not np.array_equal(runs[0].path, runs[2].path)


def test_time_budget_alone_stops_the_planner(free_space):
    res = plan_rrt_star(free_space, CENTRES[4], CENTRES[2], ALPHA, BETA, time_limit=0.3,
                        seed=0)
    assert res.exact and res.vertices > 1
    assert_path_in_free_space(res.path, free_space)
    # With both rules the vertex count wins when it is reached first.
    both = plan_rrt_star(free_space, CENTRES[4], CENTRES[2], ALPHA, BETA, vertices=50,
                         time_limit=600.0, seed=0)
    assert both.vertices == 50


def test_trials_summarise_independent_runs(free_space):
    out = rrt_star_trials(free_space, CENTRES[1], CENTRES[4], ALPHA, BETA, trials=4,
                          vertices=200, seed=5)
    assert out['costs'].shape == (4,) and out['times'].shape == (4,)
    assert out['failures'] == 0
    assert out['mean'] == pytest.approx(np.mean(out['costs']))
    assert out['std'] == pytest.approx(np.std(out['costs'], ddof=1))
    assert len(set(out['costs'].tolist())) > 1        # different seeds, different trees
    np.testing.assert_array_equal(out['vertices'], 200)
    again = plan_rrt_star(free_space, CENTRES[1], CENTRES[4], ALPHA, BETA, vertices=200,
                          seed=7)                    # seed + 2
    assert again.path_cost == out['costs'][2]


def test_motion_cost_heuristic_is_a_lower_bound_of_motion_cost():
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0.0)
    bounds.setHigh(5.0)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    goal = np.array([2.0, 3.0])
    objective = SegmentCostObjective(si, goal, ALPHA, BETA)
    s1, s2 = space.allocState(), space.allocState()
    rng = np.random.default_rng(0)
    for a, b in rng.uniform(0.0, 5.0, (200, 2, 2)):
        s1[0], s1[1] = a
        s2[0], s2[1] = b
        exact = objective.motionCost(s1, s2).value()
        assert exact == pytest.approx(float(segment_cost(a, b, goal, ALPHA, BETA)), rel=1e-13)
        assert objective.motionCostHeuristic(s1, s2).value() <= exact * (1 + 1e-13)
    assert objective.stateCost(s1).value() == 0.0


def test_rejects_bad_queries(free_space):
    with pytest.raises(ValueError, match='start'):
        plan_rrt_star(free_space, (2.8, 2.0), CENTRES[1], ALPHA, BETA, vertices=10)
    with pytest.raises(ValueError, match='goal'):
        plan_rrt_star(free_space, CENTRES[1], (6.0, 1.0), ALPHA, BETA, vertices=10)
    with pytest.raises(ValueError, match='stopping rule'):
        plan_rrt_star(free_space, CENTRES[1], CENTRES[2], ALPHA, BETA)
    # A hole touching the outer ring along an edge is invalid; GEOS answers would be junk.
    invalid = Polygon([(0, 0), (5, 0), (5, 5), (0, 5)],
                      [[(0, 2.35), (0, 2.65), (1.9, 2.65), (1.9, 2.35)]])
    with pytest.raises(ValueError, match='invalid geometry'):
        plan_rrt_star(invalid, CENTRES[1], CENTRES[2], ALPHA, BETA, vertices=10)
