"""The policy QPs: per goal (exact, warm-started) or in lifted, sparse form (OSQP).

Both the initial policy (eq. 13, minimum norm) and the exact improvement step (eq. 20,
constrained least squares) are convex QPs in ``W``. With no more goals than goal
features the problem splits into one small QP per goal in its field weights
``y_j = W^T s(g_j)`` (:func:`solve_per_goal`); each is a least-distance programme
(``min ||y||^2, A y >= b``) or is reduced to one (:func:`solve_lsi`).

Per-goal solvers (``TrainingConfig.qp_solver``):

* ``'daqp'`` (default): DAQP, a dual active-set solver (MIT, C), at tolerances that make
  it exact to ~1e-12 relative (tested against NNLS), warm-started from the multipliers
  of the previous solve of the same goal or of a neighbouring goal. The active set of a
  safety QP is about one row per panel facing away from the goal; from scratch an
  active-set method adds those rows one by one (cost ~ K^3), from a neighbour's set it
  needs a few dozen changes. Measured on one warehouse goal (K = 520, 4,160 rows):
  NNLS 12-17 s, DAQP cold 2.8-5.2 s, DAQP warm 0.23-0.35 s, all within 2e-12.
* ``'goldfarb_idnani'``: the same kind of method, compiled here with numba
  (:mod:`.dual_active_set`): the same optimum, and the same warm starts and fallbacks as
  ``'daqp'`` (the two share every code path here but the solve itself); 2-6 x faster
  per solve on 2,000-panel maps, but not the default yet (docs/performance.md).
* ``'nnls'``: Lawson and Hanson's reduction to one NNLS problem (scipy), exact; the
  reference, and the source of infeasibility certificates.
* ``'osqp'``: ADMM, approximate; also used for the lifted form.

Writing the constraint rows of eq. 12 directly in ``vec(W)`` gives the dense Kronecker
matrix ``s^T (x) a``. The lifted form (more goals than features) instead adds one
vector ``y_j`` per goal tied to ``W`` by ``y_j - W^T s(g_j) = 0``; every safety row and
fit term then touches one ``y_j`` only, and the problem stays block-sparse.
"""

import time
from dataclasses import dataclass

import daqp
import numpy as np
import osqp
from scipy import linalg, sparse
from scipy.optimize import nnls

from ahpf_nav_ros.core import dual_active_set

#: DAQP settings that make its answers exact to round-off on the safety QPs (its
#: default primal tolerance, 1e-6, left them 1e-4 off the optimum).
DAQP_SETTINGS = {'primal_tol': 1e-10, 'dual_tol': 1e-14, 'eps_prox': 0.0,
                 'iter_limit': 200000}
DAQP_OPTIMAL = 1
DAQP_OPTIMAL_INEXACT = 4
DAQP_INFEASIBLE = -1
#: A DAQP answer flagged inexact (an optimum found after cycling, with the rounding level
#: as the tolerance for adding rows, and a row violated by more than ``primal_tol``) is
#: taken when no row is violated by more than this times ``max(1, ||x||)`` (the rows have
#: unit norm). On the stalled fits of gen-11 waypoint 2 such answers violated rows by
#: 1e-9 to 6e-9 (5e-12 of ``||x||``), as NNLS's did; on nearly parallel rows NNLS's
#: violated them by 1e-6 to 4e-5 of their norm, up to 1.0 (``test_core_qp.py``).
INEXACT_TOLERANCE = 1e-9
#: Least ridge of a per-goal fit, relative to ``||B||_F^2`` (see :func:`_fit_exact`).
FIT_RELATIVE_RIDGE = 1e-6
#: The ridge a fit is retried with when DAQP stalls is raised tenfold up to this.
FIT_MAX_RELATIVE_RIDGE = 1e-4


class SolverStalledError(RuntimeError):
    """DAQP neither solved a least-distance programme nor proved it infeasible.

    It cycled or ran out of iterations, which on these QPs means nearly dependent rows
    (:func:`solve_ldp_daqp` with ``fallback=False``).

    Attributes
    ----------
    iterations : int
        The iterations spent.
    """

    def __init__(self, message, iterations=0):
        super().__init__(message)
        self.iterations = iterations


class InfeasibleError(RuntimeError):
    """The safety rows of a QP have no common solution.

    Attributes
    ----------
    certificate : ndarray, shape (R,) or None
        Farkas multipliers ``u >= 0`` with ``G^T u = 0`` and ``h . u > 0``: the rows with
        ``u > 0`` are the constraints that conflict (scaled to sum to one).
    """

    def __init__(self, message, certificate=None):
        super().__init__(message)
        self.certificate = certificate


