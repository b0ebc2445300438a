"""The safe initial policies of the paper workspace: dense safety and convergence.

For every waypoint the initial policy (``safety.initial_policy`` with the default
settings, computed once per session in ``conftest.py``) must

* pass the library's dense check;
* point strictly inward (``n . u > 0``) on an independent, denser boundary sample:
  every free-space ring walked with shapely every 2 mm, inward normals taken from the
  edge direction and verified by point-in-polygon tests, corners checked with both
  neighbouring edges' normals;
* bring 1,000 seeded random free-space starts to random goals in its region without
  any trajectory leaving the workspace.
"""

import numpy as np
import pytest
import shapely

from ahpf_nav_ros.core.policy import FatasPolicy
from ahpf_nav_ros.core.rollout import CONVERGED, rollout_policy
from ahpf_nav_ros.core.safety import (constraint_points, dense_check, region_goal_grid,
                                      safety_rows)

SPACING = 0.002   # metres between independent boundary samples
WAYPOINT_IDS = [1, 2, 3, 4]


def boundary_samples(free_space, spacing):
    """Points every ``spacing`` metres along each ring of a polygon, edge by edge.

    Each edge contributes its start, its end and the points in between, all with that
    edge's inward unit normal, so corners are checked against both edges.

    Returns
    -------
    points, normals : ndarray, shape (N, 2)
    """
    points, normals = [], []
    for ring in [free_space.exterior] + list(free_space.interiors):
        coords = np.asarray(ring.coords)
        seg = np.diff(coords, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        cum = np.concatenate([[0.0], np.cumsum(lengths)])
        for i, length in enumerate(lengths):
            count = int(np.ceil(length / spacing)) + 1
            dist = cum[i] + np.linspace(0.0, length, count)
            pts = shapely.get_coordinates(shapely.line_interpolate_point(ring, dist))
            tangent = seg[i] / length
            left = np.array([-tangent[1], tangent[0]])
            # which side is free, decided by shapely rather than by ring orientation
            mid = coords[i] + seg[i] / 2
            probe = 1e-6
            inside_left = free_space.contains(shapely.Point(mid + probe * left))
            inside_right = free_space.contains(shapely.Point(mid - probe * left))
            assert inside_left != inside_right
            normal = left if inside_left else -left
            points.append(pts)
            normals.append(np.tile(normal, (len(pts), 1)))
    return np.concatenate(points), np.concatenate(normals)


def raw_field(policy):
    """The same weights flown as the field ``u`` itself: margins and rows are of ``u``,
    whatever speed law the policy flies (a positive rescaling of ``u``)."""
    return FatasPolicy(policy.basis, policy.features, policy.W, 'paper')


@pytest.fixture(scope='module')
def dense_boundary(paper_workspace):
    return boundary_samples(paper_workspace.free_space, SPACING)


def test_independent_boundary_sample_is_dense_and_on_the_boundary(paper_workspace,
                                                                  dense_boundary):
    points, normals = dense_boundary
    free = paper_workspace.free_space
    perimeter = free.exterior.length + sum(r.length for r in free.interiors)
    assert len(points) >= perimeter / SPACING
    assert np.max(shapely.distance(free.boundary, shapely.points(points))) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)


def test_a_boundary_sample_makes_no_copy_of_its_derivatives_until_rows_are_asked():
    # the dense check's sample (3.4 GB of derivatives on gen-04) is only multiplied;
    # the row norms of the safety rows took a temporary as large as it, at once
    import tracemalloc

    from ahpf_nav_ros.core.safety import BoundarySample

    rng = np.random.default_rng(0)
    points, normals = rng.normal(size=(4000, 2)), np.tile([0.0, 1.0], (4000, 1))
    D = rng.normal(size=(4000, 500))
    tracemalloc.start()
    try:
        sample = BoundarySample(points, normals, D)
        margins = sample.margins(np.zeros((3, 2)), rng.normal(size=(3, 500)))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert margins.shape == (3, 4000)
    assert peak < 0.1 * D.nbytes
    # and the rows are unit rows of -D when asked for
    A, b = sample.rows(np.array([0.5, 0.5]), 0.1)
    np.testing.assert_allclose(A, -D / np.linalg.norm(D, axis=1)[:, None], rtol=1e-14)


