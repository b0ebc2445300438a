"""Nav2 ``map_server`` occupancy maps in, free-space polygons with holes out.

A map is a YAML file next to an image (PGM or PNG)::

    image: warehouse_map.pgm      # relative to the YAML file
    mode: trinary                 # optional: trinary (default), scale or raw
    resolution: 0.05              # metres per cell
    origin: [-1.0, -1.0, 0.0]     # pose of the lower-left cell corner: x, y (m), yaw (rad)
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196

Cells are classified as ``map_server`` does: with ``shade`` the mean of the colour
channels in ``[0, 1]`` (in trinary mode an alpha channel, as opacity, is averaged in),
the occupancy is ``p = 1 - shade`` (``shade`` when ``negate``); a cell is occupied if
``p > occupied_thresh``, free if ``p < free_thresh`` and unknown otherwise. Unknown
cells count as occupied: the robot must not plan through space nobody has seen. A
non-zero origin yaw rotates the map about its origin, as in ``nav_msgs/OccupancyGrid``.

The free cells are turned into rings by marching squares on the free indicator at
level 0.5 (scikit-image), which puts walls on cell edges and diagonal walls on
sub-cell diagonals; the half-cell chamfers it cuts at right-angle corners are squared
off again, and the rings are simplified by 0.75 cell (shapely), so walls at any angle
come out as a few straight edges. Only the connected free region that holds the
waypoints is kept; the result is the *raw* free space, before the disk robot is
accounted for (``workspace.py`` shrinks the boundary and grows the holes by the robot
radius).

**The free space never covers a blocked cell.** Marching squares cuts an eighth of a
cell off every convex corner of an obstacle, and simplification moves edges by up to
its tolerance either way: on Nav2's depot map the polygon used to cover 1.07 m^2 of
occupied cells (0.48 m^2 unsimplified), and speck removal erased its 3-cell columns.
Now every piece of the simplified polygon that lies on a blocked cell is cut out
along with the convex hull of it and the edge it hangs on (the edge becomes a short
chain through the deepest blocked corners), then the result is simplified once more
and cut again; the check is against the exact union of the blocked cells' squares
(:func:`blocked_cells`). Edges on cell edges (every axis-aligned wall) do not move.
Occupied specks are obstacles like any other: only an explicit ``min_area`` fills small
ones in, the one deliberate exception.

:func:`rasterise_polygons` and :func:`write_map` do the reverse (polygons to a map
file); the warehouse example and the round-trip tests use them.
"""

import math
import os
from dataclasses import dataclass

import numpy as np
import shapely
import yaml
from shapely import affinity
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from ahpf_nav_ros.core.errors import WorkspaceError

#: Keys map_server reads; anything else in a map file is most likely a typo.
MAP_KEYS = ('image', 'mode', 'resolution', 'origin', 'negate', 'occupied_thresh',
            'free_thresh')
_REQUIRED_KEYS = ('image', 'resolution', 'origin', 'negate', 'occupied_thresh',
                  'free_thresh')
MODES = ('trinary', 'scale', 'raw')

#: OccupancyGrid cell values (nav_msgs convention).
FREE = 0
OCCUPIED = 100
UNKNOWN = -1

#: Default speck size: 0, every occupied or unknown cell stays an obstacle. The old
#: default (3 cells^2) erased the 3-cell columns of Nav2's depot map.
DEFAULT_MIN_AREA_CELLS = 0.0
#: Default simplification tolerance, in cells. Marching squares turns an edge at a
#: shallow angle into a staircase of half-cell steps whose normals swing by 45 degrees;
#: 0.75 cell straightened them on the test maps (0.5 did not), and keeps the result
#: within about a cell of the contour, itself within half a cell of the true edge.
DEFAULT_SIMPLIFY_CELLS = 0.75

#: Overlap (cells^2) below which a piece of free polygon over a blocked cell is read as
#: floating-point noise of edges that lie on cell edges (it is ~1e-12 when it is noise).
_OVERLAP_NOISE_CELLS2 = 1e-9

#: Pixel values map_saver writes (trinary): free, occupied, unknown.
PIXEL_FREE = 254
PIXEL_OCCUPIED = 0
PIXEL_UNKNOWN = 205


