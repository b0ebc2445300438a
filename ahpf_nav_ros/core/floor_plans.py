"""Seeded floor plans with what real sites have, as workspaces and as Nav2 maps.

:func:`generate` draws one plan per seed, deterministically: a rectangular or L-shaped
building (8 x 6 m to 25 x 15 m), optionally a corridor 1-1.5 m wide between two
partition walls, partition walls 0.1-0.3 m thick that touch the outer wall (or a
corridor wall) with a door gap of 0.8-1.2 m or a passage of that width at their far
end, rows of round or square pillars, furniture that touches other furniture, shelves
that leave a narrow passage along a wall (``2 robot_radius`` plus 0.15-0.35 m), a robot
radius from 0 to 0.3 m and 4-8 waypoint regions of 0.4 x 0.4 m, some with an edge
0.05-0.15 m from an inflated wall or in a corner. Every plan is validated by building
its :class:`~ahpf_nav_ros.core.workspace.Workspace`; a failed draw is redrawn.

The result is the polygon form of a workspace file (``name``, ``robot_radius``,
``boundary``, ``obstacles``, ``waypoints``, ``cost``; no ``training:``, so the trainer's
defaults apply). :func:`write_map_form` rasterises a plan into a Nav2 ``map_server`` map
(PGM + YAML, 0.05 m cells, 0 occupied, 254 free, optionally 205 unknown outside the
building) and writes the workspace file that reads it through ``map:``.

All rectangle coordinates are multiples of :data:`GRID` (0.05 m, one map cell), so
axis-aligned walls fall on cell edges and come back from the map unchanged; round
pillars are 12-gons and come back within about a cell. Near-wall waypoints are only
placed against axis-aligned walls, and every waypoint keeps 0.25 m from round pillars,
so the map form of a plan holds the same waypoints.

Units: metres throughout.
"""

import math
import os
from dataclasses import dataclass, field

import numpy as np
import shapely
import yaml
from shapely.geometry import Polygon, box
from shapely.ops import polylabel, unary_union

from ahpf_nav_ros.core.workspace import Workspace

#: Coordinate grid of every rectangle, metres (one map cell).
GRID = 0.05
#: Map cell size of :func:`write_map_form`, metres.
RESOLUTION = 0.05
#: Side of every waypoint region, metres.
REGION = 0.4
#: Clearance of a near-wall waypoint's region from the inflated wall, metres.
NEAR_WALL = (0.05, 0.15)
#: Edges per quarter circle of a round pillar (12-gon).
PILLAR_QUAD_SEGS = 3
#: Every feature kind a plan can have (``FloorPlan.features``).
FEATURES = ('L_shape', 'corridor', 'partition_wall', 'door', 'end_passage',
            'round_pillars', 'square_pillars', 'touching_obstacles', 'narrow_passage',
            'near_wall_waypoint', 'corner_waypoint', 'zero_radius')
SIZES = {'small': (8.0, 11.0), 'medium': (11.0, 18.0), 'large': (18.0, 25.0)}


@dataclass
class FloorPlan:
    """A generated plan and what it contains.

    Attributes
    ----------
    workspace : dict
        The workspace mapping (polygon form), accepted by ``Workspace.from_dict``.
    features : set of str
        Which of :data:`FEATURES` the plan has.
    near_wall : list of int
        Ids of the waypoints placed 0.05-0.15 m from an inflated wall or corner.
    size : tuple of float
        Building bounding box width and height, metres.
    attempts : int
        Draws it took (1 when the first one was valid).
    """

    workspace: dict
    features: set = field(default_factory=set)
    near_wall: list = field(default_factory=list)
    size: tuple = (0.0, 0.0)
    attempts: int = 1


def _snap(value):
    return round(round(value / GRID) * GRID, 2)


def _rect(x0, y0, x1, y1):
    return box(_snap(x0), _snap(y0), _snap(x1), _snap(y1))


def _coords(poly):
    return [[round(float(x), 4), round(float(y), 4)] for x, y in
            np.asarray(poly.exterior.coords)[:-1]]