@pytest.mark.parametrize('wid', WAYPOINT_IDS)
def test_initial_policy_passes_the_dense_check(paper_workspace, paper_config, paper_basis,
                                               paper_initial, wid):
    panels, basis = paper_basis
    policy, info = paper_initial[wid]
    wp = paper_workspace.waypoint(wid)
    report = dense_check(policy, panels, wp, paper_config)
    assert report.passed
    assert report.worst_margin > 0
    assert report.n_goals == paper_config.dense_goal_grid ** 2
    assert report.n_points == (len(panels) * paper_config.safety_points_per_panel
                               * paper_config.dense_factor)
    # the report stored by initial_policy is the same check
    assert info['safety'] == report.to_dict()
    # and the worst point really has that inward speed
    u = raw_field(policy).velocity(report.worst_point, report.worst_goal)
    assert np.dot(report.worst_normal, u) == pytest.approx(report.worst_margin, abs=1e-12)


@pytest.mark.parametrize('wid', WAYPOINT_IDS)
def test_initial_policy_points_inward_on_a_2mm_boundary_sample(paper_workspace,
                                                               paper_initial,
                                                               dense_boundary, wid):
    policy, _ = paper_initial[wid]
    wp = paper_workspace.waypoint(wid)
    rng = np.random.default_rng(100 + wid)
    goals = np.concatenate([region_goal_grid(wp, 2), wp.center[None],
                            rng.uniform(wp.lower, wp.upper, (4, 2))])
    points, normals = dense_boundary
    for goal in goals:
        u = policy.velocity(points, goal)
        inward = np.einsum('nd,nd->n', normals, u)
        worst = int(np.argmin(inward))
        assert inward[worst] > 0, (
            f'waypoint {wid}, goal {goal}: n.u = {inward[worst]:+.5f} m/s at '
            f'{points[worst]} (normal {normals[worst]})')


@pytest.mark.parametrize('wid', WAYPOINT_IDS)
def test_initial_policy_satisfies_its_own_safety_rows(paper_workspace, paper_config,
                                                      paper_basis, paper_initial, wid):
    """At the RBF centres (the QP's goals) the rows A y >= b hold at the constraint
    points, with the configured margin: checks the QP and the field agree."""
    panels, basis = paper_basis
    policy, info = paper_initial[wid]
    points, normals = constraint_points(panels, paper_config)
    centres = policy.features.centers
    margins = np.asarray(info['margins'])
    assert np.all(margins >= paper_config.safety_margin)
    for j, g in enumerate(centres):
        A, b = safety_rows(basis, points, normals, g, margins[j])
        y = policy.weights(g)[0]
        slack = A @ y - b
        assert slack.min() > -1e-6
        # rows are the field: n . u - margin
        u = raw_field(policy).velocity(points, g)
        np.testing.assert_allclose(slack, np.einsum('nd,nd->n', normals, u) - margins[j],
                                   atol=1e-9)


def random_free_points(workspace, rng, count):
    lo, hi = np.array(workspace.bounds[:2]), np.array(workspace.bounds[2:])
    out = np.empty((0, 2))
    while len(out) < count:
        p = rng.uniform(lo, hi, (2 * count, 2))
        out = np.concatenate([out, p[workspace.contains(p)]])
    return out[:count]


@pytest.mark.parametrize('wid', WAYPOINT_IDS)
def test_initial_policy_converges_from_1000_random_starts(paper_workspace, paper_config,
                                                          paper_initial, wid):
    policy, _ = paper_initial[wid]
    wp = paper_workspace.waypoint(wid)
    rng = np.random.default_rng(2024 + wid)
    starts = random_free_points(paper_workspace, rng, 1000)
    goals = rng.uniform(wp.lower, wp.upper, (1000, 2))
    res = rollout_policy(policy, paper_workspace, starts, goals, paper_config)
    assert res.counts() == {'converged': 1000, 'left_workspace': 0, 'timed_out': 0}
    assert np.all(res.status == CONVERGED)
    assert np.all(np.linalg.norm(res.final - goals, axis=1) < paper_config.rollout_tolerance)
    # no policy beats the obstacle-free optimum sqrt(alpha beta) r0^2
    r0 = np.linalg.norm(starts - goals, axis=1)
    bound = np.sqrt(paper_workspace.alpha * paper_workspace.beta) * r0 ** 2
    assert np.all(np.isfinite(res.cost))
    assert np.all(res.cost >= bound * (1 - 1e-3))


