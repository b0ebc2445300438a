"""The map suite the trainer's defaults are chosen and judged on.

Named entries, each giving a :class:`SuiteMap` (a :class:`Workspace` and how to judge
collisions on it) through :func:`load`:

``paper``
    ``config/paper_workspace.yaml`` (5 m x 5 m, the paper's synthetic map).
``warehouse``
    ``config/warehouse.yaml`` (a Nav2 map, 20 m x 12 m) *without* its ``training:``
    overrides and its ``inflation: round``: the suite judges the defaults.
``depot``
    Nav2's depot map (30 m x 15 m), read from ``../shared/maps/nav2_depot/`` beside the
    repository (never copied into it), six waypoints chosen here, robot radius 0.25 m.
``office``
    ``config/office.yaml``: the 12 m x 8 m office of issue 10 (0.2 m partition walls,
    robot radius 0).
``pillars``
    A hall with nine round pillars drawn as a Nav2 map (:func:`floor_plans.pillar_hall`,
    robot radius 0.12 m, ~36 m of free-space boundary, 9 holes).
``gen-NN``
    Floor plan of seed NN (:mod:`floor_plans`); every third one (NN % 3 == 1) goes
    through a Nav2 map and the map reader.
``small-NN``
    Small plans (8-11 m, four waypoints) for tests; ``small-01`` is in map form.

Map-form entries are written into the ``cache_dir`` the caller gives (a temporary
directory, not the repository). :data:`CI` lists the small, fast subset the tests use.
"""

import os
from dataclasses import dataclass

import shapely
import yaml
from shapely.geometry import box
from shapely.ops import unary_union

from ahpf_nav_ros.core import floor_plans
from ahpf_nav_ros.core import occupancy_map as om
from ahpf_nav_ros.core.workspace import Workspace

#: The repository root (two levels above this file's package).
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: Where the depot map is looked for, in order.
DEPOT_PATHS = (os.path.join(ROOT, '..', 'shared', 'maps', 'nav2_depot', 'depot.yaml'),
               '/work/shared/maps/nav2_depot/depot.yaml')
#: Waypoint centres chosen on the depot map (metres, map frame): the open floor on the
#: left, the middle, the top right, between the box rows and by the right wall.
DEPOT_WAYPOINTS = ((3.0, 3.0), (3.0, 12.5), (12.0, 7.5), (19.0, 12.5), (27.5, 10.0),
                   (22.5, 5.3))
DEPOT_ROBOT_RADIUS = 0.25
#: Workspace keys that override a default; stripped from the fixed entries' files.
OVERRIDES = ('training', 'inflation')
FIXED = ('paper', 'warehouse', 'depot', 'office', 'pillars')
#: Small and quick: what the tests run.
CI = ('paper', 'pillars', 'small-00', 'small-01')
#: Generated entries in the benchmark by default.
DEFAULT_COUNT = 20


@dataclass
class SuiteMap:
    """One suite entry, built.

    Attributes
    ----------
    name : str
    workspace : Workspace
        No ``training:`` overrides: ``workspace.training_config`` is the defaults.
    kind : str
        ``'map'`` (read from a Nav2 map) or ``'polygon'``.
    source : str
        Where it came from (a file, or the generator and seed).
    map_yaml : str or None
        The Nav2 map file of a map-form entry.
    """

    name: str
    workspace: Workspace
    kind: str
    source: str
    map_yaml: str = None

    def blocked(self):
        """What the robot must not touch, metres (shapely geometry).

        Map form: the squares of every cell the map does not mark free (and a frame
        off the image). Polygon form: the raw obstacles and everything outside the raw
        boundary (before any inflation).
        """
        if self.kind == 'map':
            return om.blocked_cells(om.read_map(self.map_yaml))
        ws = self.workspace
        xmin, ymin, xmax, ymax = ws.boundary.bounds
        frame = box(xmin - 1.0, ymin - 1.0, xmax + 1.0, ymax + 1.0)
        return unary_union([frame.difference(ws.boundary)] + list(ws.obstacles))

    def collision_test(self):
        """``test(points (N, 2)) -> (N,) bool``: the robot's disc there touches blocked."""
        return om.disc_overlap_test(self.blocked(), self.workspace.robot_radius)


def names(count=DEFAULT_COUNT):
    """Entry names: the fixed maps, then ``gen-00`` .. ``gen-{count - 1}``."""
    return list(FIXED) + [f'gen-{k:02d}' for k in range(int(count))]


