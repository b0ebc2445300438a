"""Least-distance programmes by Goldfarb and Idnani's dual active-set method (numba).

Solves ``min ||x||^2 / 2  s.t.  G x >= h``, the form every safety QP and every fit of the
trainer is reduced to (:mod:`.qp`), exactly to round-off, warm-started from a working
set. It is the same kind of method as DAQP (the default, ``qp_solver: daqp``), written
here for the trainer's large problems, where DAQP's iterations stream the rows with
loops of their own: on gen-05 (8,764 rows x 4,043 columns, 1,900-3,000 active) a DAQP
iteration costs 60-150 ms. No maintained library offers this method with a warm start
from a working set at BLAS speed: quadprog (the same method) always starts cold, PIQP
and OSQP are interior-point and ADMM methods (docs/performance.md). What differs from
DAQP, and why:

* The products with the active rows and with all rows are BLAS matrix-vector products
  (``np.dot`` in numba calls BLAS), at the memory's speed.
* The primal point is not updated every step: ``x = G_A^T lam`` holds throughout, so it
  is formed once per row added, and a step that drops a row costs two triangular
  solves and a rank-one update of the factor, not a pass over the rows.
* Pricing (which violated row enters) looks at every row only every
  :data:`FULL_PRICING_EVERY` additions and in between at the rows most violated in the
  last full pass; the method is correct with any violated row, and optimality is only
  declared after a full pass.
* A warm start factorises the starting rows' Gram matrix at once (BLAS ``syrk`` and
  LAPACK's pivoted Cholesky ``dpstrf``, which also drops dependent rows) instead of
  adding them one by one; a workspace keeps the factor for the next right-hand side on
  the same rows (the goals of one QP).

The factor is ``U^T U = G_A G_A^T``, ``U`` upper triangular and stored by rows.
Multipliers are returned with DAQP's sign (negative on an active lower bound), so the
two solvers' multipliers start each other.
"""

import numba as nb
import numpy as np
from scipy import linalg

#: Exit flags, DAQP's values for the same outcomes.
OPTIMAL = 1
INFEASIBLE = -1
CYCLING = -2
ITERATION_LIMIT = -4

#: Steps in a row that change nothing (a dropped row whose multiplier was already zero)
#: before the solve is called cycling. Every other step raises the dual objective, so
#: only such steps can repeat a working set.
ZERO_STEPS = 1000

#: Full pricing (every row's slack) once in this many rows added; between, only the
#: :data:`PRICING_POOL` rows most violated at the last full pass are looked at.
FULL_PRICING_EVERY = 10
PRICING_POOL = 256
#: A row whose part orthogonal to the active rows has a squared norm below this times
#: its own is taken as dependent on them (no primal step along it).
DEPENDENT_TOLERANCE = 1e-12
#: Pivots of the starting rows' pivoted Cholesky below this (squared row norms) end the
#: independent part of a warm start.
START_PIVOT_TOLERANCE = 1e-10

# The working set's counters live in one int array (numba mutates it in place): the
# active rows, the slots of Ga in use, the free slots, then the free slots' stack.
Q, NSLOTS, NFREE, FREE = 0, 1, 2, 3


@nb.njit(fastmath=True, cache=True)
def _solve_ut(U, q, v, w):
    """``U[:q, :q]^T w = v`` (forward substitution along the rows of ``U``)."""
    for k in range(q):
        w[k] = v[k]
    for k in range(q):
        w[k] /= U[k, k]
        wk = w[k]
        row = U[k]
        for j in range(k + 1, q):
            w[j] -= wk * row[j]


@nb.njit(fastmath=True, cache=True)
def _solve_u(U, q, w, r):
    """``U[:q, :q] r = w`` (back substitution)."""
    for i in range(q - 1, -1, -1):
        acc = w[i]
        row = U[i]
        for j in range(i + 1, q):
            acc -= row[j] * r[j]
        r[i] = acc / U[i, i]


@nb.njit(fastmath=True, cache=True)
def _drop(U, lam, idx, pos, meta, k):
    """Remove active row ``k`` of ``meta[Q]``.

    Rows and columns of ``U`` after ``k`` move up and left, and the trailing factor
    takes the rank-one update by the removed row of ``U`` beyond its diagonal. The
    row's slot in ``Ga`` is freed; the rows stay where they are (moving them cost more
    than the update).
    """
    q = meta[Q]
    m = q - 1
    u = np.empty(m - k)
    for j in range(k + 1, q):
        u[j - k - 1] = U[k, j]
    for i in range(k):
        for j in range(k, m):
            U[i, j] = U[i, j + 1]
    for i in range(k, m):
        src = U[i + 1]
        dst = U[i]
        a = src[i + 1]
        b = u[i - k]
        rr = np.sqrt(a * a + b * b)
        c = rr / a
        s = b / a
        ci = 1.0 / c
        dst[i] = rr
        for j in range(i + 1, m):
            val = (src[j + 1] + s * u[j - k]) * ci
            dst[j] = val
            u[j - k] = c * u[j - k] - s * val
    meta[FREE + meta[NFREE]] = pos[k]
    meta[NFREE] += 1
    lam[k:m] = lam[k + 1:q]
    idx[k:m] = idx[k + 1:q]
    pos[k:m] = pos[k + 1:q]
    meta[Q] = m