class _Layout:
    """Obstacles drawn so far, the door keep-out zones and the features seen."""

    def __init__(self, rng, boundary, radius):
        self.rng = rng
        self.boundary = boundary
        self.radius = radius
        self.walls = []          # partition / corridor walls
        self.items = []          # pillars, furniture, shelves
        self.round = []          # round pillars (waypoints keep away from them)
        self.keepout = []        # doors and passages, grown: nothing is put there
        self.features = set()

    @property
    def obstacles(self):
        return self.walls + self.items

    def clear(self, poly, gap):
        """Whether ``poly`` is inside, ``gap`` from the others and off the keep-outs."""
        if not self.boundary.buffer(-gap, join_style='mitre').contains(poly):
            return False
        others = self.obstacles
        if others and unary_union(others).distance(poly) < gap:
            return False
        return not any(k.intersects(poly) for k in self.keepout)

    def wall(self, piece, along, thickness):
        """Add a wall piece (clipped to the building), with a door or an end passage."""
        rng = self.rng
        lo, hi = (piece.bounds[0], piece.bounds[2]) if along == 'x' else \
            (piece.bounds[1], piece.bounds[3])
        if hi - lo < 2.0:
            return
        width = _snap(rng.uniform(0.8, 1.2))
        end = rng.random() < 0.35 and along == 'y'
        x0, y0, x1, y1 = piece.bounds
        for _ in range(10):
            if end:
                # passage at the end away from the outer wall (the office's walls)
                gap = (hi - width, hi + 1.0) if rng.random() < 0.5 else (lo - 1.0, lo + width)
            else:
                start = _snap(rng.uniform(lo + 0.4, hi - 0.4 - width))
                gap = (start, start + width)
            opening = (box(max(gap[0], lo), y0, min(gap[1], hi), y1) if along == 'x'
                       else box(x0, max(gap[0], lo), x1, min(gap[1], hi)))
            # the building must be on both sides of the opening (an L's notch is not)
            if self.boundary.contains(opening.buffer(0.5, join_style='mitre')):
                break
        else:
            return
        self.features.add('end_passage' if end else 'door')
        cut = (box(gap[0], -1e3, gap[1], 1e3) if along == 'x'
               else box(-1e3, gap[0], 1e3, gap[1]))
        rest = piece.difference(cut)
        for part in shapely.get_parts(rest):
            if part.area > thickness * 0.3:
                self.walls.append(part)
        self.keepout.append(opening.buffer(0.9, join_style='mitre'))
        self.features.add('partition_wall')


def _outline(rng, width, height, shape):
    outer = box(0.0, 0.0, width, height)
    if shape == 'rect':
        return outer, None
    nw = _snap(rng.uniform(0.25, 0.45) * width)
    nh = _snap(rng.uniform(0.3, 0.5) * height)
    corner = int(rng.integers(4))
    x0 = 0.0 if corner in (0, 3) else width - nw
    y0 = 0.0 if corner in (0, 1) else height - nh
    notch = box(x0, y0, x0 + nw, y0 + nh)
    return outer.difference(notch), notch


def _corridor(layout, width, height):
    rng = layout.rng
    c = _snap(rng.uniform(1.0, 1.5))
    t = _snap(rng.uniform(0.1, 0.3))
    y0 = _snap(rng.uniform(0.35, 0.55) * height)
    bands = []
    for lo in (y0 - t, y0 + c):
        band = _rect(-1.0, lo, width + 1.0, lo + t).intersection(layout.boundary)
        for piece in shapely.get_parts(band):
            layout.wall(piece, 'x', t)
        bands.append((lo, lo + t))
    layout.features.add('corridor')
    return (bands[0][0], bands[1][1])


def _partitions(layout, width, height, corridor):
    rng = layout.rng
    spans = [(0.0, height)] if corridor is None else [(0.0, corridor[0]),
                                                      (corridor[1], height)]
    count = int(rng.integers(1, 4))
    xs = []
    for _ in range(count * 4):
        if len(xs) >= count:
            break
        x = _snap(rng.uniform(2.0, width - 2.3))
        if any(abs(x - other) < 2.5 for other in xs):
            continue
        t = _snap(rng.uniform(0.1, 0.3))
        span = spans[int(rng.integers(len(spans)))]
        strip = _rect(x, span[0] - 1.0, x + t, span[1] + 1.0)
        # A wall must not cut through a door of the corridor.
        if any(k.intersects(strip) for k in layout.keepout):
            continue
        clipped = _rect(x, span[0], x + t, span[1]).intersection(layout.boundary)
        for piece in shapely.get_parts(clipped):
            layout.wall(piece, 'y', t)
        xs.append(x)


