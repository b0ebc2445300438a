"""Exact cost of straight-line motion toward a goal for ``J = int alpha r^2 + beta |u|^2 dt``.

Along a fixed geometric path the best timing balances the two terms pointwise (speed
``sqrt(alpha / beta) r``), which leaves ``J = 2 sqrt(alpha beta) int r ds`` with
``r = ||p(s) - p_d||``. For a straight segment ``a -> b`` the integral has a closed form:
with ``L = |b - a|``, ``t = (b - a) / L``, ``u1 = (a - p_d) . t``, ``u2 = u1 + L`` and ``h``
the distance from ``p_d`` to the segment's line,

    int r ds = (F(u2) - F(u1)),   F(u) = (u sqrt(u^2 + h^2) + h^2 asinh(u / h)) / 2.

Written that way the difference cancels badly for short segments far from the goal and
divides by zero as ``h -> 0``, so it is evaluated as ``(P + Q) / 2`` with

    P = u2 s2 - u1 s1,             s1 = |a - p_d|, s2 = |b - p_d|
    Q = h^2 asinh((u2 s1 - u1 s2) / h^2)

(``asinh x2 - asinh x1 = asinh(x2 sqrt(1 + x1^2) - x1 sqrt(1 + x2^2))``). When ``u1`` and
``u2`` have the same sign both are rewritten without cancellation or division by ``h``:
``P = L (s2 + u1 (u1 + u2) / (s1 + s2))`` and
``Q = h^2 asinh(L (u1 + u2) / (u2 s1 + u1 s2))``; otherwise every term is non-negative and
``Q -> 0`` as ``h -> 0``.

The metric ``r ds`` is ``|d(z^2 / 2)|`` with ``z = p - p_d`` as a complex number, i.e. a
cone of total angle ``4 pi`` with its apex at the goal. Its geodesic distance,
:func:`free_space_cost`, is the exact optimum between two points without obstacles and a
lower bound with them; from ``a`` to the goal it is ``sqrt(alpha beta) |a - p_d|^2`` (= V*).

The ``*_xy`` functions are scalar versions on plain floats (no numpy), for per-edge
callbacks such as OMPL's ``motionCost`` where numpy's per-call overhead would dominate.
"""

import math

import numpy as np


def _weight(alpha, beta):
    """``2 sqrt(alpha beta)``, the factor turning ``int r ds`` (m^2) into the cost."""
    alpha = float(alpha)
    beta = float(beta)
    if not (math.isfinite(alpha) and alpha >= 0):
        raise ValueError(f'alpha: must be finite and >= 0, got {alpha!r}')
    if not (math.isfinite(beta) and beta >= 0):
        raise ValueError(f'beta: must be finite and >= 0, got {beta!r}')
    return 2.0 * math.sqrt(alpha * beta)


