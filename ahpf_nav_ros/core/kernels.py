"""Compiled (numba) kernels of the field ``u(p; p_d)`` and of closed-loop rollouts.

The plain-numpy references are :meth:`HarmonicBasis.gradient`,
:meth:`FatasPolicy.velocity_reference` and :func:`ahpf_nav_ros.core.rollout.rollout`; the
tests compare each pair.

Speed laws (``law``): ``LAW_PAPER`` is the paper's ``u`` itself; ``LAW_OPTIMAL`` keeps its
direction and sets the speed to ``sqrt(alpha / beta) r``, the speed of the optimal
controller at distance ``r`` from the goal (docs/method.md). A positive rescaling keeps
every streamline and the sign of every inward speed ``n . u``, so it does not touch
safety.

Circulation: ``vortices`` (shape (H, 2), possibly (0, 2)) are the centres of the basis'
point vortices; their weights are the last ``H`` entries of a weight row, after the
``K`` sources', and their gradients ``(-(y - c_y), x - c_x) / |p - c|^2`` are summed
exactly (the far-field expansion concerns the panels only).
"""

import math
import os

import numba
import numpy as np
from numba import njit, prange

from ahpf_nav_ros.core.basis import PANEL

if 'NUMBA_THREADING_LAYER' not in os.environ:
    # The parallel kernels must survive fork (the trainer's process pool forks after
    # the parent has run them); GNU OpenMP, numba's first choice here, aborts a forked
    # child that touches it. The built-in workqueue layer is fork-safe, and our kernels
    # are called from one thread at a time.
    numba.config.THREADING_LAYER = 'workqueue'

LAW_PAPER = 0
LAW_OPTIMAL = 1
#: Codes of the speed laws in policy files.
LAW_CODES = {'paper': LAW_PAPER, 'optimal': LAW_OPTIMAL}


@njit(cache=True, nogil=True)
def _element_gradient(px, py, k, anchors, tangents, normals, lengths, kind):
    """``grad phi_k(p)`` of one source element, world frame; returns ``(gx, gy)``, 1/m.

    A panel's closed form is taken in its own frame (``x`` along the tangent from its
    anchor, ``y`` along the normal) and rotated back; a point source is ``r / |r|^2``.
    """
    rx = px - anchors[k, 0]
    ry = py - anchors[k, 1]
    if kind != PANEL:
        d2 = rx * rx + ry * ry
        return rx / d2, ry / d2
    tx = tangents[k, 0]
    ty = tangents[k, 1]
    nx = normals[k, 0]
    ny = normals[k, 1]
    x = rx * tx + ry * ty
    y = rx * nx + ry * ny
    length = lengths[k]
    xl = x - length
    y2 = y * y
    gx = math.log((x * x + y2) / (xl * xl + y2)) / (2.0 * length)
    gy = math.atan2(y * length, x * xl + y2) / length
    return gx * tx + gy * nx, gx * ty + gy * ny


@njit(cache=True, nogil=True)
def _harmonic_sum(px, py, w_row, anchors, tangents, normals, lengths, kind):
    """``sum_k w_k grad phi_k(p)`` at one point; returns ``(sx, sy)``."""
    sx = 0.0
    sy = 0.0
    for k in range(anchors.shape[0]):
        w = w_row[k]
        if w == 0.0:
            continue
        gx, gy = _element_gradient(px, py, k, anchors, tangents, normals, lengths, kind)
        sx += w * gx
        sy += w * gy
    return sx, sy


#: Far-field expansion of a panel's gradient (rollouts only): used beyond
#: ``FAR_RADIUS`` half-lengths from its centre, where the first omitted term is below
#: (1 / FAR_RADIUS)^10 / 11 = 8e-11 of the panel's contribution.
FAR_RADIUS = 8.0