def test_margin_backoff_halves_every_goal_to_the_largest_feasible_level(paper_workspace,
                                                                        paper_config,
                                                                        paper_basis):
    """At 0.9 m/s waypoint 2's rows are infeasible for any basis (the flux bound of its
    region's corners is 0.76 m/s); with backoff every goal ends at the same halved
    margin, the largest 0.9 / 2^k at which all goals are feasible: at twice that margin
    some goal has no safe field (exact NNLS)."""
    from dataclasses import replace

    from ahpf_nav_ros.core.margin_bound import flux_bound
    from ahpf_nav_ros.core.qp import InfeasibleError, solve_ldp
    from ahpf_nav_ros.core.safety import BoundarySample, initial_policy

    panels, basis = paper_basis
    top = 0.9
    config = replace(paper_config, safety_margin=top, margin_backoff=4, refine_rounds=0)
    wp = paper_workspace.waypoint(2)
    assert flux_bound(panels, wp.lower) < top
    lines = []
    policy, info = initial_policy(basis, panels, wp, config, log=lines.append)
    assert any('margins lowered' in line for line in lines)
    assert info['safety']['passed']
    base = info['constraints'].base
    assert np.allclose(base, base[0])
    halvings = np.log2(top / base[0])
    assert 1 <= halvings <= 4 and halvings == pytest.approx(round(halvings))
    points, normals = constraint_points(panels, config)
    sample = BoundarySample.on(basis, points, normals)
    infeasible = 0
    for goal in policy.features.centers:
        A, b = sample.rows(goal, 2 * base[0])
        try:
            solve_ldp(A, b)
        except InfeasibleError:
            infeasible += 1
    assert infeasible >= 1


def test_goals_slower_than_the_threshold_are_logged_one_by_one(
        paper_workspace, paper_config, paper_basis, monkeypatch):
    """On 2,000-panel maps one goal can take ten minutes: each slow goal gets a line."""
    from ahpf_nav_ros.core import safety

    panels, basis = paper_basis
    wp = paper_workspace.waypoint(1)
    quiet = []
    safety.initial_policy(basis, panels, wp, paper_config, log=quiet.append)
    # the paper map's goals take milliseconds: none passes the default 30 s
    assert not any(', goal ' in line for line in quiet)
    monkeypatch.setattr(safety, 'SLOW_GOAL_S', 0.0)
    lines = []
    policy, _ = safety.initial_policy(basis, panels, wp, paper_config, log=lines.append)
    first = [line for line in lines if line.startswith('  QP 0, goal ')]
    goals = policy.features.centers
    assert len(first) == len(goals)
    for k, line in enumerate(first):
        assert line.startswith(f'  QP 0, goal {k + 1} of {len(goals)} at '
                               f'({goals[k][0]:.2f}, {goals[k][1]:.2f}): solved in ')
        assert line.endswith(' iterations)')
    # and each goal's line comes before the QP's own
    assert lines.index(first[-1]) < next(i for i, line in enumerate(lines)
                                         if line.startswith('  QP 0: '))


def test_a_margin_above_the_flux_bound_is_reported_as_the_maps_limit(paper_workspace,
                                                                     paper_config,
                                                                     paper_basis):
    from dataclasses import replace

    from ahpf_nav_ros.core.safety import UnsafeWaypointError, initial_policy

    panels, basis = paper_basis
    config = replace(paper_config, safety_margin=0.9, margin_backoff=0, refine_rounds=0)
    with pytest.raises(UnsafeWaypointError) as caught:
        initial_policy(basis, panels, paper_workspace.waypoint(2), config)
    err = caught.value
    assert err.kind == 'infeasible' and 0 < err.flux_bound < 0.9
    assert 'nothing in the basis' in str(err) and f'{err.flux_bound:.4f}' in str(err)
    assert err.to_dict()['flux_bound'] == err.flux_bound
    # below the bound the basis is what caps it, and doublets are suggested when off
    below = UnsafeWaypointError(2, err.goal, 0.5 * err.flux_bound, err.conflicts,
                                flux_bound=err.flux_bound, doublets=False)
    assert 'the basis caps the margin' in str(below) and 'wall_doublets: true' in str(below)