def depot_map_path():
    """The depot map's YAML file.

    Raises
    ------
    FileNotFoundError
        Naming every path tried.
    """
    for path in DEPOT_PATHS:
        if os.path.isfile(path):
            return os.path.normpath(path)
    raise FileNotFoundError('depot: the Nav2 depot map is not there; tried '
                            + ', '.join(os.path.normpath(p) for p in DEPOT_PATHS))


def strip_overrides(data, keys=OVERRIDES):
    """A workspace mapping without the keys that override the trainer's defaults."""
    return {k: v for k, v in data.items() if k not in keys}


def _from_file(name, relpath):
    path = os.path.join(ROOT, relpath)
    with open(path, encoding='utf-8') as stream:
        data = strip_overrides(yaml.safe_load(stream))
    ws = Workspace.from_dict(data, base_dir=os.path.dirname(path))
    map_yaml = (os.path.join(os.path.dirname(path), data['map']) if 'map' in data
                else None)
    return SuiteMap(name, ws, 'map' if map_yaml else 'polygon', relpath, map_yaml)


def _depot():
    path = depot_map_path()
    data = {'name': 'depot', 'robot_radius': DEPOT_ROBOT_RADIUS, 'map': path,
            'waypoints': [{'id': k + 1, 'center': list(c), 'size': [0.4, 0.4]}
                          for k, c in enumerate(DEPOT_WAYPOINTS)],
            'cost': {'alpha': 0.5, 'beta': 0.5}}
    return SuiteMap('depot', Workspace.from_dict(data), 'map', path, path)


def _map_form(name, plan, cache_dir, source):
    if cache_dir is None:
        raise ValueError(f'cache_dir: {name} is a Nav2 map written on the fly; give a '
                         'directory to write it into (a temporary one)')
    path = floor_plans.write_map_form(plan, cache_dir, stem=name)
    ws = Workspace.from_yaml(path)
    return SuiteMap(name, ws, 'map', source, os.path.join(cache_dir, f'{name}_map.yaml'))


def _generated(name, cache_dir):
    family, _, number = name.partition('-')
    if family not in ('gen', 'small') or not number.isdigit():
        known = ', '.join(FIXED)
        raise KeyError(f'{name!r}: no such suite entry (known: {known}, gen-NN, small-NN)')
    seed = int(number)
    if family == 'gen':
        plan, to_map = floor_plans.generate(seed), seed % 3 == 1
        source = f'floor_plans.generate({seed})'
    else:
        plan = floor_plans.generate(seed, size='small', n_waypoints=4)
        to_map = seed % 2 == 1
        source = f"floor_plans.generate({seed}, size='small', n_waypoints=4)"
    plan = dict(plan, name=name)
    if to_map:
        return _map_form(name, plan, cache_dir, source + ', map form')
    return SuiteMap(name, Workspace.from_dict(plan), 'polygon', source)


def load(name, cache_dir=None):
    """Build one suite entry.

    Parameters
    ----------
    name : str
        See the module docstring.
    cache_dir : str, optional
        Where map-form entries (``pillars``, some ``gen-NN`` / ``small-NN``) write
        their Nav2 map; required for those.

    Returns
    -------
    SuiteMap

    Raises
    ------
    KeyError
        Unknown name.
    FileNotFoundError
        ``depot`` when the map is absent (naming the paths tried).
    ValueError
        A map-form entry without ``cache_dir``.
    """
    if name == 'paper':
        return _from_file(name, os.path.join('config', 'paper_workspace.yaml'))
    if name == 'warehouse':
        return _from_file(name, os.path.join('config', 'warehouse.yaml'))
    if name == 'office':
        return _from_file(name, os.path.join('config', 'office.yaml'))
    if name == 'depot':
        return _depot()
    if name == 'pillars':
        return _map_form(name, floor_plans.pillar_hall(), cache_dir,
                         'floor_plans.pillar_hall(), map form')
    return _generated(name, cache_dir)


def boundary_stats(workspace):
    """Free-space boundary length (m) and number of holes of a workspace."""
    free = workspace.free_space
    return float(free.length), len(free.interiors)


def covered_blocked_area(region, blocked):
    """Area (m^2) of ``region`` lying on ``blocked``; 0 up to floating-point noise."""
    return float(shapely.area(shapely.intersection(region, blocked)))