@dataclass
class GoalBlock:
    """Everything the QP needs about one goal ``g_j``.

    Attributes
    ----------
    features : ndarray, shape (F,)
        ``s(g_j)``, with ``F = K_c + 1``.
    A : ndarray, shape (R, K)
        Safety rows: ``A y_j >= b``.
    b : ndarray, shape (R,)
    B : ndarray, shape (2 P, K), optional
        Fit design: the field at ``P`` fit points is ``u0 + B y_j``.
    c : ndarray, shape (2 P,), optional
        Fit target minus the goal term ``u0``, m/s.
    weight : float
        Weight of this goal's fit term.
    cache : dict, optional
        Kept across solves of the same fit term (cutting rounds, margin resets, a
        larger ridge): its Gram matrix and Cholesky factors (:func:`_fit_exact`).
        A fit term may come as ``cache['gram'] = (weight B^T B, weight B^T c)`` alone,
        with ``B`` and ``c`` None (:func:`fit_gram`): on large maps the nine goals'
        design matrices would not fit in memory, their Gram matrices do.
    """

    features: np.ndarray
    A: np.ndarray
    b: np.ndarray
    B: np.ndarray = None
    c: np.ndarray = None
    weight: float = 1.0
    cache: dict = None

    def has_fit(self):
        """Whether the goal has a fit term (a design matrix or its Gram matrix)."""
        return self.B is not None or (self.cache is not None and 'gram' in self.cache)


def fit_gram(blk):
    """``(weight B^T B, weight B^T c)`` of a goal's fit term, shapes (K, K) and (K,).

    Computed from ``B`` and ``c`` the first time, into ``blk.cache`` when there is one,
    or taken from it.
    """
    cache = blk.cache if blk.cache is not None else {}
    if 'gram' not in cache:
        cache['gram'] = (blk.weight * (blk.B.T @ blk.B), blk.weight * (blk.B.T @ blk.c))
    return cache['gram']


@dataclass
class QpResult:
    """Solution and statistics of one policy QP.

    ``iterations`` counts the solver's own steps: DAQP's active-set iterations, OSQP's
    ADMM iterations; for NNLS, which does not report them, the active rows.
    """

    W_free: np.ndarray
    status: str
    solve_time: float
    setup_time: float
    iterations: int
    n_variables: int
    n_constraints: int
    nnz: int
    worst_row_margin: float
    duals: list = None


def solve_ldp(G, h):
    """Least-distance programme ``min ||x||^2  s.t.  G x >= h``, exactly.

    Lawson and Hanson's reduction to one non-negative least-squares problem
    (``scipy.optimize.nnls``): with ``E = [G^T; h^T]`` and ``f = e_{n+1}``, the NNLS
    residual ``r = E u - f`` gives ``x = -r[:n] / r[n]``; ``r = 0`` means infeasible.
    On the safety QPs here it is ~30x faster than OSQP and active-set exact.

    Parameters
    ----------
    G : ndarray, shape (R, n)
    h : ndarray, shape (R,)

    Returns
    -------
    x : ndarray, shape (n,)
    active : int
        Number of active constraints.
    """
    E = np.vstack([G.T, h[None, :]])
    f = np.zeros(E.shape[0])
    f[-1] = 1.0
    u, _ = nnls(E, f, maxiter=50 * E.shape[1])
    r = E @ u - f
    # r[-1] -> 0 is Farkas' certificate of infeasibility; near it x = -r / r[-1] blows up,
    # so a tiny r[-1] relative to the residual is treated as infeasible too.
    if abs(r[-1]) < 1e-9 * max(1.0, float(np.linalg.norm(r[:-1]))):
        total = float(u.sum())
        raise InfeasibleError('the safety constraints are infeasible',
                              u / total if total > 0 else None)
    return -r[:-1] / r[-1], int(np.count_nonzero(u))


def within_round_off(G, h, x):
    """Whether ``x`` meets the unit rows ``G x >= h`` to :data:`INEXACT_TOLERANCE`.

    Parameters
    ----------
    G : ndarray, shape (R, n)
        Rows of unit norm.
    h : ndarray, shape (R,)
    x : ndarray, shape (n,)

    Returns
    -------
    bool
    """
    worst = float(np.max(h - G @ x)) if len(h) else 0.0
    return worst <= INEXACT_TOLERANCE * max(1.0, float(np.linalg.norm(x)))


