"""The workspace: boundary, obstacles, disk-robot inflation and waypoint regions.

A workspace is read from YAML (see ``config/paper_workspace.yaml``)::

    name: paper_synthetic
    robot_radius: 0.0
    boundary: [[0, 0], [5, 0], [5, 5], [0, 5]]
    obstacles: [[[0.0, 2.35], [1.9, 2.35], [1.9, 2.65], [0.0, 2.65]], ...]
    waypoints: [{id: 1, center: [4.0, 1.0], size: [0.4, 0.4]}, ...]
    cost: {alpha: 0.5, beta: 0.5}
    training: {}

or with ``map: FILE.yaml`` (a Nav2 ``map_server`` map) instead of ``boundary`` and
``obstacles``. Every malformed file raises :class:`WorkspaceError` naming the key.

The disk robot is handled by inflation: the outer boundary is shrunk and every obstacle
grown by ``robot_radius``, with round corners by default (``inflation: round``): each
corner becomes ``ROUND_SEGMENTS`` edges a quarter circle, offset by
``radius / cos(pi / (4 ROUND_SEGMENTS))`` so that the polygon circumscribes the true
arcs (conservative, by 4 mm at 0.22 m). ``inflation: mitre`` keeps sharp corners (a
mitred offset contains the Minkowski one, so it is conservative too).

Why round: a sharp convex corner of an obstacle is where trajectories turn around it,
and there the field must point into the cone between both faces' normals; a harmonic
flow turning round a sharp corner is singular there, which sources placed outside the
free space cannot follow. On the warehouse map the safety rows were infeasible for goals
in the aisles (a linear programme's best worst inward speed was 1e-5 m/s) and with
rounded corners they are feasible at 0.11-0.17 m/s; on the office map of the suite
(0.2 m partition walls, robot_radius 0) the best was -0.035 m/s with sharp corners and
+0.008 m/s with corners rounded to 0.05 m.

Rounding needs a radius, so with ``inflation: round`` obstacles are grown by
``max(robot_radius, corner_radius)`` (default ``corner_radius`` 0.05 m): a point robot
keeps 5 cm from every obstacle. Set ``corner_radius: 0`` (or ``inflation: mitre``) for
the exact free space of a point robot.
"""

import functools
import hashlib
import json
import math
import os
from dataclasses import dataclass

import numpy as np
import shapely
import yaml
from shapely.geometry import MultiPolygon, Polygon, box
from shapely.geometry.polygon import orient
from shapely.ops import unary_union
from shapely.validation import explain_validity

from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.errors import WorkspaceError

_TOP_KEYS = ('name', 'robot_radius', 'inflation', 'corner_radius', 'boundary', 'obstacles', 'map',
             'map_options',
             'map_source', 'waypoints', 'cost', 'training')
_WAYPOINT_KEYS = ('id', 'center', 'size')
_MITRE_LIMIT = 2.0
#: Edges per quarter circle of a rounded corner (``inflation: round``).
ROUND_SEGMENTS = 4
_INFLATION = ('mitre', 'round')
#: Defaults of the corner treatment (see the module docstring).
DEFAULT_INFLATION = 'round'
DEFAULT_CORNER_RADIUS = 0.05
#: What a workspace written before these keys existed (policy manifests of schema 1)
#: meant by their absence.
LEGACY_CORNERS = {'inflation': 'mitre', 'corner_radius': 0.0}


def as_points(points):
    """Normalise array-like input to a float ``(N, 2)`` array.

    Parameters
    ----------
    points : array_like, shape (2,) or (N, 2)
        Positions in metres.

    Returns
    -------
    pts : ndarray, shape (N, 2)
    single : bool
        True when the input was a single ``(2,)`` point.
    """
    pts = np.asarray(points, dtype=float)
    single = pts.ndim == 1
    pts = np.atleast_2d(pts)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f'points must have shape (2,) or (N, 2), got {np.shape(points)}')
    return pts, single