@nb.njit(cache=True)
def _dual_feasible(U, lam, idx, pos, meta, h):
    """Equality solution on the active rows; drops the most negative multiplier until
    none is left."""
    q = meta[Q]
    v = np.empty(max(q, 1))
    w = np.empty(max(q, 1))
    r = np.empty(max(q, 1))
    while q > 0:
        for i in range(q):
            v[i] = h[idx[i]]
        _solve_ut(U, q, v, w)
        _solve_u(U, q, w, r)
        k = -1
        worst = 0.0
        for i in range(q):
            if r[i] < worst:
                worst = r[i]
                k = i
        if k < 0:
            for i in range(q):
                lam[i] = r[i]
            return
        _drop(U, lam, idx, pos, meta, k)
        q = meta[Q]


@nb.njit(cache=True)
def _primal(Ga, lam, pos, meta, x):
    """``x = G_A^T lam`` (stationarity of the least-distance programme)."""
    q = meta[Q]
    if q == 0:
        x[:] = 0.0
        return
    weights = np.zeros(meta[NSLOTS])
    for i in range(q):
        weights[pos[i]] = lam[i]
    x[:] = np.dot(weights, Ga[:meta[NSLOTS]])


@nb.njit(cache=True)
def _iterate(G, h, U, Ga, lam, idx, pos, meta, x, tol, max_iter, refresh, pool):
    """Goldfarb-Idnani iterations from a dual-feasible working set.

    Returns ``(flag, iterations)``; the arguments hold the final working set.
    """
    R, n = G.shape
    q = meta[Q]
    v = np.empty(n + 1)
    w = np.empty(n + 1)
    r = np.empty(n + 1)
    active = np.zeros(R, dtype=np.bool_)
    for i in range(q):
        active[idx[i]] = True
    it = 0
    idle = 0
    cand = np.empty(0, dtype=np.int64)
    since = refresh
    while True:
        _primal(Ga, lam, pos, meta, x)
        p = -1
        smin = -tol
        if since >= refresh:
            s = np.dot(G, x) - h
            since = 0
            for i in range(R):
                if active[i]:
                    s[i] = np.inf
            cand = np.argsort(s)[:pool]
            if len(cand) == 0 or s[cand[0]] >= -tol:
                return OPTIMAL, it
            p = cand[0]
            smin = s[p]
        else:
            for c in cand:
                if not active[c]:
                    sc = np.dot(G[c], x) - h[c]
                    if sc < smin:
                        smin = sc
                        p = c
            if p < 0:
                since = refresh
                continue
        since += 1
        gp = G[p]
        gg = np.dot(gp, gp)
        sp = smin
        lam_p = 0.0
        if q > 0:
            products = np.dot(Ga[:meta[NSLOTS]], gp)
            for i in range(q):
                v[i] = products[pos[i]]
        while True:
            it += 1
            if it > max_iter:
                return ITERATION_LIMIT, it
            # r: the active multipliers' change per unit of lam_p; zz = |z|^2 for the
            # primal direction z = g_p - G_A^T r (never formed: x follows from lam),
            # which is also the factor's next pivot squared, gg - |w|^2: through w it
            # takes one triangular solve's rounding, not two
            _solve_ut(U, q, v, w)
            _solve_u(U, q, w, r)
            zz = gg
            for i in range(q):
                zz -= w[i] * w[i]
            k = -1
            t1 = np.inf
            for i in range(q):
                if r[i] > 0.0:
                    ratio = lam[i] / r[i]
                    if ratio < t1:
                        t1 = ratio
                        k = i
            # n independent rows span the space: a further row is dependent whatever
            # the rounding says (on gen-05, a raised margin that was infeasible filled
            # the active set and rounding let row n + 1 in, past the buffers)
            dependent = q >= n or zz <= DEPENDENT_TOLERANCE * gg
            t2 = np.inf if dependent else -sp / zz
            if k < 0 and dependent:
                # g_p is a non-negative combination of active rows that its slack
                # cannot follow: no x meets them all
                return INFEASIBLE, it
            if t2 <= t1:
                for i in range(q):
                    lam[i] -= t2 * r[i]
                    U[i, q] = w[i]
                U[q, q] = np.sqrt(zz)
                if meta[NFREE] > 0:
                    meta[NFREE] -= 1
                    slot = meta[FREE + meta[NFREE]]
                else:
                    slot = meta[NSLOTS]
                    meta[NSLOTS] += 1
                Ga[slot, :] = gp
                pos[q] = slot
                lam[q] = lam_p + t2
                idx[q] = p
                active[p] = True
                q += 1
                meta[Q] = q
                break
            if t1 > 0.0:
                idle = 0
            else:
                idle += 1
                if idle > ZERO_STEPS:
                    return CYCLING, it
            if not dependent:
                sp += t1 * zz
            for i in range(q):
                lam[i] -= t1 * r[i]
            lam_p += t1
            lam[k] = 0.0
            active[idx[k]] = False
            # the products with the rows that stay are still right
            for i in range(k, q - 1):
                v[i] = v[i + 1]
            _drop(U, lam, idx, pos, meta, k)
            q = meta[Q]


