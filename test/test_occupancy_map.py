"""Nav2 map_server maps -> free-space polygons: round trips, semantics, errors."""

import os
import runpy

import numpy as np
import pytest
import yaml
from PIL import Image
from shapely import affinity
from shapely.geometry import Point, Polygon, box

from ahpf_nav_ros.core import occupancy_map as om
from ahpf_nav_ros.core.errors import WorkspaceError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RES = 0.05


def write_yaml(path, **meta):
    """Write a map YAML with map_server defaults overridden by ``meta``."""
    data = {'image': 'map.pgm', 'mode': 'trinary', 'resolution': RES,
            'origin': [0.0, 0.0, 0.0], 'negate': 0, 'occupied_thresh': 0.65,
            'free_thresh': 0.196}
    data.update(meta)
    data = {k: v for k, v in data.items() if v is not None}
    with open(path, 'w') as stream:
        yaml.safe_dump(data, stream)
    return str(path)


def write_grid(tmp_path, pixels, name='map.pgm', **meta):
    """Save a pixel array (row 0 at the top) and its YAML; return the YAML path."""
    Image.fromarray(np.asarray(pixels, dtype=np.uint8)).save(tmp_path / name)
    return write_yaml(tmp_path / 'map.yaml', image=name, **meta)


def as_region(boundary, holes):
    return Polygon(boundary.exterior, [h.exterior for h in holes])


def room(width=40, height=30):
    """A free room of ``width`` x ``height`` cells with a one-cell occupied wall."""
    pixels = np.full((height, width), om.PIXEL_FREE, dtype=np.uint8)
    pixels[0, :] = pixels[-1, :] = pixels[:, 0] = pixels[:, -1] = om.PIXEL_OCCUPIED
    return pixels


# ---------------------------------------------------------------------- round trips


def test_round_trip_recovers_polygons_within_a_cell(tmp_path):
    boundary = Polygon([(0, 0), (5, 0), (5, 4), (2, 5), (0, 5)])
    obstacles = [box(1, 1, 2, 1.6), Polygon([(3, 2), (4, 2.5), (3.5, 3.5)]),
                 affinity.rotate(box(0.5, 3, 1.5, 4), 17)]
    shift = np.array([-3.2, 7.5])
    boundary = affinity.translate(boundary, *shift)
    obstacles = [affinity.translate(o, *shift) for o in obstacles]
    image, origin = om.rasterise_polygons(boundary, obstacles, RES, wall_thickness=0.2)
    path = om.write_map(tmp_path / 'm.yaml', image, RES, origin)
    assert os.path.basename(path) == 'm.pgm'

    got_boundary, holes = om.free_space_from_map(tmp_path / 'm.yaml', [shift + 0.5])
    truth = boundary.difference(obstacles[0]).difference(obstacles[1]).difference(obstacles[2])
    got = as_region(got_boundary, holes)
    assert got.is_valid
    assert got.area == pytest.approx(truth.area, abs=truth.length * RES / 2)
    assert got.symmetric_difference(truth).area <= truth.length * RES
    # Every hole survives, and sits where its obstacle is.
    assert len(holes) == len(obstacles)
    for obstacle in obstacles:
        nearest = min(holes, key=lambda h: h.centroid.distance(obstacle.centroid))
        assert nearest.centroid.distance(obstacle.centroid) < RES
        assert nearest.symmetric_difference(obstacle).area <= obstacle.length * RES
    # Simplification leaves straight edges, not a staircase per cell.
    assert len(got_boundary.exterior.coords) < 12


def test_axis_aligned_walls_come_back_exactly(tmp_path):
    # Edges on the cell grid: the only loss would be marching squares' corner chamfers.
    boundary = box(0, 0, 4, 3)
    obstacles = [box(1, 1, 2.5, 1.5), box(3, 2, 3.5, 2.75)]
    image, origin = om.rasterise_polygons(boundary, obstacles, RES)
    om.write_map(tmp_path / 'm.yaml', image, RES, origin)
    got_boundary, holes = om.free_space_from_map(tmp_path / 'm.yaml', [[0.5, 0.5]])
    assert got_boundary.equals(boundary)
    assert got_boundary.exterior.is_ccw
    assert sorted(h.bounds for h in holes) == sorted(o.bounds for o in obstacles)
    assert all(h.exterior.is_ccw for h in holes)


