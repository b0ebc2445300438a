"""benchmarks/bench_ldp.py: both solvers on the paper map's real first and second QPs."""

import os
import runpy

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = runpy.run_path(os.path.join(ROOT, 'benchmarks', 'bench_ldp.py'))


def test_the_paper_map_qps_are_solved_alike_by_both_solvers(capsys):
    assert BENCH['main'](['--maps', 'paper', '--waypoint', '3']) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith('paper')]
    assert len(lines) == 2
    for line in lines:
        fields = line.split()
        daqp_s, daqp_it, gi_s, gi_it, ratio, apart = fields[-6:]
        assert int(daqp_it) > 0 and int(gi_it) > 0
        assert float(daqp_s) >= 0 and float(gi_s) >= 0 and float(ratio) > 0
        # the same strictly convex problems: only round-off apart
        assert float(apart) < 1e-9
