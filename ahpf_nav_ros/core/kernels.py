"""Compiled (numba) kernels of the field ``u(p; p_d)``.

The plain-numpy references are :meth:`HarmonicBasis.gradient` and
:meth:`FatasPolicy.velocity_reference`; the tests compare the two.
"""

import math

import numpy as np
from numba import njit

from ahpf_nav_ros.core.basis import PANEL


@njit(cache=True, nogil=True)
def field_kernel(points, goal_index, goals, weights, anchors, tangents, normals, lengths,
                 kind, out):
    """Evaluate ``u = -(p - p_d) - r^2 sum_k w_k grad phi_k(p)`` for many points.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
        Positions, metres.
    goal_index : ndarray of int64, shape (N,)
        Row of ``goals`` / ``weights`` that each point uses.
    goals : ndarray, shape (G, 2)
        Goal positions, metres.
    weights : ndarray, shape (G, K)
        Non-goal weights ``w(p_d)`` for each goal.
    anchors : ndarray, shape (K, 2)
        Source start points (panels) or centres (point sources).
    tangents, normals : ndarray, shape (K, 2)
        Unit tangent and inward normal of each source.
    lengths : ndarray, shape (K,)
        Source panel lengths, metres (unused for point sources).
    kind : int
        ``PANEL`` or ``POINT``.
    out : ndarray, shape (N, 2)
        Velocities, m/s (written).
    """
    n_points = points.shape[0]
    n_basis = anchors.shape[0]
    for i in range(n_points):
        g = goal_index[i]
        px = points[i, 0]
        py = points[i, 1]
        dx = px - goals[g, 0]
        dy = py - goals[g, 1]
        r2 = dx * dx + dy * dy
        sx = 0.0
        sy = 0.0
        for k in range(n_basis):
            w = weights[g, k]
            if w == 0.0:
                continue
            rx = px - anchors[k, 0]
            ry = py - anchors[k, 1]
            if kind == PANEL:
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
                sx += w * (gx * tx + gy * nx)
                sy += w * (gx * ty + gy * ny)
            else:
                d2 = rx * rx + ry * ry
                sx += w * rx / d2
                sy += w * ry / d2
        out[i, 0] = -dx - r2 * sx
        out[i, 1] = -dy - r2 * sy


def anchors_of(basis):
    """Kernel anchor points of a basis: panel starts or point-source centres, (K, 2)."""
    if basis.kind_code == PANEL:
        return np.ascontiguousarray(basis.sources.starts)
    return np.ascontiguousarray(basis.sources.midpoints)