def test_yaw_rotates_the_map_about_its_origin(tmp_path):
    boundary, obstacle = box(0, 0, 3, 2), box(1, 0.5, 2, 1.5)
    image, _ = om.rasterise_polygons(boundary, [obstacle], RES, origin=(-0.5, -0.5),
                                     shape=(60, 80))
    om.write_map(tmp_path / 'm.yaml', image, RES, (1.0, 2.0, 0.5))

    def placed(poly):
        return affinity.translate(affinity.rotate(
            affinity.translate(poly, 0.5, 0.5), 0.5, origin=(0, 0), use_radians=True),
            1.0, 2.0)

    keep = np.asarray(placed(Point(0.3, 0.3)).coords)
    got_boundary, holes = om.free_space_from_map(tmp_path / 'm.yaml', keep)
    assert got_boundary.symmetric_difference(placed(boundary)).area < 1e-9
    assert len(holes) == 1
    assert holes[0].symmetric_difference(placed(obstacle)).area < 1e-9


def test_cell_centres_follow_map_server_layout(tmp_path):
    path = write_grid(tmp_path, room(4, 3), origin=[1.0, -2.0, 0.0])
    grid = om.read_map(path)
    centres = grid.cell_centres()
    # Row 0 is the top of the map: y = origin_y + (H - 0.5 - row) * resolution.
    assert centres[0, 0] == pytest.approx([1.0 + 0.5 * RES, -2.0 + 2.5 * RES])
    assert centres[2, 3] == pytest.approx([1.0 + 3.5 * RES, -2.0 + 0.5 * RES])
    rows, cols = grid.cell_of(centres.reshape(-1, 2))
    assert np.array_equal(rows.reshape(3, 4), np.indices((3, 4))[0])
    assert np.array_equal(cols.reshape(3, 4), np.indices((3, 4))[1])


# ---------------------------------------------------------------------- semantics


def test_negate_swaps_free_and_occupied(tmp_path):
    pixels = room()
    pixels[10:20, 15:25] = om.PIXEL_OCCUPIED
    plain = om.free_space_from_map(write_grid(tmp_path, pixels), [[0.2, 0.2]])
    negated = om.free_space_from_map(write_grid(tmp_path, 255 - pixels, negate=1),
                                     [[0.2, 0.2]])
    assert as_region(*negated).equals(as_region(*plain))
    assert len(plain[1]) == 1
    # Without negate the inverted image is one big obstacle around a free block.
    with pytest.raises(WorkspaceError, match='occupied cell'):
        om.free_space_from_map(write_grid(tmp_path, 255 - pixels), [[0.2, 0.2]])


def test_trinary_classification_and_thresholds(tmp_path):
    pixels = room()
    pixels[5:10, 5:10] = om.PIXEL_UNKNOWN          # p = 50/255 = 0.196...
    pixels[5:10, 20:25] = 100                      # p = 0.608: between the thresholds
    pixels[20:25, 5:10] = 60                       # p = 0.765: occupied
    path = write_grid(tmp_path, pixels)
    grid = om.read_map(path)
    assert grid.occupancy[7, 7] == om.UNKNOWN
    assert grid.occupancy[7, 22] == om.UNKNOWN
    assert grid.occupancy[22, 7] == om.OCCUPIED
    assert grid.occupancy[15, 15] == om.FREE
    # Unknown counts as occupied: all three blocks are holes.
    _, holes = om.free_space_from_map(path, [[0.8, 0.8]])
    assert len(holes) == 3

    # free_thresh 0.25 turns map_saver's unknown grey into free space.
    _, holes = om.free_space_from_map(write_grid(tmp_path, pixels, free_thresh=0.25),
                                      [[0.8, 0.8]])
    assert len(holes) == 2
    # occupied_thresh 0.5 makes grey 100 occupied (it was unknown): still a hole.
    grid = om.read_map(write_grid(tmp_path, pixels, occupied_thresh=0.5))
    assert grid.occupancy[7, 22] == om.OCCUPIED


