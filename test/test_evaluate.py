"""``evaluate_policies`` on freshly trained directories: printed tables, JSON, figures, report.

The paper workspace is trained once per session (``method='initial'``, the
``paper_policy_dir`` fixture of conftest.py) and evaluated once per module with small
RRT* and V* settings; the tests then check what was printed and written against the
manifest and against independent recomputations (brute-force cycle sums, V* and a
rollout recomputed here).
"""

import io
import itertools
import json
import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
from contextlib import redirect_stderr, redirect_stdout
from types import SimpleNamespace

import numpy as np
import pytest

from ahpf_nav_ros.cli import evaluate
from ahpf_nav_ros.evaluation import baselines, cycles, paper, provenance, results

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FAST = ['--rrt-trials', '2', '--rrt-vertices', '150', '--vstar-resolution', '0.05',
        '--vstar-shifts', '1']
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'


def run_main(argv):
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = evaluate.main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def matrix(rows):
    return np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=float)


@pytest.fixture(scope='module')
def evaluated(paper_policy_dir, tmp_path_factory):
    directory = paper_policy_dir[0]
    out = tmp_path_factory.mktemp('evaluate')
    (out / 'docs').mkdir()
    paths = SimpleNamespace(json=out / 'eval.json', plots=out / 'figures',
                            report=out / 'docs' / 'results.md')
    code, stdout, stderr = run_main([directory, '--json', paths.json, '--plots', paths.plots,
                                     '--report', paths.report, '--seed', '5'] + FAST)
    with open(os.path.join(directory, 'manifest.json')) as stream:
        manifest = json.load(stream)
    data = None
    if paths.json.exists():
        with open(paths.json) as stream:
            data = json.load(stream)
    return SimpleNamespace(code=code, out=stdout, err=stderr, dir=directory, paths=paths,
                           manifest=manifest, data=data)


def section(text, name):
    """The printed block of one goal set."""
    title = {'centres': 'goals at the region centres', 'disturbed': 'disturbed goals'}[name]
    start = text.index(f'======== {title}')
    end = text.find('\n======== ', start + 1)
    return text[start:end if end > 0 else None]


def parse_pair_matrix(block, title, n):
    """``{(i, j): (a, b)}`` (strings) of a printed ``a (b)`` matrix after ``title``."""
    lines = block[block.index(title):].splitlines()
    out = {}
    for i, line in enumerate(lines[2:2 + n]):
        tokens = line.split()[1:]
        j = 0
        while tokens:
            tok = tokens.pop(0)
            if tok == '-':
                j += 1
                continue
            second = tokens.pop(0) if tokens and tokens[0].startswith('(') else None
            out[i, j] = (tok, second.strip('()') if second else None)
            j += 1
    return out


def parse_transition_rows(block):
    """``{'1->2': [cells...]}`` of the 'every transition' table."""
    lines = block[block.index('every transition'):].splitlines()
    return {line.split()[0]: line.split()[1:] for line in lines[2:]
            if re.match(r'^\d+->\d+\s', line)}


def test_exit_code_and_progress(evaluated):
    assert evaluated.code == 0, evaluated.err
    assert '[V*] centres' in evaluated.err and '[RRT*] disturbed' in evaluated.err
    assert "method 'initial'" in evaluated.out
    assert 'paper workspace' in evaluated.out


def test_printed_cost_tables_equal_the_manifest(evaluated):
    ids = evaluated.manifest['transition_costs']['ids']
    initial = matrix(evaluated.manifest['transition_costs']['initial'])
    final = matrix(evaluated.manifest['transition_costs']['final'])
    block = section(evaluated.out, 'centres')
    cells = parse_pair_matrix(block, 'Table I analogue', len(ids))
    assert len(cells) == len(ids) * (len(ids) - 1)
    for (i, j), (a, b) in cells.items():
        assert a == f'{initial[i, j]:.3f}' and b == f'{final[i, j]:.3f}'
    rows = parse_transition_rows(block)
    assert len(rows) == 12
    for (i, j) in cycles.off_diagonal(len(ids)):
        row = rows[f'{ids[i]}->{ids[j]}']
        assert row[0] == f'{initial[i, j]:.3f}' and row[1] == f'{final[i, j]:.3f}'
    # the paper's own Table I beside ours
    paper = parse_pair_matrix(block, 'paper Table I (published)', 4)
    assert paper[0, 2] == ('100.68', '63.36') and paper[3, 1] == ('22.13', '13.22')


