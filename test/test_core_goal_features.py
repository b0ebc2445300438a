"""Goal features: the bilinear hats, their files, and what they buy between goals.

The hats must be non-negative, sum to one, reproduce functions linear in the goal and
clamp goals outside the grid; a policy that uses them must survive a save and reload;
and a safe policy built from per-goal solutions must stay safe between the training
goals on the paper map, where the dense check's goals are not training goals.
"""

import io
from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core.policy import (BilinearGoalFeatures, FatasPolicy, RbfGoalFeatures,
                                      features_from_arrays, goal_features_for)
from ahpf_nav_ros.core.safety import (constraint_fractions, dense_check, initial_policy,
                                      region_goal_grid)


def test_hats_are_a_partition_of_unity_exact_for_linear_functions(paper_workspace):
    wp = paper_workspace.waypoint(2)
    features = BilinearGoalFeatures.for_region(wp, 3)
    assert len(features) == 10
    rng = np.random.default_rng(3)
    goals = rng.uniform(wp.lower, wp.upper, (500, 2))
    s = features(goals)
    assert s.shape == (500, 10)
    np.testing.assert_array_equal(s[:, 0], 1.0)
    hats = s[:, 1:]
    assert np.all(hats >= 0)
    np.testing.assert_allclose(hats.sum(axis=1), 1.0, atol=1e-14)
    # a function linear in the goal, sampled at the nodes, is reproduced everywhere
    a, b, c = 0.7, -1.3, 0.25
    node_values = a * features.centers[:, 0] + b * features.centers[:, 1] + c
    np.testing.assert_allclose(hats @ node_values, a * goals[:, 0] + b * goals[:, 1] + c,
                               atol=1e-12)
    # at a node, only that node's hat is on
    np.testing.assert_allclose(features(features.centers)[:, 1:], np.eye(9), atol=1e-15)


def test_rbfs_do_not_reproduce_linear_functions(paper_workspace):
    """Why the hats exist: with RBFs the same interpolation misses by a visible amount."""
    wp = paper_workspace.waypoint(2)
    features = RbfGoalFeatures.for_region(wp, 3, 0.6)
    S = features(features.centers)
    node_values = features.centers[:, 0]
    coef = np.linalg.pinv(S) @ node_values
    goals = region_goal_grid(wp, 5)
    error = np.abs(features(goals) @ coef - goals[:, 0])
    assert error.max() > 0.01 * wp.size[0]


def test_goals_outside_the_grid_are_clamped(paper_workspace):
    wp = paper_workspace.waypoint(1)
    features = BilinearGoalFeatures.for_region(wp, 3)
    outside = np.array([wp.lower - 1.0, wp.upper + [2.0, 0.0]])
    clamped = np.clip(outside, wp.lower, wp.upper)
    np.testing.assert_array_equal(features(outside), features(clamped))
    np.testing.assert_allclose(features(outside)[:, 1:].sum(axis=1), 1.0)


def test_a_single_node_is_constant_and_bad_nodes_are_refused(paper_workspace):
    wp = paper_workspace.waypoint(1)
    one = BilinearGoalFeatures.for_region(wp, 1)
    assert len(one) == 2
    np.testing.assert_array_equal(one(np.array([[0.0, 0.0], [3.0, 4.0]])), 1.0)
    with pytest.raises(ValueError, match='strictly increasing'):
        BilinearGoalFeatures([0.0, 0.0, 1.0], [0.0, 1.0])


def test_config_selects_the_features(paper_workspace, paper_config):
    wp = paper_workspace.waypoint(3)
    assert paper_config.goal_features == 'bilinear'
    assert isinstance(goal_features_for(wp, paper_config), BilinearGoalFeatures)
    rbf = goal_features_for(wp, replace(paper_config, goal_features='rbf'))
    assert isinstance(rbf, RbfGoalFeatures)
    bilinear = goal_features_for(wp, replace(paper_config, rbf_grid=4))
    assert isinstance(bilinear, BilinearGoalFeatures)
    assert len(bilinear.centers) == 16


def test_constraint_fractions_inset():
    np.testing.assert_allclose(constraint_fractions(5, 0.0), [0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(constraint_fractions(3), [0.02, 0.5, 0.98])


def roundtrip(policy):
    buffer = io.BytesIO()
    np.savez(buffer, **policy.to_arrays())
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as arrays:
        return FatasPolicy.from_arrays({k: arrays[k] for k in arrays.files})


@pytest.mark.parametrize('kind', ['rbf', 'bilinear'])
def test_policy_files_keep_the_feature_kind(paper_workspace, paper_config, paper_basis, kind):
    _, basis = paper_basis
    wp = paper_workspace.waypoint(4)
    features = goal_features_for(wp, replace(paper_config, goal_features=kind))
    rng = np.random.default_rng(5)
    policy = FatasPolicy.from_free_weights(basis, features,
                                           rng.normal(0, 0.05, (len(features), len(basis))))
    loaded = roundtrip(policy)
    assert type(loaded.features) is type(features)
    pts = rng.uniform(0.2, 4.8, (300, 2))
    goals = rng.uniform(wp.lower, wp.upper, (300, 2))
    np.testing.assert_array_equal(loaded.velocity(pts, goals), policy.velocity(pts, goals))


def test_files_without_a_feature_kind_hold_rbfs(paper_workspace, paper_config, paper_basis):
    _, basis = paper_basis
    features = goal_features_for(paper_workspace.waypoint(1),
                                 replace(paper_config, goal_features='rbf'))
    rng = np.random.default_rng(2)
    policy = FatasPolicy.from_free_weights(basis, features,
                                           rng.normal(0, 0.05, (len(features), len(basis))))
    arrays = policy.to_arrays()
    del arrays['goal_features']
    features = features_from_arrays(arrays)
    assert isinstance(features, RbfGoalFeatures)
    np.testing.assert_array_equal(features.centers, policy.features.centers)
    arrays['goal_features'] = np.array(7)
    with pytest.raises(ValueError, match='goal-feature code 7'):
        features_from_arrays(arrays)


@pytest.fixture(scope='module')
def bilinear_initial(paper_workspace, paper_config, paper_basis):
    panels, basis = paper_basis
    config = replace(paper_config, goal_features='bilinear', safety_end_inset=0.0)
    return config, {wp.id: initial_policy(basis, panels, wp, config)
                    for wp in paper_workspace.waypoints}


@pytest.mark.parametrize('wid', [1, 2, 3, 4])
def test_bilinear_initial_policy_is_safe_between_training_goals(
        paper_workspace, paper_basis, bilinear_initial, wid):
    panels, _ = paper_basis
    config, policies = bilinear_initial
    policy, info = policies[wid]
    assert isinstance(policy.features, BilinearGoalFeatures)
    wp = paper_workspace.waypoint(wid)
    # a goal grid that avoids every training goal but the corners
    dense = replace(config, dense_goal_grid=6)
    report = dense_check(policy, panels, wp, dense)
    assert report.passed, report.to_dict()
    # between training goals the weights are exactly the hats' blend of the nodes'
    goals = region_goal_grid(wp, 6)
    nodes = policy.weights(policy.features.centers)
    np.testing.assert_allclose(policy.weights(goals),
                               policy.features(goals)[:, 1:] @ nodes, atol=1e-10)