def test_alpha_channel_follows_map_server(tmp_path):
    rgba = np.zeros((30, 40, 4), dtype=np.uint8)
    rgba[..., :3] = room()[..., None]
    rgba[..., 3] = 255
    rgba[10:20, 10:20, 3] = 0                      # white but fully transparent
    Image.fromarray(rgba, mode='RGBA').save(tmp_path / 'map.png')
    # Trinary averages opacity in: (3 * 254 + 0) / 4 -> p = 0.25, unknown.
    path = write_yaml(tmp_path / 'map.yaml', image='map.png')
    assert om.read_map(path).occupancy[15, 15] == om.UNKNOWN
    assert len(om.free_space_from_map(path, [[0.2, 0.2]])[1]) == 1
    # Scale mode: any transparency is unknown.
    grid = om.read_map(write_yaml(tmp_path / 'map.yaml', image='map.png', mode='scale',
                                  free_thresh=0.3))
    assert grid.occupancy[15, 15] == om.UNKNOWN and not grid.free[15, 15]
    assert grid.free[5, 5]


def test_scale_and_raw_modes(tmp_path):
    pixels = room()
    pixels[10:20, 10:20] = 128                     # p = 0.498
    grid = om.read_map(write_grid(tmp_path, pixels, mode='scale'))
    # Partially occupied: (0.498 - 0.196) / (0.65 - 0.196) * 100 = 67, not free.
    assert grid.occupancy[15, 15] == 67
    assert not grid.free[15, 15] and grid.free[5, 5]

    raw = np.zeros((30, 40), dtype=np.uint8)       # raw: the pixel value is the cell value
    raw[0, :] = raw[-1, :] = raw[:, 0] = raw[:, -1] = 100
    raw[10:15, 10:15] = 255
    raw[20:25, 20:25] = 50
    grid = om.read_map(write_grid(tmp_path, raw, mode='raw'))
    assert grid.occupancy[12, 12] == om.UNKNOWN
    assert grid.occupancy[22, 22] == 50 and not grid.free[22, 22]
    assert grid.occupancy[0, 0] == om.OCCUPIED and grid.free[5, 5]


def test_sixteen_bit_image(tmp_path):
    pixels = room().astype(np.uint16) * 257        # same shades on the 16-bit scale
    Image.fromarray(pixels).save(tmp_path / 'map16.png')
    with Image.open(tmp_path / 'map16.png') as img:
        assert img.mode.startswith('I')            # really read as 16-bit, not 8-bit
    path = write_yaml(tmp_path / 'map.yaml', image='map16.png')
    grid = om.read_map(path)
    assert grid.free.any() and not grid.free.all()
    assert np.array_equal(grid.free, om.read_map(write_grid(tmp_path, room())).free)


def test_specks_stay_obstacles_unless_min_area_says_otherwise(tmp_path):
    pixels = room(60, 40)
    pixels[10, 10] = om.PIXEL_OCCUPIED             # one pixel
    pixels[10, 20:22] = om.PIXEL_OCCUPIED          # two pixels
    pixels[20:24, 30:34] = om.PIXEL_OCCUPIED       # 4 x 4: a real obstacle
    pixels[5:15, 40:50] = om.PIXEL_OCCUPIED        # a block with a free speck inside
    pixels[9:11, 44:46] = om.PIXEL_FREE
    path = write_grid(tmp_path, pixels)
    # By default every blocked cell stays blocked: the lone pixels come back as their
    # own squares (Nav2's depot has 3-cell columns that the old default erased).
    boundary, holes = om.free_space_from_map(path, [[0.2, 0.2]])
    assert len(holes) == 4
    # Image row r, column c -> square [c, c + 1] x [H - r - 1, H - r] cells.
    squares = [box(10 * RES, 29 * RES, 11 * RES, 30 * RES),
               box(20 * RES, 29 * RES, 22 * RES, 30 * RES)]
    for square in squares:
        assert any(h.symmetric_difference(square).area < 1e-12 for h in holes)
    # The free speck inside the block is another component, not part of the result.
    region = as_region(boundary, holes)
    assert not region.contains(Point(45 * RES, 30 * RES))

    # min_area counts whole cells: 2.5 cells drops the one- and two-pixel specks only.
    _, holes = om.free_space_from_map(path, [[0.2, 0.2]], min_area=2.5 * RES ** 2)
    centres = sorted((round(h.centroid.x, 3), round(h.centroid.y, 3)) for h in holes)
    assert centres == [(32 * RES, (40 - 22) * RES), (45 * RES, (40 - 10) * RES)]
    _, holes = om.free_space_from_map(path, [[0.2, 0.2]], min_area=20 * RES ** 2)
    assert len(holes) == 1


