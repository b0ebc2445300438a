"""Shared pieces of the command-line tools."""

import numpy as np


def format_matrix(ids, matrix, title, fmt='{:9.3f}', paren=None):
    """A transition-cost table as text: rows = start, columns = goal.

    Parameters
    ----------
    ids : list of int
    matrix : ndarray, shape (n, n)
    title : str
    fmt : str
    paren : ndarray, shape (n, n), optional
        Second matrix printed in parentheses after each entry (the paper's style).

    Returns
    -------
    str
    """
    width = len(fmt.format(0.0)) + (len(fmt.format(0.0)) + 3 if paren is not None else 0)
    lines = [title, 'start\\goal ' + ''.join(f'{wid:>{width}}' for wid in ids)]
    for i, wid in enumerate(ids):
        cells = []
        for j in range(len(ids)):
            if i == j:
                cells.append(f'{"-":>{width}}')
                continue
            text = _cell(matrix[i, j], fmt)
            if paren is not None:
                text += ' (' + _cell(paren[i, j], fmt).strip() + ')'
            cells.append(f'{text:>{width}}')
        lines.append(f'{wid:>10} ' + ''.join(cells))
    return '\n'.join(lines)


def _cell(value, fmt):
    if np.isfinite(value):
        return fmt.format(value)
    return 'fail'.rjust(len(fmt.format(0.0)))


def parse_ids(text):
    """``'1,3,4'`` -> ``[1, 3, 4]``."""
    try:
        return [int(t) for t in text.split(',') if t.strip()]
    except ValueError:
        raise ValueError(f'waypoint ids must be comma-separated integers, got {text!r}')
