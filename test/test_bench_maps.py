"""benchmarks/bench_maps.py: the geometry columns and a --check run (no training)."""

import json
import os
import runpy
import signal
import subprocess
import sys

import numpy as np
import pytest

from ahpf_nav_ros.core import map_suite

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = runpy.run_path(os.path.join(ROOT, 'benchmarks', 'bench_maps.py'))


def test_narrowest_gap_and_thinnest_wall_of_the_paper_map():
    ws = map_suite.load('paper').workspace
    gap, wall = BENCH['narrowest_features'](ws)
    # the 0.5 m gap between the wall's end (x = 1.9) and the block (x = 2.4), and the
    # 0.3 m wall itself, after the obstacles grow by the rounding radius
    r = max(ws.robot_radius, ws.corner_radius)
    assert r > 0
    assert gap == pytest.approx(0.5 - 2 * r, abs=0.02)
    assert wall == pytest.approx(0.3 + 2 * r, abs=0.02)


def test_uniform_points_stay_in_the_polygon():
    ws = map_suite.load('paper').workspace
    pts = BENCH['uniform_in'](ws.free_space, 500, np.random.default_rng(1))
    assert pts.shape == (500, 2) and np.all(ws.contains(pts))


def test_check_run_gives_a_row_per_map_and_records_failures(tmp_path, capsys):
    out = tmp_path / 'rows.json'
    assert BENCH['main'](['--check', '--maps', 'paper,gen-x', '--json', str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[1].split()[:2] == ['paper', 'polygon']
    assert lines[2].startswith('gen-x') and 'no such suite entry' in lines[2]
    rows = json.loads(out.read_text())['rows']
    assert rows[0]['panels'] > 0 and rows[0]['holes'] == 1
    assert rows[0]['feasible'] is True
    assert 0.1 < rows[0]['peak_memory_gb'] < 50
    assert rows[1]['feasible'] is False


def test_check_run_applies_the_set_overrides(tmp_path, capsys):
    # 0.9 m/s is above the flux bound of waypoint 2's region corners (0.76 m/s), so no
    # basis gives it a safe field; the paper map passes with its own settings (above)
    out = tmp_path / 'rows.json'
    args = ['--check', '--maps', 'paper', '--json', str(out), '--set', 'safety_margin=0.9',
            '--set', 'margin_backoff=0', '--set', 'refine_rounds=0']
    assert BENCH['main'](args) == 0
    row = json.loads(out.read_text())['rows'][0]
    assert row['feasible'] is False
    assert 'waypoint 2: no safe field' in capsys.readouterr().err


def test_timed_out_trajectories_are_counted_under_their_goal_waypoint(paper_policy_dir):
    _, policy_set, _ = paper_policy_dir
    entry = map_suite.load('paper')
    ids = [str(w) for w in policy_set.waypoint_ids]
    full = BENCH['random_trajectories'](entry, policy_set, 60, seed=3)
    # 0.3 s of robot time is too short for most random starts on a 5 m map
    short = BENCH['random_trajectories'](entry, policy_set, 60, seed=3, max_time=0.3)
    for res in (full, short):
        assert sorted(res['trials_by_waypoint']) == sorted(ids)
        assert sum(res['trials_by_waypoint'].values()) == 60
        assert sum(res['timed_out_by_waypoint'].values()) == res['timed_out']
        assert all(res['timed_out_by_waypoint'][w] <= res['trials_by_waypoint'][w]
                   for w in ids)
        assert len(res['timed_out_examples']) == min(5, res['timed_out'])
    assert short['timed_out'] > full['timed_out']
    start, goal, wid = short['timed_out_examples'][0]
    region = policy_set.workspace.waypoint(wid)
    assert np.all(np.asarray(goal) >= region.lower) and np.all(np.asarray(goal) <= region.upper)


def test_a_kept_map_is_trained_once_and_judged_again_the_same(tmp_path, capsys):
    keep = tmp_path / 'kept'
    args = ['--maps', 'paper', '--method', 'initial', '--trials', '20',
            '--vstar-resolution', '0.1', '--vstar-shifts', '1', '--keep', str(keep)]
    rows = []
    for k in range(2):
        out = tmp_path / f'rows{k}.json'
        assert BENCH['main'](args + ['--json', str(out)]) == 0
        rows.append(json.loads(out.read_text())['rows'][0])
    err = capsys.readouterr().err
    assert (keep / 'paper' / 'manifest.json').exists()
    # the second run trained nothing: every waypoint of the kept directory was reused
    assert err.count('up to date, reused') == len(map_suite.load('paper').workspace.waypoints)
    first, second = rows
    assert first['feasible'] is True and second['feasible'] is True
    for key in ('s_per_waypoint', 'worst_margin', 'cost_ratio_mean', 'cost_ratio_worst'):
        assert second[key] == first[key], key
    assert second['train_s'] < first['train_s']


def _default_sigint():
    # a test run started in the background by a non-interactive shell (a CI runner, or
    # `.ci/run &`) inherits SIGINT ignored, and Python then installs no KeyboardInterrupt
    # handler: the child gets the disposition a terminal's Ctrl-C meets
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_ends_a_run_with_one_line_and_keeps_the_finished_waypoints(tmp_path):
    keep = tmp_path / 'kept'
    out = tmp_path / 'rows.json'
    # sent once the second waypoint has begun (one job: the first one's checkpoint is
    # written by then), the interrupt lands in training: the initial policies of the paper
    # map's other waypoints take seconds, the signal milliseconds
    proc = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, 'benchmarks', 'bench_maps.py'), '--maps', 'paper',
         '--method', 'initial', '--trials', '20', '--keep', str(keep), '--json', str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env=dict(os.environ, PYTHONPATH=ROOT), preexec_fn=_default_sigint)
    lines = []
    try:
        for line in proc.stderr:
            lines.append(line)
            if '[waypoint 2]' in line:
                break
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = ''.join(lines) + rest
    assert proc.returncode == 130, err
    assert 'Traceback' not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith('bench_maps.py: interrupted (0 maps finished'), last
    assert str(keep) in last and 'not written' in last
    assert not out.exists()
    # the waypoint finished before the interrupt is kept for the next run
    checkpoint = json.loads((keep / 'paper' / 'checkpoint.json').read_text())
    assert '1' in {str(w['id']) for w in checkpoint['waypoints']}