class DaqpWorkspace:
    """One DAQP workspace for least-distance programmes that share their rows ``G``.

    ``daqp.solve`` factorises the starting active set from scratch on every call, row
    by row: on gen-00 a goal warm-started from its neighbour's multipliers spent about
    as long on that as on its 100-260 iterations. The goals of a round share their unit
    rows and differ only in ``h``, so the next goal can continue from the last one's
    working set, factorisation included (``daqp.Model``), which is the start the
    neighbour's multipliers would give.
    """

    def __init__(self):
        self.model = None
        self.G = None

    def solve(self, G, h, dual_start, settings):
        """Solve ``min ||x||^2, G x >= h``: from the last working set if ``G`` is the
        rows this workspace holds (the same object), else set up from ``dual_start``.

        Returns
        -------
        x : ndarray, shape (n,)
        flag : int
            DAQP's exit flag.
        info : dict
            DAQP's ``info`` (``iterations``, ``lam``).
        warm : bool
            Whether it started from a working set (the last one, or ``dual_start``).
        """
        warm = dual_start is not None
        if self.model is None or self.G is not G:
            n = G.shape[1]
            self.model = daqp.Model()
            self.model.setup(np.eye(n), np.zeros(n), G, np.full(len(h), 1e30), h,
                             np.zeros(len(h), dtype=np.int32), dual_start=dual_start)
            self.G = G
        else:
            self.model.update(blower=h)
            warm = True
        # every call's own settings (an iteration limit), not the first call's
        self.model.settings = dict(settings)
        x, _, flag, info = self.model.solve()
        return x, flag, info, warm

    def reset(self):
        """Forget the working set (after a solve that did not end optimal)."""
        self.model = None
        self.G = None


#: The exact active-set solvers and the workspace each keeps between the goals of a QP
#: (:mod:`.dual_active_set` takes and gives DAQP's flags and multipliers, and shares
#: every code path here but the solve).
ACTIVE_SET_WORKSPACES = {'daqp': DaqpWorkspace,
                         'goldfarb_idnani': dual_active_set.ActiveSetWorkspace}
ACTIVE_SET_SOLVERS = tuple(ACTIVE_SET_WORKSPACES)


def solve_ldp_daqp(G, h, dual_start=None, confirm=True, fallback=True, iter_limit=None,
                   retry_cold=True, accept_inexact=True, workspace=None, engine='daqp'):
    """``min ||x||^2  s.t.  G x >= h`` with DAQP, optionally warm-started.

    Parameters
    ----------
    G : ndarray, shape (R, n)
    h : ndarray, shape (R,)
    dual_start : ndarray, shape (R,), optional
        Multipliers of a related solve (same rows, or its first rows; missing ones are
        taken as inactive). Only their signs matter: they pick the starting active set.
    confirm : bool
        When DAQP finds the rows infeasible, have NNLS confirm it and give the
        certificate (costly on large maps); otherwise raise at once, without one.
    fallback : bool
        When DAQP cycles or runs out of iterations, solve with NNLS (exact, but minutes
        on a 1,000-column map); otherwise raise :class:`SolverStalledError`.
    iter_limit : int, optional
        DAQP's iteration limit (default that of :data:`DAQP_SETTINGS`).
    retry_cold : bool
        When DAQP stalls from ``dual_start``, try again from scratch before giving up
        (a caller with a better next step, such as a larger ridge, says no).
    accept_inexact : bool
        Take an answer DAQP flags inexact if it meets the rows to round-off
        (:func:`within_round_off`) instead of counting it as a stall. A caller that reads
        a stall as the edge of feasibility says no.
    workspace : DaqpWorkspace, optional
        The first attempt runs in it (from its last working set when it holds these
        rows, ``G`` the same object; ``dual_start`` then goes unused), and it is left
        holding this solve, or reset if the attempt did not end optimal. What follows
        a first attempt that did not (a retry from scratch, NNLS) is as without it.
        With ``engine='goldfarb_idnani'`` it is a
        :class:`.dual_active_set.ActiveSetWorkspace`.
    engine : str
        ``'daqp'``, or ``'goldfarb_idnani'`` (:mod:`.dual_active_set`; its flags are
        DAQP's, and it never ends inexact).

    Returns
    -------
    x : ndarray, shape (n,)
    duals : ndarray, shape (R,)
        Multipliers, for the next warm start.
    iterations : int

    Raises
    ------
    InfeasibleError
        With the NNLS certificate, if the rows have no common solution.
    SolverStalledError
        With ``fallback=False``, if DAQP neither solved nor refuted the rows.
    """
    n = G.shape[1]
    G = np.ascontiguousarray(G, dtype=float)
    h = np.ascontiguousarray(h, dtype=float)
    kwargs = dict(DAQP_SETTINGS)
    if iter_limit is not None:
        kwargs['iter_limit'] = int(iter_limit)
    if dual_start is not None:
        start = np.zeros(len(h))
        k = min(len(h), len(dual_start))
        start[:k] = dual_start[:k]
        kwargs['dual_start'] = start
    iterations = 0
    while True:
        warm = 'dual_start' in kwargs
        if workspace is not None:
            settings = {k: v for k, v in kwargs.items() if k != 'dual_start'}
            x, flag, info, warm = workspace.solve(G, h, kwargs.get('dual_start'), settings)
        elif engine == 'goldfarb_idnani':
            x, flag, info = dual_active_set.solve(
                G, h, kwargs.get('dual_start'), kwargs['primal_tol'], kwargs['iter_limit'])
        else:
            x, _, flag, info = daqp.solve(np.eye(n), np.zeros(n), G, np.full(len(h), 1e30),
                                          h, np.zeros(len(h), dtype=np.int32), **kwargs)
        iterations += int(info['iterations'])
        if flag == DAQP_OPTIMAL_INEXACT and accept_inexact and within_round_off(G, h, x):
            flag = DAQP_OPTIMAL
        if flag == DAQP_OPTIMAL:
            # only then: DAQP 0.11 leaves ``lam`` unwritten (np.empty) when it fails, so
            # a start taken from a failed solve would be whatever memory held
            return np.asarray(x, dtype=float), np.asarray(info['lam'], dtype=float), \
                iterations
        if workspace is not None:
            # its working set is no start for the next goal; the rest goes as without it
            workspace.reset()
            workspace = None
        if not warm or not retry_cold or (flag == DAQP_INFEASIBLE and not confirm):
            break
        # a warm start DAQP could not continue from: start again from scratch (an
        # unconfirmed 'infeasible' is taken as it is: callers then lower a margin)
        kwargs.pop('dual_start', None)
    if flag == DAQP_INFEASIBLE and not confirm:
        raise InfeasibleError('the safety constraints are infeasible')
    if flag != DAQP_INFEASIBLE and not fallback:
        raise SolverStalledError(f'DAQP stopped with flag {flag} after {iterations} '
                                 'iterations', iterations)
    # Cycling, out of iterations, or infeasible: the exact method decides, and gives the
    # certificate when there is no solution.
    x, _ = solve_ldp(G, h)
    return x, np.zeros(len(h)), iterations


