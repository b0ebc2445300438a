"""Policy directories: save / reload is exact, tampering is refused, re-runs reuse files.

The directory is written once per session by ``pipeline.train_workspace`` with
``method='initial'`` (``conftest.paper_policy_dir``); tests that modify it work on a
copy.
"""

import json
import os
import shutil
from dataclasses import replace

import numpy as np
import pytest

from ahpf_nav_ros.core import costs as cost_tables
from ahpf_nav_ros.core.errors import PolicyError
from ahpf_nav_ros.core.pipeline import train_workspace
from ahpf_nav_ros.core.policy_set import MANIFEST, SCHEMA_VERSION, PolicySet


@pytest.fixture
def policy_copy(paper_policy_dir, tmp_path):
    src, _, _ = paper_policy_dir
    dst = tmp_path / 'policies'
    shutil.copytree(src, dst)
    return dst


def wp_file(directory, wid, key='file'):
    """The policy file of waypoint ``wid`` that the manifest names (content-addressed)."""
    manifest = read_json(directory / MANIFEST)
    entry = next(e for e in manifest['waypoints'] if e['id'] == wid)
    return directory / entry[key]


def read_json(path):
    with open(path, encoding='utf-8') as stream:
        return json.load(stream)


def write_json(path, data):
    with open(path, 'w', encoding='utf-8') as stream:
        json.dump(data, stream)


def probe_points(workspace, seed, count=2000):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.2, 5.2, (count, 2))
    return pts, workspace.contains(pts)


def test_reloaded_velocities_equal_the_in_memory_policies(paper_policy_dir, paper_initial,
                                                          paper_workspace):
    out, returned, _ = paper_policy_dir
    loaded = PolicySet.load(out)
    assert loaded.workspace.content_hash() == paper_workspace.content_hash()
    assert loaded.waypoint_ids == paper_workspace.waypoint_ids
    pts, _ = probe_points(paper_workspace, 1)   # inside and outside the free space
    rng = np.random.default_rng(2)
    for wid in paper_workspace.waypoint_ids:
        memory, _ = paper_initial[wid]
        wp = paper_workspace.waypoint(wid)
        np.testing.assert_array_equal(loaded.policy(wid).W, memory.W)
        goals = np.concatenate([wp.center[None], rng.uniform(wp.lower, wp.upper, (4, 2))])
        for goal in goals:
            expected = memory.velocity(pts, goal)
            for ps in (loaded, returned):
                got = ps.velocity(pts, goal)
                assert got.shape == pts.shape
                np.testing.assert_array_equal(got, expected)
            single = loaded.velocity(pts[7], goal)
            assert single.shape == (2,)
            np.testing.assert_array_equal(single, expected[7])


def test_policy_set_queries(paper_policy_dir, paper_workspace):
    _, ps, _ = paper_policy_dir
    assert ps.waypoint_for([4.1, 0.9]) == 1
    assert ps.waypoint_for([2.5, 2.5]) is None
    with pytest.raises(ValueError, match='lies in no waypoint region'):
        ps.velocity([1.0, 1.0], [2.5, 4.5])
    # the cache does not stick to the previous goal
    a = ps.velocity([2.0, 2.0], [4.0, 1.0])
    b = ps.velocity([2.0, 2.0], [1.0, 4.0])
    np.testing.assert_array_equal(a, ps.policy(1).velocity([2.0, 2.0], [4.0, 1.0]))
    np.testing.assert_array_equal(b, ps.policy(3).velocity([2.0, 2.0], [1.0, 4.0]))


def assert_same_report(got, want):
    """Equal dicts, floats (also inside lists) to 1e-9 relative."""
    assert got.keys() == want.keys()
    for key, value in want.items():
        if isinstance(value, (float, list)):
            assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
        else:
            assert got[key] == value, key


def test_manifest_contents(paper_policy_dir, paper_workspace, paper_initial, paper_config):
    out, ps, _ = paper_policy_dir
    manifest = read_json(os.path.join(out, MANIFEST))
    assert manifest['schema_version'] == SCHEMA_VERSION
    assert manifest['workspace_hash'] == paper_workspace.content_hash()
    assert manifest['method'] == 'initial'
    assert manifest['safety_passed'] is True
    assert [e['id'] for e in manifest['waypoints']] == [1, 2, 3, 4]
    for entry in manifest['waypoints']:
        assert entry['safety']['passed'] is True
        # computed apart (the trainer runs BLAS on one thread): equal up to round-off
        assert_same_report(entry['safety'], paper_initial[entry['id']][1]['safety'])
        # numeric arrays only: loadable without pickle
        with np.load(os.path.join(out, entry['file']), allow_pickle=False) as arrays:
            assert all(arrays[k].dtype.kind in 'fiu' for k in arrays.files)
    # stored transition costs are those of the in-memory policies
    ids, initial = ps.transition_costs('initial')
    _, final = ps.transition_costs('final')
    assert ids == [1, 2, 3, 4]
    assert np.all(np.isnan(np.diag(initial)))
    off = ~np.eye(4, dtype=bool)
    assert np.all(np.isfinite(initial[off])) and np.all(initial[off] > 0)
    np.testing.assert_array_equal(initial, final)    # method='initial': no optimiser
    policies = {wid: pol for wid, (pol, _) in paper_initial.items()}
    _, recomputed, status = cost_tables.transition_costs(paper_workspace, policies,
                                                         replace(paper_config,
                                                                 method='initial'))
    np.testing.assert_allclose(initial, recomputed, rtol=1e-12)
    assert sorted(manifest['atsp']['cycle']) == [1, 2, 3, 4]


