"""How large a uniform safety margin a goal can have: the geometry's and the basis'.

Two upper bounds on ``m`` in ``n . u(z; g) >= m`` on the boundary (docs/method.md):

* :func:`flux_bound`, a property of the free space and the goal alone. Every field of
  the form ``u / r^2 = -grad(ln r + Phi)`` with ``Phi`` harmonic has
  ``oint n . u / r^2 ds = 2 pi``, so ``m <= 2 pi / oint ds / r^2``. In the continuum it
  is also sufficient: any Neumann data of zero total flux has a harmonic ``Phi``.
* :func:`attainable_margin`, the largest ``m`` the *basis* reaches at a set of boundary
  points: a linear programme in the field weights (scipy's HiGHS). Where it lies far
  below the flux bound, the basis, not the geometry, is what makes a waypoint
  infeasible, and a lower ``safety_margin`` will not help much.

Diagnostics for ``benchmarks/bench_margin_bound.py`` and the tests; training does not
call them (one LP costs about as much as one DAQP solve).
"""

import numpy as np


def flux_bound(panels, goal, samples=40):
    """``2 pi / oint ds / r^2`` over the boundary panels, m/s.

    Parameters
    ----------
    panels : Panels
        The free space's boundary panels (every ring).
    goal : array_like, shape (2,)
        Metres; inside the free space.
    samples : int
        Midpoint-rule points per panel.

    Returns
    -------
    float
    """
    fractions = (np.arange(samples) + 0.5) / samples
    points, _ = panels.sample(fractions)
    ds = np.repeat(panels.lengths / samples, samples)
    r2 = np.sum((points - np.asarray(goal, dtype=float)) ** 2, axis=1)
    return float(2.0 * np.pi / np.sum(ds / r2))


def attainable_margin(sample, goal, weight_bound=1e4):
    """The largest uniform margin any weights of the basis reach at ``sample``'s points.

    Maximises ``t`` subject to ``n . (g - z) - |z - g|^2 (D y) >= t`` at every point
    (rows in m/s, so the solver's tolerances are in m/s too) and ``|y_k| <=
    weight_bound``.

    Parameters
    ----------
    sample : BoundarySample
        Boundary points, inward normals and the basis' normal derivatives there.
    goal : array_like, shape (2,)
        Metres.
    weight_bound : float
        Box on the weights, which keeps the LP bounded when the points do not close
        the boundary; a solution at the box is reported in ``at_bound``.

    Returns
    -------
    dict
        ``margin`` (m/s; ``None`` if the LP failed), ``at_bound`` (bool), ``weights``
        (shape (K,)), ``dual`` (shape (R,), the multipliers of the rows, summing to 1:
        where the points that cap the margin lie).
    """
    from scipy.optimize import linprog

    goal = np.asarray(goal, dtype=float)
    r2 = np.sum((sample.points - goal) ** 2, axis=1)
    A = -r2[:, None] * sample.D
    b = np.einsum('rd,rd->r', sample.normals, sample.points - goal)
    rows, cols = A.shape
    cost = np.zeros(cols + 1)
    cost[-1] = -1.0
    # A y - t >= b  as  -A y + t <= -b; the margin's own bound only keeps it finite
    res = linprog(cost, A_ub=np.hstack([-A, np.ones((rows, 1))]), b_ub=-b,
                  bounds=[(-weight_bound, weight_bound)] * cols + [(None, 1e3)],
                  method='highs')
    if res.status != 0:
        return {'margin': None, 'at_bound': False, 'weights': None, 'dual': None,
                'message': res.message}
    y = res.x[:-1]
    dual = -np.asarray(res.ineqlin.marginals)
    return {'margin': float(res.x[-1]),
            'at_bound': bool(np.max(np.abs(y)) >= weight_bound * (1 - 1e-6)),
            'weights': y, 'dual': dual / max(dual.sum(), 1e-300)}