def test_ratios_are_cost_over_v_star(evaluated):
    data = evaluated.data
    for name in ('centres', 'disturbed'):
        s = data['sets'][name]
        v = matrix(s['costs']['v_star'])
        rows = parse_transition_rows(section(evaluated.out, name))
        ids = data['workspace']['ids']
        for kind, column in (('initial', 3), ('final', 4), ('rrt', 6)):
            cost = matrix(s['costs'][kind])
            ratio = matrix(s['ratios'][kind]['matrix'])
            off = ~np.eye(4, dtype=bool)
            assert np.all(np.isfinite(v[off]))
            np.testing.assert_allclose(ratio[off], (cost / v)[off], rtol=1e-12)
            finite = ratio[off][np.isfinite(ratio[off])]
            assert s['ratios'][kind]['mean'] == pytest.approx(finite.mean(), rel=1e-12)
            assert s['ratios'][kind]['worst'] == pytest.approx(finite.max(), rel=1e-12)
            for i, j in cycles.off_diagonal(4):
                printed = rows[f'{ids[i]}->{ids[j]}']
                assert printed[2] == f'{v[i, j]:.3f}'
                assert printed[column + (1 if kind == 'rrt' else 0)] == f'{ratio[i, j]:.3f}'


def test_v_star_is_start_to_goal(evaluated, paper_workspace):
    from ahpf_nav_ros.core.optimum import optimal_cost_refined

    v = matrix(evaluated.data['sets']['centres']['costs']['v_star'])
    ws = paper_workspace
    c = {wp.id: wp.center for wp in ws.waypoints}
    # V* is not symmetric (the metric depends on the goal): check both directions
    for (i, a), (j, b) in (((0, 1), (2, 3)), ((2, 3), (0, 1))):
        expected, _ = optimal_cost_refined(ws.free_space, c[a], c[b], ws.alpha, ws.beta,
                                           0.05, shifts=1)
        assert v[i, j] == pytest.approx(expected, rel=1e-12)
    # and it is a lower bound of every cost we measured
    for kind in ('initial', 'final', 'rrt'):
        cost = matrix(evaluated.data['sets']['centres']['costs'][kind])
        off = ~np.eye(4, dtype=bool)
        assert np.all(cost[off] >= 0.99 * v[off])


def test_cycle_table_sums_and_decrease(evaluated):
    data = evaluated.data
    s = data['sets']['centres']
    ids = data['workspace']['ids']
    mats = {k: matrix(s['costs'][k]) for k in ('initial', 'final', 'rrt', 'v_star')}
    table = s['cycles']
    assert table['kind'] == 'all' and len(table['rows']) == 6
    seen = set()
    for row in table['rows']:
        cyc = row['cycle']
        assert cyc[0] == ids[0] and sorted(cyc) == ids
        seen.add(tuple(cyc))
        idx = [ids.index(w) for w in cyc]
        for kind, m in mats.items():
            expected = sum(m[a, b] for a, b in zip(idx, idx[1:] + idx[:1]))
            assert row['sums'][kind] == pytest.approx(expected, rel=1e-12)
        ini, fin = row['sums']['initial'], row['sums']['final']
        assert row['decrease_pct'] == pytest.approx(100.0 * (ini - fin) / ini, abs=1e-12)
    assert seen == {(1,) + p for p in itertools.permutations((2, 3, 4))}
    finals = [r['sums']['final'] for r in table['rows']]
    assert finals == sorted(finals)
    # the printed rows carry the same sums, and the paper's row beside the matching cycle
    block = section(evaluated.out, 'centres')
    printed = {}
    for line in block.splitlines():
        m = re.match(r'^\(([\d ]+)\)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)\s+(\S+)(.*)$', line)
        if m:
            printed[tuple(int(w) for w in m.group(1).split())] = m
    assert len(printed) == 6
    for row in table['rows']:
        m = printed[tuple(row['cycle'])]
        assert m.group(2) == f'{row["sums"]["initial"]:.2f}'
        assert m.group(3) == f'{row["sums"]["final"]:.2f}'
        assert m.group(4) == f'{row["decrease_pct"]:.2f}%'
        assert m.group(5) == f'{row["sums"]["rrt"]:.2f}'
    paper_cells = ['(4', '3', '1', '2)', '80.57', '50.37', '37.48%', '124.84']
    assert printed[(1, 2, 4, 3)].group(8).split() == paper_cells


