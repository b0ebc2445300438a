"""Policy iteration (Alg. 1-3): evaluation by rollouts, improvement by a constrained fit.

Evaluation rolls the current policy out from start points along the boundary and
inside the free space to every training goal (the RBF centres, ``p_G``), samples the
cost-to-go along the trajectories, interpolates it piecewise-linearly on a Delaunay
triangulation (dropping triangles that are long or leave the free space, so the
interpolation never bridges an obstacle) and takes ``grad V`` on a free-space grid.

Improvement fits ``u`` to the target ``-grad V / (2 beta)`` (speed capped at
``speed_cap sqrt(alpha/beta) r``) under the safety rows, either exactly (``'qp'``: one
constrained least-squares problem per goal, eq. 20) or with the paper's projected
gradient descent (``'pgd'``: eq. 21-27, ADADELTA global rate, cyclic projection,
mini-batches of neighbouring boundary starts, ``k`` steps per refresh). Iterates are
damped, ``W <- (1 - t) W + t W_new`` with ``t <= eta``: the inward speed at every
dense-check (point, goal) pair is linear in ``W``, so the largest ``t`` that keeps every
pair safe is computed exactly (:meth:`_Context.safe_step`) and no iterate can fail the
dense check. The best evaluated policy is kept.

``warm_start='eikonal'`` first fits the optimal field ``-grad V*/(2 beta)`` from fast
marching, with no rollout at all, and starts policy iteration from there.

Route-aware start (:func:`circulation_search`): which side of a hole a route passes is
a discrete choice that damped steps from the minimum-norm policy (whose vortex weights
are ~0) do not make. So before policy iteration each hole's vortex weight is searched
globally: a few fixed values, the rest of the field re-solved under the safety rows,
each candidate judged by the same rollout estimate as the iterations; the best safe one
starts them.

Convergence: stop after ``iterations`` rounds, or earlier when the evaluated mean cost
improved by less than ``convergence_tolerance`` (1 %) over the best for
``STALE_ROUNDS`` (two) rounds in a row (:func:`no_progress`).
"""

import time
from contextlib import contextmanager

import numpy as np

from ahpf_nav_ros.core.basis import hole_rings
from ahpf_nav_ros.core.optimum import optimal_cost_field
from ahpf_nav_ros.core.qp import InfeasibleError, solve_ldp_daqp
from ahpf_nav_ros.core.rollout import rollout_policy
from ahpf_nav_ros.core.safety import (BoundarySample, SafetyConstraints, basis_gradients,
                                      constraint_points, dense_check_goals, dense_sample,
                                      solve_with_cuts)

#: A fit says what its goals and cutting rounds do once it has run this long, s: on
#: small maps a fit takes seconds and says nothing, on 2,000-panel maps one round's fits
#: took 20-50 minutes of silence (gen-05, 4,043 basis functions).
SLOW_FIT_S = 30.0


def boundary_starts(workspace, count, inset=0.05):
    """Start points spread evenly along the free-space boundary, ``inset`` inside it.

    Returns
    -------
    ndarray, shape (<= count, 2)
        Ordered along the boundary (neighbours are adjacent rows), metres.
    """
    rings = [workspace.free_space.exterior] + list(workspace.free_space.interiors)
    total = sum(r.length for r in rings)
    pts = []
    for ring in rings:
        n = max(1, int(round(count * ring.length / total)))
        for s in (np.arange(n) + 0.5) / n * ring.length:
            a = np.array(ring.interpolate(s).coords[0])
            b = np.array(ring.interpolate(min(s + 1e-3, ring.length)).coords[0])
            t = (b - a) / max(np.linalg.norm(b - a), 1e-12)
            pts.append(a + inset * np.array([-t[1], t[0]]))
    pts = np.array(pts)
    return pts[workspace.contains(pts)]


#: Grid cells per chunk of a fit term's Gram matrix: the basis gradients and design rows
#: of 1,024 cells take 72 MB each at K = 4,424 (gen-04), where the whole grid's
#: gradients would take 2.3 GB and the nine goals' designs about 6.8 GB.
FIT_CHUNK_CELLS = 1024


def design_matrix(basis, points, goal, grad=None):
    """Fit design ``B`` with ``u = -(p - g) + B y``, shape (2 N, K).

    ``grad`` (N, K, 2), the basis gradients at the points, is computed if not given.
    """
    if grad is None:
        grad = basis.gradient(points)
    r2 = np.sum((points - goal) ** 2, axis=1)
    return (-r2[:, None, None] * grad).transpose(0, 2, 1).reshape(-1, grad.shape[1])


