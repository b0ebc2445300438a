"""The exact optimal cost-to-go V* by fast marching (see docs/method.md).

For dynamics ``p' = u`` and running cost ``alpha r^2 + beta |u|^2`` with
``r = |p - p_d|``, the optimal control is ``u* = -grad V* / (2 beta)`` and V* solves the
eikonal equation

    |grad V*| = 2 sqrt(alpha beta) r,    V*(p_d) = 0,

i.e. V* is the geodesic distance to the goal in the metric ``2 sqrt(alpha beta) r ds``
over the free space; in open space ``V* = sqrt(alpha beta) r^2``. Every cost this
project reports is divided by it.

Discretisation (scikit-fmm, second-order stencil):

* the grid covers the free space plus a margin, with nodes outside the (open) free space
  masked so the front goes around obstacles; where a grid edge between two free nodes
  nevertheless crosses the boundary (a wall thinner than a cell, a corner clipped
  between nodes) the node nearer the crossing is masked too, so the front can never
  tunnel through an obstacle;
* the speed ``1 / (2 sqrt(alpha beta) r)`` is singular at the goal, so the front is
  started on a circle of radius ``rho`` (a few cells, inside the free space) where V*
  is known exactly, ``sqrt(alpha beta) rho^2``; inside that disc the analytic values are
  used;
* measured in open space: absolute error about ``1.5 h^2`` (6e-4 at ``h = 0.02 m``), i.e.
  1e-4 relative at 3 m. Around obstacles the staircase boundary makes the error first
  order in ``h`` (0.4-1.4 % at 0.01 m on the test geometries, always an overestimate so
  far, because the masked obstacles are slightly larger than the real ones);
  :func:`optimal_cost_refined` extrapolates and states the error.

Units: positions and resolutions in metres, ``alpha`` per m^2 s, ``beta`` s/m^2 (the cost
weights of ``J = int alpha r^2 + beta |u|^2 dt``), costs in the units of J.
"""

import functools

import numpy as np
import shapely
import skfmm
from scipy import ndimage

# One implementation of the exact straight-segment cost; re-exported here because the
# tests of V* build their reference costs from it.
from ahpf_nav_ros.core.path_cost import polyline_cost, segment_cost  # noqa: F401


def _cost_weights(alpha, beta):
    alpha, beta = float(alpha), float(beta)
    if not (np.isfinite(alpha) and alpha > 0 and np.isfinite(beta) and beta > 0):
        raise ValueError(f'alpha, beta: cost weights must be finite and > 0, '
                         f'got alpha={alpha}, beta={beta}')
    return alpha, beta


def _point(p, name):
    p = np.asarray(p, dtype=float)
    if p.shape != (2,) or not np.all(np.isfinite(p)):
        raise ValueError(f'{name}: must be a finite (2,) point, got {p!r}')
    return p


