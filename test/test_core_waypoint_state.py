"""A waypoint interrupted between its stages resumes to the same policy, to the bit."""

import os
from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core import waypoint_state
from ahpf_nav_ros.core.pipeline import train_waypoint, train_workspace
from ahpf_nav_ros.core.policy_set import PolicySet

WID = 3


class Stop(Exception):
    """Raised from a progress callback: the run ends there, as a kill would end it."""


def _stop_after(stage):
    def progress(done, total, text):
        if done == stage and text != 'started':
            raise Stop(text)
    return progress


#: Settings whose later rounds carry other state: PGD's mini-batch draws, the
#: circulation search's cuts and choice, the eikonal warm start.
SETTINGS = {
    'qp': {},
    'pgd': {'method': 'pgd'},
    'circulation, eikonal': {'circulation': True, 'warm_start': 'eikonal',
                             'wall_doublets': False},
}
_RUNS = {}


def _whole(workspace, config, name):
    """Waypoint 3 trained in one go under ``SETTINGS[name]``: ``(initial, final, info)``."""
    if name not in _RUNS:
        _RUNS[name] = train_waypoint(workspace, WID, replace(config, **SETTINGS[name]),
                                     seed=0, log=lambda m: None)
    return _RUNS[name]


@pytest.fixture(scope='module')
def uninterrupted(paper_workspace, paper_config):
    """Waypoint 3 of the paper map trained in one go with the defaults."""
    return _whole(paper_workspace, paper_config, 'qp')


def _same_policy(a, b):
    np.testing.assert_array_equal(a.W, b.W)
    assert a.basis.to_arrays().keys() == b.basis.to_arrays().keys()
    for key, value in a.basis.to_arrays().items():
        np.testing.assert_array_equal(value, b.basis.to_arrays()[key])


@pytest.mark.parametrize('name, stage', [('qp', 1), ('qp', 2), ('qp', 3), ('pgd', 3),
                                         ('circulation, eikonal', 3)])
def test_a_resumed_waypoint_ends_with_the_policy_of_an_uninterrupted_run(
        tmp_path, paper_workspace, paper_config, name, stage):
    # stage 1: the initial policy; stage k > 1: the (k - 1)-th round after it (with the
    # eikonal warm start, the fit counts as a stage of its own)
    config = replace(paper_config, **SETTINGS[name])
    initial, final, info = _whole(paper_workspace, paper_config, name)
    before = ('initial', 'circulation')
    rounds = [h for h in info['optimiser']['history'] if h['label'] not in before]
    assert len(rounds) >= 3, 'needs a waypoint with three rounds'
    if name == 'circulation, eikonal':
        assert 'circulation' in info['optimiser']
    path = tmp_path / 'in_progress' / f'waypoint_{WID}.npz'
    with pytest.raises(Stop):
        train_waypoint(paper_workspace, WID, config, seed=0, log=lambda m: None,
                       progress=_stop_after(stage), state=path)
    stored, why = waypoint_state.load_state(
        path, waypoint_state.state_key(paper_workspace, config, 0, WID))
    assert why == ''
    done = stage - 1 - (config.warm_start == 'eikonal')
    assert (stored.optimiser is None) == (stage == 1)
    if stage > 1:
        assert stored.optimiser['round'] == done
    lines = []
    again_initial, again_final, again_info = train_waypoint(
        paper_workspace, WID, config, seed=0, log=lines.append, state=path)
    assert any('resumed from' in line for line in lines)
    _same_policy(again_initial, initial)
    _same_policy(again_final, final)
    assert again_info['resumed_after_round'] == (None if stage == 1 else done)
    assert [h['mean_cost'] for h in again_info['optimiser']['history']] \
        == [h['mean_cost'] for h in info['optimiser']['history']]
    assert again_info['safety'] == info['safety']
    # left for the caller, who removes it once the result is stored
    assert path.exists()


def test_a_state_of_other_settings_or_an_unreadable_one_is_not_used(
        tmp_path, paper_workspace, paper_config, uninterrupted):
    path = tmp_path / f'waypoint_{WID}.npz'
    with pytest.raises(Stop):
        train_waypoint(paper_workspace, WID, paper_config, seed=5, log=lambda m: None,
                       progress=_stop_after(1), state=path)
    assert path.exists()
    lines = []
    _, final, info = train_waypoint(paper_workspace, WID, paper_config, seed=0,
                                    log=lines.append, state=path)
    assert any('not used: from other settings' in line for line in lines)
    assert 'resumed_after_round' not in info
    _same_policy(final, uninterrupted[1])
    for junk in (b'not an npz file', b''):
        path.write_bytes(junk)
        lines = []
        _, final, _ = train_waypoint(paper_workspace, WID, paper_config, seed=0,
                                     log=lines.append, state=path)
        assert any('not used: unreadable' in line for line in lines)
        _same_policy(final, uninterrupted[1])
    # the initial policy alone has no later stage to resume: the file is not read
    lines = []
    _, final, _ = train_waypoint(paper_workspace, WID, replace(paper_config, method='initial'),
                                 seed=0, log=lines.append, state=path)
    assert not any(str(path) in line for line in lines)
    _same_policy(final, uninterrupted[0])


def test_train_workspace_resumes_a_waypoint_its_last_run_was_stopped_in(
        tmp_path, monkeypatch, paper_workspace, paper_config, uninterrupted):
    # one job (in this process): the run stops right after waypoint 3 kept its state
    # after round 1; waypoint 2 was finished and checkpointed before it
    out = tmp_path / 'policies'
    real_save = waypoint_state.save_state

    def save_then_stop(path, state):
        real_save(path, state)
        if state.optimiser is not None and state.optimiser['round'] == 1 \
                and path.endswith(f'waypoint_{WID}.npz'):
            raise Stop('killed')

    monkeypatch.setattr(waypoint_state, 'save_state', save_then_stop)
    with pytest.raises(Stop):
        train_workspace(paper_workspace, out, config=paper_config, only=[2, WID],
                        log=lambda m: None)
    monkeypatch.setattr(waypoint_state, 'save_state', real_save)
    state = waypoint_state.state_path(out, WID)
    assert os.path.exists(state)
    lines = []
    train_workspace(paper_workspace, out, config=paper_config, log=lines.append)
    assert any(f'[waypoint {WID}] resumed from' in line for line in lines)
    assert any('[waypoint 2] finished by an interrupted run' in line for line in lines)
    assert not os.path.exists(os.path.join(out, waypoint_state.STATE_DIR))
    policies = PolicySet.load(out)
    np.testing.assert_array_equal(policies.policies[WID].W, uninterrupted[1].W)
    entry = next(e for e in policies.manifest['waypoints'] if e['id'] == WID)
    assert entry['stats']['resumed_after_round'] == 1