def cap_speed(target, points, goal, alpha, beta, cap):
    """Scale target velocities down to at most ``cap sqrt(alpha/beta) r``, (N, 2)."""
    limit = cap * np.sqrt(alpha / beta) * np.linalg.norm(points - goal, axis=1)
    speed = np.linalg.norm(target, axis=1)
    scale = np.minimum(1.0, limit / np.maximum(speed, 1e-12))
    return target * scale[:, None]


class FreeGrid:
    """A regular grid over the free space with the neighbour links that stay inside it.

    Parameters
    ----------
    workspace : Workspace
    spacing : float
        Cell size, metres.
    clearance : float
        Cells whose centre is closer than this to the boundary are left out, metres.
    """

    def __init__(self, workspace, spacing, clearance=0.03):
        import shapely

        x0, y0, x1, y1 = workspace.bounds
        self.spacing = spacing
        self.origin = np.array([x0, y0])
        self.shape = (int(np.ceil((y1 - y0) / spacing)), int(np.ceil((x1 - x0) / spacing)))
        iy, ix = np.mgrid[0:self.shape[0], 0:self.shape[1]]
        centres = self.origin + (np.stack([ix, iy], axis=-1) + 0.5) * spacing
        inner = workspace.free_space.buffer(-clearance)
        self.free = shapely.contains_xy(inner, centres[..., 0], centres[..., 1])
        self.centres = centres
        # A link between neighbouring cells is usable only if the segment joining their
        # centres stays in the free space, so differences never bridge a thin wall.
        self.link_x = np.zeros(self.shape, dtype=bool)
        self.link_y = np.zeros(self.shape, dtype=bool)
        for link, shift in ((self.link_x, (0, 1)), (self.link_y, (1, 0))):
            a = centres[:self.shape[0] - shift[0], :self.shape[1] - shift[1]]
            b = centres[shift[0]:, shift[1]:]
            both = self.free[:self.shape[0] - shift[0], :self.shape[1] - shift[1]] & \
                self.free[shift[0]:, shift[1]:]
            lines = shapely.linestrings(np.stack([a[both], b[both]], axis=1))
            ok = np.zeros(both.shape, dtype=bool)
            ok[both] = shapely.contains(workspace.free_space, lines)
            link[:ok.shape[0], :ok.shape[1]] = ok

    @property
    def points(self):
        """Centres of the free cells, shape (N, 2), row-major order."""
        return self.centres[self.free]

    def gradient(self, samples, values):
        """``grad V`` on the free cells from scattered samples of ``V``.

        Samples are averaged per cell; the gradient takes central differences over
        usable links (one-sided where only one side has data).

        Parameters
        ----------
        samples : ndarray, shape (S, 2)
        values : ndarray, shape (S,)

        Returns
        -------
        grad : ndarray, shape (N, 2)
            At :attr:`points`.
        valid : ndarray of bool, shape (N,)
        """
        ny, nx = self.shape
        ij = np.floor((samples - self.origin) / self.spacing).astype(np.int64)
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        flat = ij[inside, 1] * nx + ij[inside, 0]
        count = np.bincount(flat, minlength=nx * ny).reshape(ny, nx)
        total = np.bincount(flat, weights=values[inside], minlength=nx * ny).reshape(ny, nx)
        has = (count > 0) & self.free
        V = np.where(has, total / np.maximum(count, 1), 0.0)
        grads = []
        for axis, link in ((1, self.link_x), (0, self.link_y)):
            fwd = np.zeros_like(V)
            ok_f = np.zeros_like(has)
            bwd = np.zeros_like(V)
            ok_b = np.zeros_like(has)
            sl_a = [slice(None), slice(None)]
            sl_b = [slice(None), slice(None)]
            sl_a[axis] = slice(0, -1)
            sl_b[axis] = slice(1, None)
            sl_a, sl_b = tuple(sl_a), tuple(sl_b)
            usable = link[sl_a] & has[sl_a] & has[sl_b]
            diff = (V[sl_b] - V[sl_a]) / self.spacing
            fwd[sl_a] = np.where(usable, diff, 0.0)
            ok_f[sl_a] = usable
            bwd[sl_b] = np.where(usable, diff, 0.0)
            ok_b[sl_b] = usable
            n = ok_f.astype(float) + ok_b.astype(float)
            grads.append((np.where(n > 0, (fwd + bwd) / np.maximum(n, 1), 0.0), n > 0))
        grad = np.stack([grads[0][0], grads[1][0]], axis=-1)
        valid = has & grads[0][1] & grads[1][1]
        return grad[self.free], valid[self.free]