class OptimalCostField:
    """V* on a regular grid for one goal, with interpolation and the optimal velocity.

    Attributes
    ----------
    x : ndarray, shape (nx,)
        Node abscissae, metres, spacing :attr:`resolution`.
    y : ndarray, shape (ny,)
        Node ordinates, metres.
    values : ndarray, shape (ny, nx)
        V* at the nodes (row = y index); NaN outside the free space and where the goal
        cannot be reached.
    valid : ndarray of bool, shape (ny, nx)
        Nodes holding a value.
    goal : ndarray, shape (2,)
    alpha, beta : float
    seed_radius : float
        Radius ``rho`` (m) of the disc around the goal where V* is taken analytically.

    Notes
    -----
    Interpolation never reads a masked node. Inside a cell with four valid corners it is
    bilinear; with one to three valid corners it averages those corners' first-order
    Taylor extrapolations ``V_c + grad V_c . (p - c)`` with the renormalised bilinear
    weights; with none, it extrapolates from the nearest valid node if that is within
    :attr:`fallback_radius`, and is NaN otherwise (as it is outside the grid). Points
    near but outside the free space therefore get a value: check membership yourself if
    that matters. Within ``seed_radius`` of the goal values and gradients are exact.
    """

    def __init__(self, x, y, values, goal, alpha, beta, seed_radius, fallback_radius=None):
        self.x = np.asarray(x, dtype=float)
        self.y = np.asarray(y, dtype=float)
        self.values = np.asarray(values, dtype=float)
        if self.values.shape != (len(self.y), len(self.x)) or len(self.x) < 2 \
                or len(self.y) < 2:
            raise ValueError(f'values: shape {self.values.shape} does not match '
                             f'(ny, nx) = ({len(self.y)}, {len(self.x)}), both >= 2')
        self.valid = np.isfinite(self.values)
        self.goal = _point(goal, 'goal')
        self.alpha, self.beta = _cost_weights(alpha, beta)
        self.seed_radius = float(seed_radius)
        self.resolution = float(self.x[1] - self.x[0])
        self.fallback_radius = (2.0 * self.resolution if fallback_radius is None
                                else float(fallback_radius))
        self._k = np.sqrt(self.alpha * self.beta)
        self._grad = self._grid_gradient()
        self._grad_valid = np.all(np.isfinite(self._grad), axis=0)

    def _grid_gradient(self):
        """Masked-aware finite differences, shape (2, ny, nx); NaN where undefined."""
        v, ok, h = self.values, self.valid, self.resolution
        grad = np.full((2,) + v.shape, np.nan)
        for axis in (0, 1):
            # axis 1 of the grid is x (gradient component 0), axis 0 is y (component 1)
            comp = 1 - axis
            fwd = np.full(v.shape, np.nan)
            bwd = np.full(v.shape, np.nan)
            sl = [slice(None)] * 2
            hi, lo = list(sl), list(sl)
            hi[axis], lo[axis] = slice(1, None), slice(None, -1)
            both = ok[tuple(hi)] & ok[tuple(lo)]
            diff = np.where(both, (v[tuple(hi)] - v[tuple(lo)]) / h, np.nan)
            fwd[tuple(lo)] = diff
            bwd[tuple(hi)] = diff
            central = 0.5 * (fwd + bwd)
            grad[comp] = np.where(np.isfinite(central), central,
                                  np.where(np.isfinite(fwd), fwd, bwd))
            grad[comp][~ok] = np.nan
        # inside the seed disc the analytic gradient is exact; finite differences of the
        # stitched analytic / marched values are not
        gx, gy = np.meshgrid(self.x, self.y)
        rx, ry = gx - self.goal[0], gy - self.goal[1]
        disc = ok & (np.hypot(rx, ry) < self.seed_radius)
        grad[0][disc] = 2.0 * self._k * rx[disc]
        grad[1][disc] = 2.0 * self._k * ry[disc]
        return grad

    @staticmethod
    def _nearest_index(ok):
        if not ok.any():
            return None
        _, (jj, ii) = ndimage.distance_transform_edt(~ok, return_indices=True)
        return jj, ii

    # the distance transforms cost as much as the gradient and are only needed for
    # points with no valid cell corner, so build them on first use
    @functools.cached_property
    def _nearest(self):
        return self._nearest_index(self.valid)

    @functools.cached_property
    def _nearest_grad(self):
        return self._nearest_index(self._grad_valid)

    def _locate(self, points):
        p = np.asarray(points, dtype=float)
        single = p.ndim == 1
        p = p.reshape(-1, 2)
        h = self.resolution
        fx = (p[:, 0] - self.x[0]) / h
        fy = (p[:, 1] - self.y[0]) / h
        nx, ny = len(self.x), len(self.y)
        inside = (fx >= 0) & (fx <= nx - 1) & (fy >= 0) & (fy <= ny - 1)
        i = np.clip(np.floor(np.nan_to_num(fx)), 0, nx - 2).astype(int)
        j = np.clip(np.floor(np.nan_to_num(fy)), 0, ny - 2).astype(int)
        tx = np.clip(fx - i, 0, 1)
        ty = np.clip(fy - j, 0, 1)
        jc = np.stack([j, j, j + 1, j + 1], axis=1)
        ic = np.stack([i, i + 1, i, i + 1], axis=1)
        w = np.stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty], axis=1)
        return p, single, inside, jc, ic, w

    def _fallback(self, p, nearest):
        """Nearest usable node (j, i) for each point in ``p`` (M, 2), or -1 when too far."""
        if nearest is None:
            return np.full(len(p), -1), np.full(len(p), -1)
        h = self.resolution
        ni = np.clip(np.rint((p[:, 0] - self.x[0]) / h), 0, len(self.x) - 1).astype(int)
        nj = np.clip(np.rint((p[:, 1] - self.y[0]) / h), 0, len(self.y) - 1).astype(int)
        jj, ii = nearest[0][nj, ni], nearest[1][nj, ni]
        dist = np.hypot(p[:, 0] - self.x[ii], p[:, 1] - self.y[jj])
        far = dist > self.fallback_radius
        return np.where(far, -1, jj), np.where(far, -1, ii)

    def __call__(self, points):
        """V* at ``points``.

        Parameters
        ----------
        points : array_like, shape (N, 2) or (2,)
            Positions, metres.

        Returns
        -------
        ndarray, shape (N,), or float
            V* (units of the cost J); NaN outside the grid or far from any valid node.
        """
        p, single, inside, jc, ic, w = self._locate(points)
        ok = self.valid[jc, ic]
        vals = np.where(ok, self.values[jc, ic], 0.0)
        wv = w * ok
        total = wv.sum(axis=1)
        out = np.full(len(p), np.nan)
        full = inside & ok.all(axis=1)
        out[full] = (w[full] * vals[full]).sum(axis=1)
        part = inside & ~full & (total > 0)
        if part.any():
            g = np.nan_to_num(self._grad[:, jc[part], ic[part]])
            dx = p[part, 0:1] - self.x[ic[part]]
            dy = p[part, 1:2] - self.y[jc[part]]
            taylor = vals[part] + g[0] * dx + g[1] * dy
            out[part] = (wv[part] * taylor).sum(axis=1) / total[part]
        rest = inside & ~full & ~part
        if rest.any():
            jj, ii = self._fallback(p[rest], self._nearest)
            got = jj >= 0
            g = np.nan_to_num(self._grad[:, jj[got], ii[got]])
            v = np.full(len(jj), np.nan)
            v[got] = (self.values[jj[got], ii[got]]
                      + g[0] * (p[rest][got, 0] - self.x[ii[got]])
                      + g[1] * (p[rest][got, 1] - self.y[jj[got]]))
            out[rest] = v
        r = np.hypot(p[:, 0] - self.goal[0], p[:, 1] - self.goal[1])
        disc = r < self.seed_radius
        out[disc] = self._k * r[disc] ** 2
        return float(out[0]) if single else out

    def gradient(self, points):
        """grad V* at ``points``, interpolated from the grid gradient.

        Parameters
        ----------
        points : array_like, shape (N, 2) or (2,)
            Positions, metres.

        Returns
        -------
        ndarray, shape (N, 2) or (2,)
            dV*/dx, dV*/dy (cost units per metre); NaN rows where :meth:`__call__` is NaN.
            Across the cut locus (where the optimal path switches sides of an obstacle)
            the gradient is discontinuous and this returns a blend of the two sides.
        """
        p, single, inside, jc, ic, w = self._locate(points)
        ok = self._grad_valid[jc, ic]
        wv = w * ok
        total = wv.sum(axis=1)
        out = np.full((len(p), 2), np.nan)
        use = inside & (total > 0)
        g = np.nan_to_num(self._grad[:, jc[use], ic[use]])
        out[use] = np.stack([(wv[use] * g[0]).sum(axis=1),
                             (wv[use] * g[1]).sum(axis=1)], axis=1) / total[use, None]
        rest = inside & ~use
        if rest.any():
            jj, ii = self._fallback(p[rest], self._nearest_grad)
            got = jj >= 0
            fill = np.full((len(jj), 2), np.nan)
            fill[got] = self._grad[:, jj[got], ii[got]].T
            out[rest] = fill
        rel = p - self.goal
        disc = np.hypot(rel[:, 0], rel[:, 1]) < self.seed_radius
        out[disc] = 2.0 * self._k * rel[disc]
        return out[0] if single else out

    def optimal_velocity(self, points):
        """The optimal feedback ``u* = -grad V* / (2 beta)``.

        Parameters
        ----------
        points : array_like, shape (N, 2) or (2,)
            Positions, metres.

        Returns
        -------
        ndarray, shape (N, 2) or (2,)
            Velocity, m/s, world frame.
        """
        return -self.gradient(points) / (2.0 * self.beta)