def test_keeps_the_component_holding_the_points(tmp_path):
    pixels = room(60, 30)
    pixels[:, 30] = om.PIXEL_OCCUPIED              # a wall splits the room in two
    path = write_grid(tmp_path, pixels)
    left, _ = om.free_space_from_map(path, [[0.5, 0.5], [1.0, 1.0]])
    right, _ = om.free_space_from_map(path, [[2.0, 0.5]])
    assert left.bounds == pytest.approx((RES, RES, 30 * RES, 29 * RES))
    assert right.bounds == pytest.approx((31 * RES, RES, 59 * RES, 29 * RES))
    with pytest.raises(WorkspaceError, match=r'waypoints\[0\] and waypoints\[1\] lie in '
                       'different connected free regions'):
        om.free_space_from_map(path, [[0.5, 0.5], [2.0, 0.5]])
    # No points: the largest region.
    largest, _ = om.free_space_from_map(path, np.zeros((0, 2)))
    assert largest.area == pytest.approx(left.area)


def test_diagonal_touch_is_no_passage(tmp_path):
    pixels = np.full((20, 20), om.PIXEL_OCCUPIED, dtype=np.uint8)
    pixels[2:10, 2:10] = om.PIXEL_FREE
    pixels[10:18, 10:18] = om.PIXEL_FREE           # meets the first room at one corner
    path = write_grid(tmp_path, pixels)
    with pytest.raises(WorkspaceError, match='different connected free regions'):
        om.free_space_from_map(path, [[0.2, 0.7], [0.7, 0.2]])
    boundary, holes = om.free_space_from_map(path, [[0.2, 0.7]])
    assert boundary.is_valid and boundary.area == pytest.approx((8 * RES) ** 2)


def test_diagonally_touching_obstacles_stay_valid(tmp_path):
    pixels = room()
    pixels[10:15, 10:15] = om.PIXEL_OCCUPIED
    pixels[15:20, 15:20] = om.PIXEL_OCCUPIED       # touches the first block at a corner
    boundary, holes = om.free_space_from_map(write_grid(tmp_path, pixels), [[0.2, 0.2]])
    region = as_region(boundary, holes)
    assert region.is_valid
    # Occupied cells are 8-connected: one obstacle, not two.
    assert len(holes) == 1
    # The link at the saddle stays a half-cell chamfer each side, and simplifying next
    # to it may cut a corner of up to 0.75 cell; a few cells squared in all.
    # Image rows 10-14 of 30 are y = 15..20 cells, rows 15-19 are y = 10..15 cells.
    blocks = box(10 * RES, 15 * RES, 15 * RES, 20 * RES).union(
        box(15 * RES, 10 * RES, 20 * RES, 15 * RES))
    assert holes[0].symmetric_difference(blocks).area < 4 * RES ** 2


# ---------------------------------------------------------------------- errors