def test_atsp_cycle_and_open_path(evaluated):
    data = evaluated.data
    s = data['sets']['centres']
    ids = data['workspace']['ids']
    final = matrix(s['costs']['final'])
    best_row = min(s['cycles']['rows'], key=lambda r: r['sums']['final'])
    assert s['atsp']['final']['cycle'] == best_row['cycle']
    assert s['atsp']['final']['cost'] == pytest.approx(best_row['sums']['final'], rel=1e-12)
    manifest_atsp = evaluated.manifest['atsp']
    assert cycles.canonical_cycle(manifest_atsp['cycle'], ids[0]) == \
        tuple(s['atsp']['final']['cycle'])
    brute = min(sum(final[a, b] for a, b in zip(p, p[1:]))
                for p in itertools.permutations(range(4)))
    assert s['atsp']['final']['best_path']['cost'] == pytest.approx(brute, rel=1e-12)
    for path in s['atsp']['final']['paths']:
        assert path['order'][0] == path['start']


def test_disturbed_goals_and_costs(evaluated, paper_workspace):
    from ahpf_nav_ros.core.costs import PAPER_DISTURBED_GOALS
    from ahpf_nav_ros.core.rollout import rollout_policy

    s = evaluated.data['sets']['disturbed']
    assert {int(k): tuple(v) for k, v in s['points'].items()} == PAPER_DISTURBED_GOALS
    initial = matrix(s['costs']['initial'])
    # recompute 2 -> 3 (the hardest) with waypoint 3's initial policy from its npz file
    entry = next(e for e in evaluated.manifest['waypoints'] if e['id'] == 3)
    policy = results.load_initial_policies(str(evaluated.dir), {'waypoints': [entry]})[3]
    config, _ = results.training_config(str(evaluated.dir), evaluated.manifest)
    res = rollout_policy(policy, paper_workspace, [PAPER_DISTURBED_GOALS[2]],
                         PAPER_DISTURBED_GOALS[3], config)
    assert initial[1, 2] == pytest.approx(res.cost[0], rel=1e-12)
    cells = parse_pair_matrix(section(evaluated.out, 'disturbed'), 'Table III analogue', 4)
    final = matrix(s['costs']['final'])
    for (i, j), (a, b) in cells.items():
        assert a == f'{initial[i, j]:.3f}' and b == f'{final[i, j]:.3f}'


def test_rrt_statistics(evaluated):
    s = evaluated.data['sets']['centres']
    rrt = s['rrt']
    assert rrt['trials'] == 2 and rrt['vertices'] == 150 and rrt['seed'] == 5
    trial_costs = np.array([[[np.nan if v is None else v for v in cell] for cell in row]
                            for row in rrt['trial_costs']], dtype=float)
    assert trial_costs.shape == (4, 4, 2)
    mean = matrix(rrt['mean'])
    for i, j in cycles.off_diagonal(4):
        c = trial_costs[i, j]
        c = c[np.isfinite(c)]
        assert c.size, 'an RRT* run should find a path on this map'
        assert mean[i, j] == pytest.approx(c.mean(), rel=1e-12)
    cells = parse_pair_matrix(section(evaluated.out, 'centres'), 'Table V analogue', 4)
    for (i, j), (a, _) in cells.items():
        assert a == f'{mean[i, j]:.3f}'


def test_json_has_every_number_and_no_nan(evaluated):
    with open(evaluated.paths.json) as stream:
        text = stream.read()

    def refuse(name):
        raise AssertionError(f'non-standard JSON constant {name}')

    data = json.loads(text, parse_constant=refuse)
    assert data['schema'] == results.SCHEMA
    assert data['method'] == 'initial' and data['paper_workspace'] is True
    assert data['speed_law'] == evaluated.manifest['speed_law'] == 'optimal'
    tc = evaluated.manifest['transition_costs']
    assert data['sets']['centres']['costs']['initial'] == tc['initial']
    assert data['sets']['centres']['costs']['final'] == tc['final']
    for name in ('numpy', 'scipy', 'osqp', 'shapely', 'ompl', 'python'):
        assert data['versions'][name]
    manifest_safety = {e['id']: e['safety'] for e in evaluated.manifest['waypoints']}
    for s in data['safety']['waypoints']:
        assert s['worst_margin'] == manifest_safety[s['id']]['worst_margin']
        assert s['worst_point'] == manifest_safety[s['id']]['worst_point']
    assert data['training']['train_s'] == evaluated.manifest['timings']['train_s']
    assert data['timings']['velocity_call_us'] > 0
    assert data['sets']['centres']['paper']['initial'][1][2] == 153.51
    assert data['commands'][1].startswith('evaluate_policies ')


