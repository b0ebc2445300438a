"""Workspace files: every rejection rule with its message, inflation and contains()."""

import copy
import os

import numpy as np
import pytest
import shapely
import yaml
from shapely.geometry import Point, Polygon

from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.errors import WorkspaceError
from ahpf_nav_ros.core.workspace import Workspace

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAPER_YAML = os.path.join(REPO, 'config', 'paper_workspace.yaml')

WALL = [[0.0, 2.35], [1.9, 2.35], [1.9, 2.65], [0.0, 2.65]]
BLOCK = [[2.4, 1.6], [3.2, 1.6], [3.2, 2.9], [2.4, 2.9]]


def paper_dict():
    return {
        'name': 'paper_synthetic',
        'robot_radius': 0.0,
        'boundary': [[0, 0], [5, 0], [5, 5], [0, 5]],
        'obstacles': [copy.deepcopy(WALL), copy.deepcopy(BLOCK)],
        'waypoints': [{'id': 1, 'center': [4.0, 1.0], 'size': [0.4, 0.4]},
                      {'id': 2, 'center': [1.0, 1.0], 'size': [0.4, 0.4]},
                      {'id': 3, 'center': [1.0, 4.0], 'size': [0.4, 0.4]},
                      {'id': 4, 'center': [4.0, 4.0], 'size': [0.4, 0.4]}],
        'cost': {'alpha': 0.5, 'beta': 0.5},
        'training': {},
    }


def load(tmp_path, data, text=None):
    path = tmp_path / 'ws.yaml'
    path.write_text(text if text is not None else yaml.safe_dump(data))
    return Workspace.from_yaml(path)


def edited(**changes):
    data = paper_dict()
    for key, value in changes.items():
        data[key] = value
    return data


def with_waypoint(index, **fields):
    data = paper_dict()
    data['waypoints'][index].update(fields)
    return data


def rejected(tmp_path, data, match, text=None):
    with pytest.raises(WorkspaceError, match=match) as info:
        load(tmp_path, data, text)
    return info.value


# ---------------------------------------------------------------- the file itself

def test_paper_file_loads_and_matches_the_dict(tmp_path):
    ws = Workspace.from_yaml(PAPER_YAML)
    assert ws.name == 'paper_synthetic'
    assert ws.waypoint_ids == [1, 2, 3, 4]
    assert (ws.alpha, ws.beta, ws.robot_radius) == (0.5, 0.5, 0.0)
    assert ws.training_config == TrainingConfig()
    assert load(tmp_path, paper_dict()).content_hash() == ws.content_hash()
    # to_dict / from_dict round trip
    again = Workspace.from_dict(ws.to_dict())
    assert again.content_hash() == ws.content_hash()
    assert again.free_space.equals(ws.free_space)


def test_missing_file_and_invalid_yaml(tmp_path):
    with pytest.raises(WorkspaceError, match='^file: cannot read'):
        Workspace.from_yaml(tmp_path / 'nope.yaml')
    rejected(tmp_path, None, '^file: .* is not valid YAML', text='boundary: [[0, 0], [1,')
    rejected(tmp_path, None, '^file: the top level must be a mapping', text='- 1\n- 2\n')


# ---------------------------------------------------------------- polygons

def test_self_intersecting_boundary(tmp_path):
    bowtie = [[0, 0], [4, 4], [4, 0], [0, 6]]
    err = rejected(tmp_path, edited(boundary=bowtie), r'^boundary: polygon is invalid: '
                   r'Self-intersection.*\(self-intersecting or repeated edges\)')
    assert err.key == 'boundary'


def test_self_intersecting_obstacle(tmp_path):
    data = paper_dict()
    data['obstacles'][1] = [[2.4, 1.6], [3.2, 2.9], [3.2, 1.6], [2.4, 2.5]]
    rejected(tmp_path, data, r'^obstacles\[1\]: polygon is invalid: Self-intersection')


def test_symmetric_bowtie_is_reported_as_self_intersecting(tmp_path):
    """Two lobes of 6.25 m^2 each: the polygon crosses itself, it is not degenerate.

    Its signed (shoelace) area is zero, so a zero-area test done before the validity
    test gives the wrong reason.
    """
    bowtie = [[0, 0], [5, 5], [5, 0], [0, 5]]
    rejected(tmp_path, edited(boundary=bowtie), r'^boundary: .*self-intersect')


