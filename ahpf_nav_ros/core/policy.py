"""FATAS policies: field weights as a function of the goal, ``w(p_d) = W^T s(p_d)``.

``s(p_d) = [1, exp(-(eps ||p_d - c_l||)^2)]`` with RBF centres ``c_l`` on a regular grid
over the waypoint region (the paper's features), or ``s(p_d) = [1, hat_l(p_d)]`` with
bilinear hat functions on the same grid. ``W`` has shape ``(K_c + 1, K + H + 1)``;
column 0 belongs to the goal term ``ln ||p - p_d||`` and is fixed to ``[1, 0, ..., 0]``
(eq. 15-16), then come the ``K`` sources and the ``H`` vortices of the basis, so

    u(p; p_d) = -(p - p_d) - r^2 sum_k w_k(p_d) grad phi_k(p).

Why the hats: the safety rows of a goal move with it (``b = margin + n . (z - p_d)``
changes by up to the goal's displacement, 0.1-0.2 m/s between neighbouring centres,
against a margin of a few cm/s), so the weights between training goals must follow
that change. Hats are non-negative, sum to one and reproduce functions linear in the
goal exactly; Gaussians plus a constant do not, and on large maps their interpolation
error alone broke the dense check.
"""

import numpy as np

from ahpf_nav_ros.core.basis import HarmonicBasis
from ahpf_nav_ros.core.kernels import LAW_CODES, anchors_of, far_field_table, field_kernel
from ahpf_nav_ros.core.workspace import as_points


#: Codes of the goal-feature kinds in policy files.
FEATURE_CODES = {'rbf': 0, 'bilinear': 1}


def region_grid(waypoint, grid):
    """Grid nodes over a waypoint region, edges included.

    Returns
    -------
    xs : ndarray, shape (grid,)
    ys : ndarray, shape (grid,)
    nodes : ndarray, shape (grid**2, 2)
        Row-major in ``y`` (``x`` varies fastest), metres.
    """
    xs = np.linspace(waypoint.lower[0], waypoint.upper[0], grid)
    ys = np.linspace(waypoint.lower[1], waypoint.upper[1], grid)
    gx, gy = np.meshgrid(xs, ys)
    return xs, ys, np.stack([gx.ravel(), gy.ravel()], axis=1)


class GoalFeatures:
    """Goal features ``s(p_d) = [1, f_1(p_d), ..., f_Kc(p_d)]``.

    ``centers``, shape (K_c, 2), holds the nodes in metres; subclasses give ``_values``,
    the ``f_l`` for goals of shape (M, 2).
    """

    centers = np.zeros((0, 2))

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
        return np.concatenate([np.ones((len(g), 1)), self._values(g)], axis=1)

    def _values(self, goals):
        raise NotImplementedError


class RbfGoalFeatures(GoalFeatures):
    """Gaussian RBF features of the goal over one waypoint region.

    Parameters
    ----------
    centers : ndarray, shape (K_c, 2)
        RBF centres, metres.
    eps : float
        Shape parameter, 1/m.
    """

    kind = 'rbf'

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
        _, _, nodes = region_grid(waypoint, grid)
        spacing = float(np.max(waypoint.size)) / (grid - 1)
        eps = 2.0 * np.sqrt(-np.log(overlap)) / spacing
        return cls(nodes, eps)

    def _values(self, g):
        d2 = np.sum((g[:, None, :] - self.centers[None, :, :]) ** 2, axis=2)
        return np.exp(-(self.eps ** 2) * d2)

    def to_arrays(self):
        """Arrays for saving, keyed by name."""
        return {'goal_features': np.array(FEATURE_CODES[self.kind]),
                'rbf_centers': self.centers, 'rbf_eps': np.array(self.eps)}