def step_floor(initial_worst, safety_margin):
    """The least dense-check inward speed an optimiser iterate may have, m/s.

    A quarter of the target margin; where the initial policy's worst is below that
    (margins lowered by backoff, or cuts that stopped just above zero), half of it.
    Keeping the worst at the initial policy's own level instead pinned the iterates: a
    fit lower at that one (point, goal) pair got a step of 0, and on gen-06 waypoint 3
    (initial worst +0.0033 m/s) policy iteration stopped after one round.

    Parameters
    ----------
    initial_worst : float
        The initial policy's worst dense-check inward speed, m/s (> 0).
    safety_margin : float
        ``TrainingConfig.safety_margin``, m/s.

    Returns
    -------
    float
    """
    quarter = 0.25 * safety_margin
    return quarter if initial_worst >= quarter else 0.5 * initial_worst


def first_fit_starts(min_norm_duals):
    """DAQP warm starts of the first improvement fit, one entry per training goal.

    The initial policy leaves each goal's minimum-norm multipliers, but a fit presses
    against about twice as many rows (on gen-01 waypoint 1, ~500 of 540 against ~260).
    A neighbouring goal's fit shares far more of that active set, so only the first
    goal starts from its minimum-norm multipliers; ``None`` makes every later goal
    start from the goal solved before it (:func:`.qp.solve_per_goal`). Later fits
    start from their own previous fit. Measured there: the first round's nine fits
    took 18.1 s from the minimum-norm starts and 6.5 s chained (2,000 DAQP iterations
    per goal against 100-600).

    Parameters
    ----------
    min_norm_duals : list of ndarray or None
        Per training goal, shape (R,).

    Returns
    -------
    list
        Same length; only the first entry kept.
    """
    return list(min_norm_duals[:1]) + [None] * (len(min_norm_duals) - 1)