def test_degenerate_polygons(tmp_path):
    rejected(tmp_path, edited(boundary=[[0, 0], [2, 0], [5, 0]]),
             r'^boundary: polygon is degenerate \(zero area\)')
    data = paper_dict()
    data['obstacles'][0] = [[1, 1], [1, 1], [1, 1]]
    rejected(tmp_path, data, r'^obstacles\[0\]: polygon is degenerate')
    rejected(tmp_path, edited(boundary=[[0, 0], [5, 0]]),
             r'^boundary: a polygon needs at least 3 vertices, got 2')
    rejected(tmp_path, edited(boundary=[[0, 0], [5, 0], [5]]),
             r'^boundary\[2\]: must be a pair \[x, y\] of numbers')
    rejected(tmp_path, edited(boundary='square'), r'^boundary: must be a list of \[x, y\]')


def test_obstacle_outside_the_boundary(tmp_path):
    data = paper_dict()
    data['obstacles'].append([[6, 6], [7, 6], [7, 7]])
    rejected(tmp_path, data, r'^obstacles\[2\]: lies entirely outside the boundary')


def test_missing_boundary_and_map_with_boundary(tmp_path):
    data = paper_dict()
    del data['boundary']
    rejected(tmp_path, data, r'^boundary: required \(or give map: FILE.yaml\)')
    data = paper_dict()
    data['map'] = os.path.join(REPO, 'config', 'warehouse_map.yaml')
    rejected(tmp_path, data, '^map: give either map or boundary/obstacles, not both')
    data = paper_dict()
    del data['boundary'], data['obstacles']
    data['map'] = os.path.join(REPO, 'config', 'warehouse_map.yaml')
    data['obstacles'] = []
    rejected(tmp_path, data, '^map: give either map or boundary/obstacles, not both')
    rejected(tmp_path, edited(map_options={'threshold': 0.5}),
             '^map_options: only valid together with map')


# ---------------------------------------------------------------- waypoints

def test_waypoint_region_outside_the_free_space(tmp_path):
    # crosses the outer boundary
    rejected(tmp_path, with_waypoint(0, center=[4.9, 1.0]),
             r'^waypoints\[0\]: region of waypoint 1 is not fully inside the free space')
    # overlaps the central block
    rejected(tmp_path, with_waypoint(3, center=[3.3, 2.0]),
             r'^waypoints\[3\]: region of waypoint 4 is not fully inside')
    # entirely inside the wall
    rejected(tmp_path, with_waypoint(1, center=[1.0, 2.5], size=[0.2, 0.2]),
             r'^waypoints\[1\]: region of waypoint 2 is not fully inside')


def test_waypoint_region_outside_the_inflated_free_space(tmp_path):
    # 0.1 m from the wall: inside the raw free space, not after inflation by 0.15
    data = with_waypoint(1, center=[1.0, 2.05])
    assert load(tmp_path, data).waypoint(2).center.tolist() == [1.0, 2.05]
    data['robot_radius'] = 0.15
    rejected(tmp_path, data, r'^waypoints\[1\]: region of waypoint 2 is not fully inside the '
             r'free space \(after inflation by 0\.15 m: robot_radius=0\.15, corner_radius=0\.05, '
             r'inflation=round\)')
    # and near the outer boundary
    data = with_waypoint(0, center=[4.7, 1.0])
    load(tmp_path, data)
    data['robot_radius'] = 0.1
    rejected(tmp_path, data, r'^waypoints\[0\]: .*robot_radius=0\.1,')


def test_overlapping_regions(tmp_path):
    rejected(tmp_path, with_waypoint(1, center=[3.7, 1.2]),
             r'^waypoints\[1\]: region of waypoint 2 overlaps the region of waypoint 1')
    # touching edges count as overlapping too
    rejected(tmp_path, with_waypoint(1, center=[3.6, 1.0]),
             r'^waypoints\[1\]: region of waypoint 2 overlaps the region of waypoint 1')


def test_duplicate_ids(tmp_path):
    rejected(tmp_path, with_waypoint(2, id=1), r'^waypoints\[2\]\.id: duplicate id 1')