class ActiveSetWorkspace:
    """The working set and factor of the last solve, for the next one on the same rows.

    The same interface as :class:`.qp.DaqpWorkspace`: :meth:`solve` continues from the
    last working set when ``G`` is the object it last solved, and ``model`` is None
    after :meth:`reset` (nothing to continue from).
    """

    def __init__(self):
        self.model = None
        self.G = None

    def solve(self, G, h, dual_start, settings):
        """Solve ``min ||x||^2, G x >= h``.

        Parameters
        ----------
        G : ndarray, shape (R, n)
        h : ndarray, shape (R,)
        dual_start : ndarray, shape (R,) or None
            Multipliers whose non-zero entries are the starting working set (unused
            when continuing).
        settings : dict
            ``primal_tol`` (a row counts as met within it) and ``iter_limit``; other
            keys (DAQP's) are ignored.

        Returns
        -------
        x : ndarray, shape (n,)
            The optimum when ``flag`` is :data:`OPTIMAL` (otherwise the point of the
            last pricing pass).
        flag : int
            :data:`OPTIMAL`, :data:`INFEASIBLE`, :data:`CYCLING` or
            :data:`ITERATION_LIMIT`.
        info : dict
            ``iterations`` and ``lam`` (shape (R,), DAQP's sign).
        warm : bool
            Whether it started from a working set.
        """
        if self.model is not None and self.G is G:
            state = self.model
            _dual_feasible(state['U'], state['lam'], state['idx'], state['pos'],
                           state['meta'], h)
            warm = True
        else:
            state = _start(G, h, dual_start)
            warm = dual_start is not None
        x = np.zeros(G.shape[1])
        flag, iterations = _iterate(G, h, state['U'], state['Ga'], state['lam'],
                                    state['idx'], state['pos'], state['meta'], x,
                                    float(settings.get('primal_tol', 1e-10)),
                                    int(settings.get('iter_limit', 200000)),
                                    FULL_PRICING_EVERY, PRICING_POOL)
        q = state['meta'][Q]
        lam = np.zeros(len(h))
        lam[state['idx'][:q]] = -state['lam'][:q]
        # x needs no pass of its own: an optimal _iterate formed it from the final
        # working set just before its last pricing pass
        self.model, self.G = state, G
        return x, flag, {'iterations': iterations, 'lam': lam}, warm

    def reset(self):
        """Forget the working set."""
        self.model = None
        self.G = None


def _start(G, h, dual_start):
    """A dual-feasible working set from the non-zero entries of ``dual_start``."""
    R, n = G.shape
    size = min(R, n) + 1
    state = {'U': np.zeros((size, size)), 'Ga': np.zeros((size, n)), 'lam': np.zeros(size),
             'idx': np.zeros(size, dtype=np.int64), 'pos': np.zeros(size, dtype=np.int64),
             'meta': np.zeros(FREE + size, dtype=np.int64)}
    if dual_start is None:
        return state
    rows = np.flatnonzero(np.asarray(dual_start)[:R] != 0)
    if not len(rows):
        return state
    A = G[rows]
    factor, piv, rank, _ = linalg.lapack.dpstrf(A @ A.T, lower=0, tol=START_PIVOT_TOLERANCE)
    rank = min(int(rank), size - 1)
    keep = rows[piv[:rank] - 1]
    state['U'][:rank, :rank] = np.triu(factor[:rank, :rank])
    state['Ga'][:rank] = G[keep]
    state['idx'][:rank] = keep
    state['pos'][:rank] = np.arange(rank)
    state['meta'][Q] = state['meta'][NSLOTS] = rank
    _dual_feasible(state['U'], state['lam'], state['idx'], state['pos'], state['meta'], h)
    return state


def solve(G, h, dual_start=None, primal_tol=1e-10, iter_limit=200000):
    """``min ||x||^2 / 2  s.t.  G x >= h`` from scratch or from ``dual_start``.

    Parameters
    ----------
    G : ndarray, shape (R, n)
    h : ndarray, shape (R,)
    dual_start : ndarray, shape (R,), optional
        Multipliers of a related solve; their non-zero entries are the start.
    primal_tol : float
        A row counts as met when ``G x - h >= -primal_tol``.
    iter_limit : int

    Returns
    -------
    x : ndarray, shape (n,)
    flag : int
    info : dict
        ``iterations``; ``lam``, shape (R,), the multipliers with DAQP's sign.
    """
    G = np.ascontiguousarray(G, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    x, flag, info, _ = ActiveSetWorkspace().solve(
        G, h, dual_start, {'primal_tol': primal_tol, 'iter_limit': iter_limit})
    return x, flag, info