def solve_lsi(B, c, ridge, G, h, solver='nnls', dual_start=None, confirm=True, info=None):
    """Constrained least squares ``min ||B x - c||^2 + ridge ||x||^2  s.t.  G x >= h``.

    Reduced to a least-distance programme (Lawson and Hanson): with
    ``B^T B + ridge I = R^T R`` and ``d = R^{-T} B^T c``, ``z = R x - d`` turns the
    objective into ``||z||^2`` and the rows into ``G R^{-1} z >= h - G R^{-1} d``.

    Parameters
    ----------
    B : ndarray, shape (P, n)
    c : ndarray, shape (P,)
    ridge : float
        Must make ``B^T B + ridge I`` positive definite.
    G : ndarray, shape (R, n)
    h : ndarray, shape (R,)
    solver : str
        ``'nnls'`` or ``'daqp'`` for the least-distance programme.
    dual_start : ndarray, shape (R,), optional
        DAQP warm start (the rows keep their meaning under the change of variables).
    confirm : bool
        See :func:`solve_ldp_daqp`.
    info : dict, optional
        ``'daqp'``: receives ``iterations``, DAQP's active-set iterations.

    Returns
    -------
    x : ndarray, shape (n,)
    active : int or ndarray
        Active rows (``'nnls'``) or the multipliers (``'daqp'``, shape (R,)).
    """
    return solve_lsi_gram(B.T @ B, B.T @ c, ridge, G, h, solver=solver,
                          dual_start=dual_start, confirm=confirm, info=info)


def solve_lsi_gram(gram, rhs, ridge, G, h, solver='nnls', dual_start=None, confirm=True,
                   info=None, fallback=True, factors=None, retry_cold=True):
    """:func:`solve_lsi` given ``B^T B`` and ``B^T c`` instead of ``B`` and ``c``.

    Parameters
    ----------
    gram : ndarray, shape (n, n)
        ``B^T B``.
    rhs : ndarray, shape (n,)
        ``B^T c``.
    fallback, retry_cold : bool
        ``'daqp'``: see :func:`solve_ldp_daqp`.
    factors : dict, optional
        ``ridge -> (R, d)``, filled and reused: the Cholesky factor and the shifted
        target of earlier solves with the same Gram matrix.
    ridge, G, h, solver, dual_start, confirm, info
        As in :func:`solve_lsi`.

    Returns
    -------
    x : ndarray, shape (n,)
    active : int or ndarray
    """
    if factors is not None and ridge in factors:
        R, d = factors[ridge]
    else:
        R = linalg.cholesky(gram + ridge * np.eye(len(gram)), lower=False)
        d = linalg.solve_triangular(R, rhs, trans='T')
        if factors is not None:
            factors[ridge] = (R, d)
    G_z = linalg.solve_triangular(R, G.T, trans='T').T
    # unit rows again after the change of variables (same feasible set, better
    # conditioned active-set steps)
    scale = np.maximum(np.linalg.norm(G_z, axis=1), 1e-300)
    G_z /= scale[:, None]
    h = h / scale
    if solver in ACTIVE_SET_SOLVERS:
        z, duals, iterations = solve_ldp_daqp(G_z, h - G_z @ d, dual_start, confirm,
                                              fallback=fallback, retry_cold=retry_cold,
                                              engine=solver)
        if info is not None:
            info['iterations'] = iterations
        return linalg.solve_triangular(R, z + d), duals
    z, active = solve_ldp(G_z, h - G_z @ d)
    return linalg.solve_triangular(R, z + d), active