def test_plots_are_non_empty_pngs(evaluated):
    margins = {e['id']: e['safety']['worst_margin'] for e in evaluated.manifest['waypoints']}
    worst = min(margins, key=margins.get)
    expected = {'trajectories_centres.png', 'trajectories_disturbed.png', 'costs_centres.png',
                'costs_disturbed.png', f'field_waypoint_{worst}.png'}
    assert set(os.listdir(evaluated.paths.plots)) == expected
    for name in expected:
        with open(evaluated.paths.plots / name, 'rb') as stream:
            data = stream.read()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    assert [os.path.basename(f['path']) for f in evaluated.data['figures']]
    # no optimiser history for method 'initial': a note instead of a training curve
    assert 'no optimiser history' in evaluated.out


def test_report_references_figures_and_tables(evaluated):
    text = evaluated.paths.report.read_text()
    links = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', text)
    assert len(links) == 5
    for link in links:
        assert link.startswith('../figures/')
        assert (evaluated.paths.report.parent / link).resolve().is_file()
    for needle in ('Table I analogue', 'Table II analogue', 'Table V analogue',
                   'Table VI analogue', '100.68 (63.36)', 'paper RRT* / our V*',
                   'ATSP', 'numpy ', 'ompl ',
                   'evaluate_policies ', 'Dense safety check', 'speed law **optimal**'):
        assert needle in text, needle
    ratio = evaluated.data['sets']['centres']['ratios']['final']['mean']
    assert f'final {ratio:.3f} mean' in text


