"""V* by fast marching against closed-form optimal costs, with and without obstacles.

The independent reference: the metric ``2 sqrt(alpha beta) |z| |dz|`` (``z = p - p_d`` as a
complex number) is the pull-back of the Euclidean metric under ``w = z^2``, scaled by
``sqrt(alpha beta)``. So in open space the geodesic cost between two points a, b is
``sqrt(alpha beta) |z_a^2 - z_b^2|`` when the angle a-goal-b is below 90 deg (otherwise
the best path runs through the goal). Around a wall end the optimal path is: geodesic to
the near corner, straight along the end face (the geodesic would bow into the wall),
then straight to the goal (radial lines are geodesics). A polyline relaxed by scipy
gives the same value from above, which checks the formula itself.
"""

import numpy as np
import pytest
import shapely
from scipy.integrate import quad
from scipy.optimize import minimize
from shapely import affinity
from shapely.geometry import Polygon, box

from ahpf_nav_ros.core import optimum
from ahpf_nav_ros.core.optimum import (OptimalCostField, optimal_cost, optimal_cost_field,
                                       optimal_cost_refined, polyline_cost, segment_cost)

ALPHA = BETA = 0.5
K = np.sqrt(ALPHA * BETA)
WALL = Polygon([[0, 2.35], [1.9, 2.35], [1.9, 2.65], [0, 2.65]])
BLOCK = Polygon([[2.4, 1.6], [3.2, 1.6], [3.2, 2.9], [2.4, 2.9]])
PAPER_FREE = box(0, 0, 5, 5).difference(shapely.union_all([WALL, BLOCK]))


def free_geodesic(a, b, goal, k=K):
    za, zb = complex(*np.subtract(a, goal)), complex(*np.subtract(b, goal))
    if (zb * za.conjugate()).real > 0:
        return k * abs(za ** 2 - zb ** 2)
    return k * (abs(za) ** 2 + abs(zb) ** 2)


def geodesic_points(a, b, goal, count=50):
    """Points on the open-space geodesic a -> b (angle at the goal below 90 deg)."""
    za, zb = complex(*np.subtract(a, goal)), complex(*np.subtract(b, goal))
    z = [za]
    for t in np.linspace(0, 1, count)[1:]:
        root = np.sqrt((1 - t) * za ** 2 + t * zb ** 2)
        z.append(root if abs(root - z[-1]) < abs(root + z[-1]) else -root)
    return np.array([[c.real, c.imag] for c in z]) + goal


def around_wall_end(start, near, far, goal):
    """Exact V* of start -> corner `near` -> along the end face -> corner `far` -> goal."""
    return (free_geodesic(start, near, goal)
            + segment_cost(near, far, goal, ALPHA, BETA)
            + K * float(np.sum((np.asarray(far) - goal) ** 2)))


PAPER_START, PAPER_GOAL = np.array([1.0, 1.0]), np.array([1.0, 4.0])
CORNER_LOW, CORNER_HIGH = np.array([1.9, 2.35]), np.array([1.9, 2.65])
PAPER_EXACT = around_wall_end(PAPER_START, CORNER_LOW, CORNER_HIGH, PAPER_GOAL)


def thin_wall_case(thickness, angle):
    """Square 0..4 with a wall from x = 0 to 2 around y = 2, rotated about (2, 2)."""
    half = thickness / 2
    free = box(0, 0, 4, 4).difference(box(0, 2 - half, 2, 2 + half))
    start, goal = np.array([1.0, 1.0]), np.array([1.0, 3.0])
    exact = around_wall_end(start, (2, 2 - half), (2, 2 + half), goal)
    c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))

    def rot(p):
        return (np.asarray(p) - 2) @ np.array([[c, s], [-s, c]]) + 2

    # the metric is isotropic, so rotating everything leaves V* unchanged
    return affinity.rotate(free, angle, origin=(2, 2)), rot(start), rot(goal), exact