def _fit_exact(blk, ridge, solver, dual_start, confirm):
    """One goal's constrained fit; returns ``(y, duals or None, iterations)``.

    The fit is solved on the rows transformed by ``R^{-1}`` (``R^T R = B^T B + ridge
    I``), so the ridge is at least :data:`FIT_RELATIVE_RIDGE` ``||B||_F^2``: ``B`` grows
    with the map (its entries carry ``r^2``), and where few grid cells have a target, or
    basis columns are nearly collinear on the grid (wall doublets beside their sources),
    ``B^T B`` is nearly singular (cond 2e9 on gen-06 waypoint 1, 436 cells for 504
    columns; numerically singular on gen-07 waypoint 1, 6,500 cells for 1,676 columns).
    There, with the absolute ridge alone, DAQP took 1,000-7,500 iterations per goal (134 s
    for nine goals), called rows infeasible that the minimum-norm QP had just met, and
    returned a field 20 m/s short of them. At ``1e-8`` it cycled on gen-07 (the NNLS
    fallback then took tens of minutes per goal) or needed 6,400 iterations (104 s); at
    ``1e-6`` it solved every goal in about 2,200 (13-17 s), the fit's residual 0.7 %
    above. If DAQP still stalls, the ridge is raised tenfold (up to
    :data:`FIT_MAX_RELATIVE_RIDGE`) before NNLS decides.

    A stalled attempt is not repeated at the same ridge (the next one starts from
    scratch), and the goals of one fit share how far the ridge had to go
    (``cache['escalation']``, one dict for all of them, set by the caller): the
    ill-conditioning is the grid's and the basis', so on gen-11
    waypoint 2 every goal of a fit stalled at every ridge, warm and cold (six DAQP runs
    of 15-32 s each, then NNLS in about 10 s, per goal: 1,618 s for the waypoint
    against 58-97 s for its neighbours). Now the first such goal makes three attempts
    and the later ones one, at the largest ridge, before NNLS. Those stalls were answers
    DAQP flags inexact (exit flag 4) that met the rows to 6e-9 (5e-12 of ``||z||``), as
    NNLS's answers did, with the same objective to seven digits: such an answer is now
    taken at the ridge it was found at (:func:`within_round_off`), so the ridge only rises
    for cycling and the iteration limit.
    """
    # B (twice the target cells by K) is far larger than its Gram matrix, and the same
    # fit term is solved again after cuts and margin resets: the Gram matrix and the
    # factors are computed once per term
    cache = blk.cache if blk.cache is not None else {}
    gram, rhs = fit_gram(blk)
    factors = cache.setdefault('factors', {})
    scale = float(np.trace(gram))
    escalation = cache.setdefault('escalation', {})
    # tenfold steps above the least relative ridge, as far as earlier goals needed
    steps = escalation.get('steps', 0) if solver in ACTIVE_SET_SOLVERS else 0
    least = max(ridge, 1e-12, FIT_RELATIVE_RIDGE * scale)
    info = {'iterations': 0}
    stalled = 0
    while True:
        ridge = least * 10.0 ** steps
        last = (solver not in ACTIVE_SET_SOLVERS
                or ridge >= FIT_MAX_RELATIVE_RIDGE * scale * (1 - 1e-9))
        try:
            y, extra = solve_lsi_gram(gram, rhs, ridge, blk.A, blk.b, solver=solver,
                                      dual_start=dual_start, confirm=confirm, info=info,
                                      fallback=last, factors=factors,
                                      retry_cold=False)
            break
        except SolverStalledError as exc:
            stalled += exc.iterations
            steps += 1
            # the start may be what stalled: the larger ridge starts from scratch
            dual_start = None
    if solver in ACTIVE_SET_SOLVERS:
        # steps started at the shared count and only grew
        escalation['steps'] = steps
        return y, extra, stalled + info['iterations']
    return y, None, extra


