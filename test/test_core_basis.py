"""Harmonic basis: closed forms against quadrature and finite differences, harmonicity,
and the compiled field kernel against the numpy reference.

References used here are independent of ``basis.py``: ``scipy.integrate.quad`` of the
definition ``phi = (1/L) int_0^L ln ||p - q(s)|| ds`` and of its gradient
``(1/L) int_0^L (p - q(s)) / ||p - q(s)||^2 ds``, central differences, and the 5-point
Laplacian.
"""

import numpy as np
import pytest
import shapely
from scipy.integrate import quad

from ahpf_nav_ros.core.basis import HarmonicBasis, Panels, boundary_panels
from ahpf_nav_ros.core.policy import FatasPolicy, RbfGoalFeatures


def random_panels(rng, count=6):
    angles = rng.uniform(0, 2 * np.pi, count)
    tangents = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    starts = rng.uniform(-1.0, 1.0, (count, 2))
    lengths = rng.uniform(0.1, 0.5, count)
    return Panels(starts, tangents, normals, lengths)


def distance_to_panels(points, panels):
    """Distance of each point to the nearest panel segment, shape (N,)."""
    rel = points[:, None, :] - panels.starts[None]
    s = np.clip(np.einsum('nkd,kd->nk', rel, panels.tangents), 0, panels.lengths[None])
    closest = panels.starts[None] + s[..., None] * panels.tangents[None]
    return np.min(np.linalg.norm(points[:, None, :] - closest, axis=2), axis=1)


def points_away(rng, panels, count, low, high=3.0, box=2.5):
    """Random points whose distance to every panel lies in [low, high]."""
    out = []
    while len(out) < count:
        p = rng.uniform(-box, box, (4 * count, 2))
        d = distance_to_panels(p, panels)
        out.extend(p[(d >= low) & (d <= high)])
    return np.array(out[:count])


def quad_potential(point, start, tangent, length):
    def integrand(s):
        return np.log(np.hypot(*(point - start - s * tangent)))

    x = float(np.dot(point - start, tangent))
    brk = [min(max(x, 0.0), length)]
    value, _ = quad(integrand, 0.0, length, points=brk, epsabs=1e-14, epsrel=1e-13,
                    limit=200)
    return value / length


def quad_gradient(point, start, tangent, length):
    x = float(np.dot(point - start, tangent))
    brk = [min(max(x, 0.0), length)]
    out = np.empty(2)
    for d in range(2):
        def integrand(s, d=d):
            rel = point - start - s * tangent
            return rel[d] / np.dot(rel, rel)

        out[d], _ = quad(integrand, 0.0, length, points=brk, epsabs=1e-14, epsrel=1e-13,
                         limit=200)
    return out / length


