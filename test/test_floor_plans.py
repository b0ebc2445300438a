"""Seeded floor plans: determinism, features, validity, the Nav2 map form."""

import numpy as np
import pytest
import shapely
from PIL import Image

from ahpf_nav_ros.core import floor_plans as fp
from ahpf_nav_ros.core import occupancy_map as om
from ahpf_nav_ros.core.workspace import Workspace

SEEDS = range(30)
KEYS = {'name', 'robot_radius', 'boundary', 'obstacles', 'waypoints', 'cost'}


@pytest.fixture(scope='module')
def plans():
    return {seed: fp.build_plan(seed) for seed in SEEDS}


def test_same_seed_same_plan_other_seed_other_plan(plans):
    assert fp.generate(3) == plans[3].workspace
    assert fp.build_plan(3).features == plans[3].features
    assert plans[3].workspace != plans[4].workspace
    assert fp.generate(5, size='small') == fp.generate(5, size='small')
    assert fp.generate(5, size='small') != plans[5].workspace


def test_every_feature_kind_appears_across_seeds(plans):
    seen = set().union(*(p.features for p in plans.values()))
    assert seen == set(fp.FEATURES)


def test_every_plan_is_a_valid_workspace_of_the_stated_kind(plans):
    for seed, plan in plans.items():
        data = plan.workspace
        assert set(data) == KEYS, seed                 # no training: the defaults apply
        ws = Workspace.from_dict(data)
        assert 4 <= len(ws.waypoints) <= 8
        assert 0.0 <= ws.robot_radius <= 0.3
        width, height = plan.size
        assert 8.0 <= width <= 25.0 and 6.0 <= height <= 15.0
        xmin, ymin, xmax, ymax = ws.boundary.bounds
        assert (xmax - xmin, ymax - ymin) == pytest.approx((width, height))
        regions = [wp.region for wp in ws.waypoints]
        for i, region in enumerate(regions):
            assert ws.free_space.contains(region)
            assert all(np.allclose(wp.size, 0.4) for wp in ws.waypoints)
            assert not any(region.intersects(other) for other in regions[i + 1:])
        if 'L_shape' in plan.features:
            assert ws.boundary.convex_hull.area > ws.boundary.area + 1.0
        # The free space kept is most of the building: no room is cut off.
        raw = ws.boundary.difference(shapely.union_all(ws.obstacles))
        assert ws.free_space.area > 0.6 * raw.area - ws.free_space.length * ws.robot_radius


def test_partition_walls_touch_the_outer_wall_and_have_the_stated_thickness(plans):
    walls = 0
    for plan in plans.values():
        ws = Workspace.from_dict(plan.workspace)
        for obstacle in ws.obstacles:
            x0, y0, x1, y1 = obstacle.bounds
            thin, long = sorted((x1 - x0, y1 - y0))
            if long >= 2.0 and thin <= 0.3 + 1e-9 and obstacle.area == pytest.approx(
                    thin * long):
                walls += 1
                assert thin >= 0.1 - 1e-9
        # at least one wall of the plan touches the outer wall
        if 'partition_wall' in plan.features:
            assert any(o.distance(ws.boundary.exterior) < 1e-9 for o in ws.obstacles)
    assert walls >= 30


def test_waypoints_near_walls_and_in_corners(plans):
    near_count = 0
    for plan in plans.values():
        ws = Workspace.from_dict(plan.workspace)
        assert plan.near_wall
        for wid in plan.near_wall:
            clearance = ws.waypoint(wid).region.distance(ws.free_space.boundary)
            assert fp.NEAR_WALL[0] - 1e-6 <= clearance <= fp.NEAR_WALL[1] + 1e-6
            near_count += 1
    assert near_count >= len(plans)


def test_touching_obstacles_touch(plans):
    for plan in plans.values():
        if 'touching_obstacles' not in plan.features:
            continue
        obstacles = Workspace.from_dict(plan.workspace).obstacles
        assert any(a.distance(b) < 1e-9 for i, a in enumerate(obstacles)
                   for b in obstacles[i + 1:])


def test_map_form_round_trip_keeps_the_free_space_within_a_cell(plans, tmp_path):
    # round pillars at robot radius 0, 0.13 m and 0.25 m
    for seed in (0, 1, 19):
        plan = plans[seed].workspace
        polygon_ws = Workspace.from_dict(plan)
        path = fp.write_map_form(plan, tmp_path, stem=f's{seed}')
        map_ws = Workspace.from_yaml(path)
        assert map_ws.waypoint_ids == polygon_ws.waypoint_ids
        assert len(map_ws.free_space.interiors) == len(polygon_ws.free_space.interiors)
        gap = shapely.hausdorff_distance(polygon_ws.free_space, map_ws.free_space,
                                         densify=0.1)
        assert gap <= fp.RESOLUTION + 1e-9, seed
        # and the map form never covers a blocked cell
        grid = om.read_map(tmp_path / f's{seed}_map.yaml')
        covered = map_ws.free_space.intersection(om.blocked_cells(grid)).area
        assert covered <= 1e-9


def test_map_form_writes_a_nav2_map(tmp_path):
    plan = fp.generate(2)
    fp.write_map_form(plan, tmp_path, stem='a')
    fp.write_map_form(plan, tmp_path, stem='b', unknown_outside=False)
    pixels_a = np.asarray(Image.open(tmp_path / 'a_map.pgm'))
    pixels_b = np.asarray(Image.open(tmp_path / 'b_map.pgm'))
    assert set(np.unique(pixels_a)) == {0, 205, 254}
    assert set(np.unique(pixels_b)) == {0, 254}
    grid = om.read_map(tmp_path / 'a_map.yaml')
    assert grid.resolution == fp.RESOLUTION
    text = (tmp_path / 'a.yaml').read_text()
    assert 'map: a_map.yaml' in text and 'training' not in text


def test_pillar_hall_is_like_the_users_map(tmp_path):
    ws = Workspace.from_yaml(fp.write_map_form(fp.pillar_hall(), tmp_path))
    assert ws.robot_radius == 0.12
    assert len(ws.free_space.interiors) == 9
    assert 30.0 <= ws.free_space.length <= 40.0


@pytest.mark.parametrize('options, key', [
    ({'seed': -1}, 'seed'), ({'seed': 1.5}, 'seed'), ({'seed': 1, 'size': 'huge'}, 'size'),
    ({'seed': 1, 'shape': 'U'}, 'shape'), ({'seed': 1, 'robot_radius': 0.5}, 'robot_radius'),
    ({'seed': 1, 'n_waypoints': 9}, 'n_waypoints'),
])
def test_bad_options_name_the_option(options, key):
    with pytest.raises(ValueError, match=f'^{key}: '):
        fp.build_plan(**options)


def test_options_are_obeyed():
    plan = fp.build_plan(7, size='small', shape='L', robot_radius=0.0, n_waypoints=4)
    assert plan.size[0] <= 11.0 and 'L_shape' in plan.features
    assert 'zero_radius' in plan.features
    assert len(plan.workspace['waypoints']) == 4