def _solve_block_exact(blk, ridge, min_norm, solver='nnls', dual_start=None, confirm=True,
                       fallback=True, workspace=None, iter_limit=None):
    """One goal's QP exactly; returns ``(QpResult, duals or None)``.

    ``fallback``: see :func:`solve_ldp_daqp` (minimum-norm QPs; a stalled fit is retried
    with a larger ridge instead, :func:`_fit_exact`). Without it the caller reads a stall
    as the edge of feasibility: an answer DAQP flags inexact counts as one too, and a
    stall from ``dual_start`` is not tried again from scratch (on the depot's waypoint 6
    both goals that cycled warm cycled again cold: 1,204 and 1,350 s more for the same
    verdict). ``workspace`` and ``iter_limit``: see :func:`solve_ldp_daqp` (minimum-norm
    QPs only).
    """
    t0 = time.perf_counter()
    duals = None
    if min_norm or not blk.has_fit():
        if solver in ACTIVE_SET_SOLVERS:
            y, duals, iterations = solve_ldp_daqp(blk.A, blk.b, dual_start, confirm,
                                                  fallback=fallback, accept_inexact=fallback,
                                                  retry_cold=fallback, workspace=workspace,
                                                  engine=solver, iter_limit=iter_limit)
        else:
            y, iterations = solve_ldp(blk.A, blk.b)
    else:
        y, duals, iterations = _fit_exact(blk, ridge, solver, dual_start, confirm)
    elapsed = time.perf_counter() - t0
    margin = float(np.min(blk.A @ y - blk.b))
    return QpResult(y[None, :], 'solved', elapsed, 0.0, iterations, len(y), len(blk.b),
                    int(blk.A.size), margin), duals