def _pillars(layout, width, height):
    rng = layout.rng
    kind = 'round_pillars' if rng.random() < 0.5 else 'square_pillars'
    size = _snap(rng.uniform(0.2, 0.5))
    spacing = rng.uniform(1.5, 3.5)
    gap = 2 * layout.radius + 0.5
    horizontal = width >= height or rng.random() < 0.3
    span = width if horizontal else height
    count = int(np.clip(rng.integers(3, 7), 2, max(2, int((span - 2.0) / spacing))))
    for _ in range(20):
        if horizontal:
            y = rng.uniform(1.5, height - 1.5)
            x0 = rng.uniform(1.0, max(1.0, width - 1.0 - spacing * (count - 1)))
            centres = [(x0 + k * spacing, y) for k in range(count)]
        else:
            x = rng.uniform(1.5, width - 1.5)
            y0 = rng.uniform(1.0, max(1.0, height - 1.0 - spacing * (count - 1)))
            centres = [(x, y0 + k * spacing) for k in range(count)]
        made = []
        for cx, cy in centres:
            cx, cy = _snap(cx), _snap(cy)
            if kind == 'round_pillars':
                poly = shapely.Point(cx, cy).buffer(size / 2, quad_segs=PILLAR_QUAD_SEGS)
            else:
                poly = _rect(cx - size / 2, cy - size / 2, cx + size / 2, cy + size / 2)
            if layout.clear(poly, gap) and all(poly.distance(m) >= gap for m in made):
                made.append(poly)
        if len(made) >= 2:
            layout.items.extend(made)
            if kind == 'round_pillars':
                layout.round.extend(made)
            layout.features.add(kind)
            return


def _furniture(layout, width, height):
    """A table with a cabinet against one side, or two boxes meeting at a corner."""
    rng = layout.rng
    gap = 2 * layout.radius + 0.5
    for _ in range(40):
        w, d = _snap(rng.uniform(0.8, 1.6)), _snap(rng.uniform(0.6, 1.0))
        x, y = _snap(rng.uniform(0.5, width - w - 0.5)), _snap(rng.uniform(0.5, height - d - 0.5))
        table = _rect(x, y, x + w, y + d)
        if rng.random() < 0.6:
            cw, ch = _snap(rng.uniform(0.4, 0.6)), _snap(rng.uniform(0.5, min(1.2, d + 0.4)))
            other = _rect(x + w, y, x + w + cw, y + ch)      # shares the table's right side
        else:
            s = _snap(rng.uniform(0.4, 0.7))
            other = _rect(x + w, y + d, x + w + s, y + d + s)  # meets it at one corner
        group = table.union(other)
        if layout.clear(group, gap):
            layout.items.extend([table, other])
            layout.features.add('touching_obstacles')
            return


def _shelf(layout, width, height):
    """A shelf along an outer wall leaving a narrow passage behind it."""
    rng = layout.rng
    r = layout.radius
    gap = 2 * r + 0.5
    for _ in range(40):
        passage = math.ceil((2 * r + rng.uniform(0.15, 0.35)) / GRID) * GRID
        length, depth = _snap(rng.uniform(1.5, 3.0)), _snap(rng.uniform(0.4, 0.6))
        side = int(rng.integers(4))
        if side in (0, 1):
            x = _snap(rng.uniform(0.8, width - length - 0.8))
            y = passage if side == 0 else height - passage - depth
            shelf = _rect(x, y, x + length, y + depth)
        else:
            y = _snap(rng.uniform(0.8, height - length - 0.8))
            x = passage if side == 2 else width - passage - depth
            shelf = _rect(x, y, x + depth, y + length)
        # Only the outer wall may be nearer than the usual gap, and it is `passage` away.
        if not layout.boundary.buffer(-passage + 1e-6, join_style='mitre').contains(shelf):
            continue
        others = layout.obstacles
        if others and unary_union(others).distance(shelf) < gap:
            continue
        if any(k.intersects(shelf.buffer(gap)) for k in layout.keepout):
            continue
        layout.items.append(shelf)
        layout.features.add('narrow_passage')
        return