def test_disconnected_waypoints(tmp_path):
    data = paper_dict()
    data['obstacles'][0] = [[0.0, 2.35], [5.0, 2.35], [5.0, 2.65], [0.0, 2.65]]
    data.update(inflation='mitre', corner_radius=0.0)
    rejected(tmp_path, data, '^waypoints: the waypoints lie in different connected parts '
             'of the free space; no path joins them')
    # the same wall with only the waypoints below it is fine, the upper part is dropped
    data['waypoints'] = data['waypoints'][:2]
    ws = load(tmp_path, data)
    assert ws.free_space.bounds[3] == pytest.approx(2.35)
    assert not ws.contains([4.0, 4.0])


def test_waypoint_structure(tmp_path):
    rejected(tmp_path, edited(waypoints=[]), '^waypoints: required: a non-empty list')
    data = paper_dict()
    del data['waypoints']
    rejected(tmp_path, data, '^waypoints: required')
    rejected(tmp_path, edited(waypoints=[[4.0, 1.0]]),
             r'^waypoints\[0\]: must be a mapping \{id, center, size\}')
    data = paper_dict()
    del data['waypoints'][0]['size']
    rejected(tmp_path, data, r'^waypoints\[0\]\.size: required')
    rejected(tmp_path, with_waypoint(0, size=[0.4, 0.0]),
             r'^waypoints\[0\]\.size: both sides must be positive')
    rejected(tmp_path, with_waypoint(0, size=[0.4, -0.1]),
             r'^waypoints\[0\]\.size: both sides must be positive')


# ---------------------------------------------------------------- unknown keys

def test_unknown_top_level_key(tmp_path):
    data = paper_dict()
    data['boundry'] = data['boundary']
    err = rejected(tmp_path, data, r'^boundry: unknown key \(known: name, robot_radius, '
                   r'inflation, corner_radius, boundary, obstacles, map')
    assert err.key == 'boundry'


def test_unknown_waypoint_key(tmp_path):
    rejected(tmp_path, with_waypoint(2, radius=0.2),
             r'^waypoints\[2\]\.radius: unknown key \(known: id, center, size\)')


def test_unknown_training_key(tmp_path):
    rejected(tmp_path, edited(training={'panel_lenght': 0.2}),
             r"^training\.panel_lenght: unknown key \(known: \[.*'panel_length'")


def test_unknown_cost_key(tmp_path):
    rejected(tmp_path, edited(cost={'alpha': 0.5, 'beta': 0.5, 'gamma': 1.0}),
             r'^cost\.gamma: unknown key \(known: alpha, beta\)')


# ---------------------------------------------------------------- types and ranges

@pytest.mark.parametrize('data,match', [
    (edited(robot_radius='0.1'), r'^robot_radius: must be a number, got str'),
    (edited(robot_radius=True), r'^robot_radius: must be a number, got bool'),
    (edited(robot_radius=-0.1), r'^robot_radius: must be non-negative'),
    (edited(robot_radius=float('nan')), r'^robot_radius: must be finite'),
    (edited(name=''), r'^name: must be a non-empty string'),
    (edited(name=5), r'^name: must be a non-empty string'),
    (edited(boundary=[[0, 0], [5, 'x'], [5, 5], [0, 5]]),
     r'^boundary\[1\]\[1\]: must be a number, got str'),
    (edited(obstacles={'wall': WALL}), r'^obstacles: must be a list of polygons'),
    (with_waypoint(0, id=True), r'^waypoints\[0\]\.id: must be an integer'),
    (with_waypoint(0, id='1'), r'^waypoints\[0\]\.id: must be an integer'),
    (with_waypoint(0, id=1.0), r'^waypoints\[0\]\.id: must be an integer'),
    (with_waypoint(0, center=['4', 1.0]), r'^waypoints\[0\]\.center\[0\]: must be a number'),
    (with_waypoint(0, center=[4.0, False]),
     r'^waypoints\[0\]\.center\[1\]: must be a number, got bool'),
    (with_waypoint(0, center=4.0), r'^waypoints\[0\]\.center: must be a pair'),
    (with_waypoint(0, size=[0.4, 0.4, 0.4]), r'^waypoints\[0\]\.size: must be a pair'),
    (edited(cost=[0.5, 0.5]), r'^cost: must be a mapping'),
    (edited(cost={'alpha': '0.5'}), r'^cost\.alpha: must be a number, got str'),
    (edited(training=[1]), r'^training: must be a mapping, got list'),
    (edited(training={'panel_length': '0.25'}), r'^training\.panel_length: must be a number'),
    (edited(training={'panel_length': True}), r'^training\.panel_length: must be a number'),
    (edited(training={'rbf_grid': 3.0}), r'^training\.rbf_grid: must be an integer'),
    (edited(training={'iterations': False}), r'^training\.iterations: must be an integer'),
    (edited(training={'method': 1}), r'^training\.method: must be a string'),
])
def test_wrong_types(tmp_path, data, match):
    rejected(tmp_path, data, match)