def far_field_table(anchors, tangents, lengths, kind):
    """Per source the far-field coefficients of its gradient, shape (K, 11).

    A uniform line source of half-length ``l`` and direction ``e^{i theta}`` centred at
    ``c`` has ``d/dz`` of its complex potential ``f'(z) = sum_n l^n e^{i n theta} /
    ((n + 1) w^(n + 1))`` over even ``n``, ``w = z - c``, and ``grad phi = (Re f',
    -Im f')``. Columns: ``cx, cy, (FAR_RADIUS l)^2`` (the squared distance beyond which
    the expansion is used; infinite for point sources, which are exact already), then
    the real and imaginary parts of the coefficients of ``n = 2, 4, 6, 8``.
    """
    table = np.zeros((len(anchors), 11))
    if kind != PANEL:
        table[:, 2] = np.inf
        return table
    half = 0.5 * lengths
    table[:, :2] = anchors + tangents * half[:, None]
    table[:, 2] = (FAR_RADIUS * half) ** 2
    e = (tangents[:, 0] + 1j * tangents[:, 1]) * half
    for col, n in zip((3, 5, 7, 9), (2, 4, 6, 8)):
        coef = e ** n / (n + 1)
        table[:, col] = coef.real
        table[:, col + 1] = coef.imag
    return np.ascontiguousarray(table)


@njit(cache=True, nogil=True)
def _harmonic_sum_far(px, py, w_row, anchors, tangents, normals, lengths, kind, far):
    """:func:`_harmonic_sum` with the far-field expansion for distant panels."""
    if kind != PANEL:
        return _harmonic_sum(px, py, w_row, anchors, tangents, normals, lengths, kind)
    sx = 0.0
    sy = 0.0
    for k in range(anchors.shape[0]):
        w = w_row[k]
        if w == 0.0:
            continue
        cx = px - far[k, 0]
        cy = py - far[k, 1]
        if cx * cx + cy * cy > far[k, 2]:
            inv = 1.0 / complex(cx, cy)
            inv2 = inv * inv
            f = inv * (1.0 + inv2 * (complex(far[k, 3], far[k, 4])
                                     + inv2 * (complex(far[k, 5], far[k, 6])
                                               + inv2 * (complex(far[k, 7], far[k, 8])
                                                         + inv2 * complex(far[k, 9],
                                                                          far[k, 10])))))
            sx += w * f.real
            sy -= w * f.imag
            continue
        gx, gy = _element_gradient(px, py, k, anchors, tangents, normals, lengths, kind)
        sx += w * gx
        sy += w * gy
    return sx, sy


@njit(cache=True, nogil=True)
def _vortex_sum(px, py, w_row, offset, vortices):
    """``sum_i w_(offset + i) grad theta_i(p)`` at one point; returns ``(sx, sy)``."""
    sx = 0.0
    sy = 0.0
    for i in range(vortices.shape[0]):
        w = w_row[offset + i]
        if w == 0.0:
            continue
        rx = px - vortices[i, 0]
        ry = py - vortices[i, 1]
        d2 = rx * rx + ry * ry
        sx -= w * ry / d2
        sy += w * rx / d2
    return sx, sy


@njit(cache=True, nogil=True)
def _velocity(px, py, gx, gy, w_row, anchors, tangents, normals, lengths, kind, vortices,
              law, gain, far):
    """The field at one point for one goal; ``gain = sqrt(alpha / beta)`` (optimal law).

    ``far`` is :func:`far_field_table`, or an empty (0, 11) array for the exact sum;
    ``vortices`` (H, 2) the vortex centres, whose weights follow the sources' in
    ``w_row``.
    """
    dx = px - gx
    dy = py - gy
    r2 = dx * dx + dy * dy
    if far.shape[0] > 0:
        sx, sy = _harmonic_sum_far(px, py, w_row, anchors, tangents, normals, lengths,
                                   kind, far)
    else:
        sx, sy = _harmonic_sum(px, py, w_row, anchors, tangents, normals, lengths, kind)
    if vortices.shape[0] > 0:
        vx, vy = _vortex_sum(px, py, w_row, anchors.shape[0], vortices)
        sx += vx
        sy += vy
    ux = -dx - r2 * sx
    uy = -dy - r2 * sy
    if law == LAW_OPTIMAL:
        speed = math.sqrt(ux * ux + uy * uy)
        if speed > 0.0:
            scale = gain * math.sqrt(r2) / speed
            ux *= scale
            uy *= scale
    return ux, uy