def _inflated_free_space(boundary, obstacles, radius):
    """The trainer's free space, built by the real Workspace around a probe waypoint."""
    raw = boundary.difference(unary_union(obstacles)) if obstacles else boundary
    parts = sorted(shapely.get_parts(raw), key=lambda p: -p.area)
    pole = polylabel(parts[0], tolerance=0.01)
    data = {'name': 'probe', 'robot_radius': radius,
            'boundary': _coords(boundary),
            'obstacles': [_coords(o) for o in obstacles],
            'waypoints': [{'id': 0, 'center': [pole.x, pole.y], 'size': [1e-3, 1e-3]}]}
    return Workspace.from_dict(data).free_space


def _axis_aligned(p, q):
    return abs(p[0] - q[0]) < 1e-9 or abs(p[1] - q[1]) < 1e-9


def _corner_centres(free):
    """Centres of regions tucked into the right-angled convex corners of ``free``."""
    out = []
    for ring in [free.exterior] + list(free.interiors):
        xy = np.asarray(ring.coords)[:-1]
        for k in range(len(xy)):
            prev, v, nxt = xy[k - 1], xy[k], xy[(k + 1) % len(xy)]
            a, b = v - prev, nxt - v
            la, lb = np.hypot(*a), np.hypot(*b)
            if la < REGION + 0.3 or lb < REGION + 0.3:
                continue
            if not (_axis_aligned(prev, v) and _axis_aligned(v, nxt)):
                continue
            # free space on the left of travel: a left turn is a convex corner
            if a[0] * b[1] - a[1] * b[0] <= 0:
                continue
            out.append((v, -a / la, b / lb))
    return out


def _wall_spots(free):
    """Axis-aligned free-space edges long enough to put a region against."""
    out = []
    for ring in [free.exterior] + list(free.interiors):
        xy = np.asarray(ring.coords)
        for p, q in zip(xy[:-1], xy[1:]):
            length = np.hypot(*(q - p))
            if length >= REGION + 1.0 and _axis_aligned(p, q):
                t = (q - p) / length
                out.append((p, t, length, np.array([-t[1], t[0]])))
    return out


def _place_waypoints(rng, free, count, round_pillars, spacing):
    """Waypoint regions: about a third near walls (one in a corner), the rest anywhere."""
    half = REGION / 2
    near_round = unary_union(round_pillars).buffer(0.25 + 0.35) if round_pillars else None
    shapely.prepare(free)
    boundary = free.boundary
    placed, near, kinds = [], [], set()

    def fits(centre, clearance):
        region = box(centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half)
        if not free.contains(region):
            return False
        dist = region.distance(boundary)
        if dist < clearance[0] - 1e-9 or dist > clearance[1] + 1e-9:
            return False
        if near_round is not None and near_round.intersects(region):
            return False
        return all(np.hypot(*(centre - c)) >= spacing for c in placed)

    corners = _corner_centres(free)
    walls = _wall_spots(free)
    n_near = max(1, int(round(count / 3)))
    for _ in range(60):
        if len(near) >= 1 or not corners:
            break
        v, u1, u2 = corners[int(rng.integers(len(corners)))]
        c = rng.uniform(*NEAR_WALL)
        centre = np.round(v + (c + half) * (u1 + u2), 4)
        if fits(centre, NEAR_WALL):
            placed.append(centre)
            near.append(len(placed) - 1)
            kinds.add('corner_waypoint')
    for _ in range(200):
        if len(near) >= n_near or not walls:
            break
        p, t, length, n = walls[int(rng.integers(len(walls)))]
        s = rng.uniform(half + 0.5, length - half - 0.5)
        c = rng.uniform(*NEAR_WALL)
        centre = np.round(p + s * t + (c + half) * n, 4)
        if fits(centre, NEAR_WALL):
            placed.append(centre)
            near.append(len(placed) - 1)
            kinds.add('near_wall_waypoint')
    xmin, ymin, xmax, ymax = free.bounds
    for _ in range(2000):
        if len(placed) >= count:
            break
        centre = np.round(rng.uniform([xmin, ymin], [xmax, ymax]), 2)
        if fits(centre, (0.25, np.inf)):
            placed.append(centre)
    return placed, near, kinds