def test_a_part_of_a_map_judges_the_same_columns_and_pairs_as_the_whole(tmp_path, capsys):
    keep = tmp_path / 'kept'
    common = ['--maps', 'paper', '--method', 'initial', '--trials', '60',
              '--vstar-resolution', '0.1', '--vstar-shifts', '1', '--keep', str(keep)]
    rows = {}
    for name, extra in (('part', ['--waypoints', '4,2']), ('whole', []),
                        ('part13', ['--waypoints', '1,3']), ('part2', ['--waypoints', '2'])):
        out = tmp_path / f'{name}.json'
        assert BENCH['main'](common + extra + ['--json', str(out)]) == 0
        rows[name] = json.loads(out.read_text())['rows'][0]
    captured = capsys.readouterr()
    part, whole = rows['part'], rows['whole']
    assert part['part'] == [2, 4] and 'part' not in whole
    assert 'only waypoints 2,4' in captured.out
    # a part writes no manifest; the whole run reused the part's two waypoints from the
    # checkpoint and trained the other two (the later parts find the manifest's)
    assert captured.err.count('finished by an interrupted run, reused') == 2
    assert part['feasible'] is True and whole['feasible'] is True
    assert sorted(part['cost_ratio_by_goal']) == ['2', '4']
    assert sorted(whole['cost_ratio_by_goal']) == ['1', '2', '3', '4']
    for wid in ('2', '4'):
        p, w = part['cost_ratio_by_goal'][wid], whole['cost_ratio_by_goal'][wid]
        assert p['n'] == w['n'] == 3
        assert p['mean'] == pytest.approx(w['mean'], rel=1e-9)
        assert p['worst'] == pytest.approx(w['worst'], rel=1e-9)
    # the whole map's figures are those of its columns put together
    cols = whole['cost_ratio_by_goal'].values()
    assert whole['cost_ratio_mean'] == pytest.approx(
        sum(c['mean'] * c['n'] for c in cols) / sum(c['n'] for c in cols), rel=1e-9)
    assert whole['cost_ratio_worst'] == max(c['worst'] for c in cols)
    assert part['cost_ratio_worst'] == max(c['worst'] for c in
                                           part['cost_ratio_by_goal'].values())
    pt, wt = part['trajectories'], whole['trajectories']
    assert sorted(pt['trials_by_waypoint']) == ['2', '4']
    for key in ('trials_by_waypoint', 'left_by_waypoint', 'timed_out_by_waypoint'):
        assert pt[key] == {w: wt[key][w] for w in ('2', '4')}, key
    assert pt['trials'] == wt['trials'] == 60
    assert 0 < pt['judged'] == sum(pt['trials_by_waypoint'].values()) < 60
    assert wt['judged'] == 60

    # --combine puts the parts together into the whole run's figures; the part of
    # waypoint 2 alone, judged again inside the first part, is used once
    files = [str(tmp_path / f'{n}.json') for n in ('part13', 'part2', 'part')]
    combined_json = tmp_path / 'combined.json'
    assert BENCH['main'](['--combine', *files, '--json', str(combined_json)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[1].startswith('paper') and out[1].endswith('(2 parts)')
    [combined] = json.loads(combined_json.read_text())['rows']
    assert 'part' not in combined and combined['combined_from'] == 2
    assert combined['cost_ratio_by_goal'] == whole['cost_ratio_by_goal']
    assert combined['cost_ratio_mean'] == pytest.approx(whole['cost_ratio_mean'], rel=1e-12)
    assert combined['cost_ratio_worst'] == whole['cost_ratio_worst']
    assert combined['worst_transition'] == whole['worst_transition']
    assert combined['worst_margin'] == whole['worst_margin']
    assert combined['s_per_waypoint'] == pytest.approx(whole['s_per_waypoint'], rel=1e-12)
    ct = combined['trajectories']
    for key in ('trials', 'judged', 'left', 'timed_out', 'trials_by_waypoint',
                'left_by_waypoint', 'timed_out_by_waypoint'):
        assert ct[key] == wt[key], key
    assert combined['feasible'] is True


def test_combine_refuses_parts_that_do_not_fit(tmp_path, capsys):
    row = {'map': 'paper', 'part': [1, 2], 'panels': 100, 'waypoints': 4, 'feasible': True,
           'per_waypoint': {w: {'time_s': 1.0, 'worst_margin': 0.1, 'peak_memory_gb': 1.0,
                                'failed': False} for w in ('1', '2')},
           'cost_ratio_by_goal': {w: {'mean': 1.1, 'worst': 1.2, 'n': 3} for w in ('1', '2')},
           'trajectories': {'trials': 10, 'trials_by_waypoint': {'1': 2, '2': 3},
                            'left_by_waypoint': {'1': 0, '2': 0},
                            'timed_out_by_waypoint': {'1': 0, '2': 0}, 'examples': [],
                            'timed_out_examples': []}}
    overlap = json.loads(json.dumps(row))
    overlap['part'] = [2, 3]
    overlap['per_waypoint']['3'] = overlap['per_waypoint'].pop('1')
    overlap['cost_ratio_by_goal']['3'] = overlap['cost_ratio_by_goal'].pop('1')
    other_map = dict(row, panels=101)
    unjudged = {'map': 'paper', 'part': [3], 'panels': 100, 'waypoints': 4, 'feasible': False,
                'error': 'RuntimeError: boom'}
    cases = [([row, overlap], 'overlap in part only'), ([row, other_map], 'differ in panels'),
             ([row, unjudged], 'was not judged: RuntimeError: boom')]
    for k, (rows, reason) in enumerate(cases):
        path = tmp_path / f'{k}.json'
        path.write_text(json.dumps({'rows': rows}))
        assert BENCH['main'](['--combine', str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith('bench_maps.py --combine: paper: ') and reason in err, err
    # parts of other seeds, though no waypoint is in both
    files = []
    for seed, part in ((0, row), (1, dict(overlap, part=[3], per_waypoint={
            '3': overlap['per_waypoint']['3']}))):
        files.append(tmp_path / f'seed{seed}.json')
        files[-1].write_text(json.dumps({'args': {'seed': seed}, 'rows': [part]}))
    assert BENCH['main'](['--combine', *map(str, files)]) == 2
    assert 'run with other settings' in capsys.readouterr().err
    # the same seeds: combined, and a part retrained elsewhere (other seconds) counts once
    again = json.loads(json.dumps(row))
    again['per_waypoint']['1']['time_s'] = 7.0
    again['part'] = [1]
    rows = json.loads(files[1].read_text())['rows'] + [again]
    files[1].write_text(json.dumps({'args': {'seed': 0}, 'rows': rows}))
    assert BENCH['main'](['--combine', *map(str, files)]) == 0
    line = capsys.readouterr().out.splitlines()[1]
    assert 'only waypoints 1,2,3' in line and line.endswith('(2 parts)')
    # one file alone is one part, said in the singular
    assert BENCH['main'](['--combine', str(files[0])]) == 0
    assert capsys.readouterr().out.splitlines()[1].endswith('only waypoints 1,2  (1 part)')


def test_a_part_naming_an_unknown_waypoint_is_a_row_with_the_reason(capsys):
    assert BENCH['main'](['--check', '--maps', 'paper', '--waypoints', '2,9']) == 0
    line = capsys.readouterr().out.strip().splitlines()[1]
    assert line.startswith('paper') and 'no waypoint [9] in paper' in line


def test_the_committed_parts_combine_into_one_row_per_map(capsys):
    # benchmarks/results/ keeps the judged parts of maps that train longer than a
    # sitting; a part that does not fit the others (another map, other settings, a
    # waypoint judged twice with other figures) would make --combine fail here
    results = os.path.join(ROOT, 'benchmarks', 'results')
    paths = sorted(os.path.join(results, f) for f in os.listdir(results)
                   if f.endswith('.json'))
    assert paths
    rows = BENCH['combine_files'](paths)
    named = {os.path.basename(p).split('_wp')[0] for p in paths}
    assert {row['map'] for row in rows} == named
    for row in rows:
        ids = [int(w) for w in row['cost_ratio_by_goal']]
        assert ids and len(ids) <= row['waypoints']
        assert row['trajectories']['judged'] == sum(
            row['trajectories']['trials_by_waypoint'].values()) > 0
    assert BENCH['main'](['--combine', *paths]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 + len(rows)