def _rings(free_space):
    """Every boundary ring of a Polygon / MultiPolygon as a list of (k, 2) arrays."""
    rings = []
    for poly in shapely.get_parts(free_space):
        rings.append(np.asarray(poly.exterior.coords))
        rings.extend(np.asarray(r.coords) for r in poly.interiors)
    return rings


def _cut_edges(p, q, u0, v0, h, n_u, n_v):
    """Grid edges crossed by boundary segments ``p -> q`` (S, 2), in (u, v) coordinates.

    Grid lines ``u = u0 + i h`` (``0 <= i < n_u``) carry edges from node ``(i, j)`` to
    ``(i, j + 1)`` in ``v``. Returns ``(i, j, f)`` for every crossing (touching counts),
    ``f`` in [0, 1) the crossing's fraction of the way from node ``j`` to ``j + 1``.
    Segments parallel to the lines are skipped: any edge they run along has its nodes on
    the boundary, which the open-set test already masks.
    """
    pu, pv, qu, qv = p[:, 0], p[:, 1], q[:, 0], q[:, 1]
    lo = np.ceil((np.minimum(pu, qu) - u0) / h).astype(int)
    hi = np.floor((np.maximum(pu, qu) - u0) / h).astype(int)
    lo, hi = np.maximum(lo, 0), np.minimum(hi, n_u - 1)
    count = np.where(pu != qu, np.maximum(hi - lo + 1, 0), 0)
    seg = np.repeat(np.arange(len(p)), count)
    first = np.cumsum(count) - count
    i = lo[seg] + np.arange(len(seg)) - first[seg]
    t = (u0 + i * h - pu[seg]) / (qu[seg] - pu[seg])
    s = (pv[seg] + t * (qv[seg] - pv[seg]) - v0) / h
    j = np.floor(s).astype(int)
    keep = (j >= 0) & (j < n_v - 1)
    return i[keep], j[keep], (s - j)[keep]