def _points(name, value):
    """Float array with a last axis of length 2, or ValueError naming ``name``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f'{name}: expected shape (..., 2), got {arr.shape}')
    return arr


def segment_integral_xy(ax, ay, bx, by, gx, gy):
    """``int ||p(s) - g|| ds`` along the straight segment ``a -> b``, scalar floats.

    Parameters
    ----------
    ax, ay, bx, by : float
        Segment end points, metres.
    gx, gy : float
        Goal, metres.

    Returns
    -------
    float
        The integral, m^2; 0 for a zero-length segment.
    """
    ex = bx - ax
    ey = by - ay
    length = math.hypot(ex, ey)
    if length == 0.0:
        return 0.0
    dx = ax - gx
    dy = ay - gy
    s1 = math.hypot(dx, dy)
    s2 = math.hypot(bx - gx, by - gy)
    u1 = (dx * ex + dy * ey) / length
    u2 = u1 + length
    # The cross product gives h without the cancellation of |a - g|^2 - u1^2.
    h = abs(dx * ey - dy * ex) / length
    h2 = h * h
    if u1 * u2 > 0.0:
        p = length * (s2 + u1 * (u1 + u2) / (s1 + s2))
        q = h2 * math.asinh(length * (u1 + u2) / (u2 * s1 + u1 * s2))
    else:
        p = u2 * s2 - u1 * s1
        q = 0.0
        if h2 > 0.0:
            ratio = (u2 * s1 - u1 * s2) / h2
            # For h this small q is ~h^2 ln(1/h^2), far below rounding of p.
            if ratio < 1e300:
                q = h2 * math.asinh(ratio)
    return 0.5 * (p + q)


def segment_cost(a, b, goal, alpha, beta):
    """Cost of moving along straight segments ``a -> b`` toward ``goal`` at optimal timing.

    ``2 sqrt(alpha beta) int ||p(s) - goal|| ds``, in closed form (see the module notes).

    Parameters
    ----------
    a, b : array_like, shape (N, 2) or (2,)
        Segment start and end points, metres; broadcast against each other.
    goal : array_like, shape (2,)
        Goal position p_d, metres.
    alpha : float
        Weight of ``r^2`` in the running cost, 1/s.
    beta : float
        Weight of ``|u|^2`` in the running cost, s.

    Returns
    -------
    ndarray, shape (N,) (or () for single points)
        Segment costs, in the units of ``J`` (m^2 for the paper's unit weights); 0 for
        zero-length segments.
    """
    w = _weight(alpha, beta)
    a = _points('a', a)
    b = _points('b', b)
    g = _points('goal', goal)
    if g.shape != (2,):
        raise ValueError(f'goal: expected shape (2,), got {g.shape}')
    a, b = np.broadcast_arrays(a, b)
    e = b - a
    d = a - g
    length = np.hypot(e[..., 0], e[..., 1])
    s1 = np.hypot(d[..., 0], d[..., 1])
    s2 = np.hypot(b[..., 0] - g[0], b[..., 1] - g[1])
    zero = length == 0.0
    safe_len = np.where(zero, 1.0, length)
    u1 = (d[..., 0] * e[..., 0] + d[..., 1] * e[..., 1]) / safe_len
    u2 = u1 + length
    h = np.abs(d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]) / safe_len
    h2 = h * h
    same = u1 * u2 > 0.0
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        # Same-sign branch: stable forms, denominators are > 0 there.
        p_same = length * (s2 + u1 * (u1 + u2) / np.where(same, s1 + s2, 1.0))
        q_same = h2 * np.arcsinh(length * (u1 + u2)
                                 / np.where(same, u2 * s1 + u1 * s2, 1.0))
        # Opposite-sign branch: all terms >= 0; q -> 0 as h -> 0.
        p_opp = u2 * s2 - u1 * s1
        ratio = (u2 * s1 - u1 * s2) / np.where(h2 > 0.0, h2, 1.0)
        q_opp = np.where((h2 > 0.0) & (ratio < 1e300), h2 * np.arcsinh(ratio), 0.0)
    integral = 0.5 * np.where(same, p_same + q_same, p_opp + q_opp)
    return w * np.where(zero, 0.0, integral)


def polyline_cost(points, goal, alpha, beta):
    """Cost of following a polyline toward ``goal`` at optimal timing.

    Parameters
    ----------
    points : array_like, shape (M, 2)
        Polyline vertices in travel order, metres, ``M >= 1``.
    goal : array_like, shape (2,)
        Goal position p_d, metres.
    alpha, beta : float
        Cost weights (see :func:`segment_cost`).

    Returns
    -------
    float
        Sum of the segment costs; 0 for a single point.
    """
    pts = _points('points', points)
    if pts.ndim != 2 or len(pts) < 1:
        raise ValueError(f'points: expected shape (M, 2) with M >= 1, got {pts.shape}')
    return float(np.sum(segment_cost(pts[:-1], pts[1:], goal, alpha, beta)))


def free_space_integral_xy(ax, ay, bx, by, gx, gy):
    """Shortest distance from ``a`` to ``b`` in the metric ``||p - g|| ds``, scalar floats.

    With ``z = p - g``: ``sqrt((|za|^2 + |zb|^2)^2 - 4 (za . zb)^2) / 2`` if
    ``za . zb >= 0``, else the path through the goal, ``(|za|^2 + |zb|^2) / 2``.

    Parameters
    ----------
    ax, ay, bx, by, gx, gy : float
        End points and goal, metres.

    Returns
    -------
    float
        The distance, m^2; a lower bound of :func:`segment_integral_xy` and of the
        integral along any path from ``a`` to ``b``.
    """
    zax = ax - gx
    zay = ay - gy
    zbx = bx - gx
    zby = by - gy
    ra2 = zax * zax + zay * zay
    rb2 = zbx * zbx + zby * zby
    dot = zax * zbx + zay * zby
    total = ra2 + rb2
    if dot <= 0.0:
        return 0.5 * total
    # (total - 2 dot)(total + 2 dot) avoids squaring total, which cancels badly.
    return 0.5 * math.sqrt(max((total - 2.0 * dot) * (total + 2.0 * dot), 0.0))


def free_space_cost(a, b, goal, alpha, beta):
    """Exact optimal cost from ``a`` to ``b`` without obstacles (the cone geodesic).

    A lower bound of the cost of any path from ``a`` to ``b`` (obstacles only add), equal
    to :func:`segment_cost` when ``a``, ``b`` and ``goal`` are collinear with the goal
    not strictly between them, and to ``sqrt(alpha beta) |a - goal|^2`` (V* in free
    space) when ``b = goal``.

    Parameters
    ----------
    a, b : array_like, shape (N, 2) or (2,)
        End points, metres; broadcast against each other.
    goal : array_like, shape (2,)
        Goal position p_d, metres.
    alpha, beta : float
        Cost weights (see :func:`segment_cost`).

    Returns
    -------
    ndarray, shape (N,) (or ())
    """
    w = _weight(alpha, beta)
    g = _points('goal', goal)
    if g.shape != (2,):
        raise ValueError(f'goal: expected shape (2,), got {g.shape}')
    za, zb = np.broadcast_arrays(_points('a', a) - g, _points('b', b) - g)
    ra2 = np.sum(za * za, axis=-1)
    rb2 = np.sum(zb * zb, axis=-1)
    dot = np.sum(za * zb, axis=-1)
    total = ra2 + rb2
    cone = np.sqrt(np.maximum((total - 2.0 * dot) * (total + 2.0 * dot), 0.0))
    return w * 0.5 * np.where(dot <= 0.0, total, cone)