def test_segment_cost_matches_quadrature():
    rng = np.random.default_rng(1)
    goal = np.array([0.3, -0.2])
    cases = [(rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)) for _ in range(20)]
    cases += [((-1.0, -0.2), (2.0, -0.2)),     # straight through the goal
              (goal, (1.0, 1.0)),              # from the goal
              ((2.0, 1.0), (4.0, 2.2)),        # collinear with the goal, moving away
              ((1.0, 1.0), (1.0, 1.0))]        # zero length
    for a, b in cases:
        a, b = np.asarray(a, float), np.asarray(b, float)
        length = np.linalg.norm(b - a)
        reference = quad(lambda s: 2 * K * np.linalg.norm(a + (b - a) * s - goal) * length,
                         0, 1, points=[0.5], epsabs=1e-12)[0]
        assert segment_cost(a, b, goal, ALPHA, BETA) == pytest.approx(reference, rel=1e-9,
                                                                      abs=1e-12)
    a = np.array([c[0] for c in cases], float)
    b = np.array([c[1] for c in cases], float)
    batch = segment_cost(a, b, goal, ALPHA, BETA)
    assert batch.shape == (len(cases),)
    assert batch[0] == pytest.approx(segment_cost(a[0], b[0], goal, ALPHA, BETA))


def test_polyline_cost_is_the_sum_of_segments_and_radial_cost_is_v_star():
    goal = np.array([1.0, 2.0])
    pts = np.array([[4.0, 0.0], [3.0, 3.0], [2.0, 2.5], goal])
    expected = sum(segment_cost(p, q, goal, ALPHA, BETA) for p, q in zip(pts, pts[1:]))
    assert polyline_cost(pts, goal, ALPHA, BETA) == pytest.approx(expected)
    # a straight radial run to the goal is optimal in open space: cost sqrt(ab) r^2
    assert polyline_cost([[4.0, 6.0], goal], goal, ALPHA, BETA) == pytest.approx(K * 25)
    assert polyline_cost([[1.0, 1.0]], goal, ALPHA, BETA) == 0.0


def test_free_space_value_is_sqrt_alpha_beta_r_squared():
    alpha, beta = 2.0, 0.5                      # sqrt(alpha beta) = 1, sqrt(alpha/beta) = 2
    free = box(0, 0, 4, 3)
    goal = np.array([1.23, 1.77])
    field = optimal_cost_field(free, goal, alpha, beta, resolution=0.02)
    pts = np.random.default_rng(2).uniform((0, 0), (4, 3), size=(3000, 2))
    r = np.linalg.norm(pts - goal, axis=1)
    exact = r ** 2
    value = field(pts)
    assert not np.any(np.isnan(value))
    # stated tolerance: 0.5 % relative beyond 0.5 m, 3e-3 absolute everywhere
    far = r > 0.5
    assert np.max(np.abs(value[far] / exact[far] - 1)) < 5e-3
    assert np.max(np.abs(value - exact)) < 3e-3
    # the optimal velocity in open space is -sqrt(alpha/beta) (p - p_d)
    inner = far & np.all((pts > 0.05) & (pts < (3.95, 2.95)), axis=1)
    u = field.optimal_velocity(pts[inner])
    u_exact = -2.0 * (pts[inner] - goal)
    err = np.linalg.norm(u - u_exact, axis=1) / np.linalg.norm(u_exact, axis=1)
    assert np.median(err) < 1e-3
    assert np.max(err) < 3e-2
    np.testing.assert_allclose(field.gradient(pts[inner]), -2 * beta * u)


def test_seed_disc_values_and_gradients_are_analytic():
    goal = np.array([2.5, 2.5])
    field = optimal_cost_field(box(0, 0, 5, 5), goal, ALPHA, BETA, resolution=0.04)
    assert 0 < field.seed_radius <= 0.2 + 1e-12
    pts = goal + np.random.default_rng(3).uniform(-0.1, 0.1, size=(50, 2))
    pts = pts[np.linalg.norm(pts - goal, axis=1) < field.seed_radius]
    np.testing.assert_allclose(field(pts), K * np.sum((pts - goal) ** 2, axis=1), rtol=1e-12)
    np.testing.assert_allclose(field.gradient(pts), 2 * K * (pts - goal), rtol=1e-12)
    assert field(goal) == 0.0