def _free_mask(free_space, x, y):
    """Free nodes such that no grid edge between two of them crosses the boundary.

    A node is free if it lies in the open free space. An edge between two free nodes can
    still cross an obstacle thinner than a cell or clip a corner; fast marching would
    propagate along it, so for each such crossing the node nearer to it is masked (one
    dead end is enough to cut the edge, and the nearer one moves the boundary least).
    """
    geom = shapely.from_wkb(shapely.to_wkb(free_space))    # prepare a copy, not the caller's
    shapely.prepare(geom)
    gx, gy = np.meshgrid(x, y)
    ok = shapely.contains_xy(geom, gx, gy)
    h = x[1] - x[0]
    bad = np.zeros_like(ok)
    for ring in _rings(free_space):
        p, q = ring[:-1], ring[1:]
        # vertical grid edges (constant x): node (j, i) to (j + 1, i)
        i, j, f = _cut_edges(p, q, x[0], y[0], h, len(x), len(y))
        both = ok[j, i] & ok[j + 1, i]
        bad[j[both] + (f[both] >= 0.5), i[both]] = True
        # horizontal grid edges (constant y): node (j, i) to (j, i + 1)
        j, i, f = _cut_edges(p[:, ::-1], q[:, ::-1], y[0], x[0], h, len(y), len(x))
        both = ok[j, i] & ok[j, i + 1]
        bad[j[both], i[both] + (f[both] >= 0.5)] = True
    return ok & ~bad