def test_margins_raised_by_an_earlier_solve_fall_back_to_the_base_ones(
        paper_workspace, paper_config, paper_basis, paper_initial, monkeypatch):
    """The optimiser's fits keep the margins earlier fits raised; raised too far they
    made its next fit's first round infeasible and policy iteration stopped there."""
    from ahpf_nav_ros.core import safety
    from ahpf_nav_ros.core.safety import dense_sample, raised_first, solve_with_cuts

    panels, basis = paper_basis
    policy, info = paper_initial[2]
    constraints = info['constraints'].copy()
    # 1.2 m/s: waypoint 2's rows are infeasible from 0.6 m/s on (test above)
    constraints.margins = 12.0 * constraints.base
    first = raised_first(constraints)
    monkeypatch.setattr(safety, 'SLOW_GOAL_S', 0.0)   # a line per goal
    lines = []
    W, rounds = solve_with_cuts(policy, paper_workspace.waypoint(2), paper_config,
                                constraints, dense_sample(basis, panels, paper_config),
                                max_rounds=0, log=lines.append)
    assert np.all(np.isfinite(W)) and rounds[0]['dense_worst_margin'] > 0
    np.testing.assert_array_equal(constraints.margins, constraints.base)
    # one failure decides: only the first goal tried is tried at the raised margins,
    # then every goal is solved once at its base margin
    m = len(constraints.base)
    per_goal = [line for line in lines if line.startswith('  QP 0, goal ') and ' at (' in line]
    assert ': infeasible after ' in per_goal[0]
    assert per_goal[0].startswith(f'  QP 0, goal {first[0] + 1} of {m} at ')
    assert lines[1] == (f'  QP 0, goal {first[0] + 1} of {m}: infeasible at its raised '
                        f'margin {12.0 * constraints.base[first[0]]:.4f} m/s: every goal '
                        'back to its base margin')
    assert len(per_goal) == m + 1 and all(': solved in ' in line for line in per_goal[1:])


@pytest.mark.parametrize('solver', ['daqp', 'goldfarb_idnani'])
def test_a_raised_goal_that_reaches_its_iteration_limit_counts_as_a_stall(
        solver, paper_workspace, paper_config, paper_basis, paper_initial, monkeypatch):
    """At raised margins a minimum-norm goal may take RAISED_ITERATIONS_PER_COLUMN
    iterations per basis function; one that needs more is at the edge of feasibility,
    so every goal goes back to its base margin, and no ceiling is set (a stall proves
    nothing). At base margins the limit does not apply."""
    from dataclasses import replace

    from ahpf_nav_ros.core import safety
    from ahpf_nav_ros.core.safety import dense_sample, raised_first, solve_with_cuts

    panels, basis = paper_basis
    config = replace(paper_config, qp_solver=solver)
    policy, info = paper_initial[2]
    dense = dense_sample(basis, panels, config)
    wp = paper_workspace.waypoint(2)
    monkeypatch.setattr(safety, 'SLOW_GOAL_S', 0.0)   # a line per goal
    runs = {}
    default, one = safety.RAISED_ITERATIONS_PER_COLUMN, 1.0 / len(basis)
    for per_column in (default, one):
        monkeypatch.setattr(safety, 'RAISED_ITERATIONS_PER_COLUMN', per_column)
        constraints = info['constraints'].copy()
        # 1.5 x: feasible (waypoint 2 is infeasible from 12 x on, tests above), but
        # not within one iteration from the base margins' multipliers
        constraints.margins = 1.5 * constraints.base
        first = raised_first(constraints)[0]
        lines = []
        W, rounds = solve_with_cuts(policy, wp, config, constraints, dense, max_rounds=0,
                                    log=lines.append)
        runs[per_column] = (W, constraints, lines, first)
    W, constraints, lines, _ = runs[default]
    np.testing.assert_allclose(constraints.margins, 1.5 * constraints.base)
    assert not any('stalled' in line for line in lines)
    W, constraints, lines, first = runs[one]
    m = len(constraints.base)
    assert lines[0].startswith(f'  QP 0, goal {first + 1} of {m} at (')
    assert lines[0].endswith(' s') and ': stalled after ' in lines[0]
    assert lines[1] == (f'  QP 0, goal {first + 1} of {m}: stalled at its raised margin '
                        f'{1.5 * constraints.base[first]:.4f} m/s: every goal back to its '
                        'base margin')
    np.testing.assert_array_equal(constraints.margins, constraints.base)
    assert np.all(np.isinf(constraints.ceiling))
    # then every goal at its base margin, where one iteration is no limit
    per_goal = [line for line in lines[2:] if line.startswith('  QP 0, goal ')]
    assert len(per_goal) == m and all(': solved in ' in line for line in per_goal)
    assert np.all(np.isfinite(W))