@pytest.mark.parametrize('meta, key, message', [
    ({'free_thresh': 1.2}, 'map.free_thresh', r'must lie in \[0, 1\]'),
    ({'occupied_thresh': -0.1}, 'map.occupied_thresh', r'must lie in \[0, 1\]'),
    ({'free_thresh': 0.7}, 'map.free_thresh', 'must be below occupied_thresh'),
    ({'free_thresh': 0.65}, 'map.free_thresh', 'must be below occupied_thresh'),
    ({'occupied_thresh': 'high'}, 'map.occupied_thresh', 'must be a number'),
    ({'resolution': 0}, 'map.resolution', 'must be a positive cell size'),
    ({'resolution': -0.05}, 'map.resolution', 'must be a positive cell size'),
    ({'resolution': '5cm'}, 'map.resolution', 'must be a number'),
    ({'origin': [0.0, 0.0]}, 'map.origin', r'must be \[x, y, yaw\]'),
    ({'origin': [0.0, float('nan'), 0.0]}, 'map.origin[1]', 'must be finite'),
    ({'negate': 2}, 'map.negate', 'must be 0 or 1'),
    ({'mode': 'ternary'}, 'map.mode', 'must be one of trinary, scale, raw'),
    ({'free_thresh': None}, 'map.free_thresh', 'required by the map_server format'),
    ({'image': None}, 'map.image', 'required'),
    ({'occupied_threshold': 0.6}, 'map.occupied_threshold', 'unknown key'),
])
def test_bad_map_fields(tmp_path, meta, key, message):
    write_grid(tmp_path, room())
    path = write_yaml(tmp_path / 'map.yaml', **meta)
    with pytest.raises(WorkspaceError, match=message) as info:
        om.free_space_from_map(path, [[0.2, 0.2]])
    assert info.value.key == key


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(WorkspaceError, match='does not exist') as info:
        om.free_space_from_map(tmp_path / 'nope.yaml', [[0.2, 0.2]])
    assert info.value.key == 'map'

    path = write_yaml(tmp_path / 'map.yaml', image='missing.pgm')
    with pytest.raises(WorkspaceError, match="image file .*missing.pgm' does not exist"):
        om.free_space_from_map(path, [[0.2, 0.2]])

    (tmp_path / 'junk.pgm').write_bytes(b'this is not an image')
    path = write_yaml(tmp_path / 'map.yaml', image='junk.pgm')
    with pytest.raises(WorkspaceError, match='cannot read image') as info:
        om.free_space_from_map(path, [[0.2, 0.2]])
    assert info.value.key == 'map.image'

    (tmp_path / 'bad.yaml').write_text('image: [unclosed\n')
    with pytest.raises(WorkspaceError, match='not valid YAML'):
        om.free_space_from_map(tmp_path / 'bad.yaml', [[0.2, 0.2]])
    (tmp_path / 'list.yaml').write_text('- 1\n- 2\n')
    with pytest.raises(WorkspaceError, match='must hold a mapping'):
        om.free_space_from_map(tmp_path / 'list.yaml', [[0.2, 0.2]])


def test_image_path_is_relative_to_the_map_file(tmp_path, monkeypatch):
    sub = tmp_path / 'maps'
    sub.mkdir()
    write_grid(sub, room())
    monkeypatch.chdir(tmp_path)                    # the image is not in the cwd
    boundary, _ = om.free_space_from_map(os.path.join('maps', 'map.yaml'), [[0.2, 0.2]])
    assert boundary.area == pytest.approx((38 * RES) * (28 * RES))


def test_points_in_occupied_unknown_or_outside_cells(tmp_path):
    pixels = room()
    pixels[10:20, 10:20] = om.PIXEL_OCCUPIED
    pixels[5:8, 30:35] = om.PIXEL_UNKNOWN
    path = write_grid(tmp_path, pixels)
    with pytest.raises(WorkspaceError, match=r'point \(0.75, 0.75\) lies in an occupied '
                       r'cell \(value 100\) at image row 14, column 15') as info:
        om.free_space_from_map(path, [[0.2, 0.2], [0.75, 0.75]])
    assert info.value.key == 'waypoints[1]'
    with pytest.raises(WorkspaceError, match='unknown cell .unknown space counts as '
                       'occupied'):
        om.free_space_from_map(path, [[1.6, 1.2]])
    with pytest.raises(WorkspaceError, match='lies outside the map image'):
        om.free_space_from_map(path, [[-0.5, 0.2]])
    with pytest.raises(WorkspaceError, match='shape'):
        om.free_space_from_map(path, [[0.2, 0.2, 0.0]])


def test_bad_options(tmp_path):
    path = write_grid(tmp_path, room())
    with pytest.raises(WorkspaceError, match='unknown option') as info:
        om.free_space_from_map(path, [[0.2, 0.2]], min_aera=0.1)
    assert info.value.key == 'map_options.min_aera'
    with pytest.raises(WorkspaceError, match='must be non-negative'):
        om.free_space_from_map(path, [[0.2, 0.2]], min_area=-1)
    with pytest.raises(WorkspaceError, match='must be a number'):
        om.free_space_from_map(path, [[0.2, 0.2]], simplify_tolerance='small')