def optimal_cost_field(free_space, goal, alpha, beta, resolution=0.02, margin=None,
                       seed_radius=None):
    """Compute V* for one goal over the whole free space.

    Parameters
    ----------
    free_space : shapely Polygon or MultiPolygon
        Where the robot's centre may be (already inflated by the robot radius), metres;
        holes are obstacles.
    goal : array_like, shape (2,)
        Goal ``p_d``, metres, inside ``free_space``.
    alpha, beta : float
        Cost weights (> 0).
    resolution : float
        Grid spacing ``h``, metres. Time and memory grow as ``h^-2`` (see the module notes
        for the error).
    margin : float, optional
        Extra grid around the free space's bounding box, metres; default ``1.5 h``, which
        keeps the bounding box's sides midway between nodes rather than on them.
    seed_radius : float, optional
        Radius of the analytic disc around the goal, metres; default
        ``min(5 h, clearance / 2)``, raised to ``1.5 h`` when the clearance allows.

    Returns
    -------
    OptimalCostField

    Raises
    ------
    ValueError
        On bad weights or resolution, a goal outside the free space, or a goal so close
        to the boundary that no free grid node lies inside the seed disc.
    """
    alpha, beta = _cost_weights(alpha, beta)
    goal = _point(goal, 'goal')
    h = float(resolution)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f'resolution: must be finite and > 0, got {resolution}')
    if not shapely.contains_xy(free_space, goal[0], goal[1]):
        raise ValueError(f'goal: {goal.tolist()} is not inside the free space')
    clearance = float(shapely.distance(free_space.boundary, shapely.Point(goal)))
    if seed_radius is None:
        rho = min(5.0 * h, 0.5 * clearance)
        if rho < 1.5 * h:
            rho = min(1.5 * h, 0.95 * clearance)
    else:
        rho = float(seed_radius)
        if not 0 < rho < clearance:
            raise ValueError(f'seed_radius: must be in (0, {clearance:.4g}) (the goal\'s '
                             f'clearance), got {seed_radius}')
    margin = 1.5 * h if margin is None else float(margin)
    xmin, ymin, xmax, ymax = free_space.bounds
    x = xmin - margin + h * np.arange(int(np.ceil((xmax - xmin + 2 * margin) / h)) + 1)
    y = ymin - margin + h * np.arange(int(np.ceil((ymax - ymin + 2 * margin) / h)) + 1)
    ok = _free_mask(free_space, x, y)
    gx, gy = np.meshgrid(x, y)
    r = np.hypot(gx - goal[0], gy - goal[1])
    disc = ok & (r < rho)
    if not disc.any():
        raise ValueError(f'goal: {goal.tolist()} is {clearance:.3g} m from the free-space '
                         f'boundary, too close for resolution {h} m; refine the grid')
    k = np.sqrt(alpha * beta)
    phi = np.ma.MaskedArray(r - rho, mask=~ok)
    # the speed is singular at the goal but only read outside the seed disc
    speed = 1.0 / (2.0 * k * np.maximum(r, 0.25 * h))
    travel = skfmm.travel_time(phi, speed, dx=h, order=2)
    values = np.ma.filled(np.ma.masked_invalid(travel).astype(float), np.nan) + k * rho ** 2
    values[~ok] = np.nan
    values[disc] = k * r[disc] ** 2
    return OptimalCostField(x, y, values, goal, alpha, beta, rho)


