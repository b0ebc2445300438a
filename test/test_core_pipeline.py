"""An interrupted training run leaves the previous policy directory loadable."""

import shutil
from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core.pipeline import train_workspace
from ahpf_nav_ros.core.policy_set import PolicySet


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
    assert after == before
    reloaded = PolicySet.load(work)
    pts = np.random.default_rng(1).uniform(0.2, 4.8, (50, 2))
    goal = paper_workspace.waypoint(2).center
    np.testing.assert_array_equal(reloaded.velocity(pts, goal), old_set.velocity(pts, goal))