@pytest.mark.parametrize('key', ['alpha', 'beta'])
@pytest.mark.parametrize('value', [0, 0.0, -0.5])
def test_non_positive_cost_weights(tmp_path, key, value):
    cost = {'alpha': 0.5, 'beta': 0.5, key: value}
    rejected(tmp_path, edited(cost=cost), rf'^cost\.{key}: must be positive, got')


@pytest.mark.parametrize('training,match', [
    ({'method': 'adam'}, r"^training\.method: must be one of \('qp', 'pgd', 'initial'\)"),
    ({'basis_kind': 'dipole'}, r'^training\.basis_kind: must be one of'),
    ({'qp_solver': 'cvxpy'}, r'^training\.qp_solver: must be one of'),
    ({'panel_length': 0}, r'^training\.panel_length: must be positive'),
    ({'safety_margin': -0.1}, r'^training\.safety_margin: must be positive'),
    ({'rbf_overlap': 1.0}, r'^training\.rbf_overlap: must lie in \(0, 1\)'),
    ({'rbf_overlap': 0.0}, r'^training\.rbf_overlap: must lie in \(0, 1\)'),
    ({'damping': 0.0}, r'^training\.damping: must lie in'),
    ({'convergence_tolerance': 1.0},
     r'^training\.convergence_tolerance: must lie in \[0, 1\)'),
    ({'convergence_tolerance': -0.01}, r'^training\.convergence_tolerance: must lie in'),
    ({'panel_end_trim': 1.0}, r'^training\.panel_end_trim: must lie in \[0, 1\)'),
    ({'source_layers': 3}, r'^training\.source_layers: must be 1 or 2'),
    ({'source_layers': True}, r'^training\.source_layers: must be an integer'),
    ({'ridge': -1e-6}, r'^training\.ridge: must be non-negative'),
    ({'rbf_grid': 0}, r'^training\.rbf_grid: must be at least 1'),
    ({'safety_points_per_panel': 1}, r'^training\.safety_points_per_panel: must be at least'),
])
def test_training_ranges(tmp_path, training, match):
    rejected(tmp_path, edited(training=training), match)


def test_training_overrides_are_applied(tmp_path):
    ws = load(tmp_path, edited(training={'panel_length': 1, 'rbf_grid': 4, 'damping': 1.0,
                                         'method': 'initial'}))
    cfg = ws.training_config
    got = (cfg.panel_length, cfg.rbf_grid, cfg.damping, cfg.method)
    assert got == (1.0, 4, 1.0, 'initial')
    assert isinstance(cfg.panel_length, float)


def test_damping_above_one_is_rejected(tmp_path):
    """``W <- (1 - eta) W + eta W_new`` stays safe only as a convex combination,
    ``eta`` in (0, 1]; 1.5 extrapolates past ``W_new``."""
    rejected(tmp_path, edited(training={'damping': 1.5}), r'^training\.damping: must lie in')


# ---------------------------------------------------------------- positive cases

def test_obstacle_touching_the_boundary_merges_into_the_outer_ring(tmp_path):
    ws = load(tmp_path, edited(inflation='mitre', corner_radius=0.0))
    free = ws.free_space
    assert isinstance(free, Polygon) and free.is_valid
    # the wall touches the left edge: it becomes part of the exterior, only the block
    # remains a hole
    assert len(free.interiors) == 1
    assert Polygon(free.interiors[0]).equals(Polygon(BLOCK))
    assert free.area == pytest.approx(25.0 - 1.9 * 0.3 - 0.8 * 1.3, abs=1e-12)
    assert not ws.contains([0.5, 2.5]) and not ws.contains([2.8, 2.0])
    assert ws.contains([0.5, 2.3]) and ws.contains([0.5, 2.7])
    # exterior counter-clockwise, hole clockwise: free space on the left of travel
    assert free.exterior.is_ccw and not free.interiors[0].is_ccw
    assert ws.bounds == (0.0, 0.0, 5.0, 5.0)