class BilinearGoalFeatures(GoalFeatures):
    """Bilinear hat features of the goal on a grid over one waypoint region.

    ``s(p_d) = [1, hat_l(p_d)]`` with ``hat_l(x, y) = h_i(x) h_j(y)`` the tensor product
    of 1-D hats on the grid nodes. Goals outside the grid are clamped to it, so the
    hats always sum to one.

    Parameters
    ----------
    xs : array_like, shape (n_x,)
        Increasing node abscissae, metres.
    ys : array_like, shape (n_y,)
        Increasing node ordinates, metres.
    """

    kind = 'bilinear'

    def __init__(self, xs, ys):
        self.xs = np.asarray(xs, dtype=float).ravel()
        self.ys = np.asarray(ys, dtype=float).ravel()
        for name, nodes in (('xs', self.xs), ('ys', self.ys)):
            if len(nodes) < 1 or np.any(np.diff(nodes) <= 0):
                raise ValueError(f'{name} must be non-empty and strictly increasing')
        gx, gy = np.meshgrid(self.xs, self.ys)
        self.centers = np.stack([gx.ravel(), gy.ravel()], axis=1)

    @classmethod
    def for_region(cls, waypoint, grid=3):
        """Nodes on a ``grid x grid`` lattice over the region, edges included."""
        if grid == 1:
            return cls(waypoint.center[:1], waypoint.center[1:])
        xs, ys, _ = region_grid(waypoint, grid)
        return cls(xs, ys)

    @staticmethod
    def _hats(values, nodes):
        if len(nodes) == 1:
            return np.ones((len(values), 1))
        v = np.clip(values, nodes[0], nodes[-1])
        cell = np.clip(np.searchsorted(nodes, v, side='right') - 1, 0, len(nodes) - 2)
        t = (v - nodes[cell]) / (nodes[cell + 1] - nodes[cell])
        out = np.zeros((len(values), len(nodes)))
        rows = np.arange(len(values))
        out[rows, cell] = 1.0 - t
        out[rows, cell + 1] += t
        return out

    def _values(self, g):
        hx = self._hats(g[:, 0], self.xs)
        hy = self._hats(g[:, 1], self.ys)
        return (hy[:, :, None] * hx[:, None, :]).reshape(len(g), -1)

    def to_arrays(self):
        """Arrays for saving, keyed by name."""
        return {'goal_features': np.array(FEATURE_CODES[self.kind]),
                'feature_xs': self.xs, 'feature_ys': self.ys}


def goal_features_for(waypoint, config):
    """The goal features a training config asks for, over one waypoint region.

    Parameters
    ----------
    waypoint : Waypoint
    config : TrainingConfig
        Uses ``goal_features``, ``rbf_grid`` and ``rbf_overlap``.

    Returns
    -------
    RbfGoalFeatures or BilinearGoalFeatures
    """
    if config.goal_features == 'bilinear':
        return BilinearGoalFeatures.for_region(waypoint, config.rbf_grid)
    return RbfGoalFeatures.for_region(waypoint, config.rbf_grid, config.rbf_overlap)


def features_from_arrays(arrays):
    """Goal features saved by ``to_arrays``; files without a kind hold RBFs."""
    code = int(arrays['goal_features']) if 'goal_features' in arrays else 0
    if code == FEATURE_CODES['bilinear']:
        return BilinearGoalFeatures(arrays['feature_xs'], arrays['feature_ys'])
    if code != FEATURE_CODES['rbf']:
        raise ValueError(f'unknown goal-feature code {code}')
    return RbfGoalFeatures(arrays['rbf_centers'], float(arrays['rbf_eps']))