# ---------------------------------------------------------------------- the warehouse


def test_warehouse_files_are_what_the_script_writes(tmp_path):
    main = runpy.run_path(os.path.join(ROOT, 'scripts', 'make_warehouse_map.py'))['main']
    assert main(['--out-dir', str(tmp_path)]) == 0
    for name in ('warehouse_map.pgm', 'warehouse_map.yaml', 'warehouse.yaml'):
        with open(tmp_path / name, 'rb') as new, \
                open(os.path.join(ROOT, 'config', name), 'rb') as committed:
            assert new.read() == committed.read(), f'config/{name} is stale: rerun the script'


def test_warehouse_map_round_trips_its_racks():
    script = runpy.run_path(os.path.join(ROOT, 'scripts', 'make_warehouse_map.py'))
    path = os.path.join(ROOT, 'config', 'warehouse_map.yaml')
    centres = [w[1] for w in script['WAYPOINTS']]
    boundary, holes = om.free_space_from_map(path, centres)
    assert boundary.equals(Polygon(script['BOUNDARY']))
    got = np.array(sorted(h.bounds for h in holes))
    assert got == pytest.approx(np.array(sorted(r.bounds for r in script['racks']())))


def test_warehouse_workspace_loads():
    workspace = pytest.importorskip('ahpf_nav_ros.core.workspace')
    ws = workspace.Workspace.from_yaml(os.path.join(ROOT, 'config', 'warehouse.yaml'))
    assert len(ws.waypoints) >= 6
    assert len(ws.obstacles) == 6
    assert ws.free_space.is_valid and len(ws.free_space.interiors) == 6
    centres = np.array([wp.center for wp in ws.waypoints])
    assert np.all(ws.contains(centres))
    for wp in ws.waypoints:
        assert ws.free_space.contains(wp.region)
    # The racks leave aisles: a point in the middle of a rack is not free.
    assert not ws.contains([5.0, 3.7])
    # Boundary length sets the basis size (one function per panel_length of boundary).
    assert ws.free_space.length < 180.0
    assert ws.free_space.length / ws.training_config.panel_length < 450


# ---------------------------------------------------------------------- never on a blocked cell


def covered(region, grid):
    """Area (m^2) of ``region`` on cells the map does not mark free."""
    return region.intersection(om.blocked_cells(grid)).area


def test_blocked_cells_and_blocked_at(tmp_path):
    pixels = room(8, 6)
    pixels[2, 3] = om.PIXEL_UNKNOWN
    grid = om.read_map(write_grid(tmp_path, pixels, origin=[1.0, 2.0, 0.0]))
    blocked = om.blocked_cells(grid)
    # the one-cell wall ring, the unknown cell and a one-cell frame off the image
    assert blocked.area == pytest.approx((10 * 8 - 6 * 4 + 1) * RES ** 2)
    unknown = box(1.0 + 3 * RES, 2.0 + 3 * RES, 1.0 + 4 * RES, 2.0 + 4 * RES)
    assert unknown.difference(blocked).area == pytest.approx(0.0, abs=1e-12)
    points = np.array([[1.0 + 3.5 * RES, 2.0 + 3.5 * RES],   # the unknown cell
                       [1.0 + 1.5 * RES, 2.0 + 1.5 * RES],   # free
                       [1.0 + 0.5 * RES, 2.0 + 1.5 * RES],   # wall
                       [0.99, 2.1]])                         # off the image
    assert grid.blocked_at(points).tolist() == [True, False, True, True]
    test = om.disc_overlap_test(blocked, 0.0)
    assert test(points).tolist() == [True, False, True, True]
    # a disc of 0.6 cell at a free cell centre one cell from the wall reaches it
    assert om.disc_overlap_test(blocked, 0.6 * RES)(points[1:2]).tolist() == [True]
    assert om.disc_overlap_test(blocked, 0.4 * RES)(points[1:2]).tolist() == [False]


