"""The map suite: every entry builds with the trainer's defaults; the CI subset is small."""

import numpy as np
import pytest
from shapely.geometry import Point, box

from ahpf_nav_ros.core import map_suite
from ahpf_nav_ros.core.basis import build_basis
from ahpf_nav_ros.core.config import TrainingConfig
from ahpf_nav_ros.core.workspace import DEFAULT_INFLATION, Workspace


@pytest.fixture(scope='module')
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp('suite'))


@pytest.fixture(scope='module')
def built(cache):
    """Suite entries by name, each built once for the module (the depot takes ~1 s)."""
    entries = {}

    def get(name):
        if name not in entries:
            entries[name] = map_suite.load(name, cache)
        return entries[name]

    return get


@pytest.mark.parametrize('name', map_suite.names() + ['small-00', 'small-01'])
def test_every_entry_builds_with_the_defaults(name, cache, built):
    entry = built(name)
    ws = entry.workspace
    assert entry.name == name
    assert ws.training == {} and ws.training_config == TrainingConfig()
    assert ws.inflation == DEFAULT_INFLATION == 'round'
    assert len(ws.waypoints) >= 4
    centres = np.array([wp.center for wp in ws.waypoints])
    assert np.all(ws.contains(centres))
    assert not np.any(entry.collision_test()(centres))
    if entry.kind == 'map':
        assert entry.map_yaml and ws.map_source
        if name not in ('warehouse', 'depot'):
            assert entry.map_yaml.startswith(cache)          # written on the fly, not in the repo


def test_the_suite_has_what_the_issue_asks_for(built):
    assert len([n for n in map_suite.names() if n.startswith('gen-')]) >= 20
    kinds = {n: built(n).kind for n in map_suite.names(6)}
    assert kinds['depot'] == kinds['warehouse'] == kinds['pillars'] == 'map'
    assert kinds['gen-01'] == kinds['gen-04'] == 'map' and kinds['gen-00'] == 'polygon'
    office = built('office').workspace
    assert (office.robot_radius, len(office.waypoints), len(office.obstacles)) == (0.0, 6, 5)
    xmin, ymin, xmax, ymax = office.boundary.bounds
    assert (xmax - xmin, ymax - ymin) == (12.0, 8.0)
    depot = built('depot').workspace
    assert depot.robot_radius == 0.25 and 5 <= len(depot.waypoints) <= 6


def test_ci_subset_is_small(built):
    assert 3 <= len(map_suite.CI) <= 4
    for name in map_suite.CI:
        ws = built(name).workspace
        panels, _ = build_basis(ws, ws.training_config)
        xmin, ymin, xmax, ymax = ws.boundary.bounds
        assert max(xmax - xmin, ymax - ymin) <= 11.0, name
        assert len(panels) <= 500, name


def test_warehouse_overrides_are_stripped():
    data = {'name': 'w', 'training': {'iterations': 4}, 'inflation': 'round', 'map': 'm'}
    assert map_suite.strip_overrides(data) == {'name': 'w', 'map': 'm'}


def test_collision_test_uses_the_raw_obstacles_and_the_radius(cache):
    entry = map_suite.load('paper', cache)
    test = entry.collision_test()
    # the wall spans y 2.35-2.65 for x < 1.9; radius 0 on the paper map
    points = np.array([[1.0, 2.5], [1.0, 2.3], [-0.1, 1.0]])
    assert test(points).tolist() == [True, False, True]
    data = dict(map_suite.strip_overrides(entry.workspace.to_dict()), robot_radius=0.1)
    wider = map_suite.SuiteMap('paper-0.1', Workspace.from_dict(data), 'polygon', 'test')
    points = np.array([[1.0, 2.3], [1.0, 2.2]])
    assert wider.collision_test()(points).tolist() == [True, False]


def test_map_entries_are_judged_on_cells(cache):
    entry = map_suite.load('pillars', cache)
    test = entry.collision_test()
    blocked = entry.blocked()
    # the pillar at (1.7, 1.1): its centre, then 0.1 m and 0.14 m right of its cells
    # (robot radius 0.12 m)
    assert blocked.contains(Point(1.7, 1.1))
    right = blocked.intersection(box(1.4, 0.8, 2.0, 1.4)).bounds[2]
    points = np.array([[1.7, 1.1], [right + 0.1, 1.1], [right + 0.14, 1.1]])
    assert test(points).tolist() == [True, True, False]


def test_errors_name_what_is_wrong(monkeypatch):
    with pytest.raises(KeyError, match='no such suite entry'):
        map_suite.load('gen-x')
    with pytest.raises(ValueError, match='^cache_dir: pillars'):
        map_suite.load('pillars')
    monkeypatch.setattr(map_suite, 'DEPOT_PATHS', ('/nonexistent/a.yaml', '/nope/b.yaml'))
    with pytest.raises(FileNotFoundError, match='tried /nonexistent/a.yaml, /nope/b.yaml'):
        map_suite.load('depot')