def _draw(rng, seed, size, shape, radius, n_waypoints):
    lo, hi = SIZES[size] if size else (8.0, 25.0)
    width = round(rng.uniform(lo, hi), 1)
    height = round(float(np.clip(rng.uniform(0.45, 0.75) * width, 6.0, 15.0)), 1)
    shape = shape or ('L' if rng.random() < 0.5 else 'rect')
    if radius is None:
        radius = 0.0 if rng.random() < 0.25 else round(rng.uniform(0.05, 0.3), 2)
    count = n_waypoints or int(rng.integers(4, 9))
    boundary, _ = _outline(rng, width, height, shape)
    layout = _Layout(rng, boundary, radius)
    if shape == 'L':
        layout.features.add('L_shape')
    if radius == 0.0:
        layout.features.add('zero_radius')
    corridor = _corridor(layout, width, height) if rng.random() < 0.5 else None
    _partitions(layout, width, height, corridor)
    if rng.random() < 0.7:
        _pillars(layout, width, height)
    for _ in range(int(rng.integers(1, 3))):
        _furniture(layout, width, height)
    if rng.random() < 0.7:
        _shelf(layout, width, height)
    obstacles = [o for o in layout.obstacles if o.area > 1e-9]
    free = _inflated_free_space(boundary, obstacles, radius)
    raw = boundary.difference(unary_union(obstacles))
    if free.area < 0.6 * raw.area:
        return None                 # rooms cut off (by inflation or a doorless wall)
    spacing = 1.2 if width < 12 else 2.0
    centres, near, kinds = _place_waypoints(rng, free, count, layout.round, spacing)
    if len(centres) < 4:
        return None
    layout.features |= kinds
    data = {
        'name': f'gen-{seed:02d}',
        'robot_radius': radius,
        'boundary': _coords(boundary),
        'obstacles': [_coords(o) for o in obstacles],
        'waypoints': [{'id': k + 1, 'center': [float(c[0]), float(c[1])],
                       'size': [REGION, REGION]} for k, c in enumerate(centres)],
        'cost': {'alpha': 0.5, 'beta': 0.5},
    }
    Workspace.from_dict(data)       # raises if the draw is invalid
    return FloorPlan(data, layout.features, [k + 1 for k in near], (width, height))