@pytest.mark.parametrize('tolerance', [None, 0.0, 2 * RES])
def test_free_polygon_covers_no_blocked_cell_on_diagonals_and_curves(tmp_path, tolerance):
    # Rotated blocks, a circle and a diagonal wall: marching squares' chamfers and the
    # simplifier's straight edges both used to reach into blocked cells.
    boundary = Polygon([(0, 0), (6, 0), (6, 4), (3, 5), (0, 4)])
    obstacles = [affinity.rotate(box(1, 1, 2.2, 1.6), 23), Point(4, 2.5).buffer(0.4),
                 affinity.rotate(box(0.5, 2.8, 2.5, 3.0), -31), Point(3.0, 1.0).buffer(0.04)]
    image, origin = om.rasterise_polygons(boundary, obstacles, RES, wall_thickness=0.2)
    path = om.write_map(tmp_path / 'm.yaml', image, RES, origin)
    grid = om.read_map(tmp_path / 'm.yaml')
    got_boundary, holes = om.free_space_from_grid(grid, [[0.3, 0.3]],
                                                  simplify_tolerance=tolerance)
    region = as_region(got_boundary, holes)
    assert region.is_valid
    assert covered(region, grid) <= 1e-9
    # ... and it is still the map: every obstacle a hole, little area lost
    assert len(holes) == 4
    free_area = grid.free.sum() * RES ** 2
    assert region.area > free_area - region.length * RES
    assert os.path.basename(path) == 'm.pgm'


def depot_path():
    from ahpf_nav_ros.core.map_suite import depot_map_path
    return depot_map_path()


@pytest.mark.parametrize('radius', [0.0, 0.25])
def test_depot_free_space_covers_no_blocked_cell(radius):
    from ahpf_nav_ros.core.map_suite import DEPOT_WAYPOINTS
    from ahpf_nav_ros.core.workspace import Workspace

    path = depot_path()
    grid = om.read_map(path)
    boundary, holes = om.free_space_from_grid(grid, DEPOT_WAYPOINTS)
    region = as_region(boundary, holes)
    assert covered(region, grid) <= 1e-9
    ws = Workspace.from_dict({'robot_radius': radius, 'map': path, 'waypoints': [
        {'id': k, 'center': list(c), 'size': [0.4, 0.4]} for k, c in enumerate(DEPOT_WAYPOINTS)]})
    assert covered(ws.free_space, grid) <= 1e-9
    # The depot's columns are 3-cell specks (image rows 45-46, columns 332-333): they
    # stay obstacles.
    column = grid.cell_centres()[45, 333]
    assert grid.blocked_at(column[None]).tolist() == [True]
    assert not region.contains(Point(column))
    # Cutting the pieces out costs little: within 0.5 % of the unclipped area.
    assert region.area > 0.995 * 436.9


@pytest.mark.parametrize('radius', [0.0, 0.22])
def test_warehouse_free_space_covers_no_blocked_cell(radius):
    from ahpf_nav_ros.core.workspace import Workspace

    script = runpy.run_path(os.path.join(ROOT, 'scripts', 'make_warehouse_map.py'))
    path = os.path.join(ROOT, 'config', 'warehouse_map.yaml')
    grid = om.read_map(path)
    ws = Workspace.from_dict({'robot_radius': radius, 'map': path, 'waypoints': [
        {'id': w[0], 'center': list(w[1]), 'size': [0.4, 0.4]} for w in script['WAYPOINTS']]})
    assert covered(ws.free_space, grid) <= 1e-9


@pytest.mark.parametrize('seed', [0, 7, 1, 19])      # robot radius 0, 0, 0.13, 0.25 m
def test_generated_map_free_space_covers_no_blocked_cell(tmp_path, seed):
    from ahpf_nav_ros.core import floor_plans
    from ahpf_nav_ros.core.workspace import Workspace

    plan = floor_plans.generate(seed)
    path = floor_plans.write_map_form(plan, tmp_path, stem='p')
    grid = om.read_map(tmp_path / 'p_map.yaml')
    boundary, holes = om.free_space_from_grid(grid, [w['center'] for w in plan['waypoints']])
    assert covered(as_region(boundary, holes), grid) <= 1e-9
    ws = Workspace.from_yaml(path)
    assert ws.robot_radius == plan['robot_radius']
    assert covered(ws.free_space, grid) <= 1e-9