def solve_per_goal(blocks, features, ridge=0.0, min_norm=True, warm_start=None,
                   solver='daqp', duals=None, confirm=True, memo=None, keys=None,
                   stop_at_first=False, stalled_is_infeasible=False, on_goal=None,
                   order=None, iter_limit=None, **kwargs):
    """Solve the policy QP goal by goal, then ``W = pinv(S) Y``.

    With no more goals than features (``M <= F``) and ``S`` of full row rank, every
    ``W`` with ``S W = Y`` reproduces the per-goal fields exactly at the goals, so the
    problem splits into ``M`` small QPs in ``y_j`` (minimising ``||y_j||^2`` or the
    goal's fit) and the minimum-norm ``W`` through them. This is 5-10x faster than the
    lifted problem; between the goals the field is the RBF interpolation, which the
    dense check verifies.

    Parameters
    ----------
    blocks : list of GoalBlock
        One per goal, ``M <= F``.
    features : ndarray, shape (M, F)
        ``s(g_j)`` stacked.
    ridge, min_norm, warm_start
        As in :func:`solve_policy_qp`; ``warm_start`` is ``W`` (F, K) (OSQP only).
    solver : str
        ``'daqp'`` or ``'nnls'`` (exact, :func:`solve_ldp` / :func:`solve_lsi`) or
        ``'osqp'``.
    duals : list of ndarray, optional
        ``'daqp'``: per goal, multipliers of an earlier solve (None entries: start from
        the previous goal's, which usually shares most of the active set).
    confirm : bool
        ``'daqp'``: have NNLS confirm an infeasibility (and certify it).
    memo : dict, optional
        Per goal index ``(key, y, duals)`` of an earlier solve, updated here; a goal
        whose ``keys[j]`` matches is not solved again (a round that lowered one goal's
        margin re-solves that goal only).
    keys : list, optional
        Per goal, what its QP depends on (with ``memo``).
    stop_at_first : bool
        Raise at the first infeasible goal instead of trying every goal (a caller that
        will lower every margin anyway needs no more; each infeasible verdict costs
        about a full solve).
    stalled_is_infeasible : bool
        ``'daqp'``, minimum norm: a goal on which DAQP stalls (cycles, runs out of
        iterations, or ends inexact) counts as infeasible (``stalled`` set on the
        error) instead of going to NNLS. For a caller that lowers the margin then: such
        a goal is at the edge of feasibility, where the minimum-norm field is huge.
    on_goal : callable, optional
        ``'daqp'`` / ``'nnls'``: ``on_goal(j, outcome, seconds, iterations)`` after each
        goal solved here (not one taken from ``memo``), with ``outcome`` ``'solved'``,
        ``'infeasible'`` or ``'stalled'``, the goal's wall time in seconds and its
        solver iterations (None unless solved). For progress reports on large maps,
        where one goal can take many minutes.
    order : sequence of int, optional
        The goals' indices in the order they are solved (default ``0 .. M-1``). With
        ``stop_at_first``, a caller that expects some goal to fail puts it first: the
        goals solved before a failure are solved for nothing when the caller then
        changes every goal's rows.
    iter_limit : int, optional
        ``'daqp'`` / ``'goldfarb_idnani'``, minimum norm: the active-set iterations a
        goal may take (default that of :data:`DAQP_SETTINGS`); a goal that reaches it
        has stalled (with ``stalled_is_infeasible``: counts as infeasible).
    **kwargs
        Passed to :func:`solve_policy_qp`.

    Returns
    -------
    QpResult
        ``duals`` holds the per-goal multipliers (``'daqp'``).

    Raises
    ------
    InfeasibleError
        If some goals' rows have no solution; ``goals`` lists their indices (every goal
        is tried unless ``stop_at_first``), ``goal`` the first, ``duals`` the multipliers
        of the goals solved so far (warm starts for a retry).
    """
    rows = [None] * len(blocks)
    failed = []
    first_error = None
    totals = {'solve_time': 0.0, 'setup_time': 0.0, 'iterations': 0, 'n_variables': 0,
              'n_constraints': 0, 'nnz': 0}
    worst = np.inf
    statuses = set()
    new_duals = {}
    last = None          # the multipliers of the goal handled just before
    # Every goal after the first continues in the DAQP workspace of the goal solved just
    # before it (that goal's final working set, factorisation included), also when it
    # has multipliers of its own from an earlier round: DAQP sets up a start row by
    # row, which on 2,400-panel maps cost 60-100 s per goal, more than the iterations
    # it saved (gen-10 waypoint 8's second QP: 605-655 iterations and 73-103 s per goal
    # from their own multipliers, 98-215 iterations and 8-16 s chained;
    # docs/performance.md). Only the first goal, and one after a failure or a memo
    # hit, starts from its own multipliers (or its neighbour's).
    workspace = ACTIVE_SET_WORKSPACES[solver]() if min_norm and \
        solver in ACTIVE_SET_WORKSPACES else None
    chained = False
    for j in (range(len(blocks)) if order is None else order):
        blk = blocks[j]
        if solver == 'nnls' or solver in ACTIVE_SET_SOLVERS:
            if memo is not None and keys is not None and j in memo and memo[j][0] == keys[j]:
                _, rows[j], last = memo[j]
                new_duals[j] = last
                statuses.add('solved')      # the memo holds solved goals only
                chained = False
                continue
            start = duals[j] if duals is not None and j < len(duals) else None
            if start is None:
                start = last
            if workspace is not None and not chained:
                workspace.reset()
            t_goal = time.perf_counter()
            try:
                try:
                    res, dual = _solve_block_exact(blk, ridge, min_norm, solver, start,
                                                   confirm, fallback=not stalled_is_infeasible,
                                                   workspace=workspace, iter_limit=iter_limit)
                except SolverStalledError as stalled:
                    exc = InfeasibleError(f'goal {j}: {stalled}')
                    exc.stalled = True
                    raise exc from None
            except InfeasibleError as exc:
                if on_goal is not None:
                    on_goal(j, 'stalled' if getattr(exc, 'stalled', False) else 'infeasible',
                            time.perf_counter() - t_goal, None)
                failed.append(j)
                first_error = first_error or exc
                new_duals[j] = last = start
                chained = False
                if stop_at_first:
                    break
                continue
            new_duals[j] = last = dual
            # NNLS's answer (zero multipliers) leaves the workspace reset
            chained = workspace is not None and workspace.model is not None
            if on_goal is not None:
                on_goal(j, 'solved', time.perf_counter() - t_goal, int(res.iterations))
            if memo is not None and keys is not None:
                memo[j] = (keys[j], res.W_free[0], dual)
        else:
            single = GoalBlock(np.ones(1), blk.A, blk.b, blk.B, blk.c, blk.weight, blk.cache)
            y0 = None if warm_start is None else (warm_start.T @ features[j])[None, :]
            res = solve_policy_qp([single], ridge=ridge, min_norm=min_norm, warm_start=y0,
                                  **kwargs)
        rows[j] = res.W_free[0]
        statuses.add(res.status)
        worst = min(worst, res.worst_row_margin)
        for key in totals:
            totals[key] += getattr(res, key)
    # per goal up to the last one handled (None: not tried, start from a neighbour's)
    new_duals = [new_duals.get(j) for j in range(max(new_duals, default=-1) + 1)]
    if failed:
        first_error.goal = failed[0]
        first_error.goals = failed
        first_error.duals = new_duals
        raise first_error
    W_free = np.linalg.pinv(features) @ np.array(rows)
    worst = min(float(np.min(blk.A @ (W_free.T @ s) - blk.b))
                for blk, s in zip(blocks, features))
    result = QpResult(W_free, '/'.join(sorted(statuses)), totals['solve_time'],
                      totals['setup_time'], totals['iterations'], totals['n_variables'],
                      totals['n_constraints'], totals['nnz'], worst)
    result.duals = new_duals if solver in ACTIVE_SET_SOLVERS else None
    return result