@dataclass(frozen=True)
class Waypoint:
    """A rectangular waypoint region ``S_i``.

    Attributes
    ----------
    id : int
        Waypoint identifier from the workspace file.
    center : ndarray, shape (2,)
        Region centre, metres.
    size : ndarray, shape (2,)
        Region width and height, metres.
    """

    id: int
    center: np.ndarray
    size: np.ndarray

    @property
    def lower(self):
        """Lower-left corner, shape (2,), metres."""
        return self.center - self.size / 2

    @property
    def upper(self):
        """Upper-right corner, shape (2,), metres."""
        return self.center + self.size / 2

    @property
    def region(self):
        """The region as a shapely box."""
        return box(*self.lower, *self.upper)

    def contains(self, points):
        """Whether points lie in the (closed) region.

        Parameters
        ----------
        points : array_like, shape (2,) or (N, 2)

        Returns
        -------
        bool or ndarray of bool, shape (N,)
        """
        pts, single = as_points(points)
        inside = np.all((pts >= self.lower) & (pts <= self.upper), axis=1)
        return bool(inside[0]) if single else inside

    def to_dict(self):
        """Plain-dict form as in the workspace file."""
        return {'id': self.id, 'center': self.center.tolist(), 'size': self.size.tolist()}


def _number(value, key, positive=False, non_negative=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise WorkspaceError(key, f'must be a number, got {type(value).__name__}')
    value = float(value)
    if not math.isfinite(value):
        raise WorkspaceError(key, 'must be finite')
    if positive and value <= 0:
        raise WorkspaceError(key, f'must be positive, got {value}')
    if non_negative and value < 0:
        raise WorkspaceError(key, f'must be non-negative, got {value}')
    return value


def _pair(value, key):
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise WorkspaceError(key, 'must be a pair [x, y] of numbers')
    return np.array([_number(v, f'{key}[{i}]') for i, v in enumerate(value)])


def _polygon(value, key):
    if not isinstance(value, (list, tuple)):
        raise WorkspaceError(key, 'must be a list of [x, y] vertices')
    if len(value) < 3:
        raise WorkspaceError(key, f'a polygon needs at least 3 vertices, got {len(value)}')
    coords = [_pair(v, f'{key}[{i}]') for i, v in enumerate(value)]
    poly = Polygon(coords)
    # Collinear or repeated vertices first; then validity, since a symmetric bowtie has
    # zero signed area but is self-intersecting rather than degenerate.
    centred = np.array(coords) - np.mean(coords, axis=0)
    if np.linalg.matrix_rank(centred, tol=1e-9) < 2:
        raise WorkspaceError(key, 'polygon is degenerate (zero area)')
    if not poly.is_valid:
        raise WorkspaceError(key, f'polygon is invalid: {explain_validity(poly)} '
                             '(self-intersecting or repeated edges)')
    if poly.area <= 1e-12:
        raise WorkspaceError(key, 'polygon is degenerate (zero area)')
    return orient(poly, 1.0)


def _or_default(value, default):
    # Only an absent or null key takes the default: `cost: 0` or `obstacles: ''` must
    # reach the type checks and be refused, not be read as empty.
    return default if value is None else value


def _ring_coords(ring):
    coords = np.asarray(ring.coords)[:-1]
    return [[float(x), float(y)] for x, y in coords]


class Workspace:
    """A bounded 2-D workspace with obstacles, a disk robot and waypoint regions.

    Parameters
    ----------
    name : str
        Workspace name.
    boundary : shapely.geometry.Polygon
        Outer boundary (raw, before inflation), metres.
    obstacles : list of shapely.geometry.Polygon
        Obstacles (raw), metres; they may touch or cross the boundary.
    waypoints : list of Waypoint
        The waypoint regions.
    robot_radius : float
        Disk-robot radius, metres.
    inflation : str
        Corners of the inflated free space: ``'mitre'`` (sharp) or ``'round'``.
    alpha, beta : float
        Cost weights of ``J = int alpha r^2 + beta |u|^2 dt``.
    training : dict, optional
        Raw overrides of :class:`TrainingConfig`.
    map_source : dict, optional
        Where the geometry came from when read from an occupancy map (informational).
    """

    def __init__(self, name, boundary, obstacles, waypoints, robot_radius=0.0,
                 alpha=0.5, beta=0.5, training=None, map_source=None,
                 inflation=DEFAULT_INFLATION, corner_radius=DEFAULT_CORNER_RADIUS):
        self.name = str(name)
        self.boundary = orient(boundary, 1.0)
        self.obstacles = [orient(o, 1.0) for o in obstacles]
        self.waypoints = list(waypoints)
        self.robot_radius = float(robot_radius)
        if inflation not in _INFLATION:
            raise WorkspaceError('inflation', f'must be one of {_INFLATION}, got {inflation!r}')
        self.inflation = inflation
        self.corner_radius = float(corner_radius)
        if not (np.isfinite(self.corner_radius) and self.corner_radius >= 0):
            raise WorkspaceError('corner_radius', 'must be a non-negative number (metres)')
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.training = dict(training or {})
        self.map_source = dict(map_source) if map_source else None
        self.training_config = TrainingConfig.from_dict(self.training)
        self.free_space = self._inflate()
        self._prepared = shapely.prepare(self.free_space) or self.free_space
        self._check_waypoints()

    @property
    def inflation_radius(self):
        """How far obstacles are grown and the boundary shrunk, metres.

        ``robot_radius``, or ``corner_radius`` when that is larger and the corners are
        rounded: the only conservative way to round a corner is to grow the obstacle.
        """
        if self.inflation == 'round':
            return max(self.robot_radius, self.corner_radius)
        return self.robot_radius

    def _inflate(self):
        radius = self.inflation_radius
        outer = self.boundary
        blocked = unary_union(self.obstacles) if self.obstacles else None
        if radius > 0:
            if self.inflation == 'round':
                radius /= math.cos(math.pi / (4 * ROUND_SEGMENTS))
                style = {'join_style': 'round', 'quad_segs': ROUND_SEGMENTS}
            else:
                style = {'join_style': 'mitre', 'mitre_limit': _MITRE_LIMIT}
            outer = outer.buffer(-radius, **style)
            if blocked is not None:
                blocked = blocked.buffer(radius, **style)
        free = outer.difference(blocked) if blocked is not None else outer
        # Snap away slivers that boolean operations leave at touching edges.
        free = free.buffer(0)
        if free.is_empty:
            raise WorkspaceError('robot_radius' if radius > 0 else 'obstacles',
                                 'no free space is left')
        parts = list(free.geoms) if isinstance(free, MultiPolygon) else [free]
        parts = [p for p in parts if p.area > 1e-9]
        holders = set()
        for wp in self.waypoints:
            for k, part in enumerate(parts):
                if part.contains(shapely.Point(wp.center)):
                    holders.add(k)
        if len(holders) > 1:
            raise WorkspaceError('waypoints', 'the waypoints lie in different connected parts '
                                 'of the free space; no path joins them')
        keep = parts[holders.pop()] if holders else max(parts, key=lambda p: p.area)
        return orient(keep, 1.0)

    def _check_waypoints(self):
        if not self.waypoints:
            raise WorkspaceError('waypoints', 'at least one waypoint is required')
        seen = set()
        for i, wp in enumerate(self.waypoints):
            if wp.id in seen:
                raise WorkspaceError(f'waypoints[{i}].id', f'duplicate id {wp.id}')
            seen.add(wp.id)
            if not self.free_space.contains(wp.region):
                raise WorkspaceError(
                    f'waypoints[{i}]', f'region of waypoint {wp.id} is not fully inside the '
                    f'free space (after inflation by {self.inflation_radius:g} m: '
                    f'robot_radius={self.robot_radius:g}, corner_radius='
                    f'{self.corner_radius:g}, inflation={self.inflation})')
        for i, a in enumerate(self.waypoints):
            for j in range(i + 1, len(self.waypoints)):
                b = self.waypoints[j]
                if a.region.intersects(b.region):
                    raise WorkspaceError(f'waypoints[{j}]', f'region of waypoint {b.id} '
                                         f'overlaps the region of waypoint {a.id}')

    # ------------------------------------------------------------------ loading

    @classmethod
    def from_yaml(cls, path):
        """Load and validate a workspace file.

        Parameters
        ----------
        path : str or os.PathLike
            YAML workspace file; ``map:`` paths are relative to it.

        Returns
        -------
        Workspace
        """
        path = os.fspath(path)
        try:
            with open(path, encoding='utf-8') as stream:
                data = yaml.safe_load(stream)
        except OSError as exc:
            raise WorkspaceError('file', f'cannot read {path}: {exc.strerror}') from exc
        except yaml.YAMLError as exc:
            raise WorkspaceError('file', f'{path} is not valid YAML: {exc}') from exc
        return cls.from_dict(data, base_dir=os.path.dirname(os.path.abspath(path)))

    @classmethod
    def from_dict(cls, data, base_dir=None, defaults=None):
        """Build a workspace from the parsed YAML mapping (see the module docstring).

        Parameters
        ----------
        data : dict
            The parsed file.
        base_dir : str, optional
            Directory that relative ``map:`` paths are resolved against.
        defaults : dict, optional
            Other defaults of ``inflation`` / ``corner_radius`` (:data:`LEGACY_CORNERS`
            for workspaces saved before those keys existed).

        Returns
        -------
        Workspace
        """
        if not isinstance(data, dict):
            raise WorkspaceError('file', 'the top level must be a mapping')
        for key in data:
            if key not in _TOP_KEYS:
                raise WorkspaceError(str(key), f'unknown key (known: {", ".join(_TOP_KEYS)})')
        name = data.get('name', 'workspace')
        if not isinstance(name, str) or not name:
            raise WorkspaceError('name', 'must be a non-empty string')
        radius = _number(data.get('robot_radius', 0.0), 'robot_radius', non_negative=True)
        defaults = defaults or {}
        inflation = _or_default(data.get('inflation'),
                                defaults.get('inflation', DEFAULT_INFLATION))
        corner_radius = _number(_or_default(data.get('corner_radius'),
                                            defaults.get('corner_radius',
                                                         DEFAULT_CORNER_RADIUS)),
                                'corner_radius', non_negative=True)
        cost = _or_default(data.get('cost'), {})
        if not isinstance(cost, dict):
            raise WorkspaceError('cost', 'must be a mapping {alpha, beta}')
        for key in cost:
            if key not in ('alpha', 'beta'):
                raise WorkspaceError(f'cost.{key}', 'unknown key (known: alpha, beta)')
        alpha = _number(cost.get('alpha', 0.5), 'cost.alpha', positive=True)
        beta = _number(cost.get('beta', 0.5), 'cost.beta', positive=True)
        training = _or_default(data.get('training'), {})
        TrainingConfig.from_dict(training)
        waypoints = cls._parse_waypoints(data.get('waypoints'))

        map_source = data.get('map_source')
        if 'map' in data:
            if 'boundary' in data or 'obstacles' in data:
                raise WorkspaceError('map', 'give either map or boundary/obstacles, not both')
            boundary, obstacles, map_source = cls._from_map(data, base_dir, waypoints)
        else:
            if 'map_options' in data:
                raise WorkspaceError('map_options', 'only valid together with map')
            if 'boundary' not in data:
                raise WorkspaceError('boundary', 'required (or give map: FILE.yaml)')
            boundary = _polygon(data['boundary'], 'boundary')
            raw = _or_default(data.get('obstacles'), [])
            if not isinstance(raw, list):
                raise WorkspaceError('obstacles', 'must be a list of polygons')
            obstacles = []
            for i, item in enumerate(raw):
                poly = _polygon(item, f'obstacles[{i}]')
                if not poly.intersects(boundary):
                    raise WorkspaceError(f'obstacles[{i}]', 'lies entirely outside the boundary')
                obstacles.append(poly)
        return cls(name, boundary, obstacles, waypoints, robot_radius=radius, alpha=alpha,
                   beta=beta, training=training, map_source=map_source, inflation=inflation,
                   corner_radius=corner_radius)

    @staticmethod
    def _parse_waypoints(raw):
        if not isinstance(raw, list) or not raw:
            raise WorkspaceError('waypoints', 'required: a non-empty list of '
                                 '{id, center, size}')
        waypoints = []
        for i, item in enumerate(raw):
            key = f'waypoints[{i}]'
            if not isinstance(item, dict):
                raise WorkspaceError(key, 'must be a mapping {id, center, size}')
            for k in item:
                if k not in _WAYPOINT_KEYS:
                    raise WorkspaceError(f'{key}.{k}', 'unknown key (known: id, center, size)')
            for k in _WAYPOINT_KEYS:
                if k not in item:
                    raise WorkspaceError(f'{key}.{k}', 'required')
            wid = item['id']
            if isinstance(wid, bool) or not isinstance(wid, int):
                raise WorkspaceError(f'{key}.id', 'must be an integer')
            center = _pair(item['center'], f'{key}.center')
            size = _pair(item['size'], f'{key}.size')
            if np.any(size <= 0):
                raise WorkspaceError(f'{key}.size', 'both sides must be positive')
            waypoints.append(Waypoint(int(wid), center, size))
        return waypoints

    @staticmethod
    def _from_map(data, base_dir, waypoints):
        from ahpf_nav_ros.core import occupancy_map

        rel = data['map']
        if not isinstance(rel, str) or not rel:
            raise WorkspaceError('map', 'must be the path of a map_server YAML file')
        path = rel if os.path.isabs(rel) else os.path.join(base_dir or os.getcwd(), rel)
        options = _or_default(data.get('map_options'), {})
        if not isinstance(options, dict):
            raise WorkspaceError('map_options', 'must be a mapping')
        keep = np.array([wp.center for wp in waypoints])
        boundary, holes = occupancy_map.free_space_from_map(path, keep, **options)
        # Hash the image as well as the YAML: editing only the PGM changes the map.
        digest = hashlib.sha256()
        with open(path, 'rb') as stream:
            digest.update(stream.read())
        with open(path, encoding='utf-8') as stream:
            image = (yaml.safe_load(stream) or {}).get('image', '')
        image_path = os.path.join(os.path.dirname(path), str(image))
        with open(image_path, 'rb') as stream:
            digest.update(stream.read())
        return boundary, holes, {'map': rel, 'map_sha256': digest.hexdigest(),
                                 'map_options': options}

    # ------------------------------------------------------------------ queries

    @property
    def bounds(self):
        """``(xmin, ymin, xmax, ymax)`` of the free space, metres."""
        return tuple(float(v) for v in self.free_space.bounds)

    @property
    def waypoint_ids(self):
        """Waypoint ids in file order."""
        return [wp.id for wp in self.waypoints]

    def waypoint(self, wid):
        """The waypoint with id ``wid``; KeyError if there is none."""
        for wp in self.waypoints:
            if wp.id == wid:
                return wp
        raise KeyError(f'no waypoint with id {wid} (known: {self.waypoint_ids})')

    def waypoint_for(self, goal):
        """Id of the waypoint whose region holds ``goal`` (2,), or None."""
        goal = np.asarray(goal, dtype=float)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            return None
        for wp in self.waypoints:
            if wp.contains(goal):
                return wp.id
        return None

    def contains(self, points):
        """Whether points lie strictly inside the (inflated) free space.

        Parameters
        ----------
        points : array_like, shape (2,) or (N, 2)
            Positions, metres.

        Returns
        -------
        bool or ndarray of bool, shape (N,)
        """
        pts, single = as_points(points)
        inside = shapely.contains_xy(self.free_space, pts[:, 0], pts[:, 1])
        return bool(inside[0]) if single else inside

    @functools.cached_property
    def edges(self):
        """Every edge of the free space's rings as ``x0 y0 x1 y1`` rows, shape (E, 4), m.

        For the compiled inside test of the rollouts (even-odd rule over all rings).
        """
        rows = [np.concatenate([ring, np.roll(ring, -1, axis=0)], axis=1)
                for ring in self.rings()]
        return np.ascontiguousarray(np.concatenate(rows))

    def rings(self):
        """Boundary rings of the free space, interior on the left of travel.

        Returns
        -------
        list of ndarray, each shape (V, 2)
            Vertices without the closing repeat; exterior first, then holes.
        """
        rings = [self.free_space.exterior] + list(self.free_space.interiors)
        return [np.asarray(r.coords)[:-1] for r in rings]

    # ------------------------------------------------------------------ export

    def to_dict(self):
        """JSON-serialisable raw geometry; :meth:`from_dict` rebuilds the same workspace."""
        out = {
            'name': self.name,
            'robot_radius': self.robot_radius,
            'boundary': _ring_coords(self.boundary.exterior),
            'obstacles': [_ring_coords(o.exterior) for o in self.obstacles],
            'waypoints': [wp.to_dict() for wp in self.waypoints],
            'cost': {'alpha': self.alpha, 'beta': self.beta},
            'training': dict(self.training),
        }
        if self.map_source:
            out['map_source'] = self.map_source
        out['inflation'] = self.inflation
        out['corner_radius'] = self.corner_radius
        return out

    def content_hash(self):
        """sha256 (hex) of the canonical JSON of :meth:`to_dict`."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode()).hexdigest()