def build_plan(seed, size=None, shape=None, robot_radius=None, n_waypoints=None,
               max_attempts=30):
    """Draw the floor plan of ``seed`` with its feature list.

    Parameters
    ----------
    seed : int
        Non-negative; the same seed and options always give the same plan.
    size : {'small', 'medium', 'large'}, optional
        Building width range 8-11, 11-18 or 18-25 m (default: any, 8-25 m).
    shape : {'rect', 'L'}, optional
        Outer wall; default drawn (L-shaped half of the time).
    robot_radius : float, optional
        Metres, 0-0.3; default drawn (0 a quarter of the time, else 0.05-0.3).
    n_waypoints : int, optional
        4-8; default drawn.
    max_attempts : int
        Draws tried before giving up.

    Returns
    -------
    FloorPlan

    Raises
    ------
    ValueError
        Bad options, naming the option, or no valid plan in ``max_attempts`` draws.
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f'seed: must be a non-negative integer, got {seed!r}')
    if size is not None and size not in SIZES:
        raise ValueError(f'size: must be one of {", ".join(SIZES)}, got {size!r}')
    if shape not in (None, 'rect', 'L'):
        raise ValueError(f"shape: must be 'rect' or 'L', got {shape!r}")
    if robot_radius is not None and not 0.0 <= float(robot_radius) <= 0.3:
        raise ValueError(f'robot_radius: must lie in [0, 0.3] m, got {robot_radius!r}')
    if n_waypoints is not None and not 4 <= int(n_waypoints) <= 8:
        raise ValueError(f'n_waypoints: must lie in 4..8, got {n_waypoints!r}')
    errors = []
    for attempt in range(max_attempts):
        rng = np.random.default_rng([int(seed), attempt])
        try:
            plan = _draw(rng, int(seed), size, shape,
                         None if robot_radius is None else float(robot_radius),
                         None if n_waypoints is None else int(n_waypoints))
        except ValueError as exc:      # WorkspaceError included: draw again
            errors.append(str(exc))
            continue
        if plan is not None:
            plan.attempts = attempt + 1
            return plan
        errors.append('rooms cut off, or fewer than 4 waypoint regions fitted')
    raise ValueError(f'seed: no valid plan for seed {seed} in {max_attempts} draws '
                     f'(last: {errors[-1] if errors else "none"})')


def generate(seed, **options):
    """The workspace mapping of seed ``seed`` (see :func:`build_plan` for options).

    Returns
    -------
    dict
        Polygon form of a workspace file, accepted by ``Workspace.from_dict``.
    """
    return build_plan(seed, **options).workspace


def pillar_hall():
    """A hall with nine round pillars, like a user's Nav2 map (robot radius 0.12 m).

    6.6 m x 4.4 m, a 3 x 3 grid of round pillars 0.3 m across; about 36 m of inflated
    free-space boundary and 9 holes. Polygon form; :func:`write_map_form` makes the
    Nav2 map the suite uses.

    Returns
    -------
    dict
        Workspace mapping.
    """
    pillars = [shapely.Point(x, y).buffer(0.15, quad_segs=PILLAR_QUAD_SEGS)
               for x in (1.7, 3.3, 4.9) for y in (1.1, 2.2, 3.3)]
    centres = [(0.6, 0.6), (6.0, 0.6), (6.0, 3.8), (0.6, 3.8), (2.5, 1.65), (4.1, 2.75)]
    return {
        'name': 'pillars',
        'robot_radius': 0.12,
        'boundary': [[0.0, 0.0], [6.6, 0.0], [6.6, 4.4], [0.0, 4.4]],
        'obstacles': [_coords(p) for p in pillars],
        'waypoints': [{'id': k + 1, 'center': list(c), 'size': [REGION, REGION]}
                      for k, c in enumerate(centres)],
        'cost': {'alpha': 0.5, 'beta': 0.5},
    }


def write_map_form(plan, directory, stem=None, unknown_outside=True, wall_thickness=0.15,
                   resolution=RESOLUTION):
    """Rasterise a plan into a Nav2 map and write the workspace file that reads it.

    Parameters
    ----------
    plan : dict
        Polygon-form workspace mapping (e.g. from :func:`generate`).
    directory : str or os.PathLike
        Where to write ``STEM_map.pgm``, ``STEM_map.yaml`` and ``STEM.yaml``.
    stem : str, optional
        File stem; default the plan's name.
    unknown_outside : bool
        Cells beyond ``wall_thickness`` outside the building are unknown (205), as
        map_saver writes unexplored space; otherwise occupied (0).
    wall_thickness : float
        Occupied band drawn outside the building's outline, metres.
    resolution : float
        Cell side, metres.

    Returns
    -------
    str
        Path of the workspace YAML (``map: STEM_map.yaml``).

    Raises
    ------
    ValueError
        If the map form does not hold the plan's waypoints (not expected: see the
        module docstring), naming the waypoint.
    """
    from ahpf_nav_ros.core import occupancy_map as om

    directory = os.fspath(directory)
    os.makedirs(directory, exist_ok=True)
    stem = stem or plan['name']
    obstacles = [Polygon(o) for o in plan.get('obstacles') or []]
    image, origin = om.rasterise_polygons(Polygon(plan['boundary']), obstacles, resolution,
                                          margin=wall_thickness + 0.35,
                                          wall_thickness=wall_thickness)
    if not unknown_outside:
        image[image == om.PIXEL_UNKNOWN] = om.PIXEL_OCCUPIED
    om.write_map(os.path.join(directory, f'{stem}_map.yaml'), image, resolution, origin)
    data = {key: plan[key] for key in ('name', 'robot_radius', 'waypoints', 'cost')
            if key in plan}
    data['map'] = f'{stem}_map.yaml'
    path = os.path.join(directory, f'{stem}.yaml')
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write(f'# {stem}: Nav2 map form of a generated floor plan '
                     '(ahpf_nav_ros.core.floor_plans)\n')
        yaml.safe_dump(data, stream, sort_keys=False, default_flow_style=None)
    try:
        Workspace.from_yaml(path)
    except ValueError as exc:
        raise ValueError(f'{stem}: the map form does not hold the plan: {exc}') from exc
    return path