@pytest.mark.parametrize('radius', [0.05, 0.1, 0.2])
def test_inflation_by_robot_radius(tmp_path, radius):
    ws = load(tmp_path, edited(robot_radius=radius, inflation='mitre'))
    raw = load(tmp_path, edited(inflation='mitre', corner_radius=0.0))
    free = ws.free_space
    r = radius
    # the outer square shrinks by r, the wall and the block grow by r (mitred: square
    # corners stay square)
    assert ws.bounds == pytest.approx((r, r, 5 - r, 5 - r), abs=1e-12)
    inner = (5 - 2 * r) ** 2
    wall = (1.9 + r - r) * (0.3 + 2 * r)          # clipped by the shrunk left edge
    block = (0.8 + 2 * r) * (1.3 + 2 * r)
    assert free.area == pytest.approx(inner - wall - block, abs=1e-9)
    assert free.area < raw.free_space.area
    # every free point keeps at least r from each raw obstacle and from the raw boundary
    rng = np.random.default_rng(int(radius * 100))
    pts = rng.uniform(0, 5, (4000, 2))
    inside = pts[ws.contains(pts)]
    assert len(inside) > 2000
    cloud = shapely.points(inside)
    for obstacle in ws.obstacles:
        assert np.min(shapely.distance(obstacle, cloud)) >= r - 1e-9
    assert np.min(shapely.distance(ws.boundary.exterior, cloud)) >= r - 1e-9
    # and the free-space boundary lies at distance r from the raw geometry (mitred
    # corners at most r sqrt(2))
    raw_blocked = shapely.union_all([ws.boundary.exterior] + ws.obstacles)
    ring_pts = shapely.points(np.asarray(free.exterior.coords))
    dist = shapely.distance(raw_blocked, ring_pts)
    assert np.all(dist >= r - 1e-9) and np.all(dist <= r * np.sqrt(2) + 1e-9)
    # the raw geometry is unchanged
    assert ws.boundary.equals(raw.boundary)
    assert all(a.equals(b) for a, b in zip(ws.obstacles, raw.obstacles))


def turning_angles(ring):
    """Exterior turning angle at every vertex of a closed ring, radians, shape (V,)."""
    xy = np.asarray(ring.coords)[:-1]
    a = np.roll(xy, 1, axis=0) - xy
    b = np.roll(xy, -1, axis=0) - xy
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = np.einsum('vd,vd->v', a, b)
    return np.pi - np.abs(np.arctan2(cross, dot))


def test_round_inflation_is_conservative_close_and_has_no_sharp_corners(tmp_path):
    from ahpf_nav_ros.core.workspace import ROUND_SEGMENTS

    r = 0.2
    ws = load(tmp_path, edited(robot_radius=r, inflation='round'))
    assert ws.inflation == 'round'
    free = ws.free_space
    # conservative: every free point keeps r from the raw obstacles and boundary
    raw_blocked = shapely.union_all([ws.boundary.exterior] + ws.obstacles)
    ring_pts = shapely.points(np.concatenate(
        [np.asarray(free.exterior.coords)] + [np.asarray(i.coords) for i in free.interiors]))
    dist = shapely.distance(raw_blocked, ring_pts)
    assert np.all(dist >= r - 1e-9)
    # close: within the circumscribed polygon's excess of the exact Minkowski offset
    excess = r * (1 / np.cos(np.pi / (4 * ROUND_SEGMENTS)) - 1)
    assert np.all(dist <= r + excess + 1e-9)
    exact = ws.boundary.buffer(-r, quad_segs=256).difference(
        shapely.union_all(ws.obstacles).buffer(r, quad_segs=256))
    assert free.difference(exact).area < 1e-9
    assert exact.difference(free).area < free.length * excess
    # the corners of the grown obstacles turn by at most 90 / ROUND_SEGMENTS degrees
    for hole in free.interiors:
        assert np.max(turning_angles(hole)) <= np.pi / (2 * ROUND_SEGMENTS) + 1e-9
    # the mitred default has sharp 90-degree corners there
    mitred = load(tmp_path, edited(robot_radius=r, inflation='mitre'))
    assert max(np.max(turning_angles(h)) for h in mitred.free_space.interiors) == \
        pytest.approx(np.pi / 2)