def test_bad_directory_exit_code_2(tmp_path, paper_policy_dir, capsys):
    assert evaluate.main([str(paper_policy_dir[0]), '--append-report']) == 2
    assert 'needs --report' in capsys.readouterr().err

    assert evaluate.main([str(tmp_path / 'missing')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and err.startswith('evaluate_policies: ')
    assert 'does not exist' in err

    assert evaluate.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'manifest.json' in err

    copy = tmp_path / 'copy'
    shutil.copytree(paper_policy_dir[0], copy)
    manifest = json.loads((copy / 'manifest.json').read_text())
    name = next(e['initial_file'] for e in manifest['waypoints'] if e['id'] == 2)
    assert name.startswith('waypoint_2_initial-') and name.endswith('.npz')
    with open(copy / name, 'ab') as stream:
        stream.write(b'\0')
    assert evaluate.main([str(copy), '--no-rrt']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and 'sha256' in err and name in err


def test_no_rrt_imports_neither_ompl_nor_matplotlib(paper_policy_dir, tmp_path):
    out = tmp_path / 'e.json'
    code = textwrap.dedent(f"""
        import sys
        from ahpf_nav_ros.cli import evaluate
        rc = evaluate.main([{str(paper_policy_dir[0])!r}, '--no-rrt', '--json', {str(out)!r},
                            '--vstar-resolution', '0.05', '--vstar-shifts', '1'])
        print('RESULT', rc, 'ompl' in sys.modules, 'matplotlib' in sys.modules)
    """)
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT, capture_output=True,
                          text=True, timeout=300, check=False)
    assert 'RESULT 0 False False' in proc.stdout, proc.stderr[-2000:]
    data = json.loads(out.read_text())
    assert data['sets']['centres']['rrt'] is None and data['sets']['disturbed']['rrt'] is None
    assert 'rrt' not in data['sets']['centres']['ratios']


SMALL_WORKSPACE = """\
name: small_three
robot_radius: 0.05
boundary: [[0, 0], [3, 0], [3, 2], [0, 2]]
obstacles:
  - [[1.3, 0.4], [1.7, 0.4], [1.7, 1.2], [1.3, 1.2]]
waypoints:
  - {id: 10, center: [0.5, 0.5], size: [0.3, 0.3]}
  - {id: 20, center: [2.5, 0.5], size: [0.3, 0.3]}
  - {id: 30, center: [1.5, 1.6], size: [0.3, 0.3]}
cost: {alpha: 1.0, beta: 0.25}
training: {panel_length: 0.4}
"""


def test_other_workspace_random_disturbed_goals_no_paper_numbers(tmp_path):
    from ahpf_nav_ros.core.config import TrainingConfig
    from ahpf_nav_ros.core.pipeline import train_workspace
    from ahpf_nav_ros.core.workspace import Workspace

    path = tmp_path / 'small.yaml'
    path.write_text(SMALL_WORKSPACE)
    ws = Workspace.from_yaml(path)
    config = TrainingConfig.from_dict(dict(ws.training, method='initial'))
    train_workspace(ws, tmp_path / 'pol', config=config, log=lambda m: None)
    page = tmp_path / 'results.md'
    page.write_text('# Evaluation: another workspace\n\nits tables\n')
    code, out, err = run_main([tmp_path / 'pol', '--no-rrt', '--seed', '11', '--json',
                               tmp_path / 'e.json', '--vstar-resolution', '0.05',
                               '--vstar-shifts', '1', '--report', page, '--append-report'])
    assert code == 0, err
    # one results page for several workspaces: the old report stays, the new one follows
    text = page.read_text()
    assert text.startswith('# Evaluation: another workspace\n\nits tables\n\n---\n\n'
                           f'# Evaluation: {ws.name}\n')
    assert text.count('## Summary') == 1
    assert 'published' not in out and 'paper Table' not in out and 'paper init' not in out
    data = json.loads((tmp_path / 'e.json').read_text())
    assert data['paper_workspace'] is False and data['sets']['centres']['paper'] is None
    points = {int(k): v for k, v in data['sets']['disturbed']['points'].items()}
    again, _ = results.disturbed_points(ws, 11)
    for wp in ws.waypoints:
        assert wp.contains(points[wp.id]) and ws.contains(points[wp.id])
        assert not np.allclose(points[wp.id], wp.center)
        np.testing.assert_array_equal(points[wp.id], again[wp.id])
    rows = data['sets']['centres']['cycles']['rows']
    assert sorted(tuple(r['cycle']) for r in rows) == [(10, 20, 30), (10, 30, 20)]


# ------------------------------------------------------------------ pure table building


def test_paper_reference_data_is_self_consistent():
    """The hard-coded cycle tables agree with the hard-coded matrices (paper rounding)."""
    for name in ('centres', 'disturbed'):
        ref = paper.PAPER[name]
        for printed, ini, fin, dec, rrt in ref['cycles']:
            idx = [w - 1 for w in printed]
            assert cycles.cycle_sum(ref['initial'], idx) == pytest.approx(ini, abs=0.035)
            assert cycles.cycle_sum(ref['final'], idx) == pytest.approx(fin, abs=0.035)
            assert cycles.cycle_sum(ref['rrt_mean'], idx) == pytest.approx(rrt, abs=0.035)
            assert cycles.decrease_pct(ini, fin) == pytest.approx(dec, abs=0.005)
    assert cycles.decrease_pct(80.57, 50.37) == pytest.approx(37.48, abs=0.005)
    assert math.isnan(cycles.decrease_pct(0.0, 1.0))


def test_git_description_ignores_generated_docs(tmp_path):
    def git(*args):
        subprocess.run(['git', '-c', 'user.name=t', '-c', 'user.email=t@example.com', *args],
                       cwd=tmp_path, check=True, capture_output=True)

    (tmp_path / 'docs').mkdir()
    (tmp_path / 'code.py').write_text('x = 1\n')
    (tmp_path / 'docs' / 'results.md').write_text('old\n')
    git('init', '-q')
    git('add', '.')
    git('commit', '-qm', 'first')
    commit = provenance.git_description(str(tmp_path))
    assert commit and not commit.endswith('-dirty')
    (tmp_path / 'docs' / 'results.md').write_text('regenerated\n')
    (tmp_path / 'docs' / 'results.md').unlink()
    assert provenance.git_description(str(tmp_path)) == commit
    (tmp_path / 'code.py').write_text('x = 2\n')
    assert provenance.git_description(str(tmp_path)) == commit + '-dirty'
    assert provenance.git_description(str(tmp_path / 'docs')) == commit + '-dirty'


def test_rrt_defaults_are_the_paper_protocol():
    from ahpf_nav_ros.evaluation import rrt_star

    assert baselines.RRT_TRIALS == rrt_star.PAPER_TRIALS == 50
    assert baselines.RRT_VERTICES == rrt_star.PAPER_VERTICES == 700


def test_cycle_table_beyond_five_waypoints_lists_atsp_and_file_order():
    rng = np.random.default_rng(4)
    n = 7
    ids = [3, 5, 7, 9, 11, 13, 15]
    final = rng.uniform(1.0, 10.0, (n, n))
    np.fill_diagonal(final, np.nan)
    initial = final * rng.uniform(1.1, 2.0, (n, n))
    final[0, 1] = np.nan                       # a failed transition on the file-order cycle
    table = cycles.cycle_table(ids, {'initial': initial, 'final': final})
    assert table['kind'] == 'selected'
    labels = [r['label'] for r in table['rows']]
    assert labels[0] == 'ATSP best (final costs)' and labels[-1] == 'file order'
    usable = np.where(np.isfinite(final), final, np.inf)
    best = min((sum(usable[a, b] for a, b in zip((0,) + p, p + (0,))), p)
               for p in itertools.permutations(range(1, n)))
    assert table['rows'][0]['sums']['final'] == pytest.approx(best[0], rel=1e-12)
    assert table['rows'][0]['cycle'] == [ids[0]] + [ids[k] for k in best[1]]
    file_order = table['rows'][-1]
    assert file_order['cycle'] == ids and math.isnan(file_order['sums']['final'])
    assert math.isnan(file_order['decrease_pct'])
    stats = cycles.ratio_stats(ids, final, initial)
    assert stats['failed'] == 1 and stats['n'] == n * (n - 1) - 1
    assert stats['worst'] < 1.0


def test_optimiser_history_gives_training_curves(paper_policy_dir, tmp_path):
    """A manifest with ``stats.optimiser.history`` (as method 'qp' writes it) is plotted."""
    copy = tmp_path / 'pol'
    shutil.copytree(paper_policy_dir[0], copy)
    manifest = json.loads((copy / 'manifest.json').read_text())
    for k, entry in enumerate(manifest['waypoints']):
        entry['stats']['optimiser'] = {'time_s': 1.5, 'history': [
            {'iteration': 0, 'label': 'initial', 'mean_cost': 10.0 + k},
            {'iteration': 0, 'label': 'eikonal fit', 'mean_cost': 8.0 + k},
            {'iteration': 1, 'label': 'qp', 'mean_cost': 7.5 + k}]}
    (copy / 'manifest.json').write_text(json.dumps(manifest))
    code, out, err = run_main([copy, '--no-rrt', '--plots', tmp_path / 'fig', '--report',
                               tmp_path / 'r.md', '--vstar-resolution', '0.05',
                               '--vstar-shifts', '1'])
    assert code == 0, err
    assert 'waypoint 2: initial 11.000, eikonal fit 9.000, 1 8.500' in out
    with open(tmp_path / 'fig' / 'training_curves.png', 'rb') as stream:
        assert stream.read(8) == PNG_MAGIC
    text = (tmp_path / 'r.md').read_text()
    assert '(../pol' not in text and '](fig/training_curves.png)' in text
    assert '| 1 | 10.000 | 8.000 | 7.500 |' in text


def test_a_failed_waypoint_is_printed_unavailable_and_left_out(paper_policy_dir, tmp_path):
    from policy_testing import fail_waypoint

    copy = fail_waypoint(paper_policy_dir[0], tmp_path / 'pol', 3,
                         error='safety rows infeasible for goal (1.0, 4.0)')
    code, out, err = run_main([copy, '--no-rrt', '--json', tmp_path / 'e.json', '--report',
                               tmp_path / 'r.md', '--vstar-resolution', '0.05',
                               '--vstar-shifts', '1'])
    assert code == 0, err
    assert ('unavailable, left out of every table: waypoint 3 failed training: safety rows '
            'infeasible for goal (1.0, 4.0)') in out
    data = json.loads((tmp_path / 'e.json').read_text())
    assert data['workspace']['ids'] == [1, 2, 4]
    assert data['unavailable'] == {'3': 'waypoint 3 failed training: safety rows infeasible '
                                        'for goal (1.0, 4.0)'}
    # Rows and columns of waypoint 3 are gone; the others are the manifest's numbers.
    manifest = json.loads((paper_policy_dir[0] / 'manifest.json').read_text())
    final = matrix(manifest['transition_costs']['final'])[np.ix_([0, 1, 3], [0, 1, 3])]
    np.testing.assert_array_equal(matrix(data['sets']['centres']['costs']['final']), final)
    rows = parse_transition_rows(section(out, 'centres'))
    assert sorted(rows) == ['1->2', '1->4', '2->1', '2->4', '4->1', '4->2']
    assert [s['id'] for s in data['safety']['waypoints']] == [1, 2, 4]
    assert sorted(tuple(r['cycle']) for r in data['sets']['centres']['cycles']['rows']) == \
        [(1, 2, 4), (1, 4, 2)]
    assert 'waypoint 3 failed training' in (tmp_path / 'r.md').read_text()
