"""Session fixtures shared by the core tests (no ROS imports, nothing autouse).

The paper workspace's safe initial policies are expensive (~15 s for the four
waypoints), so they are computed once per session: once directly with
``safety.initial_policy`` (the in-memory policies) and once through
``pipeline.train_workspace(method='initial')`` into a temporary directory (the saved and
reloaded policy set). Core modules are imported inside the fixtures so that collecting
the ROS tests does not pay for them.
"""

import os

import pytest

PAPER_YAML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                          'config', 'paper_workspace.yaml')


@pytest.fixture(scope='session')
def paper_workspace():
    """The paper workspace (config/paper_workspace.yaml)."""
    from ahpf_nav_ros.core.workspace import Workspace

    return Workspace.from_yaml(PAPER_YAML)


@pytest.fixture(scope='session')
def paper_config(paper_workspace):
    """The trainer settings of the paper file (its ``training:`` is empty: defaults)."""
    return paper_workspace.training_config


@pytest.fixture(scope='session')
def paper_basis(paper_workspace, paper_config):
    """``(panels, basis)`` of the paper workspace with the default settings."""
    from ahpf_nav_ros.core.basis import build_basis

    return build_basis(paper_workspace, paper_config)


@pytest.fixture(scope='session')
def paper_safety_blocks(paper_workspace, paper_config, paper_basis):
    """A function ``(waypoint_id, goals=None) -> (blocks, S)``: the normalised safety rows
    of the paper workspace's waypoint at its RBF training goals (``goals``: indices into
    them, default all), one ``qp.GoalBlock`` each, and their goal features ``S``, shape
    (M, F)."""
    from ahpf_nav_ros.core.policy import RbfGoalFeatures
    from ahpf_nav_ros.core.qp import GoalBlock
    from ahpf_nav_ros.core.safety import constraint_points, normalised_rows

    panels, basis = paper_basis
    points, normals = constraint_points(panels, paper_config)

    def blocks_of(waypoint_id, goals=None):
        wp = paper_workspace.waypoint(waypoint_id)
        features = RbfGoalFeatures.for_region(wp, paper_config.rbf_grid,
                                              paper_config.rbf_overlap)
        centres = features.centers if goals is None else features.centers[list(goals)]
        S = features(centres)
        blocks = [GoalBlock(s, *normalised_rows(basis, points, normals, g,
                                                paper_config.safety_margin))
                  for g, s in zip(centres, S)]
        return blocks, S
    return blocks_of


@pytest.fixture(scope='session')
def paper_initial(paper_workspace, paper_config, paper_basis):
    """Per waypoint id ``(policy, info)`` from ``safety.initial_policy`` with defaults."""
    from ahpf_nav_ros.core.safety import initial_policy

    panels, basis = paper_basis
    return {wp.id: initial_policy(basis, panels, wp, paper_config)
            for wp in paper_workspace.waypoints}


@pytest.fixture(scope='session')
def paper_policy_dir(tmp_path_factory, paper_workspace, paper_config):
    """``(directory, PolicySet, log lines)`` of ``train_workspace(method='initial')``.

    Tests that modify files must copy the directory first.
    """
    from dataclasses import replace

    from ahpf_nav_ros.core.pipeline import train_workspace

    out = tmp_path_factory.mktemp('paper_policies')
    lines = []
    policy_set = train_workspace(paper_workspace, out,
                                 config=replace(paper_config, method='initial'), jobs=1,
                                 log=lines.append)
    return out, policy_set, lines


@pytest.fixture(scope='session')
def paper_circ_config(paper_config):
    """The paper settings with circulation terms and the optimal speed law.

    Without wall doublets, so the only vortex is the block's: the circulation tests
    count and weight that one column. Doublets beside circulation:
    ``test_the_search_tries_the_holes_vortices_not_the_wall_doublets``.
    """
    from dataclasses import replace

    return replace(paper_config, circulation=True, speed_law='optimal',
                   wall_doublets=False)


@pytest.fixture(scope='session')
def paper_circ_basis(paper_workspace, paper_circ_config):
    """``(panels, basis)`` of the paper workspace with its one vortex (in the block)."""
    from ahpf_nav_ros.core.basis import build_basis

    return build_basis(paper_workspace, paper_circ_config)


@pytest.fixture(scope='session')
def paper_circ_initial(paper_workspace, paper_circ_config, paper_circ_basis):
    """Per waypoint id ``(policy, info)``: the safe initial policies with the vortex."""
    import numpy as np

    from ahpf_nav_ros.core.safety import initial_policy

    panels, basis = paper_circ_basis
    gain = float(np.sqrt(paper_workspace.alpha / paper_workspace.beta))
    return {wp.id: initial_policy(basis, panels, wp, paper_circ_config,
                                  speed_law='optimal', gain=gain)
            for wp in paper_workspace.waypoints}