def _starts(start):
    s = np.asarray(start, dtype=float)
    if s.shape != (2,) and (s.ndim != 2 or s.shape[1] != 2):
        raise ValueError(f'start: must have shape (2,) or (N, 2), got {s.shape}')
    return s


def optimal_cost(free_space, start, goal, alpha, beta, resolution=0.02):
    """V* from ``start`` to ``goal``: the least cost J of any safe trajectory.

    Parameters
    ----------
    free_space : shapely Polygon or MultiPolygon
        As for :func:`optimal_cost_field`.
    start : array_like, shape (2,) or (N, 2)
        Start position(s), metres.
    goal : array_like, shape (2,)
        Goal, metres.
    alpha, beta : float
        Cost weights.
    resolution : float
        Grid spacing, metres.

    Returns
    -------
    float or ndarray, shape (N,)

    Raises
    ------
    ValueError
        If a start is outside the grid, far from the free space, or cannot reach the goal.
    """
    s = _starts(start)
    value = optimal_cost_field(free_space, goal, alpha, beta, resolution)(s)
    if np.any(np.isnan(value)):
        bad = np.atleast_2d(s)[np.isnan(np.atleast_1d(value))][0]
        raise ValueError(f'start: {bad.tolist()} is outside the free space or cannot '
                         f'reach the goal')
    return value


def optimal_cost_refined(free_space, start, goal, alpha, beta, resolution=0.02, shifts=4):
    """V* with a discretisation-error estimate, by grid refinement and extrapolation.

    Around obstacles the single-grid error is first order in ``h`` but its constant
    depends on where the grid nodes fall relative to the obstacle corners, so one grid
    refined once does not converge monotonically (measured: a 5 cm wall tip at 45 deg,
    1.3 % error at 0.02 m and 1.4 % at 0.01 m). Averaging over ``shifts`` grids offset
    diagonally by fractions of a cell removes most of that scatter, after which the
    average converges at first order and Richardson extrapolation
    ``2 V_{h/2} - V_h`` applies.

    Parameters
    ----------
    free_space, start, goal, alpha, beta
        As for :func:`optimal_cost`.
    resolution : float
        Coarse grid spacing ``h``, metres; the fine grids use ``h / 2``.
    shifts : int
        Grids per resolution, offset by ``(s / shifts) h`` in x and y, ``s < shifts``.
        Time is about ``5 * shifts`` single fields at ``h``.

    Returns
    -------
    value : float or ndarray, shape (N,)
        The extrapolated V*. Measured on the test geometries (paper map, thin walls at
        several angles) with ``h = 0.02``: within 0.05 % of the exact cost, against
        0.4-1.4 % for a single 0.01 m grid.
    relative_change : float or ndarray, shape (N,)
        ``|V_h - V_{h/2}| / V_{h/2}`` of the shift averages (0 where V* is 0): about the
        error of the unextrapolated ``h/2`` average, so a conservative error bar for
        ``value``.
    """
    shifts = int(shifts)
    if shifts < 1:
        raise ValueError(f'shifts: must be >= 1, got {shifts}')
    s = _starts(start)

    def averaged(h):
        total = 0.0
        for k in range(shifts):
            field = optimal_cost_field(free_space, goal, alpha, beta, h,
                                       margin=(1.5 + k / shifts) * h)
            value = field(s)
            if np.any(np.isnan(value)):
                bad = np.atleast_2d(s)[np.isnan(np.atleast_1d(value))][0]
                raise ValueError(f'start: {bad.tolist()} is outside the free space or '
                                 f'cannot reach the goal')
            total = total + value
        return total / shifts

    h = float(resolution)
    coarse = averaged(h)
    fine = averaged(0.5 * h)
    value = 2.0 * fine - coarse
    change = np.abs(coarse - fine) / np.where(fine > 0, fine, 1.0)
    if np.ndim(fine) == 0:
        return float(value), float(change)
    return value, change
