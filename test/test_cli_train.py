"""``train_policies``: failed waypoints, ``--check`` and the progress output.

The failing workspace is the paper map with an inward margin no field of the basis can
give for the goals of waypoints 2 and 3 (0.6 m/s, no backoff, no refinement, a basis
without wall doublets, which make 0.6 m/s feasible; 1 and 4 stay feasible):
real QPs, real files, the real command.
"""

import contextlib
import io
import json
import math
import os
import re

import pytest
import yaml

from ahpf_nav_ros.cli import train
from ahpf_nav_ros.cli.progress import Progress
from ahpf_nav_ros.core import run_lock
from ahpf_nav_ros.core.policy_set import MANIFEST, PolicySet


@pytest.fixture(scope='module')
def hard_yaml(tmp_path_factory, paper_workspace):
    data = paper_workspace.to_dict()
    data['training'] = {'safety_margin': 0.6, 'margin_backoff': 0, 'refine_rounds': 0,
                        'method': 'initial', 'wall_doublets': False}
    path = tmp_path_factory.mktemp('hard') / 'hard.yaml'
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope='module')
def hard_run(hard_yaml, tmp_path_factory):
    out = tmp_path_factory.mktemp('hard_policies') / 'p'
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = train.main([str(hard_yaml), '--out', str(out)])
    return code, stdout.getvalue(), stderr.getvalue(), out


def test_failed_waypoints_exit_1_with_one_line_each(hard_run):
    code, _, err, _ = hard_run
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 2
    for wid, line in zip((2, 3), lines):
        assert line.startswith(f'train_policies: waypoint {wid}: no safe field for goal')
        assert 'boundary points (' in line and 'What helps:' in line
        # 0.6 m/s is below the flux bound there: the basis, without doublets, caps it
        assert 'the basis caps the margin' in line and 'wall_doublets: true' in line
        assert 'Traceback' not in line


def test_the_others_are_trained_and_the_manifest_says_which_failed(hard_run, paper_workspace):
    _, out_text, _, out = hard_run
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest['failed_waypoints'] == [2, 3]
    status = {e['id']: e['status'] for e in manifest['waypoints']}
    assert status == {1: 'trained', 2: 'failed', 3: 'failed', 4: 'trained'}
    for entry in manifest['waypoints']:
        if entry['status'] == 'failed':
            assert 'file' not in entry and entry['error'].startswith(f'waypoint {entry["id"]}')
            assert entry['details']['conflicts']
        else:
            assert (out / entry['file']).is_file() and (out / entry['initial_file']).is_file()
    assert sorted(manifest['atsp']['cycle']) == [1, 4]
    ps = PolicySet.load(out)
    assert sorted(ps.failed) == [2, 3] and ps.waypoint_ids == [1, 4]
    ids, costs = ps.transition_costs('final')
    row = {wid: i for i, wid in enumerate(ids)}
    if 2 in row:
        assert all(math.isnan(c) for c in costs[row[2]])
    assert math.isfinite(costs[row[1]][row[4]])
    assert 'waypoint 2: FAILED' in out_text
    # the goal region of a failed waypoint is refused with its reason
    with pytest.raises(ValueError, match='waypoint 3 failed training'):
        ps.velocity([4.0, 4.0], paper_workspace.waypoint(3).center)


def test_a_rerun_retries_only_the_failed_waypoints(hard_run, hard_yaml, capsys):
    _, _, _, out = hard_run
    before = json.loads((out / MANIFEST).read_text())
    assert train.main([str(hard_yaml), '--out', str(out), '--no-progress']) == 1
    text = capsys.readouterr().out
    assert '[waypoint 1] up to date, reused' in text and '[waypoint 4] up to date, reused' in text
    assert '[waypoint 2] up to date, reused' not in text
    after = json.loads((out / MANIFEST).read_text())
    files = {e['id']: e.get('file') for e in before['waypoints']}
    assert files == {e['id']: e.get('file') for e in after['waypoints']}