def solve_policy_qp(blocks, ridge=0.0, min_norm=True, warm_start=None, eps=1e-5,
                    max_iter=20000, time_limit=0.0, rho=1.0):
    """Solve for the trainable block ``W[:, 1:]`` of a FATAS policy.

    Minimises ``||W||^2`` (``min_norm=True``, eq. 13) or
    ``sum_j weight_j ||B_j y_j - c_j||^2 + ridge ||W||^2`` (eq. 20), subject to
    ``A_j y_j >= b_j`` and ``y_j = W^T s(g_j)`` for every block.

    Parameters
    ----------
    blocks : list of GoalBlock
    ridge : float
        Ridge weight on ``W`` (fit mode).
    min_norm : bool
        Minimum-norm objective instead of the fit.
    warm_start : ndarray, shape (F, K), optional
    eps : float
        OSQP absolute and relative tolerance.
    max_iter : int
    time_limit : float
        OSQP time limit, s (0 = none).
    rho : float
        Initial ADMM step; 1 converged 5-10x faster than OSQP's 0.1 on these rows.

    Returns
    -------
    QpResult
    """
    n_f = len(blocks[0].features)
    n_k = blocks[0].A.shape[1]
    n_g = len(blocks)
    n_w = n_f * n_k
    n_x = n_w + n_g * n_k
    t0 = time.perf_counter()

    # Objective. W is stored row-major: x[f * K + k] = W[f, k].
    diag_w = 2.0 if min_norm else 2.0 * ridge
    p_blocks = [sparse.identity(n_w, format='csc') * diag_w]
    q = np.zeros(n_x)
    for j, blk in enumerate(blocks):
        if min_norm or not blk.has_fit():
            p_blocks.append(sparse.csc_matrix((n_k, n_k)))
            continue
        gram, rhs = fit_gram(blk)
        p_blocks.append(sparse.csc_matrix(2.0 * gram))
        q[n_w + j * n_k:n_w + (j + 1) * n_k] = -2.0 * rhs
    P = sparse.triu(sparse.block_diag(p_blocks, format='csc'), format='csc')

    # Lifting rows: y_j[k] - sum_f s_j[f] W[f, k] = 0.
    eye_k = sparse.identity(n_k, format='csr')
    feats = np.stack([blk.features for blk in blocks])
    lift_w = sparse.kron(sparse.csr_matrix(-feats), eye_k, format='csr')
    lift_y = sparse.identity(n_g * n_k, format='csr')
    lift = sparse.hstack([lift_w, lift_y], format='csr')
    rows = sparse.block_diag([sparse.csr_matrix(blk.A) for blk in blocks], format='csr')
    safety = sparse.hstack([sparse.csr_matrix((rows.shape[0], n_w)), rows], format='csr')
    A = sparse.vstack([lift, safety], format='csc')
    lower = np.concatenate([np.zeros(n_g * n_k)] + [blk.b for blk in blocks])
    upper = np.concatenate([np.zeros(n_g * n_k), np.full(rows.shape[0], np.inf)])

    solver = osqp.OSQP()
    settings = dict(verbose=False, eps_abs=eps, eps_rel=eps, max_iter=max_iter,
                    polishing=True, rho=rho)
    if time_limit > 0:
        settings['time_limit'] = time_limit
    solver.setup(P, q, A, lower, upper, **settings)
    if warm_start is not None:
        y0 = feats @ warm_start
        solver.warm_start(x=np.concatenate([warm_start.ravel(), y0.ravel()]))
    setup_time = time.perf_counter() - t0
    res = solver.solve()
    solve_time = time.perf_counter() - t0 - setup_time
    status = res.info.status
    if res.x is None or not np.all(np.isfinite(res.x)):
        raise RuntimeError(f'OSQP failed on the policy QP: {status}')
    W_free = res.x[:n_w].reshape(n_f, n_k)
    worst = min(float(np.min(blk.A @ (W_free.T @ blk.features) - blk.b)) for blk in blocks)
    return QpResult(W_free, status, solve_time, setup_time, int(res.info.iter), n_x,
                    A.shape[0], int(P.nnz + A.nnz), worst)
