"""Closed-form straight-segment cost against quadrature and the free-space optimum."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from ahpf_nav_ros.core.path_cost import (
    free_space_cost, free_space_integral_xy, polyline_cost, segment_cost,
    segment_integral_xy)


def quadrature_cost(a, b, goal, alpha, beta):
    """``2 sqrt(alpha beta) int r ds`` by adaptive quadrature (the reference)."""
    a, b, goal = (np.asarray(v, dtype=float) for v in (a, b, goal))
    length = np.linalg.norm(b - a)

    def r(s):
        return np.linalg.norm(a + s * (b - a) - goal) * length

    # The integrand has a kink where the segment passes closest to the goal.
    e = b - a
    s_star = np.clip(np.dot(goal - a, e) / max(np.dot(e, e), 1e-300), 0.0, 1.0)
    points = [s_star] if 0.0 < s_star < 1.0 else None
    val, _ = quad(r, 0.0, 1.0, points=points, epsabs=0.0, epsrel=1e-13, limit=200)
    return 2.0 * math.sqrt(alpha * beta) * val


def test_matches_quadrature_on_random_segments():
    rng = np.random.default_rng(1)
    a = rng.uniform(-4.0, 4.0, (300, 2))
    b = rng.uniform(-4.0, 4.0, (300, 2))
    goal = np.array([0.4, -0.7])
    got = segment_cost(a, b, goal, 0.5, 0.5)
    assert got.shape == (300,)
    ref = np.array([quadrature_cost(a[i], b[i], goal, 0.5, 0.5) for i in range(300)])
    np.testing.assert_allclose(got, ref, rtol=1e-11)


def test_weights_scale_as_two_sqrt_alpha_beta():
    a, b, goal = [1.0, 2.0], [3.0, -1.0], [0.0, 0.0]
    base = segment_cost(a, b, goal, 1.0, 0.25)  # 2 sqrt(alpha beta) = 1
    assert segment_cost(a, b, goal, 2.0, 0.5) == pytest.approx(2.0 * base, rel=1e-14)
    assert segment_cost(a, b, goal, 0.0, 3.0) == 0.0


def test_scalar_version_agrees_with_vectorised():
    rng = np.random.default_rng(2)
    a = rng.uniform(-3.0, 3.0, (200, 2))
    b = a + rng.normal(scale=0.3, size=(200, 2))
    goal = np.array([0.1, 0.2])
    vec = segment_cost(a, b, goal, 0.25, 1.0)  # weight 1: cost == integral
    scal = [segment_integral_xy(*a[i], *b[i], *goal) for i in range(200)]
    np.testing.assert_allclose(scal, vec, rtol=1e-14, atol=0.0)


@pytest.mark.parametrize('a, b, integral', [
    ([-1.0, 0.0], [1.0, 0.0], 1.0),     # through the goal: two triangles of area 1/2
    ([1.0, 0.0], [3.0, 0.0], 4.0),      # on the goal's line, away from it: int_1^3 u du
    ([3.0, 0.0], [1.0, 0.0], 4.0),      # the same, travelled toward the goal
    ([0.0, -2.0], [0.0, 1.0], 2.5),     # along the y axis through the goal: 2 + 1/2
    ([0.0, 0.0], [0.0, 2.0], 2.0),      # starting at the goal
])
def test_segments_on_a_line_through_the_goal(a, b, integral):
    # h = 0 exactly: the naive formula divides 0 by 0 here.
    got = segment_cost(a, b, [0.0, 0.0], 0.5, 0.5)
    assert np.isfinite(got)
    assert got == pytest.approx(integral, rel=1e-14)
    assert segment_integral_xy(*a, *b, 0.0, 0.0) == pytest.approx(integral, rel=1e-14)


def test_nearly_through_the_goal_is_continuous():
    for h in (1e-4, 1e-8, 1e-150, 1e-300, 5e-324):
        got = segment_cost([-1.0, h], [1.0, h], [0.0, 0.0], 0.5, 0.5)
        assert np.isfinite(got)
        # F(1) - F(-1) evaluated directly; its second term underflows to 0 for tiny h.
        tail = h * h * math.asinh(1.0 / h) if h > 1e-150 else 0.0
        assert got == pytest.approx(math.sqrt(1.0 + h * h) + tail, rel=1e-14)
        assert segment_integral_xy(-1.0, h, 1.0, h, 0.0, 0.0) == pytest.approx(
            float(got), rel=1e-14)


def test_zero_length_segments_cost_nothing():
    pts = np.array([[1.0, 1.0], [0.0, 0.0], [2.5, -1.0]])
    got = segment_cost(pts, pts, [0.0, 0.0], 0.5, 0.5)
    np.testing.assert_array_equal(got, 0.0)
    assert segment_integral_xy(0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == 0.0


def test_short_segment_far_from_the_goal_keeps_its_digits():
    # F(u2) - F(u1) in the naive form loses all digits here (u^2 ~ 1e4, difference 1e-7).
    a = np.array([100.0, 30.0])
    b = a + np.array([1e-9, -2e-9])
    goal = np.array([0.0, 0.0])
    mid = 0.5 * (a + b)
    approx = np.linalg.norm(b - a) * np.linalg.norm(mid - goal)  # midpoint rule, O(L^3)
    assert segment_cost(a, b, goal, 0.25, 1.0) == pytest.approx(approx, rel=1e-12)


@pytest.mark.parametrize('alpha, beta', [(0.5, 0.5), (2.0, 0.3), (1.0, 4.0)])
def test_segment_ending_at_goal_costs_v_star(alpha, beta):
    rng = np.random.default_rng(3)
    goal = np.array([4.0, 4.0])
    starts = goal + rng.normal(scale=2.0, size=(50, 2))
    r = np.linalg.norm(starts - goal, axis=1)
    got = segment_cost(starts, goal, goal, alpha, beta)
    np.testing.assert_allclose(got, math.sqrt(alpha * beta) * r**2, rtol=1e-14)
    np.testing.assert_allclose(free_space_cost(starts, goal, goal, alpha, beta),
                               math.sqrt(alpha * beta) * r**2, rtol=1e-14)


def test_paper_free_space_example():
    # In free space V* = sqrt(alpha beta) r^2: a 3 m move with alpha = beta = 0.5 costs 4.5.
    assert segment_cost([1.0, 1.0], [4.0, 1.0], [4.0, 1.0], 0.5, 0.5) == pytest.approx(4.5)


def test_polyline_cost_sums_segments_and_is_reversible():
    rng = np.random.default_rng(4)
    pts = rng.uniform(0.0, 5.0, (12, 2))
    goal = np.array([2.0, 3.0])
    total = polyline_cost(pts, goal, 0.5, 0.5)
    assert isinstance(total, float)
    parts = sum(float(segment_cost(pts[i], pts[i + 1], goal, 0.5, 0.5)) for i in range(11))
    assert total == pytest.approx(parts, rel=1e-14)
    # int r ds does not depend on the direction of travel.
    assert polyline_cost(pts[::-1], goal, 0.5, 0.5) == pytest.approx(total, rel=1e-13)
    assert polyline_cost(pts[:1], goal, 0.5, 0.5) == 0.0


def test_refined_polyline_approaches_the_curve_integral():
    # A quarter circle of radius 2 about the goal: int r ds = 2 * pi.
    theta = np.linspace(0.0, np.pi / 2, 2001)
    pts = 2.0 * np.column_stack([np.cos(theta), np.sin(theta)])
    assert polyline_cost(pts, [0.0, 0.0], 0.5, 0.5) == pytest.approx(2.0 * np.pi, rel=1e-6)


def test_free_space_cost_is_a_lower_bound():
    rng = np.random.default_rng(5)
    goal = np.array([0.5, 0.5])
    a = rng.uniform(-3.0, 3.0, (400, 2))
    b = rng.uniform(-3.0, 3.0, (400, 2))
    lower = free_space_cost(a, b, goal, 0.5, 0.5)
    assert np.all(lower <= segment_cost(a, b, goal, 0.5, 0.5) * (1 + 1e-13))
    # ... of bent paths as well, and for the path through the goal it is attained.
    mids = rng.uniform(-3.0, 3.0, (400, 2))
    bent = segment_cost(a, mids, goal, 0.5, 0.5) + segment_cost(mids, b, goal, 0.5, 0.5)
    assert np.all(lower <= bent * (1 + 1e-13))
    via_goal = segment_cost(a, goal, goal, 0.5, 0.5) + segment_cost(goal, b, goal, 0.5, 0.5)
    assert np.all(lower <= via_goal * (1 + 1e-13))
    scal = [free_space_integral_xy(*a[i], *b[i], *goal) for i in range(400)]
    np.testing.assert_allclose(scal, lower, rtol=1e-13)


def test_free_space_cost_is_attained_by_the_optimal_curve():
    # In w = z^2 / 2 the optimum is a straight line; map it back and integrate.
    za = complex(2.0, 0.5)
    zb = complex(0.3, 1.8)                 # angle between them < 90 degrees
    wa, wb = za * za / 2, zb * zb / 2
    w = wa + (wb - wa) * np.linspace(0.0, 1.0, 4001)
    z = np.sqrt(2 * w)                     # principal branch is continuous here
    pts = np.column_stack([z.real, z.imag])
    curve = polyline_cost(pts, [0.0, 0.0], 0.5, 0.5)
    exact = float(free_space_cost([za.real, za.imag], [zb.real, zb.imag], [0.0, 0.0], 0.5, 0.5))
    assert exact == pytest.approx(abs(wb - wa), rel=1e-14)
    assert curve == pytest.approx(exact, rel=1e-6)
    assert exact < float(segment_cost(pts[0], pts[-1], [0.0, 0.0], 0.5, 0.5))


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match='alpha'):
        segment_cost([0, 0], [1, 0], [0, 0], -1.0, 0.5)
    with pytest.raises(ValueError, match='beta'):
        polyline_cost([[0, 0], [1, 0]], [0, 0], 0.5, float('nan'))
    with pytest.raises(ValueError, match='goal'):
        segment_cost([0, 0], [1, 0], [[0, 0]], 0.5, 0.5)
    with pytest.raises(ValueError, match='points'):
        polyline_cost(np.zeros((0, 2)), [0, 0], 0.5, 0.5)