def test_reference_path_around_the_wall_is_optimal_and_free():
    # relaxing the first leg as a polyline approaches the closed form from above
    def cost(inner):
        pts = np.vstack([PAPER_START, inner.reshape(-1, 2), CORNER_LOW, CORNER_HIGH,
                         PAPER_GOAL])
        return polyline_cost(pts, PAPER_GOAL, ALPHA, BETA)

    x0 = np.linspace(PAPER_START, CORNER_LOW, 6)[1:-1].ravel()
    relaxed = minimize(cost, x0, method='BFGS').fun
    assert PAPER_EXACT <= relaxed <= PAPER_EXACT * (1 + 5e-4)
    # the geodesic leg and the final radial leg really lie in the free space
    leg = geodesic_points(PAPER_START, CORNER_LOW, PAPER_GOAL)[:-1]
    assert np.all(shapely.contains_xy(PAPER_FREE, leg[:, 0], leg[:, 1]))
    tail = np.linspace(CORNER_HIGH, PAPER_GOAL, 50)[1:]
    assert np.all(shapely.contains_xy(PAPER_FREE, tail[:, 0], tail[:, 1]))


def test_paper_map_goes_around_the_wall():
    field = optimal_cost_field(PAPER_FREE, PAPER_GOAL, ALPHA, BETA, resolution=0.02)
    value = field(PAPER_START)
    free_value = K * 9.0                        # 4.5: straight through the wall
    assert PAPER_EXACT > 1.25 * free_value
    assert value > 1.25 * free_value
    # stated tolerance for one 0.02 m grid around an obstacle: 1.5 %, from above
    assert PAPER_EXACT * (1 - 1e-3) <= value <= PAPER_EXACT * 1.015
    assert optimal_cost(PAPER_FREE, PAPER_START, PAPER_GOAL, ALPHA, BETA) == value
    # mirrored about y = 2.5 the path is the same, so the reverse trip costs the same
    back = optimal_cost(PAPER_FREE, PAPER_GOAL, PAPER_START, ALPHA, BETA)
    assert back == pytest.approx(PAPER_EXACT, rel=0.015)
    # downhill from just below the wall points towards the wall end, not through it
    u = field.optimal_velocity((1.0, 2.2))
    assert u[0] > 0 and u[0] > abs(u[1])


def test_grid_refinement_reduces_the_error():
    errors = [optimal_cost(PAPER_FREE, PAPER_START, PAPER_GOAL, ALPHA, BETA, h) / PAPER_EXACT
              - 1 for h in (0.04, 0.02, 0.01)]
    assert errors[0] > errors[1] > errors[2] > -1e-3
    assert errors[2] < 6e-3


def test_refined_value_is_extrapolated_and_its_error_bar_covers_the_truth():
    value, change = optimal_cost_refined(PAPER_FREE, PAPER_START, PAPER_GOAL, ALPHA, BETA,
                                         resolution=0.02)
    single = optimal_cost(PAPER_FREE, PAPER_START, PAPER_GOAL, ALPHA, BETA, 0.01)
    error = abs(value / PAPER_EXACT - 1)
    assert error < 2e-3
    assert error < abs(single / PAPER_EXACT - 1)
    assert error < change < 0.02
    values, changes = optimal_cost_refined(PAPER_FREE, [PAPER_START, (4.0, 4.0)],
                                           PAPER_GOAL, ALPHA, BETA, resolution=0.04)
    assert values.shape == changes.shape == (2,)
    # (4, 4) sees (1, 4) directly: open-space value, second-order accurate
    assert values[1] == pytest.approx(K * 9.0, rel=1e-3)


def test_refined_value_fixes_non_monotone_convergence_at_a_rotated_wall_tip():
    free, start, goal, exact = thin_wall_case(0.05, 45)
    single = [abs(optimal_cost(free, start, goal, ALPHA, BETA, h) / exact - 1)
              for h in (0.02, 0.01)]
    value, change = optimal_cost_refined(free, start, goal, ALPHA, BETA, resolution=0.02)
    assert abs(value / exact - 1) < 3e-3
    assert abs(value / exact - 1) < min(single)
    assert change > abs(value / exact - 1)