def test_a_raised_margin_found_infeasible_is_not_tried_again(
        paper_workspace, paper_config, paper_basis, paper_initial, monkeypatch):
    """Points are only ever added, so a goal infeasible at a margin stays so: a later
    round that raises it that far again goes straight back to the base margins."""
    from ahpf_nav_ros.core import safety
    from ahpf_nav_ros.core.safety import dense_sample, raised_first, solve_with_cuts

    panels, basis = paper_basis
    policy, info = paper_initial[2]
    constraints = info['constraints'].copy()
    base = constraints.base.copy()
    dense = dense_sample(basis, panels, paper_config)
    wp = paper_workspace.waypoint(2)
    constraints.margins = 12.0 * base             # 1.2 m/s: infeasible (test above)
    k = raised_first(constraints)[0]
    W1, _ = solve_with_cuts(policy, wp, paper_config, constraints, dense, max_rounds=0)
    expected = np.full(len(base), np.inf)
    expected[k] = 12.0 * base[k]
    np.testing.assert_array_equal(constraints.ceiling, expected)
    np.testing.assert_array_equal(constraints.copy().ceiling, expected)
    # at or above the ceiling again: no attempt, the same field as the attempt gave
    monkeypatch.setattr(safety, 'SLOW_GOAL_S', 0.0)   # a line per goal solved
    constraints.margins = 12.0 * base
    constraints.margins[k] = 13.0 * base[k]
    lines = []
    W2, _ = solve_with_cuts(policy, wp, paper_config, constraints, dense, max_rounds=0,
                            log=lines.append)
    assert lines[0] == (f'  QP 0, goal {k + 1} of {len(base)}: its raised margin '
                        f'{13.0 * base[k]:.4f} m/s was infeasible already: every goal '
                        'back to its base margin')
    assert not any(' infeasible after ' in line for line in lines)
    np.testing.assert_array_equal(constraints.margins, base)
    np.testing.assert_allclose(W2, W1, rtol=0, atol=1e-9 * np.abs(W1).max())
    # at base margins nothing is known infeasible, whatever the ceiling
    assert len(constraints.known_infeasible()) == 0
    # below the ceiling the goal is tried again
    constraints.margins[k] = 11.0 * base[k]
    assert len(constraints.known_infeasible()) == 0
    lines.clear()
    solve_with_cuts(policy, wp, paper_config, constraints, dense, max_rounds=0,
                    log=lines.append)
    assert lines[0].startswith(f'  QP 0, goal {k + 1} of {len(base)} at (')
    assert ' infeasible after ' in lines[0]
    assert constraints.ceiling[k] == 11.0 * base[k]


def test_a_fit_never_takes_the_memo_entries_of_another_fit(paper_config, paper_initial,
                                                           monkeypatch):
    """Fit entries are keyed on the fit's id, and a freed fit's id can come back as a
    later fit's: every fit here gets the same id, as if each reused the last one's."""
    from ahpf_nav_ros.core import safety

    policy, constraints = _waypoint_2_at_base(paper_initial)
    features = policy.features
    goals = features.centers
    k = constraints.sample.D.shape[1]
    rng = np.random.default_rng(8)
    fit_a = [(rng.standard_normal((40, k)), rng.standard_normal(40), 1.0) for _ in goals]
    fit_b = [(B, c + 2.0, w) for B, c, w in fit_a]          # other targets
    monkeypatch.setattr(safety, 'id', lambda obj: 7, raising=False)
    kwargs = dict(ridge=paper_config.ridge, confirm=False)
    a = safety.solve_safe(features, goals, constraints, fit=fit_a, **kwargs)
    b = safety.solve_safe(features, goals, constraints, fit=fit_b, **kwargs)
    fresh = safety.solve_safe(features, goals, constraints.copy(), fit=fit_b, **kwargs)
    np.testing.assert_allclose(b.W_free, fresh.W_free, rtol=0,
                               atol=1e-8 * np.abs(fresh.W_free).max())
    assert np.abs(b.W_free - a.W_free).max() > 1e-3 * np.abs(a.W_free).max()
    # the same fit again is taken from the memo: nothing solved
    seen = []
    again = safety.solve_safe(features, goals, constraints, fit=fit_b,
                              on_goal=lambda *args: seen.append(args), **kwargs)
    assert not seen
    np.testing.assert_array_equal(again.W_free, b.W_free)