def test_check_names_the_failing_waypoints_and_writes_nothing(hard_yaml, tmp_path, capsys,
                                                              monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert train.main([str(hard_yaml), '--check']) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert [line.split(':')[1].strip() for line in err] == ['waypoint 2', 'waypoint 3']
    assert '2 of 4 waypoints feasible' in captured.out
    assert 'waypoint 1: feasible, margin 0.6000' in captured.out
    assert list(tmp_path.iterdir()) == []


def test_check_passes_on_the_paper_map(tmp_path, capsys):
    from conftest import PAPER_YAML

    assert train.main([PAPER_YAML, '--check']) == 0
    out = capsys.readouterr().out
    assert '4 of 4 waypoints feasible' in out
    # each waypoint says how much memory its check took, which a job needs
    peaks = [float(p) for p in re.findall(r'peak memory ([0-9.]+) GB', out)]
    assert len(peaks) == 4 and all(0.1 < p < 50 for p in peaks)


def test_usage_errors_exit_2(hard_yaml, capsys):
    assert train.main([str(hard_yaml)]) == 2
    assert '--out is required' in capsys.readouterr().err
    assert train.main([str(hard_yaml), '--check', '--jobs', '0']) == 2


class Terminal(io.StringIO):
    """A text stream that says it is a terminal, so ``Progress`` draws bars."""

    def isatty(self):
        return True


def test_progress_bars_on_a_terminal_and_stage_lines_off_it():
    tty = Terminal()
    bars = Progress([1, 2], stream=tty)
    bars.update({'wid': 1, 'done': 0, 'total': 4, 'text': 'initial QP'})
    bars.update({'wid': 1, 'done': 2, 'total': 4, 'text': 'round 1'})
    bars.log('[waypoint 2] something')
    bars.close()
    shown = tty.getvalue()
    assert 'waypoint 1:' in shown and '2/4' in shown and '<' in shown     # elapsed<ETA
    assert '[waypoint 2] something' in shown
    plain = io.StringIO()
    lines = Progress([1], stream=plain)
    assert not lines.bars
    lines.update({'wid': 1, 'done': 0, 'total': 4, 'text': 'initial QP'})
    lines.update({'wid': 1, 'done': 1, 'total': 4, 'text': 'round 1'})
    lines.update({'wid': 1, 'done': 4, 'total': 4, 'text': 'done'})
    text = plain.getvalue().splitlines()
    assert len(text) == 2
    assert text[0].startswith('[waypoint 1] 1/4 stages (round 1)') and 's left' in text[0]
    assert text[1].startswith('[waypoint 1] 4/4 stages (done)') and 'left' not in text[1]


def test_check_with_waypoints_checks_those_only(hard_yaml, tmp_path, capsys, monkeypatch):
    # waypoint 2 fails and 1 passes in the whole check above; asked for 1 alone, the
    # check does not reach 2 and so succeeds
    monkeypatch.chdir(tmp_path)
    assert train.main([str(hard_yaml), '--check', '--waypoints', '1']) == 0
    out = capsys.readouterr().out
    assert 'checking' in out and '1 of 4 waypoints' in out
    assert '1 of 1 waypoints feasible' in out
    assert 'waypoint 1: feasible' in out and 'waypoint 2' not in out


def test_a_busy_out_directory_exits_2_and_is_left_alone(hard_yaml, tmp_path, capsys):
    out = tmp_path / 'busy'
    out.mkdir()
    with run_lock.hold(str(out)):
        code = train.main([str(hard_yaml), '--out', str(out), '--no-progress'])
    err = capsys.readouterr().err
    assert code == 2
    assert err.strip().splitlines() == [
        f'train_policies: {out}: another training run is writing this directory; wait for '
        "it to end or train into another directory (two runs would drop each other's "
        'finished waypoints)']
    assert os.listdir(out) == []
