"""core/margin_bound.py: the flux bound and the basis' attainable margin."""

import numpy as np
import pytest

from ahpf_nav_ros.core.basis import boundary_panels
from ahpf_nav_ros.core.margin_bound import attainable_margin, flux_bound
from ahpf_nav_ros.core.safety import BoundarySample, constraint_points


def test_flux_bound_of_a_disc_is_its_closed_form():
    # a disc of radius R, goal at distance a from its centre: oint ds / r^2 is
    # 2 pi R / (R^2 - a^2), so the bound is (R^2 - a^2) / R
    t = np.linspace(0.0, 2.0 * np.pi, 257)[:-1]
    panels = boundary_panels([np.stack([2.0 * np.cos(t), 2.0 * np.sin(t)], axis=1)], 0.1)
    assert flux_bound(panels, [0.0, 0.0]) == pytest.approx(2.0, rel=1e-3)
    assert flux_bound(panels, [1.0, 0.0]) == pytest.approx(1.5, rel=1e-3)
    assert flux_bound(panels, [1.9, 0.0]) == pytest.approx(0.195, rel=1e-2)


def test_the_basis_reaches_between_the_trained_margin_and_the_flux_bound(
        paper_workspace, paper_config, paper_basis, paper_initial):
    panels, basis = paper_basis
    sample = BoundarySample.on(basis, *constraint_points(panels, paper_config))
    for wp in paper_workspace.waypoints:
        goal = np.asarray(wp.center, dtype=float)
        policy, _ = paper_initial[wp.id]
        trained = sample.margins(goal[None], policy.weights(goal[None])).min()
        res = attainable_margin(sample, goal)
        assert not res['at_bound']
        # no weights beat the LP's optimum, and its weights meet it at every point
        assert res['margin'] >= trained - 1e-7
        reached = sample.margins(goal[None], res['weights'][None]).min()
        assert reached == pytest.approx(res['margin'], abs=1e-6)
        # the flux identity holds on the whole boundary; the points only sample it
        assert res['margin'] <= flux_bound(panels, goal) * 1.01
        assert res['dual'].sum() == pytest.approx(1.0) and np.all(res['dual'] >= -1e-12)


def two_rooms():
    """8 m x 4 m, a 0.15 m wall at x = 4 with a 1 m door at its top; goal room left."""
    from ahpf_nav_ros.core.workspace import Workspace

    return Workspace.from_dict({
        'name': 'two-rooms', 'robot_radius': 0.2,
        'boundary': [[0, 0], [8.15, 0], [8.15, 4], [0, 4]],
        'obstacles': [[[4, 0], [4.15, 0], [4.15, 3], [4, 3]]],
        'waypoints': [{'id': 1, 'center': [2.0, 2.0], 'size': [0.4, 0.4]}]})


@pytest.mark.parametrize('extra', [{'source_layers': 2, 'wall_doublets': False},
                                   {'wall_doublets': True}])
def test_a_dipole_layer_lifts_the_margin_a_thin_wall_capped(extra):
    from dataclasses import replace

    from ahpf_nav_ros.core.basis import build_basis

    ws = two_rooms()
    goal = np.array([2.0, 2.0])
    out = {}
    for case, settings in (('sources', {'wall_doublets': False}), ('dipoles', extra)):
        config = replace(ws.training_config, **settings)
        panels, basis = build_basis(ws, config)
        sample = BoundarySample.on(basis, *constraint_points(panels, config))
        res = attainable_margin(sample, goal)
        heaviest = sample.points[np.argmax(res['dual'])]
        out[case] = res['margin'] / flux_bound(panels, goal), heaviest
    # sources alone: capped by rows in the far room, at two thirds of the flux bound
    assert out['sources'][0] < 0.75 and out['sources'][1][0] > 4.0
    # a second layer or doublets: most of the bound, capped next to the goal
    assert out['dipoles'][0] > out['sources'][0] + 0.15 and out['dipoles'][1][0] < 4.0