@dataclass(frozen=True)
class OccupancyMap:
    """A map_server map, classified.

    Attributes
    ----------
    occupancy : ndarray of int8, shape (H, W)
        Cell values as map_server would publish them (0 free, 100 occupied, -1 unknown,
        1..99 partially occupied in ``scale`` / ``raw`` mode), in *image* order: row 0
        is the top of the map (largest y), unlike ``nav_msgs/OccupancyGrid.data``.
    free : ndarray of bool, shape (H, W)
        Cells the robot may occupy (occupancy below ``free_thresh``), image order.
    resolution : float
        Cell side, metres.
    origin : tuple of float
        ``(x, y, yaw)``: map-frame pose of the lower-left corner of the lower-left
        cell, metres and radians.
    path : str
        The map YAML file.
    """

    occupancy: np.ndarray
    free: np.ndarray
    resolution: float
    origin: tuple
    path: str = ''

    @property
    def shape(self):
        """``(H, W)`` in cells."""
        return self.free.shape

    def cell_centres(self):
        """Map-frame centres of all cells.

        Returns
        -------
        xy : ndarray, shape (H, W, 2)
            Metres; ``xy[row, col]`` is the centre of image cell ``(row, col)``.
        """
        rows, cols = np.indices(self.shape, dtype=float)
        return self._to_world(cols + 0.5, self.shape[0] - 0.5 - rows)

    def _to_world(self, u, v):
        # (u, v) are lower-left-corner-relative coordinates in cells.
        x0, y0, yaw = self.origin
        lx, ly = u * self.resolution, v * self.resolution
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([x0 + c * lx - s * ly, y0 + s * lx + c * ly], axis=-1)

    def cell_of(self, points):
        """Image cell ``(row, col)`` holding each point.

        Parameters
        ----------
        points : ndarray, shape (N, 2)
            Map-frame positions, metres.

        Returns
        -------
        rows, cols : ndarray of int, shape (N,)
            May lie outside the image; check against :attr:`shape`.
        """
        x0, y0, yaw = self.origin
        dx, dy = points[:, 0] - x0, points[:, 1] - y0
        c, s = math.cos(yaw), math.sin(yaw)
        u = (c * dx + s * dy) / self.resolution
        v = (-s * dx + c * dy) / self.resolution
        cols = np.floor(u).astype(int)
        rows = self.shape[0] - 1 - np.floor(v).astype(int)
        return rows, cols

    def blocked_at(self, points):
        """Whether each point lies in a cell that is not free, or outside the image.

        Parameters
        ----------
        points : array_like, shape (N, 2)
            Map-frame positions, metres.

        Returns
        -------
        ndarray of bool, shape (N,)
            True for occupied, unknown (and, in scale / raw mode, partially occupied)
            cells and for points off the image.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        rows, cols = self.cell_of(pts)
        height, width = self.shape
        inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
        out = np.ones(len(pts), dtype=bool)
        out[inside] = ~self.free[rows[inside], cols[inside]]
        return out


# ---------------------------------------------------------------------- reading


def _number(value, key):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WorkspaceError(key, f'must be a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise WorkspaceError(key, f'must be finite, got {value}')
    return value


def _read_yaml(path):
    if not os.path.isfile(path):
        raise WorkspaceError('map', f'map file {path!r} does not exist')
    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except OSError as exc:
        raise WorkspaceError('map', f'cannot read {path!r}: {exc.strerror}') from exc
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise WorkspaceError('map', f'{path!r} is not valid YAML: {exc}') from exc
    if not isinstance(data, dict):
        raise WorkspaceError('map', f'{path!r} must hold a mapping with the map_server '
                             f'keys {", ".join(_REQUIRED_KEYS)}')
    return data


def _parse_metadata(data):
    for key in data:
        if key not in MAP_KEYS:
            raise WorkspaceError(f'map.{key}', f'unknown key (map_server reads only '
                                 f'{", ".join(MAP_KEYS)})')
    for key in _REQUIRED_KEYS:
        if key not in data:
            raise WorkspaceError(f'map.{key}', 'required by the map_server format')
    image = data['image']
    if not isinstance(image, str) or not image:
        raise WorkspaceError('map.image', 'must be the path of the map image')
    resolution = _number(data['resolution'], 'map.resolution')
    if resolution <= 0:
        raise WorkspaceError('map.resolution', f'must be a positive cell size in metres, '
                             f'got {resolution}')
    origin = data['origin']
    if not isinstance(origin, (list, tuple)) or len(origin) != 3:
        raise WorkspaceError('map.origin', f'must be [x, y, yaw], got {origin!r}')
    origin = tuple(_number(v, f'map.origin[{i}]') for i, v in enumerate(origin))
    negate = data['negate']
    if negate not in (0, 1) or isinstance(negate, float):
        raise WorkspaceError('map.negate', f'must be 0 or 1 (or a boolean), got {negate!r}')
    thresholds = {}
    for key in ('occupied_thresh', 'free_thresh'):
        value = _number(data[key], f'map.{key}')
        if not 0.0 <= value <= 1.0:
            raise WorkspaceError(f'map.{key}', f'must lie in [0, 1] (it is an occupancy '
                                 f'probability), got {value}')
        thresholds[key] = value
    if thresholds['free_thresh'] >= thresholds['occupied_thresh']:
        raise WorkspaceError('map.free_thresh', f'must be below occupied_thresh '
                             f'({thresholds["free_thresh"]} >= '
                             f'{thresholds["occupied_thresh"]}): a cell cannot be free '
                             'and occupied at once')
    mode = data.get('mode', 'trinary')
    if mode not in MODES:
        raise WorkspaceError('map.mode', f'must be one of {", ".join(MODES)}, got {mode!r}')
    return {'image': image, 'resolution': resolution, 'origin': origin,
            'negate': bool(negate), 'mode': mode, **thresholds}


def _load_pixels(path):
    """Return ``(shade, opaque)``: mean channel value in [0, 1] and the alpha test.

    ``shade`` follows map_server: in trinary mode an alpha channel is averaged in with
    the colour channels (alpha = opacity), in the other modes it is not.
    """
    from PIL import Image, UnidentifiedImageError

    if not os.path.isfile(path):
        raise WorkspaceError('map.image', f'image file {path!r} does not exist')
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode in ('I;16', 'I;16L', 'I;16B', 'I;16N', 'I'):
                # 16-bit grey: Pillow scales PGM maxval to the full 16-bit range.
                grey = np.asarray(img, dtype=np.float64) / 65535.0
                if grey.min() < 0 or grey.max() > 1:
                    raise WorkspaceError('map.image', f'{path!r}: pixel values outside '
                                         'the 16-bit range')
                return grey, grey, None
            if mode == 'F':
                raise WorkspaceError('map.image', f'{path!r}: floating-point images are '
                                     'not a map_server format; use 8- or 16-bit grey')
            has_alpha = (mode in ('RGBA', 'LA', 'PA', 'RGBa', 'La')
                         or (mode == 'P' and 'transparency' in img.info))
            rgba = np.asarray(img.convert('RGBA' if has_alpha else 'RGB'), dtype=np.float64)
    except (OSError, UnidentifiedImageError, ValueError) as exc:
        raise WorkspaceError('map.image', f'cannot read image {path!r}: {exc}') from exc
    rgba = rgba / 255.0
    colour = rgba[..., :3].mean(axis=-1)
    if not has_alpha:
        return colour, colour, None
    alpha = rgba[..., 3]
    with_alpha = rgba.mean(axis=-1)
    return colour, with_alpha, alpha >= 1.0


def read_map(map_yaml_path):
    """Read and classify a map_server map.

    Parameters
    ----------
    map_yaml_path : str or os.PathLike
        The map YAML file; its ``image`` is resolved relative to it.

    Returns
    -------
    OccupancyMap

    Raises
    ------
    WorkspaceError
        Key ``map`` (file missing / not YAML), ``map.<field>`` (bad or missing field),
        ``map.image`` (image missing or unreadable).
    """
    path = os.fspath(map_yaml_path)
    meta = _parse_metadata(_read_yaml(path))
    image = meta['image']
    if not os.path.isabs(image):
        image = os.path.join(os.path.dirname(os.path.abspath(path)), image)
    colour, trinary_shade, opaque = _load_pixels(image)
    if colour.ndim != 2 or colour.size == 0:
        raise WorkspaceError('map.image', f'{image!r} holds no pixels')
    occ_th, free_th = meta['occupied_thresh'], meta['free_thresh']
    mode = meta['mode']
    if mode == 'raw':
        # map_server publishes round(shade * 255) as the cell value when it lies in
        # [0, 100] and unknown otherwise; negate does not apply.
        value = np.rint(colour * 255.0)
        occupancy = np.where(value <= 100, value, UNKNOWN).astype(np.int8)
        # Apply the file's thresholds to the published percentage, so that a "free"
        # cell means the same thing in every mode.
        prob = value / 100.0
        free = (value <= 100) & (prob < free_th)
    else:
        shade = trinary_shade if mode == 'trinary' else colour
        prob = shade if meta['negate'] else 1.0 - shade
        occupied = prob > occ_th
        free = prob < free_th
        if mode == 'trinary':
            occupancy = np.full(prob.shape, UNKNOWN, dtype=np.int8)
        else:
            scaled = np.rint((prob - free_th) / (occ_th - free_th) * 100.0)
            occupancy = np.clip(scaled, 0, 100).astype(np.int8)
            if opaque is not None:
                # scale mode: any transparency means "unknown", whatever the colour.
                free &= opaque
                occupied &= opaque
                occupancy[~opaque] = UNKNOWN
        occupancy[occupied] = OCCUPIED
        occupancy[free] = FREE
    return OccupancyMap(occupancy=occupancy, free=free, resolution=meta['resolution'],
                        origin=meta['origin'], path=path)


# ---------------------------------------------------------------------- polygons


def _rings_of(free):
    """Closed marching-squares rings of a boolean grid, in cell coordinates.

    Returns a list of ``(V, 2)`` arrays of ``(u, v)`` without the closing repeat:
    ``u`` to the right and ``v`` up from the lower-left corner of the grid, in cells.
    """
    from skimage import measure

    # Pad with non-free cells so every contour closes inside the padded grid.
    padded = np.pad(free, 1, constant_values=False)
    # fully_connected='low': occupied cells are 8-connected and free cells only
    # 4-connected, so two free cells touching at a corner are not a passage.
    contours = measure.find_contours(padded.astype(np.float64), 0.5, fully_connected='low')
    height = free.shape[0]
    rings = []
    for contour in contours:
        contour = contour[:-1] if np.array_equal(contour[0], contour[-1]) else contour
        if len(contour) < 3:
            continue
        # Padded (row, col) at cell centres -> corner-relative (u, v).
        u = contour[:, 1] - 1 + 0.5
        v = height - 0.5 - (contour[:, 0] - 1)
        rings.append(_square_corners(np.column_stack([u, v])))
    return rings


def _square_corners(ring):
    """Replace marching squares' half-cell chamfers at right-angle corners by the corner.

    Marching squares cuts every corner of an axis-aligned wall at 45 degrees. Left in,
    the chamfer vertices are what a simplifier keeps, and it then tilts the long edges
    by half a cell (walls move, obstacles shrink). A chamfer between a horizontal and
    a vertical run is snapped to the cell corner the two runs meet at, which is exact
    for what the cells show; chamfers along diagonal walls (no perpendicular axis runs
    on both sides) are the sub-cell estimate of the wall and stay.

    Parameters
    ----------
    ring : ndarray, shape (V, 2)
        Corner-relative ``(u, v)`` vertices in cells, no closing repeat.

    Returns
    -------
    ndarray, shape (V', 2)
    """
    seg = np.roll(ring, -1, axis=0) - ring          # seg[k] runs ring[k] -> ring[k + 1]
    ax, ay = np.abs(seg[:, 0]), np.abs(seg[:, 1])
    chamfer = (np.abs(ax - 0.5) < 1e-9) & (np.abs(ay - 0.5) < 1e-9)
    horizontal = (ay < 1e-9) & (ax > 1e-9)
    vertical = (ax < 1e-9) & (ay > 1e-9)
    prev_h, prev_v = np.roll(horizontal, 1), np.roll(vertical, 1)
    next_h, next_v = np.roll(horizontal, -1), np.roll(vertical, -1)
    snap = chamfer & ((prev_h & next_v) | (prev_v & next_h))
    if not snap.any():
        return ring
    nxt = np.roll(ring, -1, axis=0)
    corner = np.where(prev_h[:, None], np.column_stack([nxt[:, 0], ring[:, 1]]),
                      np.column_stack([ring[:, 0], nxt[:, 1]]))
    # At a saddle (free cells touching only at a corner) one ring can pass the same
    # cell corner twice; snapping both passes would make it touch itself, which is an
    # invalid polygon. Those stay chamfered. A corner shared by two different rings is
    # fine: they bound different free regions, and only one region is kept.
    keys = np.rint(corner[snap] * 2).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    snap[np.flatnonzero(snap)[counts[inverse.ravel()] > 1]] = False
    out = ring.copy()
    out[snap] = corner[snap]
    # Drop the chamfer's second vertex: it now duplicates the corner.
    drop = np.roll(snap, 1)
    return out[~drop]


def _nest(rings):
    """Group rings into polygons: even nesting depth is free-space exterior.

    Returns a list of ``(exterior, holes, exterior_area)``: shapely Polygons (each hole
    as a polygon) and the area enclosed by the exterior ring, in cells squared.
    """
    polys = [Polygon(r) for r in rings]
    if not polys:
        return []
    # Rings never cross, and touch at most at a snapped corner vertex, so the midpoint
    # of a ring's first edge tells whether the whole ring is inside another.
    probes = shapely.points([(r[0] + r[1]) / 2 for r in rings])
    tree = shapely.STRtree(polys)
    inner, outer = tree.query(probes, predicate='within')
    depth = np.bincount(inner, minlength=len(polys))
    areas = np.array([p.area for p in polys])
    parent = np.full(len(polys), -1)
    for i, j in zip(inner, outer):
        # The direct parent is the smallest ring containing this one.
        if depth[j] == depth[i] - 1:
            parent[i] = j
    groups = {i: [] for i in range(len(polys)) if depth[i] % 2 == 0}
    for i in range(len(polys)):
        if depth[i] % 2 == 1:
            groups[parent[i]].append(i)
    return [(polys[e], [polys[h] for h in holes], areas[e]) for e, holes in groups.items()]


def _as_keep_points(keep_points, key):
    pts = np.asarray(keep_points, dtype=float)
    if pts.size == 0:
        return np.zeros((0, 2))
    pts = np.atleast_2d(pts)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise WorkspaceError(key, f'points to keep must have shape (N, 2), got '
                             f'{np.shape(keep_points)}')
    if not np.all(np.isfinite(pts)):
        raise WorkspaceError(key, 'points to keep must be finite')
    return pts


def free_space_from_grid(grid, keep_points, min_area=None, simplify_tolerance=None,
                         points_key='waypoints'):
    """Free-space polygon of a classified map (see :func:`free_space_from_map`).

    Parameters
    ----------
    grid : OccupancyMap
        From :func:`read_map`.
    keep_points : array_like, shape (N, 2)
        Map-frame points (metres) that must lie in the kept free region.
    min_area : float, optional
        Blocked specks (8-connected groups of blocked cells clear of the image border)
        of fewer cells than this area (m^2) are made free before contouring; default
        ``DEFAULT_MIN_AREA_CELLS * resolution**2`` = 0, none. A positive value is the
        one way to let the free space cover cells the map blocks.
    simplify_tolerance : float, optional
        Douglas-Peucker tolerance, metres; default ``DEFAULT_SIMPLIFY_CELLS *
        resolution``. 0 disables simplification.
    points_key : str
        Name used for the points in error messages (``waypoints[i]``).

    Returns
    -------
    boundary : shapely.geometry.Polygon
        Outer boundary of the kept free region (no interiors), counter-clockwise.
    holes : list of shapely.geometry.Polygon
        Obstacles inside it, each counter-clockwise. ``boundary`` less the holes
        covers no part of a cell that is not free (bar specks filled by ``min_area``).
    """
    res = grid.resolution
    min_area = DEFAULT_MIN_AREA_CELLS * res ** 2 if min_area is None else min_area
    tol = DEFAULT_SIMPLIFY_CELLS * res if simplify_tolerance is None else simplify_tolerance
    min_area = _number(min_area, 'map_options.min_area')
    tol = _number(tol, 'map_options.simplify_tolerance')
    if min_area < 0:
        raise WorkspaceError('map_options.min_area', f'must be non-negative, got {min_area}')
    if tol < 0:
        raise WorkspaceError('map_options.simplify_tolerance',
                             f'must be non-negative, got {tol}')
    pts = _as_keep_points(keep_points, points_key)
    height, width = grid.shape
    rows, cols = grid.cell_of(pts)
    for i, (r, c) in enumerate(zip(rows, cols)):
        where = f'point ({pts[i, 0]:g}, {pts[i, 1]:g})'
        if not (0 <= r < height and 0 <= c < width):
            raise WorkspaceError(f'{points_key}[{i}]', f'{where} lies outside the map '
                                 f'image ({width} x {height} cells from origin '
                                 f'{list(grid.origin)})')
        if not grid.free[r, c]:
            value = int(grid.occupancy[r, c])
            kind = ('an unknown cell (unknown space counts as occupied)'
                    if value == UNKNOWN else f'an occupied cell (value {value})')
            raise WorkspaceError(f'{points_key}[{i}]', f'{where} lies in {kind} at image '
                                 f'row {r}, column {c}')

    # Cell units throughout, so that tolerances are resolution-free; metres at the end.
    scale = 1.0 / res
    free = _fill_specks(grid.free, min_area * scale ** 2) if min_area > 0 else grid.free
    components = _nest(_rings_of(free))
    if not components:
        raise WorkspaceError('map', f'{grid.path!r} has no free cells')
    cell_pts = shapely.points(_world_to_cells(grid, pts))
    # Each point is in a free cell, whose centre lies inside the contours. Exteriors of
    # free regions nest (an island in a hole of a region is inside its exterior), so
    # the region holding a free point is the smallest exterior containing it.
    tree = shapely.STRtree([c[0] for c in components])
    point_idx, comp_idx = tree.query(cell_pts, predicate='within')
    holder = np.full(len(pts), -1)
    best = np.full(len(pts), np.inf)
    for i, k in zip(point_idx, comp_idx):
        if components[k][2] < best[i]:
            holder[i], best[i] = k, components[k][2]
    if len(pts) == 0:
        keep = int(np.argmax([c[2] for c in components]))
    else:
        first = int(holder[0])
        for i in range(1, len(pts)):
            if holder[i] != first:
                a, b = (_net_area(components[k]) for k in (first, holder[i]))
                raise WorkspaceError(
                    points_key, f'{points_key}[0] and {points_key}[{i}] lie in different '
                    f'connected free regions of the map ({a * res ** 2:.3g} m^2 and '
                    f'{b * res ** 2:.3g} m^2); no path joins them')
        keep = first
    exterior, holes, _ = components[keep]
    polygon = Polygon(exterior.exterior, [h.exterior for h in holes])
    if tol > 0:
        polygon = polygon.simplify(tol * scale, preserve_topology=True)
    if not polygon.is_valid:
        # Not expected (rings never cross, and simplification preserves topology), but
        # downstream offsetting needs a valid polygon, so repair rather than pass it on.
        polygon = polygon.buffer(0)
    blocked = _blocked_squares(free)
    polygon = _clear_of_blocked(polygon, blocked, cell_pts, points_key)
    if tol > 0:
        # The cuts bend edges into chains of short ones (depot map: 2,289 -> 3,697
        # quarter-metre panels); simplifying once more by 2/3 of the tolerance and
        # cutting again straightens most of them (2,957), for 0.4 % of the area.
        polygon = polygon.simplify(tol * scale * 2 / 3, preserve_topology=True)
        polygon = _clear_of_blocked(polygon, blocked, cell_pts, points_key)
    polygon = _cells_to_world(grid, polygon)
    boundary = orient(Polygon(polygon.exterior), 1.0)
    holes = [orient(Polygon(ring), 1.0) for ring in polygon.interiors]
    return boundary, holes


def _fill_specks(free, min_cells):
    """``free`` with every blocked speck of fewer than ``min_cells`` cells made free.

    A speck is an 8-connected group of blocked cells that does not touch the image
    border (so that it lies inside a free region, as a hole would).
    """
    from scipy import ndimage

    labels, _ = ndimage.label(~free, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel())
    small = sizes < min_cells
    small[0] = False                                # label 0 is the free cells
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    small[border] = False
    return free | small[labels]


def _blocked_squares(free):
    """Union of the squares of the cells that are not free, in cell units.

    Includes a one-cell frame around the image: off the map is not free either. Built
    from one box per run of blocked cells in a row, so the union is exact (cell edges
    are integers) and quick (a few thousand boxes for a 600 x 300 map).

    Parameters
    ----------
    free : ndarray of bool, shape (H, W)
        Image order (row 0 at the top).

    Returns
    -------
    shapely Polygon or MultiPolygon
        In corner-relative ``(u, v)`` cell coordinates.
    """
    height = free.shape[0]
    blocked = np.pad(~free, 1, constant_values=True).astype(np.int8)
    edges = np.diff(np.pad(blocked, ((0, 0), (1, 1))), axis=1)
    rows, starts = np.nonzero(edges == 1)
    _, ends = np.nonzero(edges == -1)
    # np.nonzero walks row by row, so the k-th start and the k-th end are one run.
    # Padded row r is image row r - 1, whose cells span v in [H - r, H - r + 1].
    v0 = height - rows
    boxes = shapely.box(starts - 1, v0, ends - 1, v0 + 1)
    return shapely.union_all(boxes)


def _clear_of_blocked(polygon, blocked, keep_points, points_key):
    """Cut from ``polygon`` every piece of it that lies on a blocked cell, smoothly.

    The pieces are slivers between an edge the simplifier straightened and the cells'
    staircase (or the eighth-cell chamfers marching squares cuts at convex obstacle
    corners). Each piece is charged to the edge it is shallowest from among those it
    touches, and the convex hull of an edge's pieces is cut out: that replaces the edge
    locally by a chain of a few segments through the deepest blocked corners, instead
    of putting the staircase back. A hull stays within its pieces' depth of the edge
    (at most about the simplification tolerance plus half a cell), so the cut is local.

    Parameters
    ----------
    polygon : shapely Polygon
        Free region, cell units.
    blocked : shapely geometry
        :func:`_blocked_squares`.
    keep_points : shapely Points, shape (N,)
        Cell-unit points whose part is kept should a cut split the region.
    points_key : str
        Key for the error raised if they end up in different parts.

    Returns
    -------
    shapely Polygon
        Inside ``polygon`` and overlapping no blocked cell by more than
        ``_OVERLAP_NOISE_CELLS2``.
    """
    pieces = _pieces_on(polygon, blocked)
    if not pieces:
        return polygon
    edges = []
    for ring in [polygon.exterior] + list(polygon.interiors):
        xy = np.asarray(ring.coords)
        edges.extend(shapely.linestrings(np.stack([xy[:-1], xy[1:]], axis=1)))
    piece_idx, edge_idx = shapely.STRtree(edges).query(pieces, predicate='intersects')
    owner = {}
    for i, k in zip(piece_idx, edge_idx):
        depth = shapely.distance(edges[k], shapely.points(
            shapely.get_coordinates(pieces[i]))).max()
        if i not in owner or depth < owner[i][0]:
            owner[i] = (depth, k)
    groups = {}
    for i, piece in enumerate(pieces):
        # A piece touching no edge is not expected; cut it out exactly.
        groups.setdefault(owner[i][1] if i in owner else -1 - i, []).append(piece)
    # The hull includes the whole edge, so the edge becomes a chain from its start
    # through the deepest blocked corners to its end: no new short edges.
    cuts = [shapely.union(shapely.multipolygons(group), edges[key]).convex_hull
            if key >= 0 else group[0] for key, group in groups.items()]
    polygon = _part_holding(polygon.difference(shapely.union_all(cuts)), keep_points,
                            points_key)
    # Every piece lies inside its cut, so nothing is left but floating-point noise; if
    # some were, the exact difference is safe (it only leaves cell steps).
    if _pieces_on(polygon, blocked):
        polygon = _part_holding(polygon.difference(blocked), keep_points, points_key)
    return polygon


def _pieces_on(polygon, blocked):
    """The polygons of ``polygon`` on ``blocked`` larger than floating-point noise."""
    return [p for p in shapely.get_parts(polygon.intersection(blocked))
            if p.geom_type == 'Polygon' and p.area > _OVERLAP_NOISE_CELLS2]


def _part_holding(region, keep_points, points_key):
    """The polygon of ``region`` nearest the keep points (all of them, or an error)."""
    parts = [p for p in shapely.get_parts(region) if p.geom_type == 'Polygon']
    if not parts:
        raise WorkspaceError('map', 'no free space is left once it is kept clear of the '
                             'blocked cells')
    if len(parts) == 1:
        return parts[0]
    if len(keep_points) == 0:
        return max(parts, key=lambda p: p.area)
    dist = shapely.distance(np.array(parts, dtype=object)[:, None], keep_points[None, :])
    nearest = np.argmin(dist, axis=0)
    if np.any(nearest != nearest[0]):
        i = int(np.flatnonzero(nearest != nearest[0])[0])
        raise WorkspaceError(points_key, f'{points_key}[0] and {points_key}[{i}] are joined '
                             'only through a passage narrower than about a cell, which '
                             'keeping the free space clear of the blocked cells closes')
    return parts[int(nearest[0])]


def blocked_cells(grid):
    """The squares of every cell that is not free, plus a one-cell frame, in metres.

    What the free space of :func:`free_space_from_grid` is kept clear of: occupied and
    unknown cells (and in ``scale`` / ``raw`` mode partially occupied ones), with the
    ring of cells just off the image, as off the map is not free either.

    Parameters
    ----------
    grid : OccupancyMap

    Returns
    -------
    shapely Polygon or MultiPolygon
        Map frame, metres.
    """
    return _cells_to_world(grid, _blocked_squares(grid.free))


def disc_overlap_test(blocked, radius, quad_segs=16):
    """A test whether a disc at each point overlaps ``blocked``.

    Parameters
    ----------
    blocked : shapely geometry
        What a robot must not touch (e.g. :func:`blocked_cells`), metres.
    radius : float
        Disc radius, metres; 0 tests the points themselves (touching is not overlap).
    quad_segs : int
        Edges per quarter circle of the buffer. The buffer is grown to circumscribe
        the true arcs, so the test is strict by at most ``radius * (1 / cos(pi /
        (4 quad_segs)) - 1)`` (0.6 mm at 0.3 m).

    Returns
    -------
    callable
        ``test(points (N, 2)) -> (N,) bool``, True where the disc overlaps.
    """
    radius = float(radius)
    if radius > 0:
        grown = blocked.buffer(radius / math.cos(math.pi / (4 * quad_segs)),
                               quad_segs=quad_segs)
    else:
        grown = blocked
    shapely.prepare(grown)

    def test(points):
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        return shapely.contains_xy(grown, pts[:, 0], pts[:, 1])

    return test


def _net_area(component):
    exterior, holes, _ = component
    return exterior.area - sum(h.area for h in holes)


def _world_to_cells(grid, pts):
    x0, y0, yaw = grid.origin
    dx, dy = pts[:, 0] - x0, pts[:, 1] - y0
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy]) / grid.resolution


def _cells_to_world(grid, geom):
    x0, y0, yaw = grid.origin
    geom = affinity.scale(geom, grid.resolution, grid.resolution, origin=(0.0, 0.0))
    if yaw != 0.0:
        geom = affinity.rotate(geom, yaw, origin=(0.0, 0.0), use_radians=True)
    return affinity.translate(geom, x0, y0)


def free_space_from_map(map_yaml_path, keep_points, min_area=None, simplify_tolerance=None,
                        **options):
    """Raw free space of a Nav2 map_server map, as one polygon with holes.

    Parameters
    ----------
    map_yaml_path : str or os.PathLike
        The map YAML file (``image``, ``resolution``, ``origin``, ``negate``,
        ``occupied_thresh``, ``free_thresh``, optional ``mode``).
    keep_points : array_like, shape (N, 2)
        Map-frame points in metres, typically the waypoint centres in file order. The
        connected free region holding them is kept, every other one dropped. With
        ``N = 0`` the largest region is kept.
    min_area : float, optional
        Blocked specks smaller than this (m^2, counted in whole cells) are treated as
        noise and made free; default 0, every blocked cell is kept blocked.
    simplify_tolerance : float, optional
        Simplification tolerance, metres; default 0.75 cell; 0 disables it.
    **options
        Rejected: the workspace file's ``map_options`` arrive here, and a misspelt
        option must not be silently ignored.

    Returns
    -------
    boundary : shapely.geometry.Polygon
        Outer boundary of the free region, metres, counter-clockwise, no interiors.
    holes : list of shapely.geometry.Polygon
        Obstacles inside it (occupied or unknown space), metres, counter-clockwise.

    Raises
    ------
    WorkspaceError
        Naming the key (``map``, ``map.<field>``, ``map_options.<option>``,
        ``waypoints[i]``): missing or malformed file, unreadable image, a point outside
        the image or in an occupied / unknown cell, points in different free regions.
    """
    for name in options:
        raise WorkspaceError(f'map_options.{name}', 'unknown option (known: min_area, '
                             'simplify_tolerance)')
    grid = read_map(map_yaml_path)
    return free_space_from_grid(grid, keep_points, min_area=min_area,
                                simplify_tolerance=simplify_tolerance)


# ---------------------------------------------------------------------- writing


def rasterise_polygons(boundary, obstacles, resolution, origin=None, shape=None, margin=0.5,
                       wall_thickness=0.0):
    """Draw a map_server image from known polygons (the inverse of the reader).

    A cell is free when its centre lies inside ``boundary`` and outside every obstacle.

    Parameters
    ----------
    boundary : shapely.geometry.Polygon or array_like, shape (V, 2)
        Outer boundary of the free space, metres.
    obstacles : list of Polygon or array_like, each shape (V, 2)
        Occupied regions, metres.
    resolution : float
        Cell side, metres.
    origin : (float, float), optional
        Map-frame position of the image's lower-left corner, metres; default the
        boundary's lower-left bound less ``margin``, snapped down to the cell grid.
    shape : (int, int), optional
        ``(H, W)`` in cells; default enough to cover the boundary plus ``margin``.
    margin : float
        Space around the boundary when ``origin`` / ``shape`` are derived, metres.
    wall_thickness : float
        Cells outside the boundary but within this distance (metres) of it are drawn
        occupied, as a wall in a real map would be; the rest of the outside is unknown.

    Returns
    -------
    image : ndarray of uint8, shape (H, W)
        Row 0 at the top; 254 free, 0 occupied, 205 unknown (map_saver's values).
    origin : tuple of float
        ``(x, y)`` of the image's lower-left corner, metres.
    """
    boundary = boundary if isinstance(boundary, Polygon) else Polygon(boundary)
    obstacles = [o if isinstance(o, Polygon) else Polygon(o) for o in obstacles]
    xmin, ymin, xmax, ymax = boundary.bounds
    if origin is None:
        origin = (math.floor((xmin - margin) / resolution + 1e-9) * resolution,
                  math.floor((ymin - margin) / resolution + 1e-9) * resolution)
    origin = (float(origin[0]), float(origin[1]))
    if shape is None:
        shape = (int(math.ceil((ymax + margin - origin[1]) / resolution - 1e-9)),
                 int(math.ceil((xmax + margin - origin[0]) / resolution - 1e-9)))
    height, width = shape
    xs = origin[0] + (np.arange(width) + 0.5) * resolution
    ys = origin[1] + (height - 0.5 - np.arange(height)) * resolution
    gx, gy = np.meshgrid(xs, ys)
    free = shapely.contains_xy(boundary, gx, gy)
    for obstacle in obstacles:
        free &= ~shapely.contains_xy(obstacle, gx, gy)
    image = np.full(shape, PIXEL_UNKNOWN, dtype=np.uint8)
    if wall_thickness > 0:
        wall = shapely.contains_xy(boundary.buffer(wall_thickness), gx, gy)
        image[wall] = PIXEL_OCCUPIED
    inside = shapely.contains_xy(boundary, gx, gy)
    image[inside] = PIXEL_OCCUPIED
    image[free] = PIXEL_FREE
    return image, origin


def write_map(map_yaml_path, image, resolution, origin, negate=0, occupied_thresh=0.65,
              free_thresh=0.196, mode='trinary'):
    """Write an image and its map_server YAML (the image as PGM next to the YAML).

    Parameters
    ----------
    map_yaml_path : str or os.PathLike
        The YAML file to write; the image goes to the same name with ``.pgm``.
    image : ndarray of uint8, shape (H, W)
        Row 0 at the top.
    resolution : float
        Cell side, metres.
    origin : sequence of float
        ``(x, y)`` or ``(x, y, yaw)`` of the lower-left corner, metres / radians.
    negate, occupied_thresh, free_thresh, mode
        Written as given. The default ``free_thresh`` of 0.196 (just below 50/255)
        makes map_saver's unknown grey 205 read back as unknown; Nav2's saver default
        of 0.25 would read it back as free.

    Returns
    -------
    str
        Path of the image written.
    """
    from PIL import Image

    path = os.fspath(map_yaml_path)
    stem = os.path.splitext(os.path.basename(path))[0]
    image_path = os.path.join(os.path.dirname(os.path.abspath(path)), stem + '.pgm')
    Image.fromarray(np.asarray(image, dtype=np.uint8), mode='L').save(image_path)
    origin = [float(v) for v in origin] + [0.0] * (3 - len(origin))
    text = (f'image: {stem}.pgm\n'
            f'mode: {mode}\n'
            f'resolution: {float(resolution)!r}\n'
            f'origin: [{", ".join(repr(round(v, 9)) for v in origin)}]\n'
            f'negate: {int(negate)}\n'
            f'occupied_thresh: {float(occupied_thresh)!r}\n'
            f'free_thresh: {float(free_thresh)!r}\n')
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(text)
    return image_path
