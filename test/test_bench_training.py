"""benchmarks/bench_training.py: one small site, its row, its JSON and its profile."""

import json
import os
import pstats
import runpy

from ahpf_nav_ros.core.config import TrainingConfig

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = runpy.run_path(os.path.join(ROOT, 'benchmarks', 'bench_training.py'))


def test_the_30_m_site_is_timed_profiled_and_written(tmp_path, capsys):
    out = tmp_path / 'rows.json'
    prefix = str(tmp_path / 'p')
    assert BENCH['main'](['--sizes', '30', '--json', str(out), '--profile', prefix]) == 0
    printed = capsys.readouterr().out
    row = json.loads(out.read_text())['rows'][0]
    assert row['nominal_m'] == 30 and 25 < row['boundary_m'] < 35 and row['holes'] == 1
    assert row['panels'] > 0 and row['basis'] >= row['panels']
    # the parts are parts of the whole, and the field passed the dense check's margin
    assert 0 < row['rollouts_s'] + row['fits_s'] <= row['optimise_s'] <= row['total_s']
    assert row['margin'] > 0
    # the improvement rounds run, within the configured most
    assert 1 <= row['rounds'] <= TrainingConfig().iterations
    # the process's peak memory, which the interpreter and its libraries alone exceed
    assert 0.1 < row['peak_gb'] < 50
    assert BENCH['format_row'](row) in printed
    # the profile holds the training itself, and its table was printed
    stats = pstats.Stats(prefix + '_30.prof')
    assert any(name == 'train_waypoint' for _, _, name in stats.stats)
    assert 'tottime' in printed


def test_every_waypoint_of_a_kept_site_is_trained_once_over_two_runs(tmp_path, capsys):
    keep = tmp_path / 'site30'
    args = ['--sizes', '30', '--no-table', '--method', 'initial', '--keep', str(keep)]
    runs = []
    for k in range(2):
        out = tmp_path / f'rows{k}.json'
        assert BENCH['main'](args + ['--json', str(out)]) == 0
        runs.append(json.loads(out.read_text())['every_waypoint'])
    captured = capsys.readouterr()
    first, second = runs
    assert [r['id'] for r in first['waypoints']] == [1, 2, 3, 4]
    assert all(r['status'] == 'trained' and r['margin'] > 0 and r['time_s'] > 0
               for r in first['waypoints'])
    # the second run reused every waypoint, each with the seconds it took to train
    assert captured.err.count('up to date, reused') == 4
    assert second['waypoints'] == first['waypoints']
    assert second['wall_s'] < sum(r['time_s'] for r in first['waypoints'])
    assert 'sum of the waypoints' in captured.out and 'nominal' not in captured.out
    assert (keep / 'manifest.json').exists()