def test_inflation_and_corner_radius_are_recorded_and_hashed(tmp_path):
    rounded = load(tmp_path, edited(robot_radius=0.1))
    assert rounded.to_dict()['inflation'] == 'round'
    assert rounded.to_dict()['corner_radius'] == 0.05
    explicit = load(tmp_path, edited(robot_radius=0.1, inflation='round', corner_radius=0.05))
    assert explicit.content_hash() == rounded.content_hash()
    mitred = load(tmp_path, edited(robot_radius=0.1, inflation='mitre'))
    assert mitred.to_dict()['inflation'] == 'mitre'
    assert rounded.content_hash() != mitred.content_hash()
    wider = load(tmp_path, edited(robot_radius=0.1, corner_radius=0.2))
    assert wider.content_hash() != rounded.content_hash()
    assert wider.free_space.area < rounded.free_space.area
    again = Workspace.from_dict(rounded.to_dict())
    assert again.free_space.equals(rounded.free_space)
    rejected(tmp_path, edited(inflation='chamfer'), r"^inflation: must be one of \('mitre', "
             r"'round'\), got 'chamfer'")


def test_too_large_robot_radius(tmp_path):
    rejected(tmp_path, edited(robot_radius=3.0), '^robot_radius: no free space is left')


def test_contains_matches_shapely(tmp_path):
    ws = Workspace.from_yaml(PAPER_YAML)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.5, 5.5, (5000, 2))
    # points exactly on edges and corners: the free space is open
    edge = np.array([[0.0, 1.0], [5.0, 5.0], [2.4, 2.0], [1.9, 2.5], [1.0, 2.35], [0, 0]])
    pts = np.concatenate([pts, edge])
    expected = np.array([ws.free_space.contains(Point(p)) for p in pts])
    got = ws.contains(pts)
    assert got.dtype == bool and got.shape == (len(pts),)
    np.testing.assert_array_equal(got, expected)
    assert not got[-len(edge):].any()
    assert 0.5 < expected.mean() < 0.8
    # single points give a Python bool
    assert ws.contains([1.0, 1.0]) is True
    assert ws.contains(np.array([2.8, 2.0])) is False
    with pytest.raises(ValueError, match='shape'):
        ws.contains(np.zeros((3, 3)))


def test_waypoint_lookup():
    ws = Workspace.from_yaml(PAPER_YAML)
    assert ws.waypoint_for([4.0, 1.0]) == 1
    assert ws.waypoint_for([0.8, 0.8]) == 2            # the closed region includes corners
    assert ws.waypoint_for([1.0, 3.79]) is None
    assert ws.waypoint_for([np.nan, 1.0]) is None
    assert ws.waypoint(3).center.tolist() == [1.0, 4.0]
    with pytest.raises(KeyError, match='no waypoint with id 9'):
        ws.waypoint(9)


@pytest.mark.parametrize('key, value, message', [
    ('cost', 0, r'^cost: must be a mapping'),
    ('obstacles', '', r'^obstacles: must be a list'),
    ('training', [], r'^training: must be a mapping'),
])
def test_falsy_values_of_the_wrong_type_are_refused(tmp_path, key, value, message):
    rejected(tmp_path, edited(**{key: value}), message)


def test_default_rounds_corners_even_for_a_point_robot(tmp_path):
    ws = load(tmp_path, edited(robot_radius=0.0))
    assert (ws.inflation, ws.corner_radius) == ('round', 0.05)
    raw_blocked = shapely.union_all([ws.boundary.exterior] + ws.obstacles)
    free = ws.free_space
    ring_pts = shapely.points(np.concatenate(
        [np.asarray(free.exterior.coords)] + [np.asarray(i.coords) for i in free.interiors]))
    assert np.min(shapely.distance(raw_blocked, ring_pts)) >= 0.05 - 1e-9
    for hole in free.interiors:
        assert np.max(turning_angles(hole)) < np.pi / 4
    # corner_radius: 0 with round inflation leaves a point robot's free space unchanged
    sharp = load(tmp_path, edited(robot_radius=0.0, corner_radius=0.0))
    assert sharp.free_space.area > free.area
    rejected(tmp_path, edited(corner_radius=-0.1), r'^corner_radius: must be non-negative')