@pytest.mark.parametrize('angle', [0, 30])
def test_wall_thinner_than_a_cell_does_not_leak(angle):
    free, start, goal, exact = thin_wall_case(0.006, angle)
    h = 0.02
    field = optimal_cost_field(free, goal, ALPHA, BETA, resolution=h)
    value = field(start)
    assert K * 4.0 < 0.65 * value              # 2.0 straight through, 3.24 around
    assert exact * (1 - 1e-3) <= value <= exact * 1.04
    # no grid edge between two valid nodes leaves the free space
    gx, gy = np.meshgrid(field.x, field.y)
    nodes = np.stack([gx, gy], axis=-1)
    for a, b, both in ((nodes[:, :-1], nodes[:, 1:], field.valid[:, :-1] & field.valid[:, 1:]),
                       (nodes[:-1], nodes[1:], field.valid[:-1] & field.valid[1:])):
        lines = shapely.linestrings(np.stack([a[both], b[both]], axis=1))
        assert np.all(shapely.covered_by(lines, free))


def test_masked_nodes_hold_nan_and_valid_nodes_are_free():
    field = optimal_cost_field(PAPER_FREE, PAPER_GOAL, ALPHA, BETA, resolution=0.04)
    gx, gy = np.meshgrid(field.x, field.y)
    assert field.values.shape == (len(field.y), len(field.x))
    assert np.all(np.isnan(field.values[~field.valid]))
    assert np.all(np.isfinite(field.values[field.valid]))
    assert np.all(shapely.contains_xy(PAPER_FREE, gx[field.valid], gy[field.valid]))
    assert not np.any(field.valid & shapely.contains_xy(BLOCK, gx, gy))
    assert field.x[0] < 0 and field.x[-1] > 5 and field.y[0] < 0 and field.y[-1] > 5
    assert field.resolution == pytest.approx(0.04)


def test_queries_near_and_outside_the_free_space():
    field = optimal_cost_field(PAPER_FREE, PAPER_GOAL, ALPHA, BETA, resolution=0.02)
    on_face, below = field(np.array([[1.0, 2.35], [1.0, 2.33]]))
    # on the wall face the value continues the field from just below it
    slope = np.linalg.norm(field.gradient((1.0, 2.33)))
    assert abs(on_face - below) < 2.5 * slope * 0.02
    deep = [(2.8, 2.2), (1.0, 2.5), (-1.0, 1.0), (2.0, 7.0), (np.nan, 1.0)]
    assert np.all(np.isnan(field(deep)))
    assert np.all(np.isnan(field.gradient(deep)))
    assert isinstance(field((1.0, 1.0)), float)
    assert field.gradient((1.0, 1.0)).shape == (2,)
    assert field(np.zeros((3, 2))).shape == (3,)
    assert field.optimal_velocity(np.zeros((3, 2))).shape == (3, 2)
    assert field(np.zeros((0, 2))).shape == (0,)


def linear_field(mask_fn, resolution=0.1):
    """A hand-made field V = 3 + 2x - y on a 2 m grid, masked where mask_fn is True."""
    x = np.arange(21) * resolution
    y = np.arange(21) * resolution
    gx, gy = np.meshgrid(x, y)
    values = 3 + 2 * gx - gy
    values[mask_fn(gx, gy)] = np.nan
    # the goal is off the grid so the analytic disc never applies
    return OptimalCostField(x, y, values, goal=(50.0, 50.0), alpha=1.0, beta=1.0,
                            seed_radius=1e-3)


