"""FATAS policies: field weights as a function of the goal, ``w(p_d) = W^T s(p_d)``.

``s(p_d) = [1, exp(-(eps ||p_d - c_l||)^2)]`` with RBF centres ``c_l`` on a regular grid
over the waypoint region. ``W`` has shape ``(K_c + 1, K + 1)``; column 0 belongs to the
goal term ``ln ||p - p_d||`` and is fixed to ``[1, 0, ..., 0]`` (eq. 15-16), so

    u(p; p_d) = -(p - p_d) - r^2 sum_k w_k(p_d) grad phi_k(p).
"""

import numpy as np

from ahpf_nav_ros.core.basis import HarmonicBasis
from ahpf_nav_ros.core.kernels import anchors_of, field_kernel
from ahpf_nav_ros.core.workspace import as_points


class RbfGoalFeatures:
    """Gaussian RBF features of the goal over one waypoint region.

    Parameters
    ----------
    centers : ndarray, shape (K_c, 2)
        RBF centres, metres.
    eps : float
        Shape parameter, 1/m.
    """

    def __init__(self, centers, eps):
        self.centers = np.asarray(centers, dtype=float).reshape(-1, 2)
        self.eps = float(eps)

    @classmethod
    def for_region(cls, waypoint, grid=3, overlap=0.6):
        """Centres on a ``grid x grid`` lattice over the region, edges included.

        ``eps`` makes two neighbours with equal weights overlap at ``overlap`` at their
        midpoint, ``exp(-(eps h_c / 2)^2) = overlap``, with ``h_c`` the larger spacing.
        """
        if grid == 1:
            return cls(waypoint.center[None, :], 0.0)
        xs = np.linspace(waypoint.lower[0], waypoint.upper[0], grid)
        ys = np.linspace(waypoint.lower[1], waypoint.upper[1], grid)
        gx, gy = np.meshgrid(xs, ys)
        spacing = float(np.max(waypoint.size)) / (grid - 1)
        eps = 2.0 * np.sqrt(-np.log(overlap)) / spacing
        return cls(np.stack([gx.ravel(), gy.ravel()], axis=1), eps)

    def __len__(self):
        return len(self.centers) + 1

    def __call__(self, goals):
        """Features ``s(p_d)``.

        Parameters
        ----------
        goals : array_like, shape (M, 2) or (2,)

        Returns
        -------
        ndarray, shape (M, K_c + 1)
        """
        g = np.atleast_2d(np.asarray(goals, dtype=float))
        d2 = np.sum((g[:, None, :] - self.centers[None, :, :]) ** 2, axis=2)
        return np.concatenate([np.ones((len(g), 1)), np.exp(-(self.eps ** 2) * d2)], axis=1)


class FatasPolicy:
    """A From-All-To-A-Subset policy of one waypoint.

    Parameters
    ----------
    basis : HarmonicBasis
        The ``K`` non-goal basis functions.
    features : RbfGoalFeatures
        The goal features ``s(p_d)``, length ``K_c + 1``.
    W : ndarray, shape (K_c + 1, K + 1)
        Weights; column 0 must be ``[1, 0, ..., 0]``.
    """

    def __init__(self, basis, features, W):
        W = np.array(W, dtype=float)
        expected = (len(features), len(basis) + 1)
        if W.shape != expected:
            raise ValueError(f'W must have shape {expected}, got {W.shape}')
        goal_column = np.zeros(expected[0])
        goal_column[0] = 1.0
        if not np.array_equal(W[:, 0], goal_column):
            raise ValueError('the goal column W[:, 0] must be [1, 0, ..., 0]')
        self.basis = basis
        self.features = features
        self.W = W
        self._anchors = anchors_of(basis)
        src = basis.sources
        self._tangents = np.ascontiguousarray(src.tangents)
        self._normals = np.ascontiguousarray(src.normals)
        self._lengths = np.ascontiguousarray(src.lengths)

    @classmethod
    def from_free_weights(cls, basis, features, W_free):
        """Build from the non-goal block ``W[:, 1:]``, shape (K_c + 1, K)."""
        W = np.zeros((len(features), len(basis) + 1))
        W[0, 0] = 1.0
        W[:, 1:] = W_free
        return cls(basis, features, W)

    @property
    def W_free(self):
        """The trainable block ``W[:, 1:]``, shape (K_c + 1, K)."""
        return self.W[:, 1:]

    def weights(self, goals):
        """Non-goal field weights ``w(p_d)``, shape (M, K)."""
        return self.features(goals) @ self.W_free

    def velocity_for(self, points, goal_index, goals, weights):
        """Compiled field evaluation with precomputed weights.

        Parameters
        ----------
        points : ndarray, shape (N, 2)
        goal_index : ndarray of int64, shape (N,)
            Row of ``goals`` / ``weights`` for each point.
        goals : ndarray, shape (G, 2)
        weights : ndarray, shape (G, K)

        Returns
        -------
        ndarray, shape (N, 2)
            Velocities, m/s.
        """
        out = np.empty((len(points), 2))
        field_kernel(np.ascontiguousarray(points, dtype=float),
                     np.ascontiguousarray(goal_index, dtype=np.int64),
                     np.ascontiguousarray(goals, dtype=float),
                     np.ascontiguousarray(weights, dtype=float), self._anchors,
                     self._tangents, self._normals, self._lengths, self.basis.kind_code, out)
        return out

    def velocity(self, points, goals):
        """Field velocity ``u(p; p_d)``, world frame, unsaturated.

        Parameters
        ----------
        points : array_like, shape (2,) or (N, 2)
            Positions, metres.
        goals : array_like, shape (2,) or (N, 2)
            One goal for all points, or one per point.

        Returns
        -------
        ndarray, shape (2,) or (N, 2)
            Velocities, m/s.
        """
        pts, single = as_points(points)
        g = np.atleast_2d(np.asarray(goals, dtype=float))
        if len(g) == 1:
            index = np.zeros(len(pts), dtype=np.int64)
        elif len(g) == len(pts):
            index = np.arange(len(pts), dtype=np.int64)
        else:
            raise ValueError(f'goals must have shape (2,) or ({len(pts)}, 2), got {g.shape}')
        out = self.velocity_for(pts, index, g, self.weights(g))
        return out[0] if single else out

    def velocity_reference(self, points, goals):
        """Plain-numpy reference of :meth:`velocity` (same shapes)."""
        pts, single = as_points(points)
        g = np.broadcast_to(np.atleast_2d(np.asarray(goals, dtype=float)), pts.shape)
        w = self.weights(g)
        grad = self.basis.gradient(pts)
        r2 = np.sum((pts - g) ** 2, axis=1)
        out = -(pts - g) - r2[:, None] * np.einsum('nk,nkd->nd', w, grad)
        return out[0] if single else out

    def to_arrays(self):
        """Arrays for saving, keyed by name."""
        out = self.basis.to_arrays()
        out.update({'W': self.W, 'rbf_centers': self.features.centers,
                    'rbf_eps': np.array(self.features.eps)})
        return out

    @classmethod
    def from_arrays(cls, arrays):
        """Inverse of :meth:`to_arrays`."""
        basis = HarmonicBasis.from_arrays(arrays)
        features = RbfGoalFeatures(arrays['rbf_centers'], float(arrays['rbf_eps']))
        return cls(basis, features, arrays['W'])