class FatasPolicy:
    """A From-All-To-A-Subset policy of one waypoint.

    Parameters
    ----------
    basis : HarmonicBasis
        The ``K + H`` non-goal basis functions (sources, then vortices).
    features : GoalFeatures
        The goal features ``s(p_d)``, length ``K_c + 1``.
    W : ndarray, shape (K_c + 1, K + H + 1)
        Weights; column 0 must be ``[1, 0, ..., 0]``.
    speed_law : str
        ``'paper'`` (the field ``u`` itself) or ``'optimal'`` (``u``'s direction at speed
        ``gain * r``, see :mod:`.kernels`).
    gain : float
        ``sqrt(alpha / beta)`` of the workspace, 1/s; used by the optimal law.
    """

    def __init__(self, basis, features, W, speed_law='paper', gain=1.0):
        W = np.array(W, dtype=float)
        expected = (len(features), len(basis) + 1)
        if W.shape != expected:
            raise ValueError(f'W must have shape {expected}, got {W.shape}')
        goal_column = np.zeros(expected[0])
        goal_column[0] = 1.0
        if not np.array_equal(W[:, 0], goal_column):
            raise ValueError('the goal column W[:, 0] must be [1, 0, ..., 0]')
        if speed_law not in LAW_CODES:
            raise ValueError(f'speed_law must be one of {tuple(LAW_CODES)}, got {speed_law!r}')
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f'gain must be finite and positive, got {gain!r}')
        self.basis = basis
        self.features = features
        self.W = W
        self.speed_law = speed_law
        self.gain = float(gain)
        self._anchors = anchors_of(basis)
        src = basis.sources
        self._tangents = np.ascontiguousarray(src.tangents)
        self._normals = np.ascontiguousarray(src.normals)
        self._lengths = np.ascontiguousarray(src.lengths)
        self._vortices = np.ascontiguousarray(basis.vortices)
        self._far = None

    @classmethod
    def from_free_weights(cls, basis, features, W_free, speed_law='paper', gain=1.0):
        """Build from the non-goal block ``W[:, 1:]``, shape (K_c + 1, K + H)."""
        W = np.zeros((len(features), len(basis) + 1))
        W[0, 0] = 1.0
        W[:, 1:] = W_free
        return cls(basis, features, W, speed_law, gain)

    def with_weights(self, W_free):
        """The same policy (basis, features, speed law) with other free weights."""
        return self.from_free_weights(self.basis, self.features, W_free, self.speed_law,
                                      self.gain)

    @property
    def law_code(self):
        """Integer code of :attr:`speed_law` for the compiled kernels."""
        return LAW_CODES[self.speed_law]

    def kernel_args(self):
        """``(anchors, tangents, normals, lengths, kind, vortices)`` for the kernels."""
        return (self._anchors, self._tangents, self._normals, self._lengths,
                self.basis.kind_code, self._vortices)

    @property
    def far_table(self):
        """Far-field coefficients of the sources for the rollout kernel, (K, 11)."""
        if self._far is None:
            self._far = far_field_table(self._anchors, self._tangents, self._lengths,
                                        self.basis.kind_code)
        return self._far

    @property
    def W_free(self):
        """The trainable block ``W[:, 1:]``, shape (K_c + 1, K + H)."""
        return self.W[:, 1:]

    def weights(self, goals):
        """Non-goal field weights ``w(p_d)``, shape (M, K + H)."""
        return self.features(goals) @ self.W_free

    def velocity_for(self, points, goal_index, goals, weights):
        """Compiled field evaluation with precomputed weights.

        Parameters
        ----------
        points : ndarray, shape (N, 2)
        goal_index : ndarray of int64, shape (N,)
            Row of ``goals`` / ``weights`` for each point.
        goals : ndarray, shape (G, 2)
        weights : ndarray, shape (G, K + H)

        Returns
        -------
        ndarray, shape (N, 2)
            Velocities, m/s.
        """
        out = np.empty((len(points), 2))
        field_kernel(np.ascontiguousarray(points, dtype=float),
                     np.ascontiguousarray(goal_index, dtype=np.int64),
                     np.ascontiguousarray(goals, dtype=float),
                     np.ascontiguousarray(weights, dtype=float), *self.kernel_args(), out,
                     self.law_code, self.gain)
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
        if self.speed_law == 'optimal':
            speed = np.linalg.norm(out, axis=1)
            scale = np.where(speed > 0, self.gain * np.sqrt(r2) / np.where(speed > 0, speed, 1),
                             0.0)
            out = out * scale[:, None]
        return out[0] if single else out

    def to_arrays(self):
        """Arrays for saving, keyed by name (the basis' ``vortex_centres`` if any)."""
        out = self.basis.to_arrays()
        out.update(self.features.to_arrays())
        out['W'] = self.W
        if self.speed_law != 'paper':
            # only when set, so that files of the paper law keep their bytes and hashes
            out['speed_law'] = np.array(self.law_code)
            out['speed_gain'] = np.array(self.gain)
        return out

    @classmethod
    def from_arrays(cls, arrays):
        """Inverse of :meth:`to_arrays`; files without a speed law use the paper's, files
        without vortex centres (schema 1-2) have no circulation terms (``H = 0``)."""
        basis = HarmonicBasis.from_arrays(arrays)
        law = 'paper'
        if 'speed_law' in arrays:
            code = int(arrays['speed_law'])
            names = {v: k for k, v in LAW_CODES.items()}
            if code not in names:
                raise ValueError(f'unknown speed-law code {code}')
            law = names[code]
        gain = float(arrays['speed_gain']) if 'speed_gain' in arrays else 1.0
        return cls(basis, features_from_arrays(arrays), arrays['W'], law, gain)