@njit(cache=True, nogil=True)
def field_kernel(points, goal_index, goals, weights, anchors, tangents, normals, lengths,
                 kind, vortices, out, law=LAW_PAPER, gain=1.0):
    """Evaluate ``u = -(p - p_d) - r^2 sum_k w_k grad phi_k(p)`` for many points.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
        Positions, metres.
    goal_index : ndarray of int64, shape (N,)
        Row of ``goals`` / ``weights`` that each point uses.
    goals : ndarray, shape (G, 2)
        Goal positions, metres.
    weights : ndarray, shape (G, K + H)
        Non-goal weights ``w(p_d)`` for each goal: sources, then vortices.
    anchors : ndarray, shape (K, 2)
        Source start points (panels) or centres (point sources).
    tangents, normals : ndarray, shape (K, 2)
        Unit tangent and inward normal of each source.
    lengths : ndarray, shape (K,)
        Source panel lengths, metres (unused for point sources).
    kind : int
        ``PANEL`` or ``POINT``.
    vortices : ndarray, shape (H, 2)
        Vortex centres, metres; (0, 2) for none.
    out : ndarray, shape (N, 2)
        Velocities, m/s (written).
    law : int
        ``LAW_PAPER`` or ``LAW_OPTIMAL``.
    gain : float
        ``sqrt(alpha / beta)``, 1/s (only used by ``LAW_OPTIMAL``).
    """
    exact = np.zeros((0, 11))
    for i in range(points.shape[0]):
        g = goal_index[i]
        ux, uy = _velocity(points[i, 0], points[i, 1], goals[g, 0], goals[g, 1], weights[g],
                           anchors, tangents, normals, lengths, kind, vortices, law, gain,
                           exact)
        out[i, 0] = ux
        out[i, 1] = uy


@njit(cache=True, nogil=True, parallel=True)
def normal_derivative_kernel(points, directions, anchors, tangents, normals, lengths, kind,
                             vortices, out):
    """Directional derivatives ``d . grad phi_k(z)`` of every basis function at many points.

    Parameters
    ----------
    points : ndarray, shape (R, 2)
        Positions, metres.
    directions : ndarray, shape (R, 2)
        Unit direction per point (the boundary's inward normal).
    anchors, tangents, normals, lengths, kind, vortices
        The basis, as in :func:`field_kernel`.
    out : ndarray, shape (R, K + H)
        Written, 1/m: sources, then vortices.
    """
    n_src = anchors.shape[0]
    for i in prange(points.shape[0]):
        px = points[i, 0]
        py = points[i, 1]
        dx = directions[i, 0]
        dy = directions[i, 1]
        for k in range(anchors.shape[0]):
            gx, gy = _element_gradient(px, py, k, anchors, tangents, normals, lengths, kind)
            out[i, k] = dx * gx + dy * gy
        for v in range(vortices.shape[0]):
            rx = px - vortices[v, 0]
            ry = py - vortices[v, 1]
            d2 = rx * rx + ry * ry
            out[i, n_src + v] = (dy * rx - dx * ry) / d2


@njit(cache=True, nogil=True)
def _inside(px, py, edges):
    """Even-odd point-in-polygon test over all ring edges ``(E, 4)``: ``x0 y0 x1 y1``."""
    inside = False
    for e in range(edges.shape[0]):
        x0 = edges[e, 0]
        y0 = edges[e, 1]
        x1 = edges[e, 2]
        y1 = edges[e, 3]
        if (y0 > py) != (y1 > py):
            xc = x0 + (py - y0) * (x1 - x0) / (y1 - y0)
            if px < xc:
                inside = not inside
    return inside