def central_gradient(fun, points, h):
    """Central-difference gradient of ``fun: (N, 2) -> (N, K)``, shape (N, K, 2)."""
    cols = []
    for d in range(2):
        e = np.zeros(2)
        e[d] = h
        cols.append((fun(points + e) - fun(points - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def laplacian_and_scale(fun, points, h):
    """5-point Laplacian of ``fun`` and the Frobenius norm of its finite-difference Hessian.

    The Hessian norm is the natural scale: a harmonic function's ``f_xx`` and ``f_yy``
    cancel, and either may vanish where the cross derivative does not.
    """
    f0 = fun(points)
    ex, ey = np.array([h, 0.0]), np.array([0.0, h])
    fxx = (fun(points + ex) + fun(points - ex) - 2 * f0) / h ** 2
    fyy = (fun(points + ey) + fun(points - ey) - 2 * f0) / h ** 2
    fxy = (fun(points + ex + ey) - fun(points + ex - ey) - fun(points - ex + ey)
           + fun(points - ex - ey)) / (4 * h ** 2)
    return fxx + fyy, np.sqrt(fxx ** 2 + fyy ** 2 + 2 * fxy ** 2)


@pytest.fixture(scope='module')
def panel_basis():
    return HarmonicBasis('panel', random_panels(np.random.default_rng(11)))


@pytest.fixture(scope='module')
def point_basis():
    return HarmonicBasis('point', random_panels(np.random.default_rng(12)))


# ---------------------------------------------------------------- panel sources

def test_panel_potential_matches_quadrature(panel_basis):
    rng = np.random.default_rng(1)
    src = panel_basis.sources
    # far, near (1 mm) and on the panel's own line beyond its ends
    far = points_away(rng, src, 30, 0.05)
    near = points_away(rng, src, 10, 1e-3, 5e-3)
    pts = np.concatenate([far, near])
    line = src.starts[0] + np.outer([-0.3, 1.7], src.lengths[0] * src.tangents[0])
    pts = np.concatenate([pts, line])
    phi = panel_basis.potential(pts)
    for i, p in enumerate(pts):
        for k in range(len(src)):
            ref = quad_potential(p, src.starts[k], src.tangents[k], src.lengths[k])
            assert phi[i, k] == pytest.approx(ref, abs=1e-10)


def test_panel_gradient_matches_quadrature(panel_basis):
    rng = np.random.default_rng(2)
    src = panel_basis.sources
    far = points_away(rng, src, 30, 0.05)
    near = points_away(rng, src, 10, 1e-3, 5e-3)
    pts = np.concatenate([far, near])
    grad = panel_basis.gradient(pts)
    for i, p in enumerate(pts):
        for k in range(len(src)):
            ref = quad_gradient(p, src.starts[k], src.tangents[k], src.lengths[k])
            np.testing.assert_allclose(grad[i, k], ref, rtol=1e-8,
                                       atol=1e-9 * np.linalg.norm(ref))


def test_panel_gradient_matches_finite_differences_of_potential(panel_basis):
    rng = np.random.default_rng(3)
    pts = points_away(rng, panel_basis.sources, 200, 0.02)
    grad = panel_basis.gradient(pts)
    fd = central_gradient(panel_basis.potential, pts, 1e-6)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7)


def test_panel_potential_is_harmonic_away_from_panels(panel_basis):
    rng = np.random.default_rng(4)
    pts = points_away(rng, panel_basis.sources, 300, 0.1)
    lap, scale = laplacian_and_scale(panel_basis.potential, pts, 1e-3)
    assert np.all(np.abs(lap) <= 1e-3 * scale + 1e-8)
    # the criterion is not vacuous: adding |p|^2 / 2 (Laplacian 2) must fail it everywhere

    def bumped(p):
        return panel_basis.potential(p) + 0.5 * np.sum(p * p, axis=1)[:, None]

    lap, scale = laplacian_and_scale(bumped, pts, 1e-3)
    assert np.all(np.abs(lap) > 1e-3 * scale + 1e-8)
    np.testing.assert_allclose(lap, 2.0, atol=1e-3)


def test_panel_gradient_has_no_branch_cut_off_the_panel():
    """gy is continuous across the panel's line outside the panel and jumps by 2 pi / L
    across the panel itself (source strength 1/L per unit length)."""
    length = 0.4
    basis = HarmonicBasis('panel', Panels(np.array([[0.3, -0.2]]), np.array([[0.6, 0.8]]),
                                          np.array([[-0.8, 0.6]]), np.array([length])))
    src = basis.sources
    eps = 1e-9
    for frac in (-2.0, -0.1, 0.05, 0.5, 0.95, 1.1, 3.0):
        on_line = src.starts[0] + frac * length * src.tangents[0]
        above = basis.gradient(on_line + eps * src.normals[0])[0, 0]
        below = basis.gradient(on_line - eps * src.normals[0])[0, 0]
        jump = np.dot(above - below, src.normals[0])
        expected = 2 * np.pi / length if 0 < frac < 1 else 0.0
        assert jump == pytest.approx(expected, abs=1e-6)
        assert np.dot(above - below, src.tangents[0]) == pytest.approx(0.0, abs=1e-6)


# ---------------------------------------------------------------- point sources

def test_point_potential_and_gradient_are_log_distance(point_basis):
    rng = np.random.default_rng(5)
    centres = point_basis.sources.midpoints
    pts = rng.uniform(-2.5, 2.5, (100, 2))
    rel = pts[:, None, :] - centres[None]
    d2 = np.sum(rel ** 2, axis=2)
    np.testing.assert_allclose(point_basis.potential(pts), np.log(np.sqrt(d2)), rtol=1e-12,
                               atol=1e-13)
    np.testing.assert_allclose(point_basis.gradient(pts), rel / d2[..., None], rtol=1e-12)


def test_point_gradient_matches_finite_differences(point_basis):
    rng = np.random.default_rng(6)
    centres = point_basis.sources.midpoints
    pts = rng.uniform(-2.5, 2.5, (400, 2))
    pts = pts[np.min(np.linalg.norm(pts[:, None] - centres[None], axis=2), axis=1) > 0.02]
    fd = central_gradient(point_basis.potential, pts, 1e-6)
    np.testing.assert_allclose(point_basis.gradient(pts), fd, rtol=1e-6, atol=1e-7)


def test_point_potential_is_harmonic(point_basis):
    rng = np.random.default_rng(7)
    centres = point_basis.sources.midpoints
    pts = rng.uniform(-2.5, 2.5, (600, 2))
    pts = pts[np.min(np.linalg.norm(pts[:, None] - centres[None], axis=2), axis=1) > 0.1]
    lap, scale = laplacian_and_scale(point_basis.potential, pts, 1e-3)
    assert len(pts) > 300
    assert np.all(np.abs(lap) <= 1e-3 * scale + 1e-8)


# ---------------------------------------------------------------- geometry

def test_boundary_panels_split_edges_evenly_with_inward_normals(paper_workspace):
    panels = boundary_panels(paper_workspace.rings(), 0.25)
    assert np.all(panels.lengths <= 0.25 + 1e-12)
    # every ring is covered exactly: total panel length equals the perimeter
    free = paper_workspace.free_space
    perimeter = free.exterior.length + sum(r.length for r in free.interiors)
    assert panels.lengths.sum() == pytest.approx(perimeter, rel=1e-12)
    # a point just off each panel midpoint along the normal is free, just behind it is not
    mids = panels.midpoints
    assert np.all(paper_workspace.contains(mids + 1e-6 * panels.normals))
    assert not np.any(paper_workspace.contains(mids - 1e-6 * panels.normals))


def test_sources_sit_outside_the_free_space(paper_workspace, paper_basis):
    from ahpf_nav_ros.core.basis import SOURCE_CLEARANCE, adaptive_panels

    panels, basis = paper_basis
    config = paper_workspace.training_config
    src = basis.sources
    samples = np.concatenate([src.sample(np.linspace(0, 1, 11))[0], src.midpoints])
    assert not np.any(paper_workspace.contains(samples))
    # each source copy is its panel pushed out by its own offset, at most
    # panel_offset * panel_length, and trimmed at both ends
    again, offsets = adaptive_panels(paper_workspace.free_space, paper_workspace.rings(),
                                     config)
    np.testing.assert_allclose(again.midpoints, panels.midpoints, atol=1e-12)
    assert np.all(offsets <= config.panel_offset * config.panel_length + 1e-12)
    assert np.all(panels.lengths <= offsets / config.panel_offset * (1 + 1e-9))
    np.testing.assert_allclose(src.midpoints, panels.midpoints - offsets[:, None] * panels.normals,
                               atol=1e-12)
    cut = np.minimum(config.panel_end_trim * offsets, panels.lengths / 4)
    np.testing.assert_allclose(src.lengths, panels.lengths - 2 * cut, atol=1e-12)
    # and clear of the free space by at least SOURCE_CLEARANCE of that offset
    mids = shapely.points(src.midpoints)
    dist = shapely.distance(paper_workspace.free_space, mids)
    assert np.all(dist >= SOURCE_CLEARANCE * offsets - 1e-9)
    # the 0.4 m thick inflated wall holds sources at most 0.25 x 0.4 m deep; elsewhere
    # the full offset is used
    assert np.min(offsets) < config.panel_offset * config.panel_length
    assert np.max(offsets) == pytest.approx(config.panel_offset * config.panel_length)


# ---------------------------------------------------------------- compiled field kernel

def random_policy(paper_workspace, basis, seed):
    rng = np.random.default_rng(seed)
    wp = paper_workspace.waypoints[0]
    features = RbfGoalFeatures.for_region(wp, 3, 0.6)
    W_free = rng.normal(0.0, 0.05, (len(features), len(basis)))
    W_free[:, rng.choice(len(basis), 10, replace=False)] = 0.0   # kernel skips w == 0
    return FatasPolicy.from_free_weights(basis, features, W_free), wp


@pytest.mark.parametrize('kind', ['panel', 'point'])
def test_compiled_field_matches_numpy_reference(paper_workspace, paper_basis, kind):
    panels, panel_basis = paper_basis
    basis = panel_basis if kind == 'panel' else HarmonicBasis.from_panels(
        panels, 0.1, 0.05, kind='point')
    policy, wp = random_policy(paper_workspace, basis, seed=8)
    rng = np.random.default_rng(9)
    lo, hi = np.array(paper_workspace.bounds[:2]), np.array(paper_workspace.bounds[2:])
    pts = rng.uniform(lo, hi, (3000, 2))
    pts = pts[paper_workspace.contains(pts)]
    near, _ = panels.sample(np.linspace(0, 1, 5))
    pts = np.concatenate([pts, near + 1e-3 * np.repeat(panels.normals, 5, axis=0), near])
    goal = wp.center + np.array([0.05, -0.03])
    fast = policy.velocity(pts, goal)
    ref = policy.velocity_reference(pts, goal)
    assert np.all(np.isfinite(fast))
    scale = np.abs(ref).max()
    np.testing.assert_allclose(fast, ref, rtol=1e-10, atol=1e-12 * scale)
    # one goal per point
    goals = rng.uniform(wp.lower, wp.upper, (len(pts), 2))
    np.testing.assert_allclose(policy.velocity(pts, goals),
                               policy.velocity_reference(pts, goals), rtol=1e-10,
                               atol=1e-12 * scale)
    # a single point gives shape (2,)
    single = policy.velocity(pts[0], goal)
    assert single.shape == (2,)
    np.testing.assert_array_equal(single, fast[0])


def test_field_is_goal_term_when_weights_vanish(paper_workspace, paper_basis):
    _, basis = paper_basis
    wp = paper_workspace.waypoints[1]
    features = RbfGoalFeatures.for_region(wp)
    policy = FatasPolicy.from_free_weights(basis, features,
                                           np.zeros((len(features), len(basis))))
    pts = np.random.default_rng(10).uniform(0.1, 4.9, (200, 2))
    np.testing.assert_allclose(policy.velocity(pts, wp.center), -(pts - wp.center),
                               rtol=0, atol=1e-15)


def test_goal_column_must_be_fixed(paper_basis):
    _, basis = paper_basis
    features = RbfGoalFeatures(np.zeros((1, 2)), 1.0)
    W = np.zeros((2, len(basis) + 1))
    with pytest.raises(ValueError, match='goal column'):
        FatasPolicy(basis, features, W)
    W[0, 0] = 1.0
    with pytest.raises(ValueError, match='shape'):
        FatasPolicy(basis, features, W[:, :-1])


def test_a_second_source_layer_sits_at_half_the_offset(paper_workspace, paper_config):
    from dataclasses import replace

    from ahpf_nav_ros.core.basis import build_basis

    panels, one = build_basis(paper_workspace, paper_config)
    panels2, two = build_basis(paper_workspace, replace(paper_config, source_layers=2))
    k = len(panels)
    assert len(panels2) == k and two.n_sources == 2 * k and one.n_sources == k
    first = two.sources.midpoints[:k] - panels.midpoints
    second = two.sources.midpoints[k:] - panels.midpoints
    depth1 = -np.einsum('kd,kd->k', first, panels.normals)
    depth2 = -np.einsum('kd,kd->k', second, panels.normals)
    assert np.allclose(two.sources.midpoints[:k], one.sources.midpoints)
    assert np.all(depth1 > 0) and np.allclose(depth2, depth1 / 2)


def test_wall_doublets_sit_on_the_sources_of_thin_obstacles_only(
        paper_workspace, paper_config):
    from dataclasses import replace

    from ahpf_nav_ros.core.basis import (DOUBLET_REACH, build_basis, hole_centres,
                                         obstacle_thickness)

    panels, plain = build_basis(paper_workspace, replace(paper_config, wall_doublets=False))
    config = replace(paper_config, wall_doublets=True, circulation=True)
    panels2, basis = build_basis(paper_workspace, config)
    assert len(panels2) == len(panels) and basis.n_sources == plain.n_sources
    holes = hole_centres(paper_workspace.free_space)
    np.testing.assert_allclose(basis.vortices[:len(holes)], holes)
    doublets = basis.vortices[len(holes):]
    thin = obstacle_thickness(paper_workspace.free_space, panels, DOUBLET_REACH) < DOUBLET_REACH
    # the wall and the block are thin, the outer walls (nothing behind them) are not
    assert 0 < thin.sum() < len(panels)
    np.testing.assert_allclose(doublets, plain.sources.starts[thin])
    assert not np.any(paper_workspace.contains(doublets))
    # with a second source layer the doublets stay on the first layer's starts
    _, both = build_basis(paper_workspace, replace(config, source_layers=2))
    np.testing.assert_allclose(both.vortices, basis.vortices)
    assert both.n_sources == 2 * plain.n_sources