def test_raised_goals_are_tried_first_the_largest_last_solution_first(paper_initial):
    from ahpf_nav_ros.core.safety import raised_first

    _, constraints = _waypoint_2_at_base(paper_initial)
    m = len(constraints.base)
    assert raised_first(constraints) == list(range(m))
    # the memo's solutions (key, y, multipliers); goal j's has norm sizes[j]
    sizes = [0.3, 0.2, 0.5, 0.1, 0.9, 0.4, 0.7, 0.6, 0.8][:m]
    constraints.memo = {j: (None, np.array([0.6, 0.8]) * v, None) for j, v in enumerate(sizes)}
    constraints.margins[[1, 4, 6]] *= 1.5
    assert raised_first(constraints) == [4, 6, 1] + [j for j in range(m) if j not in (1, 4, 6)]
    # a goal with no solution yet counts as the smallest
    del constraints.memo[4]
    assert raised_first(constraints)[:3] == [6, 1, 4]


class ScriptedDense:
    """The real dense sample, whose worst inward speed in check ``i`` is set to
    ``script[i]`` (m/s; None leaves the check as computed).

    It records, per check, the margins and the number of constraint points the QP just
    solved with, so a test can see what :func:`solve_with_cuts` asked of each round.
    """

    def __init__(self, dense, constraints, script):
        self.dense = dense
        self.constraints = constraints
        self.script = list(script)
        self.seen = []

    def margins(self, goals, weights):
        margins = self.dense.margins(goals, weights)
        self.seen.append((self.constraints.margins.copy(), self.constraints.base.copy(),
                          len(self.constraints.sample)))
        forced = self.script[len(self.seen) - 1] if len(self.seen) <= len(self.script) \
            else None
        if forced is not None:
            margins.flat[np.argmin(margins)] = forced
        return margins

    def take(self, index):
        return self.dense.take(index)


def _waypoint_2_at_base(paper_initial):
    constraints = paper_initial[2][1]['constraints'].copy()
    constraints.margins[:] = constraints.base
    return paper_initial[2][0], constraints


def test_a_first_field_dipping_ten_margins_short_halves_the_margin_once(
        paper_workspace, paper_config, paper_basis, paper_initial):
    from ahpf_nav_ros.core.safety import EDGE_DIP_RATIO, dense_sample, solve_with_cuts

    panels, basis = paper_basis
    policy, constraints = _waypoint_2_at_base(paper_initial)
    base = constraints.base.copy()
    deep = -2 * EDGE_DIP_RATIO * float(base.max())
    # both first fields dip; halvings are allowed three times, the rule takes one
    dense = ScriptedDense(dense_sample(basis, panels, paper_config), constraints,
                          [deep, deep])
    W, rounds = solve_with_cuts(policy, paper_workspace.waypoint(2), paper_config,
                                constraints, dense, max_rounds=0, backoff=3)
    assert len(rounds) == 2 and [r['round'] for r in rounds] == [0, 0]
    np.testing.assert_allclose(constraints.base, 0.5 * base)
    np.testing.assert_allclose(dense.seen[0][0], base)
    np.testing.assert_allclose(dense.seen[1][0], 0.5 * base)
    assert np.all(np.isfinite(W))


@pytest.mark.parametrize('second, swings', [(-1.0, True), (-0.3, False)])
def test_a_raised_round_whose_dip_deepens_twofold_goes_back_to_the_base_margins(
        paper_workspace, paper_config, paper_basis, paper_initial, second, swings):
    """After a swing the round is solved again at the base margins without its points,
    and the margins are not raised again in that call; a dip that deepens less than
    ``SWING_RATIO``-fold keeps its raised margins and its points."""
    from ahpf_nav_ros.core.safety import dense_sample, solve_with_cuts

    panels, basis = paper_basis
    policy, constraints = _waypoint_2_at_base(paper_initial)
    b = float(constraints.base.max())
    script = [-0.2 * b, second * b, -0.3 * b]
    dense = ScriptedDense(dense_sample(basis, panels, paper_config), constraints, script)
    W, rounds = solve_with_cuts(policy, paper_workspace.waypoint(2), paper_config,
                                constraints, dense, max_rounds=6)
    (m0, base, n0), (m1, _, n1), (m2, _, n2), (m3, _, n3) = dense.seen[:4]
    np.testing.assert_allclose(m0, base)
    assert np.any(m1 > base + 1e-12) and n1 > n0   # round 0 raised a margin, added a cut
    if swings:
        np.testing.assert_allclose(m2, base)
        assert n2 == n1                             # the swung field's points left out
        np.testing.assert_allclose(m3, base)        # ... and no raise after the swing
        assert n3 > n2                              # round 2's cuts still join
    else:
        assert np.all(m2 >= m1 - 1e-12) and np.any(m2 > m1 + 1e-12) and n2 > n1
    assert rounds[-1]['dense_worst_margin'] > 0 and np.all(np.isfinite(W))