def test_interpolation_never_reads_masked_nodes():
    field = linear_field(lambda gx, gy: (gx > 0.95) & (gx < 1.25))
    # the masked strip holds NaN; any read of it would turn the answer into NaN
    pts = np.array([[0.5, 0.52], [0.93, 1.0], [0.97, 0.31], [1.27, 1.5], [1.24, 0.1]])
    np.testing.assert_allclose(field(pts), 3 + 2 * pts[:, 0] - pts[:, 1], rtol=1e-12)
    # the gradient is exact away from the strip and one-sided next to it
    np.testing.assert_allclose(field.gradient(pts), np.tile([2.0, -1.0], (len(pts), 1)),
                               rtol=1e-12)
    # a cell with no valid corner extrapolates from the nearest valid node when it is
    # within the default 2 h = 0.2 m (here 0.15 m), and is NaN beyond (here 0.6 m)
    assert field((1.05, 1.0)) == pytest.approx(3 + 2.1 - 1.0)
    far = linear_field(lambda gx, gy: (gx > 0.45) & (gx < 1.55))
    assert np.isnan(far((1.0, 1.0)))
    assert far((0.52, 1.0)) == pytest.approx(3 + 1.04 - 1.0)


def test_full_cells_are_bilinear():
    x = y = np.linspace(0, 1, 3)
    gx, gy = np.meshgrid(x, y)
    field = OptimalCostField(x, y, gx * gy + gx, goal=(9.0, 9.0), alpha=1, beta=1,
                             seed_radius=1e-3)
    p = np.array([[0.3, 0.7], [0.9, 0.1]])
    np.testing.assert_allclose(field(p), p[:, 0] * p[:, 1] + p[:, 0], rtol=1e-12)


def test_unreachable_component_is_nan():
    free = shapely.union_all([box(0, 0, 2, 2), box(3, 0, 5, 2)])
    field = optimal_cost_field(free, (1.0, 1.0), ALPHA, BETA, resolution=0.05)
    assert field((1.5, 1.5)) == pytest.approx(K * 0.5, rel=5e-2)
    assert np.isnan(field((4.0, 1.0)))
    with pytest.raises(ValueError, match='cannot reach'):
        optimal_cost(free, (4.0, 1.0), (1.0, 1.0), ALPHA, BETA, 0.05)


@pytest.mark.parametrize('kwargs, match', [
    (dict(goal=(2.8, 2.2)), 'goal.*not inside'),
    (dict(goal=(7.0, 1.0)), 'goal.*not inside'),
    (dict(goal=(1.0,)), 'goal'),
    (dict(goal=(1.0, 0.0005)), 'too close'),
    (dict(alpha=0.0), 'alpha'),
    (dict(beta=-1.0), 'beta'),
    (dict(alpha=np.inf), 'alpha'),
    (dict(resolution=0.0), 'resolution'),
    (dict(resolution=np.nan), 'resolution'),
    (dict(seed_radius=5.0), 'seed_radius'),
])
def test_bad_field_arguments_are_rejected(kwargs, match):
    args = dict(goal=(1.0, 1.0), alpha=ALPHA, beta=BETA, resolution=0.05)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        optimal_cost_field(PAPER_FREE, **args)


def test_bad_cost_arguments_are_rejected():
    with pytest.raises(ValueError, match='start'):
        optimal_cost(PAPER_FREE, (1.0, 1.0, 1.0), PAPER_GOAL, ALPHA, BETA, 0.05)
    with pytest.raises(ValueError, match='start.*outside'):
        optimal_cost(PAPER_FREE, (9.0, 9.0), PAPER_GOAL, ALPHA, BETA, 0.05)
    with pytest.raises(ValueError, match='shifts'):
        optimal_cost_refined(PAPER_FREE, PAPER_START, PAPER_GOAL, ALPHA, BETA, 0.05, shifts=0)
    with pytest.raises(ValueError, match='points'):
        polyline_cost(np.zeros(4), PAPER_GOAL, ALPHA, BETA)
    with pytest.raises(ValueError, match='values'):
        OptimalCostField(np.arange(3.0), np.arange(4.0), np.zeros((3, 3)), (0, 0), 1, 1, 0.1)


def test_module_has_no_ros_imports():
    source = open(optimum.__file__).read()
    assert 'rclpy' not in source and 'import ros' not in source
