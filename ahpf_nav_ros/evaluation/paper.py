"""The paper's published numbers (Tables I-VI), and how to tell its workspace.

Reference data of "Reinforcement Learning-Based Optimal Multiple Waypoint Navigation",
Section V, hard-coded: row = start waypoint, column = goal waypoint, NaN on the diagonal.
They belong to the paper's synthetic workspace only; :func:`is_paper_workspace` decides
whether a workspace is that one (same waypoint ids and centres, same cost weights — the
obstacle geometry in ``config/paper_workspace.yaml`` is our reconstruction of the paper's
figure).
"""

import math

import numpy as np

from ahpf_nav_ros.evaluation.cycles import canonical_cycle

NAN = math.nan

#: Waypoint centres of the paper's synthetic workspace (Table I headings), metres.
PAPER_CENTRES = {1: (4.0, 1.0), 2: (1.0, 1.0), 3: (1.0, 4.0), 4: (4.0, 4.0)}

#: Cost weights used in all of the paper's simulations.
PAPER_ALPHA = PAPER_BETA = 0.5


def _m(rows):
    return np.array([[NAN if v is None else float(v) for v in row] for row in rows])


# The paper's published numbers, row = start, column = goal, waypoint order 1..4.
_TABLE_I = (  # initial, final
    _m([[None, 7.25, 100.68, 7.65], [7.94, None, 153.51, 19.28],
        [31.31, 40.20, None, 9.71], [9.25, 22.13, 22.73, None]]),
    _m([[None, 6.38, 63.36, 6.07], [5.64, None, 112.91, 9.99],
        [12.94, 26.89, None, 5.97], [5.83, 13.22, 21.06, None]]))
_TABLE_III = (
    _m([[None, 9.04, 117.47, 6.49], [11.18, None, 283.69, 21.55],
        [47.61, 63.78, None, 11.89], [9.37, 27.0, 29.62, None]]),
    _m([[None, 8.19, 77.01, 5.41], [6.81, None, 195.0, 10.90],
        [15.44, 41.87, None, 7.03], [5.62, 15.83, 28.83, None]]))
_TABLE_V = (  # RRT* mean, std over 50 trials of 700 vertices
    _m([[None, 20.0, 40.0, 20.0], [22.3, None, 27.2, 44.94],
        [41.41, 26.63, None, 20.0], [18.23, 42.03, 18.49, None]]),
    _m([[None, 10.56, 22.35, 12.59], [14.83, None, 20.36, 28.76],
        [30.0, 15.70, None, 17.47], [9.44, 21.10, 9.0, None]]))
_TABLE_VI = (
    _m([[None, 23.75, 47.59, 17.70], [28.40, None, 32.41, 48.43],
        [48.96, 33.74, None, 23.18], [15.76, 45.74, 21.94, None]]),
    _m([[None, 14.08, 30.33, 11.29], [20.42, None, 14.85, 24.0],
        [30.53, 19.39, None, 16.27], [8.30, 23.75, 11.99, None]]))
# Cycle tables: (cycle as printed in the paper, initial, final, decrease %, RRT*).
_TABLE_II = [
    ((4, 3, 1, 2), 80.57, 50.37, 37.48, 124.84),
    ((4, 3, 2, 1), 78.52, 59.66, 24.02, 87.42),
    ((3, 4, 2, 1), 140.47, 88.19, 37.22, 124.33),
    ((1, 3, 2, 4), 169.41, 106.08, 37.38, 129.8),
    ((4, 1, 2, 3), 179.72, 131.09, 27.06, 85.43),
    ((2, 3, 1, 4), 214.60, 145.13, 32.37, 130.64),
]
_TABLE_IV = [
    ((4, 3, 1, 2), 107.82, 63.39, 41.21, 143.08),
    ((4, 3, 2, 1), 111.07, 82.92, 25.34, 101.78),
    ((3, 4, 2, 1), 167.54, 106.68, 36.33, 144.91),
    ((1, 3, 2, 4), 212.17, 135.40, 36.18, 145.52),
    ((4, 1, 2, 3), 313.99, 215.83, 31.26, 95.1),
    ((2, 3, 1, 4), 364.80, 231.68, 36.49, 144.81),
]

#: The paper's published numbers per goal set, keyed like the evaluator's sets.
PAPER = {
    'centres': {
        'cost_table': 'Table I', 'cycle_table': 'Table II', 'rrt_table': 'Table V',
        'initial': _TABLE_I[0], 'final': _TABLE_I[1],
        'rrt_mean': _TABLE_V[0], 'rrt_std': _TABLE_V[1], 'cycles': _TABLE_II,
        # Section V: "initial route (2 3 1 4) ... 214.6 ... ATSP ... (4 3 1 2) ... 50.37,
        # leading to a 76.64% decrease of the total cost".
        'headline': {'initial_route': (2, 3, 1, 4), 'initial_route_initial': 214.60,
                     'initial_route_final': 145.13, 'atsp_cycle': (4, 3, 1, 2),
                     'atsp_final': 50.37, 'decrease_pct': 76.64},
    },
    'disturbed': {
        'cost_table': 'Table III', 'cycle_table': 'Table IV', 'rrt_table': 'Table VI',
        'initial': _TABLE_III[0], 'final': _TABLE_III[1],
        'rrt_mean': _TABLE_VI[0], 'rrt_std': _TABLE_VI[1], 'cycles': _TABLE_IV,
        'headline': None,
    },
}

#: Table and figure numbers of the paper that each goal set is the analogue of.
SET_TABLES = {
    'centres': {'costs': 'Table I', 'cycles': 'Table II', 'rrt': 'Table V', 'figure': '1a'},
    'disturbed': {'costs': 'Table III', 'cycles': 'Table IV', 'rrt': 'Table VI',
                  'figure': '1b'},
}


def is_paper_workspace(workspace):
    """Whether ``workspace`` is the paper's synthetic workspace (ids, centres, weights).

    Parameters
    ----------
    workspace : Workspace

    Returns
    -------
    bool
    """
    if workspace.waypoint_ids != list(PAPER_CENTRES):
        return False
    if not (math.isclose(workspace.alpha, PAPER_ALPHA)
            and math.isclose(workspace.beta, PAPER_BETA)):
        return False
    return all(np.allclose(workspace.waypoint(w).center, c, atol=1e-9)
               for w, c in PAPER_CENTRES.items())


def paper_cycle_rows(set_name, first=1):
    """The paper's cycle table for a set, each cycle also rotated to start at ``first``.

    Returns
    -------
    list of dict
        ``{'cycle': [ids from first], 'printed': [ids as in the paper], 'initial',
        'final', 'decrease_pct', 'rrt'}`` in the paper's row order.
    """
    return [{'cycle': list(canonical_cycle(printed, first)), 'printed': list(printed),
             'initial': ini, 'final': fin, 'decrease_pct': dec, 'rrt': rrt}
            for printed, ini, fin, dec, rrt in PAPER[set_name]['cycles']]