# Dormand-Prince 5(4) tableau (FSAL): nodes c, stages a, 5th-order weights b, and the
# difference e = b - b* to the embedded 4th-order solution.
_C2, _C3, _C4, _C5 = 1 / 5, 3 / 10, 4 / 5, 8 / 9
_A21 = 1 / 5
_A31, _A32 = 3 / 40, 9 / 40
_A41, _A42, _A43 = 44 / 45, -56 / 15, 32 / 9
_A51, _A52, _A53, _A54 = 19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729
_A61, _A62, _A63, _A64, _A65 = (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176,
                                -5103 / 18656)
_B1, _B3, _B4, _B5, _B6 = 35 / 384, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84
_E1, _E3, _E4, _E5, _E6, _E7 = (71 / 57600, -71 / 16695, 71 / 1920, -17253 / 339200,
                                22 / 525, -1 / 40)

CONVERGED = 0
LEFT_WORKSPACE = 1
TIMED_OUT = 2


@njit(cache=True, nogil=True, parallel=True)
def rollout_kernel(starts, goal_of, goals, weights, anchors, tangents, normals, lengths,
                   kind, vortices, far, law, alpha, beta, edges, check_inside, tolerance, max_time,
                   max_step, atol, rtol, max_steps, rec_spacing, rec_dt, rec_pos, rec_spent,
                   rec_count, cost, status, final, clock, steps):
    """Integrate many closed-loop trajectories with adaptive Dormand-Prince 5(4) steps.

    The state is ``(x, y, c)`` with ``c' = alpha r^2 + beta |u|^2``; the local error of
    the position (absolute, ``atol`` metres) and of the cost (relative, ``rtol``)
    controls the step, and no step moves farther than ``max_step``. Trajectories run
    in parallel threads, one trajectory per thread at a time.

    Parameters
    ----------
    starts : ndarray, shape (M, 2)
    goal_of : ndarray of int64, shape (M,)
        Row of ``goals`` / ``weights`` of each trajectory.
    goals, weights, anchors, tangents, normals, lengths, kind, vortices, law
        As in :func:`field_kernel`.
    far : ndarray, shape (K, 11) or (0, 11)
        :func:`far_field_table` (distant panels by their expansion, ~5x fewer
        transcendental evaluations on a 5 m map), or empty for the exact sum.
    alpha, beta : float
        Cost weights.
    edges : ndarray, shape (E, 4)
        Every edge of the free space's rings, for the inside test.
    check_inside : bool
        Stop a trajectory as ``LEFT_WORKSPACE`` when a step ends outside.
    tolerance : float
        Stop within this distance of the goal and add the exact tail, metres.
    max_time : float
        Simulated time limit, s.
    max_step : float
        Largest distance moved in one step, metres.
    atol, rtol : float
        Local error tolerances: position in metres, cost relative to the cost so far
        (so that the short trajectories' small costs are as accurate as the long ones').
    max_steps : int
        Accepted steps after which a trajectory counts as timed out.
    rec_spacing : float
        Recorded points are spaced about this far apart along the path (cubic Hermite
        interpolation within a step), metres; 0 records nothing.
    rec_dt : float
        ... and at most this far apart in time, s (so the slow approach to the goal is
        sampled as densely as the rest).
    rec_pos : ndarray, shape (M, C, 2)
        Recorded positions (written); ``C`` caps the record per trajectory.
    rec_spent : ndarray, shape (M, C)
        Cost spent up to each recorded position (written).
    rec_count : ndarray of int64, shape (M,)
        Recorded points per trajectory (written).
    cost, clock : ndarray, shape (M,)
        Total cost including the tail, and simulated time (written).
    status, steps : ndarray of int64, shape (M,)
        ``CONVERGED`` / ``LEFT_WORKSPACE`` / ``TIMED_OUT`` and accepted steps (written).
    final : ndarray, shape (M, 2)
        Last position (written).
    """
    gain = math.sqrt(alpha / beta)
    if law == LAW_OPTIMAL:
        tail = math.sqrt(alpha * beta)
    else:
        tail = 0.5 * (alpha + beta)
    capacity = rec_pos.shape[1]
    for m in prange(starts.shape[0]):
        g = goal_of[m]
        gx = goals[g, 0]
        gy = goals[g, 1]
        w_row = weights[g]
        x = starts[m, 0]
        y = starts[m, 1]
        c = 0.0
        t = 0.0
        n_rec = 0
        if rec_spacing > 0.0 and capacity > 0:
            rec_pos[m, 0, 0] = x
            rec_pos[m, 0, 1] = y
            rec_spent[m, 0] = 0.0
            n_rec = 1
        state = -1
        r0 = math.hypot(x - gx, y - gy)
        if r0 < tolerance:
            state = CONVERGED
            c = tail * r0 * r0
        elif check_inside and not _inside(x, y, edges):
            state = LEFT_WORKSPACE
        k1x, k1y = _velocity(x, y, gx, gy, w_row, anchors, tangents, normals, lengths,
                             kind, vortices, law, gain, far)
        k1c = alpha * r0 * r0 + beta * (k1x * k1x + k1y * k1y)
        speed = math.hypot(k1x, k1y)
        h = 0.1
        if speed * h > max_step:
            h = max_step / speed
        n_steps = 0
        while state < 0:
            if t >= max_time or n_steps >= max_steps:
                state = TIMED_OUT
                break
            speed = math.hypot(k1x, k1y)
            if speed * h > max_step:
                h = max_step / speed
            x2 = x + h * _A21 * k1x
            y2 = y + h * _A21 * k1y
            k2x, k2y = _velocity(x2, y2, gx, gy, w_row, anchors, tangents, normals,
                                 lengths, kind, vortices, law, gain, far)
            # (the second stage has weight 0 in both solutions: no cost rate needed)
            x3 = x + h * (_A31 * k1x + _A32 * k2x)
            y3 = y + h * (_A31 * k1y + _A32 * k2y)
            k3x, k3y = _velocity(x3, y3, gx, gy, w_row, anchors, tangents, normals,
                                 lengths, kind, vortices, law, gain, far)
            k3c = alpha * ((x3 - gx) ** 2 + (y3 - gy) ** 2) + beta * (k3x * k3x + k3y * k3y)
            x4 = x + h * (_A41 * k1x + _A42 * k2x + _A43 * k3x)
            y4 = y + h * (_A41 * k1y + _A42 * k2y + _A43 * k3y)
            k4x, k4y = _velocity(x4, y4, gx, gy, w_row, anchors, tangents, normals,
                                 lengths, kind, vortices, law, gain, far)
            k4c = alpha * ((x4 - gx) ** 2 + (y4 - gy) ** 2) + beta * (k4x * k4x + k4y * k4y)
            x5 = x + h * (_A51 * k1x + _A52 * k2x + _A53 * k3x + _A54 * k4x)
            y5 = y + h * (_A51 * k1y + _A52 * k2y + _A53 * k3y + _A54 * k4y)
            k5x, k5y = _velocity(x5, y5, gx, gy, w_row, anchors, tangents, normals,
                                 lengths, kind, vortices, law, gain, far)
            k5c = alpha * ((x5 - gx) ** 2 + (y5 - gy) ** 2) + beta * (k5x * k5x + k5y * k5y)
            x6 = x + h * (_A61 * k1x + _A62 * k2x + _A63 * k3x + _A64 * k4x + _A65 * k5x)
            y6 = y + h * (_A61 * k1y + _A62 * k2y + _A63 * k3y + _A64 * k4y + _A65 * k5y)
            k6x, k6y = _velocity(x6, y6, gx, gy, w_row, anchors, tangents, normals,
                                 lengths, kind, vortices, law, gain, far)
            k6c = alpha * ((x6 - gx) ** 2 + (y6 - gy) ** 2) + beta * (k6x * k6x + k6y * k6y)
            xn = x + h * (_B1 * k1x + _B3 * k3x + _B4 * k4x + _B5 * k5x + _B6 * k6x)
            yn = y + h * (_B1 * k1y + _B3 * k3y + _B4 * k4y + _B5 * k5y + _B6 * k6y)
            cn = c + h * (_B1 * k1c + _B3 * k3c + _B4 * k4c + _B5 * k5c + _B6 * k6c)
            k7x, k7y = _velocity(xn, yn, gx, gy, w_row, anchors, tangents, normals,
                                 lengths, kind, vortices, law, gain, far)
            rn2 = (xn - gx) ** 2 + (yn - gy) ** 2
            k7c = alpha * rn2 + beta * (k7x * k7x + k7y * k7y)
            ex = h * (_E1 * k1x + _E3 * k3x + _E4 * k4x + _E5 * k5x + _E6 * k6x + _E7 * k7x)
            ey = h * (_E1 * k1y + _E3 * k3y + _E4 * k4y + _E5 * k5y + _E6 * k6y + _E7 * k7y)
            ec = h * (_E1 * k1c + _E3 * k3c + _E4 * k4c + _E5 * k5c + _E6 * k6c + _E7 * k7c)
            err = max(math.hypot(ex, ey) / atol, abs(ec) / (1e-12 + rtol * abs(cn)))
            if not (err <= 1.0):
                # rejected (or NaN): shrink and retry from the same state
                if err != err:
                    h *= 0.1
                else:
                    h *= max(0.1, 0.9 * err ** -0.2)
                if h < 1e-12:
                    state = TIMED_OUT
                continue
            # accepted
            if rec_spacing > 0.0:
                seg = math.hypot(xn - x, yn - y)
                pieces = max(1, int(math.ceil(seg / rec_spacing)),
                             int(math.ceil(h / rec_dt)))
                for q in range(1, pieces + 1):
                    if n_rec >= capacity:
                        break
                    # cubic Hermite between the step's ends (values and rates known):
                    # a chord would cut 1-2 cm off a curved 0.25 m step
                    f = q / pieces
                    h00 = (1.0 + 2.0 * f) * (1.0 - f) ** 2
                    h10 = f * (1.0 - f) ** 2
                    h01 = f * f * (3.0 - 2.0 * f)
                    h11 = f * f * (f - 1.0)
                    rec_pos[m, n_rec, 0] = h00 * x + h10 * h * k1x + h01 * xn + h11 * h * k7x
                    rec_pos[m, n_rec, 1] = h00 * y + h10 * h * k1y + h01 * yn + h11 * h * k7y
                    rec_spent[m, n_rec] = h00 * c + h10 * h * k1c + h01 * cn + h11 * h * k7c
                    n_rec += 1
            x = xn
            y = yn
            c = cn
            t += h
            n_steps += 1
            k1x = k7x
            k1y = k7y
            k1c = k7c
            rn = math.sqrt(rn2)
            if rn < tolerance:
                c += tail * rn2
                state = CONVERGED
                break
            if check_inside and not _inside(x, y, edges):
                state = LEFT_WORKSPACE
                break
            grow = 5.0 if err < 1e-4 else min(5.0, 0.9 * err ** -0.2)
            h *= grow
        cost[m] = c
        status[m] = state
        final[m, 0] = x
        final[m, 1] = y
        clock[m] = t
        steps[m] = n_steps
        rec_count[m] = n_rec


def anchors_of(basis):
    """Kernel anchor points of a basis: panel starts or point-source centres, (K, 2)."""
    if basis.kind_code == PANEL:
        return np.ascontiguousarray(basis.sources.starts)
    return np.ascontiguousarray(basis.sources.midpoints)
