"""An interrupted training run leaves the previous policy directory loadable."""

import json
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest
import yaml

from ahpf_nav_ros.core.pipeline import check_workspace, train_workspace
from ahpf_nav_ros.core.policy_set import PolicySet
from conftest import PAPER_YAML


def test_interrupt_before_commit_keeps_the_old_directory(
        tmp_path, paper_policy_dir, paper_workspace, paper_config):
    directory, old_set, _ = paper_policy_dir
    work = tmp_path / 'policies'
    shutil.copytree(directory, work)
    before = {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()}

    def interrupt(message):
        # The transition costs come after every waypoint is trained, before the commit.
        if message.startswith('transition costs'):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        # A new seed changes the settings hash, so every waypoint is retrained.
        train_workspace(paper_workspace, work, config=replace(paper_config, method='initial'),
                        seed=99, log=interrupt)
    after = {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()}
    # the old files as they were; beside them what the run finished, for the next run:
    # the checkpoint and the policy files it names (the same bytes as the old ones here,
    # as the seed does not change an initial policy, so the same content-named files)
    assert {name: after[name] for name in before} == before
    from ahpf_nav_ros.core.pipeline import CHECKPOINT

    saved = json.loads(after[CHECKPOINT])
    assert [e['id'] for e in saved['waypoints']] == [1, 2, 3, 4]
    assert set(after) == set(before) | {CHECKPOINT}
    assert {e[key] for e in saved['waypoints'] for key in ('file', 'initial_file')} <= set(after)
    reloaded = PolicySet.load(work)
    pts = np.random.default_rng(1).uniform(0.2, 4.8, (50, 2))
    goal = paper_workspace.waypoint(2).center
    np.testing.assert_array_equal(reloaded.velocity(pts, goal), old_set.velocity(pts, goal))


def _wide_regions():
    """The paper workspace with 1.2 m regions and a 2 x 2 goal grid: waypoint 2's
    fields are safe at its four training goals but not half-way between them (without
    wall doublets; with them the blend holds)."""
    from ahpf_nav_ros.core.workspace import Workspace

    with open(PAPER_YAML, encoding='utf-8') as stream:
        data = yaml.safe_load(stream)
    for wp in data['waypoints']:
        wp['size'] = [1.2, 1.2]
    data['training'] = {'rbf_grid': 2, 'refine_rounds': 1, 'wall_doublets': False}
    return Workspace.from_dict(data, base_dir=os.path.dirname(PAPER_YAML))


def test_a_dense_failure_between_training_goals_adds_goals(tmp_path):
    from ahpf_nav_ros.core.basis import build_basis
    from ahpf_nav_ros.core.pipeline import check_waypoint
    from ahpf_nav_ros.core.policy import goal_features_for
    from ahpf_nav_ros.core.safety import dense_check, dense_check_goals

    ws = _wide_regions()
    config = ws.training_config
    coarse = check_waypoint(ws, 2, replace(config, refine_rounds=0), log=lambda m: None)
    assert not coarse['feasible']
    assert coarse['details']['kind'] == 'dense'
    worst = np.asarray(coarse['details']['goal'])
    centres = goal_features_for(ws.waypoint(2), config).centers
    assert len(centres) == 4
    assert np.min(np.linalg.norm(centres - worst, axis=1)) > 1e-6

    lines = []
    train_workspace(ws, tmp_path, config=replace(config, method='initial'), waypoints=[2],
                    log=lines.append)
    assert any('3 x 3 training goals' in line for line in lines)
    policy = PolicySet.load(tmp_path).policy(2)
    assert len(policy.features.centers) == 9
    # the finer grid's dense check (5 x 5 goals: every half-way goal of 3 x 3) passes
    finer = replace(config, rbf_grid=3)
    assert len(dense_check_goals(ws.waypoint(2), finer)) == 25
    panels, _ = build_basis(ws, config)
    assert dense_check(policy, panels, ws.waypoint(2), finer).passed


def test_a_part_leaves_an_existing_manifest_alone(tmp_path, paper_policy_dir, paper_workspace,
                                                  paper_config):
    directory, old_set, _ = paper_policy_dir
    work = tmp_path / 'policies'
    shutil.copytree(directory, work)
    manifest = (work / 'manifest.json').read_bytes()
    with pytest.raises(ValueError, match=r'no waypoint \[9\]'):
        train_workspace(paper_workspace, work, config=replace(paper_config, method='initial'),
                        only=[9], log=lambda m: None)
    with pytest.raises(ValueError, match=r'no waypoint \[9\]'):
        check_workspace(paper_workspace, waypoints=[1, 9], log=lambda m: None)
    # a new seed: waypoint 3 is trained again, into the checkpoint only
    part = train_workspace(paper_workspace, work, config=replace(paper_config, method='initial'),
                           seed=5, only=[3], log=lambda m: None)
    assert part.waypoint_ids == [3] and part.manifest['partial'] is True
    assert [e['id'] for e in part.manifest['waypoints']] == [3]
    assert (work / 'manifest.json').read_bytes() == manifest
    checkpoint = json.loads((work / 'checkpoint.json').read_text())
    assert [e['id'] for e in checkpoint['waypoints']] == [3]
    assert PolicySet.load(work).waypoint_ids == old_set.waypoint_ids