# ---------------------------------------------------------------- refusals

def test_tampered_npz_is_refused(policy_copy):
    path = wp_file(policy_copy, 2)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(PolicyError, match=rf'{path.name} does not match the sha256'):
        PolicySet.load(policy_copy)


def test_swapped_npz_is_refused(policy_copy):
    """A valid policy file of another waypoint is still not the one the manifest names."""
    shutil.copyfile(wp_file(policy_copy, 1), wp_file(policy_copy, 3))
    with pytest.raises(PolicyError, match='sha256'):
        PolicySet.load(policy_copy)


def test_missing_files_are_refused(policy_copy, tmp_path):
    with pytest.raises(PolicyError, match='does not exist'):
        PolicySet.load(tmp_path / 'no_such_dir')
    gone = wp_file(policy_copy, 4)
    os.unlink(gone)
    with pytest.raises(PolicyError, match=rf'{gone.name} is missing'):
        PolicySet.load(policy_copy)
    os.unlink(policy_copy / MANIFEST)
    with pytest.raises(PolicyError, match=r'manifest.json is missing: not a policy directory'):
        PolicySet.load(policy_copy)


@pytest.mark.parametrize('version', [99, 0, '1', None, True])
def test_bad_schema_version_is_refused(policy_copy, version):
    manifest = read_json(policy_copy / MANIFEST)
    if version is None:
        del manifest['schema_version']
    else:
        manifest['schema_version'] = version
    write_json(policy_copy / MANIFEST, manifest)
    with pytest.raises(PolicyError, match=rf'schema_version {version!r} is not supported '
                       r'\(supported: 1, 2, 3\)'):
        PolicySet.load(policy_copy)


def test_edited_manifest_workspace_is_refused(policy_copy):
    manifest = read_json(policy_copy / MANIFEST)
    manifest['workspace']['waypoints'][0]['center'] = [4.1, 1.0]
    write_json(policy_copy / MANIFEST, manifest)
    with pytest.raises(PolicyError, match='the manifest workspace does not match its hash'):
        PolicySet.load(policy_copy)
    # an edit that makes the workspace invalid is reported as such
    manifest['workspace']['robot_radius'] = -1
    write_json(policy_copy / MANIFEST, manifest)
    with pytest.raises(PolicyError, match='manifest workspace is invalid: robot_radius'):
        PolicySet.load(policy_copy)


def test_corrupt_manifest_is_refused(policy_copy):
    (policy_copy / MANIFEST).write_text('{"schema_version": 1,')
    with pytest.raises(PolicyError, match='not valid JSON'):
        PolicySet.load(policy_copy)
    (policy_copy / MANIFEST).write_text('[1, 2]')
    with pytest.raises(PolicyError, match='must be a JSON object'):
        PolicySet.load(policy_copy)


# ---------------------------------------------------------------- re-runs

def snapshot(directory):
    out = {}
    for name in sorted(os.listdir(directory)):
        if name.endswith('.npz'):
            path = os.path.join(directory, name)
            st = os.stat(path)
            with open(path, 'rb') as stream:
                out[name] = (stream.read(), st.st_mtime_ns, st.st_ino)
    return out


def test_rerun_with_same_settings_reuses_the_files(policy_copy, paper_workspace,
                                                   paper_config, paper_initial):
    before = snapshot(policy_copy)
    assert len(before) == 8       # final and initial file per waypoint
    lines = []
    ps = train_workspace(paper_workspace, policy_copy,
                         config=replace(paper_config, method='initial'), log=lines.append)
    for wid in paper_workspace.waypoint_ids:
        assert f'[waypoint {wid}] up to date, reused' in lines
    assert not any('basis functions' in line for line in lines)    # nothing trained
    assert snapshot(policy_copy) == before
    assert not os.path.exists(policy_copy / '.staging')
    pts, _ = probe_points(paper_workspace, 3, 300)
    for wid, (memory, _) in paper_initial.items():
        goal = paper_workspace.waypoint(wid).center
        np.testing.assert_array_equal(ps.velocity(pts, goal), memory.velocity(pts, goal))


def test_rerun_retrains_only_the_requested_waypoint(policy_copy, paper_workspace,
                                                    paper_config):
    before = snapshot(policy_copy)
    lines = []
    train_workspace(paper_workspace, policy_copy, config=replace(paper_config,
                                                                 method='initial'),
                    waypoints=[4], log=lines.append)
    assert '[waypoint 4] up to date, reused' not in lines
    assert any(line.startswith('[waypoint 4] done in') for line in lines)
    for wid in (1, 2, 3):
        assert not any(line.startswith(f'[waypoint {wid}] done in') for line in lines)
        assert f'[waypoint {wid}] up to date, reused' in lines
    after = snapshot(policy_copy)
    for name, (data, mtime, inode) in before.items():
        if name.startswith('waypoint_4'):
            # rewritten (new file), but training is deterministic: same bytes
            assert after[name][0] == data
            assert after[name][2] != inode or after[name][1] != mtime
        else:
            assert after[name] == (data, mtime, inode)
    PolicySet.load(policy_copy)