class _Context:
    """What every improvement step of one waypoint shares."""

    def __init__(self, workspace, initial, panels, waypoint, config, seed, dense=None,
                 constraints=None):
        self.ws = workspace
        self.cfg = config
        self.initial = initial
        self.basis = initial.basis
        self.features = initial.features
        self.goals = initial.features.centers.copy()
        self.s_goals = self.features(self.goals)
        self.panels = panels
        self.waypoint = waypoint
        rng = np.random.default_rng(seed)
        self.starts_boundary = boundary_starts(workspace, config.boundary_starts)
        self.free_grid = FreeGrid(workspace, config.grid_spacing)
        inner = self.free_grid.points
        pick = rng.choice(len(inner), size=min(len(inner), config.boundary_starts // 2),
                          replace=False)
        self.starts_inner = inner[pick]
        self.grid = inner
        if constraints is None:
            points, normals = constraint_points(panels, config)
            constraints = SafetyConstraints(BoundarySample.on(self.basis, points, normals),
                                            np.full(len(self.goals), config.safety_margin))
        # a copy: the caller's constraints (the initial policy's) stay as they were
        self.constraints = constraints.copy()
        if self.constraints.duals:
            self.constraints.duals = first_fit_starts(self.constraints.duals)
        self.base = [-(self.grid - g) for g in self.goals]
        self.rng = rng
        self.dense_sample = dense if dense is not None else dense_sample(self.basis, panels,
                                                                         config)
        self.dense_goals = dense_check_goals(waypoint, config)
        self.s_dense = self.features(self.dense_goals)
        self.step_floor = step_floor(float(self.dense(initial.W_free).min()),
                                     config.safety_margin)
        #: where a slow fit's lines go (see :meth:`fit`), or None
        self.log = None
        #: seconds spent per part of policy iteration (what grows with the map)
        self.timings = {'rollouts_s': 0.0, 'targets_s': 0.0, 'fits_s': 0.0,
                        'safe_steps_s': 0.0, 'circulation_qps_s': 0.0}

    @contextmanager
    def timed(self, part):
        """Add the time of the ``with`` block to ``timings[part]``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[part] += time.perf_counter() - t0

    def cell_fit(self, j, cells, targets, grad=None):
        """Fit design and target of training goal ``j`` on some grid cells.

        Parameters
        ----------
        j : int
        cells : ndarray of int, shape (P,)
            Indices into :attr:`grid`.
        targets : list of ndarray, shape (N, 2)
            Per training goal, the target velocities on the grid, m/s.
        grad : ndarray, shape (P, K, 2), optional
            The basis gradients at those cells, 1/m (computed if not given).

        Returns
        -------
        B : ndarray, shape (2 P, K)
        c : ndarray, shape (2 P,)
            Target minus the goal term, m/s.
        """
        if grad is None:
            grad = basis_gradients(self.basis, self.grid[cells])
        B = design_matrix(self.basis, self.grid[cells], self.goals[j], grad)
        return B, (targets[j] - self.base[j])[cells].ravel()

    def dense(self, W):
        """Dense-check inward speeds of the policy with weights ``W``, shape (G, R)."""
        return self.dense_sample.margins(self.dense_goals, self.s_dense @ W)

    def safe_step(self, W_cur, W_new, eta):
        """Largest step ``<= eta`` from ``W_cur`` toward ``W_new`` that stays safe.

        The inward speed at every dense (point, goal) pair is linear in ``W``, so along
        ``W_cur + t (W_new - W_cur)`` it is a line in ``t``: the step that keeps every
        pair above :attr:`step_floor` (or the current worst, if that is lower) is exact,
        not a guess.

        Returns
        -------
        W : ndarray
        t : float
            The step taken, in [0, eta].
        """
        with self.timed('safe_steps_s'):
            m_cur = self.dense(W_cur)
            m_new = self.dense(W_new)
        floor = min(float(m_cur.min()), self.step_floor)
        short = m_new < floor
        t = eta
        if short.any():
            t = min(eta, float(np.min((m_cur[short] - floor)
                                      / (m_cur[short] - m_new[short]))))
        t = max(t, 0.0)
        return (1 - t) * W_cur + t * W_new, t

    def evaluate(self, policy, starts=None, record=True):
        """Roll out to every training goal; return (mean cost, per-goal samples)."""
        starts = np.concatenate([self.starts_boundary, self.starts_inner]) \
            if starts is None else starts
        all_s = np.repeat(starts, len(self.goals), axis=0)
        all_g = np.tile(self.goals, (len(starts), 1))
        with self.timed('rollouts_s'):
            res = rollout_policy(policy, self.ws, all_s, all_g, self.cfg, record=record)
        ok = res.converged
        mean = float(np.mean(res.cost[ok])) if ok.any() else np.inf
        if not ok.all():
            mean = np.inf if not ok.any() else mean * (1 + (~ok).mean())
        return mean, res, all_g

    def fit_terms(self, targets, weights_valid):
        """Per training goal, the fit term on its valid grid cells, as its Gram matrix.

        Each term is ``(None, None, weight, cache)`` with ``cache['gram'] = (weight B^T
        B, weight B^T c)`` (:class:`.qp.GoalBlock`): the design ``B`` of a goal, two rows
        per valid cell (often a third of the grid), is built and summed into the Gram
        matrix a chunk of :data:`FIT_CHUNK_CELLS` cells at a time and never held whole.
        On gen-04 the nine goals' design matrices would take about 6.8 GB, their Gram
        matrices 1.4 GB. One ``'escalation'`` dict shared by the goals says how far the
        ridge had to be raised for DAQP (:func:`.qp._fit_exact`).
        """
        n_k = len(self.basis)
        valid = [np.asarray(v, dtype=bool) for v in weights_valid]
        grams = [np.zeros((n_k, n_k)) for _ in self.goals]
        rhs = [np.zeros(n_k) for _ in self.goals]
        used = np.flatnonzero(np.any(valid, axis=0))
        for start in range(0, len(used), FIT_CHUNK_CELLS):
            chunk = used[start:start + FIT_CHUNK_CELLS]
            grad = basis_gradients(self.basis, self.grid[chunk])
            for j in range(len(self.goals)):
                mine = valid[j][chunk]
                if not mine.any():
                    continue
                B, c = self.cell_fit(j, chunk[mine], targets, grad[mine])
                grams[j] += B.T @ B
                rhs[j] += B.T @ c
        fit = []
        escalation = {}
        for j, v in enumerate(valid):
            weight = 1.0 / max(2 * int(v.sum()), 1)
            fit.append((None, None, weight, {'gram': (weight * grams[j], weight * rhs[j]),
                                             'escalation': escalation}))
        return fit

    def fit(self, targets, weights_valid, warm, label='fit'):
        """Constrained least squares of the field to per-goal grid targets.

        The cuts this fit adds stay in :attr:`constraints` for the later fits. Once the
        fit has run for :data:`SLOW_FIT_S`, its lines (slow goals, cutting rounds) go to
        :attr:`log`, each after ``label``.
        """
        with self.timed('fits_s'):
            W, _ = solve_with_cuts(self.initial, self.waypoint, self.cfg, self.constraints,
                                   self.dense_sample,
                                   fit=self.fit_terms(targets, weights_valid),
                                   warm_start=warm, max_rounds=1,
                                   log=self._slow_log(label))
        return W

    def _slow_log(self, label):
        if self.log is None:
            return None
        t0 = time.perf_counter()

        def log(message):
            if time.perf_counter() - t0 >= SLOW_FIT_S:
                self.log(f'{label}: {message.lstrip()}')
        return log

    def targets_from_rollouts(self, res, goals_per_traj):
        """Per training goal: capped target velocities on the grid and validity."""
        targets, valid = [], []
        for j, g in enumerate(self.goals):
            mine = np.flatnonzero(np.all(goals_per_traj == g, axis=1) & res.converged)
            pts = np.concatenate([res.paths[i] for i in mine] + [g[None]])
            val = np.concatenate([res.cost_to_go[i] for i in mine] + [[0.0]])
            grad, ok = self.free_grid.gradient(pts, val)
            target = cap_speed(-grad / (2 * self.ws.beta), self.grid, g, self.ws.alpha,
                               self.ws.beta, self.cfg.speed_cap)
            targets.append(target)
            valid.append(ok)
        return targets, valid

    def targets_from_optimum(self):
        """Per training goal: the capped optimal field ``-grad V*/(2 beta)`` on the grid."""
        targets, valid = [], []
        for g in self.goals:
            field = optimal_cost_field(self.ws.free_space, g, self.ws.alpha, self.ws.beta,
                                       resolution=self.cfg.vstar_resolution)
            target = field.optimal_velocity(self.grid)
            ok = np.all(np.isfinite(target), axis=1)
            target = np.where(ok[:, None], target, 0.0)
            targets.append(cap_speed(target, self.grid, g, self.ws.alpha, self.ws.beta,
                                     self.cfg.speed_cap))
            valid.append(ok)
        return targets, valid


STALE_ROUNDS = 2


def no_progress(costs, tolerance, rounds=STALE_ROUNDS):
    """Whether the last ``rounds`` rounds each failed to beat the best before them.

    Parameters
    ----------
    costs : sequence of float
        Evaluated mean costs, the starting policy's first, then one per round.
    tolerance : float
        Relative gain over the best so far that counts as progress.
    rounds : int

    Returns
    -------
    bool
        True when each of the last ``rounds`` costs is at least ``(1 - tolerance)``
        times the lowest cost before it. A round may lose: the best policy is kept, and
        a later round that gains more than ``tolerance`` over it resets the count.
    """
    if len(costs) <= rounds:
        return False
    return all(costs[i] >= (1 - tolerance) * min(costs[:i])
               for i in range(len(costs) - rounds, len(costs)))


def optimise_policy(workspace, initial, panels, waypoint, config, seed=0, log=print,
                    constraints=None, dense=None, progress=None, resume=None, on_round=None):
    """Optimise one waypoint's policy by policy iteration.

    Parameters
    ----------
    workspace : Workspace
    initial : FatasPolicy
        The safe initial policy.
    panels : Panels
    waypoint : Waypoint
    config : TrainingConfig
    seed : int
    log : callable
    constraints : SafetyConstraints, optional
        The constraints the initial policy was solved with (after its cutting planes);
        the improvement steps keep them and add their own cuts.
    dense : BoundarySample, optional
        The dense check's sample (computed if not given).
    progress : callable, optional
        ``progress(rounds_done, text)`` after the eikonal fit and each round.
    resume : dict, optional
        A state ``on_round`` was given: continue after its round, with its
        ``constraints``, as if never stopped (:mod:`.waypoint_state`).
    on_round : callable, optional
        ``on_round(state)`` after the stages before the first round (``round`` 0) and
        after each round: a dict with ``round``, ``W_current`` and ``W_best`` (free
        weights, shape (K_c + 1, K + H)), ``best_cost``, ``costs``, ``history``,
        ``timings``, ``search``, ``rng`` (the generator's state), ``elapsed_s`` and
        ``constraints``
        (:class:`.safety.SafetyConstraints`, not a copy), everything later rounds use.

    Returns
    -------
    policy : FatasPolicy
        The best evaluated policy (every iterate is safe on the dense check).
    info : dict
        ``history`` (per iteration: mean cost, step taken, time), ``timings`` (seconds
        of rollouts, targets, fits, safe steps and circulation QPs), method.
    """
    t0 = time.perf_counter()
    ctx = _Context(workspace, initial, panels, waypoint, config, seed, dense=dense,
                   constraints=constraints)
    ctx.log = log
    if resume is None:
        history, costs, search, best, best_cost, current, res, goals_per = \
            _first_stages(ctx, initial, config, t0, log, progress)
        first = 1
    else:
        # the rollouts of the current policy give the next round's targets: rolled out
        # again (deterministic, a few per cent of a round) rather than stored
        ctx.constraints = resume['constraints']
        # the draws of the rounds before (PGD's mini-batches) are behind it
        ctx.rng.bit_generator.state = resume['rng']
        ctx.timings.update(resume['timings'])
        t0 -= resume['elapsed_s']
        history, costs, search = list(resume['history']), list(resume['costs']), \
            resume['search']
        best = initial.with_weights(resume['W_best'])
        best_cost = resume['best_cost']
        current = initial.with_weights(resume['W_current'])
        _, res, goals_per = ctx.evaluate(current)
        first = resume['round'] + 1
        log(f'resumed after round {resume["round"]}: best mean cost {best_cost:.3f}')

    def finished(it):
        if on_round is not None:
            on_round({'round': it, 'W_current': current.W_free, 'W_best': best.W_free,
                      'best_cost': best_cost, 'costs': costs, 'history': history,
                      'timings': dict(ctx.timings), 'search': search,
                      'rng': ctx.rng.bit_generator.state,
                      'elapsed_s': time.perf_counter() - t0,
                      'constraints': ctx.constraints})

    if resume is None:
        finished(0)
    for it in range(first, config.iterations + 1):
        with ctx.timed('targets_s'):
            targets, valid = ctx.targets_from_rollouts(res, goals_per)
        try:
            if config.method == 'pgd':
                with ctx.timed('fits_s'):
                    W_new = _pgd_steps(ctx, current.W_free, targets, valid)
            else:
                W_new = ctx.fit(targets, valid, current.W_free, label=f'round {it} fit')
        except InfeasibleError:
            # the rows grew with the fits' cuts until no field meets them all: the
            # policies found so far are safe, so stop improving and keep the best
            log(f'iteration {it}: the improvement step is infeasible; stopping')
            break
        W, step = ctx.safe_step(current.W_free, W_new, config.damping)
        candidate = initial.with_weights(W)
        cost, res_c, goals_c = ctx.evaluate(candidate)
        history.append({'iteration': it, 'label': config.method, 'mean_cost': cost,
                        'step': step, 'time_s': time.perf_counter() - t0})
        log(f'iteration {it} ({config.method}, step {step:.2f}): mean cost {cost:.3f}')
        current, res, goals_per = candidate, res_c, goals_c
        costs.append(cost)
        if cost < best_cost:
            best, best_cost = candidate, cost
        stop = no_progress(costs, config.convergence_tolerance)
        if not stop and it < config.iterations:
            finished(it)
        if progress:
            progress(it + (config.warm_start == 'eikonal'), f'round {it}: mean cost {cost:.3f}')
        if stop:
            break
    info = {'history': history, 'best_mean_cost': best_cost,
            'initial_mean_cost': history[0]['mean_cost'], 'method': config.method,
            'warm_start': config.warm_start, 'time_s': time.perf_counter() - t0,
            'timings': dict(ctx.timings)}
    if search is not None:
        info['circulation'] = search
    return best, info


def _first_stages(ctx, initial, config, t0, log, progress):
    """Evaluate the initial policy, then the circulation search and the eikonal fit.

    Returns
    -------
    history, costs, search, best, best_cost, current, res, goals_per
    """
    history = []
    best_cost, res, goals_per = ctx.evaluate(initial)
    best = initial
    history.append({'iteration': 0, 'label': 'initial', 'mean_cost': best_cost,
                    'step': 0.0, 'time_s': time.perf_counter() - t0})
    log(f'iteration 0 (initial): mean cost {best_cost:.3f}')
    current = initial
    search = None
    if config.circulation and config.circulation_holes > 0 and basis_has_vortices(initial):
        found, search = circulation_search(ctx, initial, best_cost, log=log)
        if found is not None:
            best, best_cost, res, goals_per = found
            current = best
        history.append({'iteration': 0, 'label': 'circulation', 'mean_cost': best_cost,
                        'step': 1.0, 'time_s': time.perf_counter() - t0})
    if config.warm_start == 'eikonal':
        with ctx.timed('targets_s'):
            targets, valid = ctx.targets_from_optimum()
        W_fit = ctx.fit(targets, valid, current.W_free, label='eikonal fit')
        W, step = ctx.safe_step(current.W_free, W_fit, 1.0)
        candidate = initial.with_weights(W)
        cost, res_c, goals_c = ctx.evaluate(candidate)
        history.append({'iteration': 0, 'label': 'eikonal fit', 'mean_cost': cost,
                        'step': step, 'time_s': time.perf_counter() - t0})
        log(f'iteration 0 (eikonal fit, step {step:.2f}): mean cost {cost:.3f}')
        if progress:
            progress(1, f'eikonal fit: mean cost {cost:.3f}')
        if cost < best_cost:
            best, best_cost, res, goals_per = candidate, cost, res_c, goals_c
            current = candidate
    return history, [best_cost], search, best, best_cost, current, res, goals_per


# ------------------------------------------------------------- circulation search

def basis_has_vortices(policy):
    """Whether a policy's basis holds circulation terms."""
    return policy.basis.n_vortices > 0


def circulation_candidates(config):
    """The vortex weights the search tries per hole, zero excluded, shape (2 S,)."""
    steps = np.arange(1, config.circulation_steps + 1) / config.circulation_steps
    mags = config.circulation_strength * steps
    return np.concatenate([-mags[::-1], mags])


def fixed_column_policy(ctx, template, fixed, cut_rounds=3):
    """The minimum-norm safe policy with some basis columns' weights fixed.

    Per training goal ``g``: ``min ||y_free||^2`` subject to the safety rows with the
    fixed columns moved to the right-hand side, ``A_free y_free >= b - A_fixed gamma``
    (the same unit-norm rows and per-goal margins as the waypoint's QPs, cuts
    included). A fixed weight is the same for every goal (``W[0, col] = gamma``: the
    goal features' constant). Then the dense check; where it falls short of half the
    base margin, its worst point per panel joins the rows and the goals are solved
    again, up to ``cut_rounds`` times.

    Parameters
    ----------
    ctx : _Context
    template : FatasPolicy
        Basis, features and speed law.
    fixed : dict
        Column index (into ``W_free``) -> weight.
    cut_rounds : int

    Returns
    -------
    policy : FatasPolicy or None
        None when the rows are infeasible or the dense check still fails: never an
        unsafe policy.
    cuts : BoundarySample or None
        The dense points added as rows.
    """
    cons = ctx.constraints
    n_cols = len(template.basis)
    cols = np.array(sorted(fixed), dtype=int)
    vals = np.array([fixed[c] for c in cols], dtype=float)
    free = np.setdiff1d(np.arange(n_cols), cols)
    sample = cons.sample
    row_scale = cons.row_scale
    per_panel = ctx.cfg.safety_points_per_panel * ctx.cfg.dense_factor
    cuts = None
    for _ in range(cut_rounds + 1):
        Y = np.zeros((len(ctx.goals), n_cols))
        for j, g in enumerate(ctx.goals):
            A, b = sample.rows(g, cons.base[j] * row_scale)
            try:
                y, _, _ = solve_ldp_daqp(A[:, free], b - A[:, cols] @ vals, confirm=False)
            except InfeasibleError:
                return None, cuts
            Y[j, free] = y
            Y[j, cols] = vals
        W = np.linalg.pinv(ctx.s_goals) @ Y
        margins = ctx.dense(W)
        if margins.min() > 0:
            return template.with_weights(W), cuts
        # as solve_with_cuts: the worst short point of each panel joins the rows
        low = margins.min(axis=0).reshape(-1, per_panel)
        short = np.flatnonzero(low.min(axis=1) < 0.5 * float(cons.base.min()))
        bad = short * per_panel + np.argmin(low[short], axis=1)
        new = ctx.dense_sample.take(bad)
        cuts = new if cuts is None else cuts.extend(new)
        sample = sample.extend(new)
        row_scale = np.concatenate([row_scale, np.full(len(new), 0.5)])
    return None, cuts


def circulation_search(ctx, initial, initial_cost, log=print):
    """Search each hole's vortex weight globally; the best safe policy found.

    Coordinate search, one sweep: holes in order of their vortex centre's distance to
    the waypoint (at most ``circulation_holes`` of them); for each, every weight of
    :func:`circulation_candidates` with the holes already searched kept at their
    chosen weights (:func:`fixed_column_policy`), judged by :meth:`_Context.evaluate`
    (mean rollout cost to the training goals, penalised for starts that fail). A
    candidate replaces the best only when it is safe (dense check passed) and cheaper.

    Parameters
    ----------
    ctx : _Context
    initial : FatasPolicy
        The safe minimum-norm policy (vortex weights left to the QP).
    initial_cost : float
        Its evaluated mean cost.
    log : callable

    Returns
    -------
    found : tuple or None
        ``(policy, cost, rollouts, goals_per_trajectory)`` of the best candidate, or
        None when no candidate beat the initial policy.
    info : dict
        ``tried`` (per candidate: hole, weight, cost or None when infeasible or unsafe),
        ``chosen`` (hole -> weight), ``time_s``.
    """
    t0 = time.perf_counter()
    basis = initial.basis
    k = basis.n_sources
    # the holes' vortices come first; doublet vortices (wall_doublets) are not searched
    holes = basis.vortices[:len(hole_rings(ctx.ws.free_space))]
    order = np.argsort(np.linalg.norm(holes - ctx.waypoint.center, axis=1))
    order = order[:ctx.cfg.circulation_holes]
    fixed = {}
    found = None
    best_cost = initial_cost
    tried = []
    for hole in order:
        col = k + int(hole)
        choice = None
        for gamma in circulation_candidates(ctx.cfg):
            with ctx.timed('circulation_qps_s'):
                policy, cuts = fixed_column_policy(ctx, initial, {**fixed, col: float(gamma)})
            if policy is None:
                tried.append({'hole': int(hole), 'gamma': float(gamma), 'cost': None})
                log(f'circulation: hole {hole} gamma {gamma:+.3f}: no safe field')
                continue
            cost, res, goals_per = ctx.evaluate(policy)
            # (the manifest is strict JSON: a candidate none of whose rollouts converged
            # is recorded without a cost)
            tried.append({'hole': int(hole), 'gamma': float(gamma),
                          'cost': float(cost) if np.isfinite(cost) else None})
            log(f'circulation: hole {hole} gamma {gamma:+.3f}: mean cost {cost:.3f}')
            if cost < best_cost:
                best_cost = cost
                found = (policy, cost, res, goals_per)
                choice = (float(gamma), cuts)
        if choice is not None:
            fixed[col] = choice[0]
            if choice[1] is not None:
                # the improvement fits keep the rows that made the chosen field safe
                ctx.constraints.add_cuts(choice[1])
        # a hole no candidate improved stays free: its weight is left to the QPs
    chosen = {int(c - k): float(v) for c, v in fixed.items()}
    log(f'circulation search: {len(tried)} candidates in {time.perf_counter() - t0:.1f} s, '
        f'mean cost {initial_cost:.3f} -> {best_cost:.3f}')
    return found, {'tried': tried, 'chosen': chosen, 'time_s': time.perf_counter() - t0}


# ---------------------------------------------------------------------------- PGD

def _pgd_steps(ctx, W0, targets, valid):
    """The paper's PGD (Alg. 2-3): ``k`` ADADELTA steps on eq. 25, each projected.

    Mini-batch: the gradient uses the grid points nearest to a window of neighbouring
    boundary starts (the paper's mini-batches of neighbouring boundary points).
    """
    cfg = ctx.cfg
    n_f, n_k = W0.shape
    W = W0.copy()
    # Mini-batch of grid points near a window of consecutive boundary starts.
    nb = len(ctx.starts_boundary)
    first = int(ctx.rng.integers(nb))
    window = ctx.starts_boundary[(first + np.arange(min(cfg.pgd_batch, nb))) % nb]
    dist = np.min(np.linalg.norm(ctx.grid[:, None] - window[None], axis=2), axis=1)
    batch = dist <= np.quantile(dist, 0.5)
    rows = _projection_rows(ctx)
    acc_g = np.zeros_like(W)
    acc_dx = np.zeros_like(W)
    rho, eps = cfg.pgd_rho, cfg.pgd_eps
    # the batch and the targets stay fixed over the steps: each goal's design once
    terms = []
    for j in range(len(ctx.goals)):
        cells = np.flatnonzero(valid[j] & batch)
        if len(cells):
            terms.append((j, *ctx.cell_fit(j, cells, targets), len(cells)))
    for _ in range(cfg.pgd_steps_per_refresh):
        grad = np.zeros_like(W)
        for j, B, c, n_cells in terms:
            y = W.T @ ctx.s_goals[j]
            resid = B @ y - c
            # d/dW ||B W^T s - c||^2 / n = 2 s (B^T r)^T / n  (eq. 23, mean of eq. 25)
            grad += 2.0 * np.outer(ctx.s_goals[j], B.T @ resid) / n_cells
        grad /= len(ctx.goals)
        grad += 2.0 * cfg.ridge * W
        # Alg. 2, with one global rate from all parameters' statistics.
        acc_g = rho * acc_g + (1 - rho) * np.mean(grad ** 2)
        step = -np.sqrt(np.mean(acc_dx) + eps) / np.sqrt(acc_g + eps) * grad
        acc_dx = rho * acc_dx + (1 - rho) * np.mean(step ** 2)
        W = _cyclic_projection(W + step, rows, cfg.pgd_projection_sweeps)
    return W


def _projection_rows(ctx):
    """Safety half-spaces in ``vec(W)``: ``(s_j (x) a_i) . vec(W) >= b_i``."""
    normals, offsets = [], []
    for j, g in enumerate(ctx.goals):
        A, b = ctx.constraints.rows(g, ctx.constraints.margins[j])
        normals.append(np.einsum('f,rk->rfk', ctx.s_goals[j], A).reshape(len(b), -1))
        offsets.append(b)
    return np.concatenate(normals), np.concatenate(offsets)


def _cyclic_projection(W, rows, sweeps):
    """Eq. 26-27: project onto each violated half-space in turn, for a few sweeps.

    This returns a feasible point of the intersection (if the sweeps suffice) but, as
    docs/method.md notes, not the orthogonal projection (Dykstra's method would be).
    """
    normals, offsets = rows
    norms2 = np.sum(normals * normals, axis=1)
    x = W.ravel().copy()
    for _ in range(sweeps):
        slack = normals @ x - offsets
        bad = np.flatnonzero(slack < 0)
        if not len(bad):
            break
        for i in bad[np.argsort(slack[bad])]:
            s = normals[i] @ x - offsets[i]
            if s < 0:
                x -= s / norms2[i] * normals[i]
    return x.reshape(W.shape)