def test_an_interrupted_run_keeps_the_waypoints_it_finished(paper_workspace, paper_config,
                                                            paper_policy_dir, tmp_path,
                                                            monkeypatch):
    # hours per waypoint on a large map: a run stopped at waypoint 3 (Ctrl-C here; a
    # killed process the same) leaves waypoints 1 and 2 for the next run, and the
    # manifest, the commit, untouched
    from ahpf_nav_ros.core import pipeline

    config = replace(paper_config, method='initial')
    real = pipeline.train_waypoint

    def interrupted_at_3(workspace, wid, *args, **kwargs):
        if wid == 3:
            raise KeyboardInterrupt
        return real(workspace, wid, *args, **kwargs)

    monkeypatch.setattr(pipeline, 'train_waypoint', interrupted_at_3)
    out = tmp_path / 'p'
    with pytest.raises(KeyboardInterrupt):
        train_workspace(paper_workspace, out, config=config, jobs=1, log=lambda m: None)
    assert not (out / MANIFEST).exists()
    saved = json.loads((out / pipeline.CHECKPOINT).read_text())
    assert [e['id'] for e in saved['waypoints']] == [1, 2]
    monkeypatch.setattr(pipeline, 'train_waypoint', real)
    lines = []
    policy_set = train_workspace(paper_workspace, out, config=config, jobs=1,
                                 log=lines.append)
    assert policy_set.waypoint_ids == [1, 2, 3, 4]
    for wid in (1, 2):
        assert f'[waypoint {wid}] finished by an interrupted run, reused' in lines
        assert not any(line.startswith(f'[waypoint {wid}] done in') for line in lines)
    assert not (out / pipeline.CHECKPOINT).exists()
    # the same files as one uninterrupted run with these settings
    files = {e['id']: (e['file'], e['initial_file'])
             for e in policy_set.manifest['waypoints']}
    assert files == {e['id']: (e['file'], e['initial_file'])
                     for e in paper_policy_dir[1].manifest['waypoints']}
    assert sorted(os.listdir(out)) == sorted([MANIFEST] + [f for pair in files.values()
                                                           for f in pair])


def test_first_run_logged_training(paper_policy_dir):
    _, _, lines = paper_policy_dir
    for wid in (1, 2, 3, 4):
        assert not any(line == f'[waypoint {wid}] up to date, reused' for line in lines)
        assert any(line.startswith(f'[waypoint {wid}] done in') and '(passed)' in line
                   and 'GB' in line for line in lines)


def test_the_manifest_records_each_waypoints_peak_memory(paper_policy_dir):
    # what each of --jobs N needs, at least (the interpreter and its libraries alone
    # take over 100 MB)
    policy_set = PolicySet.load(paper_policy_dir[0])
    peaks = [e['stats']['peak_memory_gb'] for e in policy_set.manifest['waypoints']]
    assert len(peaks) == 4 and all(0.1 < p < 50 for p in peaks)


# ---------------------------------------------------------------- failed waypoints

def test_a_failed_waypoint_loads_as_unavailable(policy_copy):
    gone = wp_file(policy_copy, 3)
    manifest = read_json(policy_copy / MANIFEST)
    entry = next(e for e in manifest['waypoints'] if e['id'] == 3)
    for key in ('file', 'sha256', 'initial_file', 'initial_sha256'):
        entry.pop(key)
    entry.update(status='failed', error='safety rows infeasible for goal (1.0, 4.0)')
    os.unlink(gone)
    write_json(policy_copy / MANIFEST, manifest)
    ps = PolicySet.load(policy_copy)
    assert ps.waypoint_ids == [1, 2, 4]
    assert ps.failed == {3: 'safety rows infeasible for goal (1.0, 4.0)'}
    assert not ps.available(3) and ps.available(1)
    assert ps.unavailable_reason(1) is None
    assert ps.waypoint_for([1.0, 4.0]) == 3          # the region is still known
    with pytest.raises(ValueError, match=r'waypoint 3 failed training: safety rows'):
        ps.velocity([2.0, 2.0], [1.0, 4.0])
    with pytest.raises(KeyError, match='waypoint 3 failed training'):
        ps.policy(3)
    assert ps.velocity([2.0, 2.0], [4.0, 1.0]).shape == (2,)


def test_schema_version_1_directories_still_load(policy_copy):
    manifest = read_json(policy_copy / MANIFEST)
    assert manifest['schema_version'] == SCHEMA_VERSION == 3
    manifest['schema_version'] = 1
    write_json(policy_copy / MANIFEST, manifest)
    assert PolicySet.load(policy_copy).waypoint_ids == [1, 2, 3, 4]
