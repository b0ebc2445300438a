"""Trainer settings: every knob with its documented default.

A workspace file's ``training:`` mapping overrides these by name; unknown keys and
wrong types are rejected with a :class:`~ahpf_nav_ros.core.errors.WorkspaceError`.
"""

from dataclasses import asdict, dataclass, fields

from ahpf_nav_ros.core.errors import WorkspaceError


@dataclass(frozen=True)
class TrainingConfig:
    """Settings of the basis, the safe initial policy and the optimiser.

    Attributes
    ----------
    basis_kind : str
        ``'panel'`` (uniform line sources, default) or ``'point'`` (point sources).
    panel_length : float
        Target boundary panel length ``h`` in metres.
    panel_offset : float
        Outward offset of each source copy, as a fraction of ``h`` (less where the
        obstacle is thin, see :func:`.basis.adaptive_panels`; panels there are shortened
        to ``offset / panel_offset``). Deep sources give smooth fields that can follow
        the flow through a building: on generated floor plans the best worst inward
        speed a linear programme reached for one goal rose from 0.0009 m/s at 0.4 to
        0.040 m/s at 0.8 (docs/defaults.md).
    panel_end_trim : float
        How much each source copy is shortened at both ends, as a fraction of the
        offset. 0: sources meet at panel junctions; trimmed sources left the junctions
        uncontrolled and made the office map's rows infeasible at any margin (sources
        too near the free space at corners are pulled in by the adaptive offsets).
    source_layers : int
        Source copies behind each panel: 1, or 2 for a second copy at half the offset.
        A single layer cannot make the field differ much between the two faces of a thin
        wall; two layers at different depths can (their difference acts as a dipole
        layer). See docs/defaults.md, "Where the basis, not the map, caps the margin".
    wall_doublets : bool
        Add doublet panels along the sources of thin obstacles (walls between rooms,
        pillars, racks: free space again within 2 m behind the panel), as point vortices
        at the source panels' starts (:func:`.basis.doublet_centres`). Sources alone
        feed both faces of a thin wall alike; on gen-16 and gen-19, whose rooms lie
        doors apart behind thin walls, no margin was feasible without them
        (docs/defaults.md). False gives the paper's sources-only basis.
    circulation : bool
        Add one point vortex per hole of the free space to the basis (centre: the hole's
        pole of inaccessibility), after the panel sources. Source panels carry no
        circulation, so without them the field cannot change which side of a hole a
        route takes (docs/method.md, "Circulation around holes"). Off by default: on
        the paper map the trained fields already take the gap without it (cost/V*
        mean 1.150 -> 1.146), on pillars it lowered the worst transition from 2.04 to
        1.57 x V*, on small-00 raised it from 1.24 to 1.27, at 1.2-2x the training time.
    circulation_holes : int
        Holes whose vortex weight the route-aware search tries, nearest to the
        waypoint first (0: no search; the vortex weights are then left to the QPs).
        Each hole costs ``2 * circulation_steps`` QP solves and rollout evaluations.
    circulation_strength : float
        Largest vortex weight ``|gamma|`` the search tries, 1 (the weight of
        ``grad theta``; ``gamma r^2 / d`` is the swirl speed at distance ``d`` from the
        vortex, m/s).
    circulation_steps : int
        Candidate weights per sign: ``gamma = +-strength * i / steps``, ``i = 1..steps``.
    goal_features : str
        ``'bilinear'`` (hat functions on the feature grid, exact for weights linear in
        the goal: the safety rows move linearly with it, so fields between the training
        goals stay safe) or ``'rbf'`` (the paper's Gaussian RBFs, see :mod:`.policy`).
    rbf_grid : int
        Feature centres per axis over each waypoint region (``rbf_grid**2`` in all).
    rbf_overlap : float
        Value ``c`` at which two neighbouring RBFs overlap at their midpoint.
    safety_points_per_panel : int
        Constraint points per panel, including points near both panel ends. Four, with
        the cutting planes adding what the dense check finds: eight near-parallel rows
        per panel made the problems ill-conditioned (solution norms 100x larger) and
        twice as slow without making them safer.
    safety_end_inset : float
        Distance of the first and last constraint point from the panel's ends, as a
        fraction of its length; 0 puts points on the vertices themselves, where the
        field of offset sources is smooth and the largest dips between points were.
    safety_margin : float
        Required inward speed ``n . u`` at constraint points, m/s.
    margin_backoff : int
        How often the margin may be halved when some training goal's safety rows are
        infeasible; all goals of the region are halved together (only ``n . u > 0`` is
        required; the margin is a buffer).
    refine_rounds : int
        How often a waypoint whose safety failed is retried with its panels halved (in
        length and offset) near the points where it failed, or, when the dense check
        failed for a goal between the training goals, with one more goal per axis
        (``rbf_grid + 1`` for that waypoint).
    refine_radius : float
        Radius around those points within which panels are refined, m.
    dense_factor : int
        Dense safety check: boundary points per constraint point.
    dense_goal_grid : int
        Dense safety check: goals per axis over each region (at least
        ``2 * rbf_grid - 1``, so the goals half-way between training goals are in it).
    qp_solver : str
        Per-goal QP solver: ``'daqp'`` (dual active set, warm-started, exact to
        round-off; default), ``'goldfarb_idnani'`` (the same kind of method, compiled
        here; the same optimum, faster on large maps), ``'nnls'`` (Lawson-Hanson
        least-distance programme, exact, the reference) or ``'osqp'`` (approximate). See
        :mod:`.qp`.
    cutting_plane_rounds : int
        How often the initial QP is re-solved with the dense check's violations added.
    ridge : float
        Ridge weight on ``W`` in the constrained fits (the basis is nearly collinear);
        per goal at least ``1e-6 ||B||_F^2`` (:data:`.qp.FIT_RELATIVE_RIDGE`), so fits
        on few target cells stay well conditioned (:func:`.qp._fit_exact`).
    rollout_max_time : float
        Simulated time after which a rollout counts as timed out, s.
    rollout_max_step : float
        Largest distance a rollout moves in one step, m.
    rollout_atol : float
        Local error tolerance of a rollout step on the position, m.
    rollout_rtol : float
        Local error tolerance of a rollout step on the accumulated cost (relative).
    rollout_max_steps : int
        Steps after which a rollout counts as timed out.
    record_spacing : float
        Spacing of the cost-to-go samples recorded along policy-evaluation rollouts, m
        (interpolated within the adaptive steps).
    record_dt : float
        ... and their largest spacing in time, s.
    rollout_tolerance : float
        Distance to the goal at which a rollout stops and the exact tail is added, m.
    speed_law : str
        ``'optimal'`` (``u``'s direction at the speed the cost prefers,
        ``sqrt(alpha / beta) r``) or ``'paper'`` (the field ``u`` of eq. 5 itself);
        recorded in the policy files and used by training, evaluation and the nodes
        alike. Both fly the same streamlines, so safety and convergence do not depend on
        it; the cost does (docs/defaults.md, "The speed law").
    method : str
        Policy improvement: ``'qp'`` (exact constrained least squares), ``'pgd'`` (the
        paper's projected gradient descent) or ``'initial'`` (no optimisation).
    warm_start : str
        ``'min_norm'`` (policy iteration from the initial policy, default) or
        ``'eikonal'`` (first fit the optimal field ``-grad V*/(2 beta)``). Measured with
        benchmarks/bench_optimiser.py on the paper map the two end at the same cost
        (cost/V* into each waypoint 1.19/2.71/2.54/1.32 vs 1.18/2.75/2.50/1.31) and
        min_norm trains ~20 % faster, so it is the default.
    iterations : int
        Policy-iteration rounds at most (each is one evaluation and one improvement).
    convergence_tolerance : float
        Relative gain of the evaluated mean cost over the best so far below which a round
        counts as no progress; two such rounds in a row stop policy iteration early
        (0.01: on 69 waypoints of 13 suite maps it ran 18 % fewer rounds than 0.001 for a
        best cost 0.04 % higher on average, docs/performance.md).
    damping : float
        ``eta`` in ``W <- (1 - eta) W + eta W_new``.
    speed_cap : float
        Target speed cap, as a multiple of ``sqrt(alpha / beta) r``.
    grid_spacing : float
        Spacing of the free-space grid on which ``grad V`` is fitted, m.
    boundary_starts : int
        Rollout start points along the boundary per evaluation.
    pgd_steps_per_refresh : int
        PGD steps per refresh of ``grad V`` (the paper's ``k``).
    pgd_rho : float
        ADADELTA decay rate of the PGD learning rate.
    pgd_eps : float
        ADADELTA constant of the PGD learning rate.
    pgd_projection_sweeps : int
        Cyclic-projection sweeps per PGD step.
    pgd_batch : int
        Neighbouring boundary starts per PGD mini-batch.
    vstar_resolution : float
        Fast-marching grid spacing for V*, m.
    """

    basis_kind: str = 'panel'
    panel_length: float = 0.25
    panel_offset: float = 0.8
    panel_end_trim: float = 0.0
    source_layers: int = 1
    wall_doublets: bool = True
    circulation: bool = False
    circulation_holes: int = 3
    circulation_strength: float = 0.2
    circulation_steps: int = 2
    goal_features: str = 'bilinear'
    rbf_grid: int = 3
    rbf_overlap: float = 0.6
    safety_points_per_panel: int = 4
    safety_end_inset: float = 0.0
    safety_margin: float = 0.1
    margin_backoff: int = 6
    refine_rounds: int = 2
    refine_radius: float = 0.75
    dense_factor: int = 10
    dense_goal_grid: int = 5
    qp_solver: str = 'daqp'
    cutting_plane_rounds: int = 16
    ridge: float = 1e-6
    rollout_max_time: float = 60.0
    rollout_max_step: float = 0.25
    rollout_atol: float = 1e-5
    rollout_rtol: float = 1e-5
    rollout_max_steps: int = 20000
    record_spacing: float = 0.02
    record_dt: float = 0.05
    rollout_tolerance: float = 1e-3
    speed_law: str = 'optimal'
    method: str = 'qp'
    warm_start: str = 'min_norm'
    iterations: int = 6
    convergence_tolerance: float = 0.01
    damping: float = 0.5
    speed_cap: float = 3.0
    grid_spacing: float = 0.1
    boundary_starts: int = 64
    pgd_steps_per_refresh: int = 5
    pgd_rho: float = 0.95
    pgd_eps: float = 1e-6
    pgd_projection_sweeps: int = 20
    pgd_batch: int = 16
    vstar_resolution: float = 0.02

    @classmethod
    def from_dict(cls, data, key='training'):
        """Build a config from overrides, rejecting unknown keys and bad values.

        Parameters
        ----------
        data : dict or None
            Overrides by field name.
        key : str
            Name of the mapping in the file, used in error messages.

        Returns
        -------
        TrainingConfig
        """
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise WorkspaceError(key, f'must be a mapping, got {type(data).__name__}')
        known = {f.name: f for f in fields(cls)}
        values = {}
        for name, value in data.items():
            if name not in known:
                raise WorkspaceError(f'{key}.{name}', f'unknown key (known: {sorted(known)})')
            default = known[name].default
            if isinstance(default, bool):
                if not isinstance(value, bool):
                    raise WorkspaceError(f'{key}.{name}', 'must be true or false')
            elif isinstance(default, str):
                if not isinstance(value, str):
                    raise WorkspaceError(f'{key}.{name}', 'must be a string')
            elif isinstance(default, int):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise WorkspaceError(f'{key}.{name}', 'must be an integer')
            elif isinstance(value, bool) or not isinstance(value, (int, float)):
                raise WorkspaceError(f'{key}.{name}', 'must be a number')
            values[name] = type(default)(value)
        config = cls(**values)
        config.validate(key)
        return config

    def validate(self, key='training'):
        """Check ranges; raise :class:`WorkspaceError` naming the field."""
        choices = {'basis_kind': ('panel', 'point'), 'method': ('qp', 'pgd', 'initial'),
                   'warm_start': ('eikonal', 'min_norm'),
                   'qp_solver': ('daqp', 'goldfarb_idnani', 'nnls', 'osqp'),
                   'speed_law': ('paper', 'optimal'),
                   'goal_features': ('rbf', 'bilinear')}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise WorkspaceError(f'{key}.{name}', f'must be one of {allowed}')
        positive = ('panel_length', 'panel_offset', 'safety_margin', 'rollout_max_time',
                    'rollout_max_step', 'rollout_atol', 'rollout_rtol', 'rollout_tolerance',
                    'record_spacing', 'record_dt', 'refine_radius',
                    'speed_cap', 'circulation_strength',
                    'grid_spacing', 'vstar_resolution', 'pgd_eps')
        for name in positive:
            if not getattr(self, name) > 0:
                raise WorkspaceError(f'{key}.{name}', 'must be positive')
        for name in ('rbf_overlap', 'pgd_rho'):
            if not 0 < getattr(self, name) < 1:
                raise WorkspaceError(f'{key}.{name}', 'must lie in (0, 1)')
        if not 0 <= self.convergence_tolerance < 1:
            raise WorkspaceError(f'{key}.convergence_tolerance', 'must lie in [0, 1)')
        if not 0 < self.damping <= 1:
            raise WorkspaceError(f'{key}.damping', 'must lie in (0, 1]')
        if not 0 <= self.safety_end_inset < 0.5:
            raise WorkspaceError(f'{key}.safety_end_inset', 'must lie in [0, 0.5)')
        if not 0 <= self.panel_end_trim < 1:
            raise WorkspaceError(f'{key}.panel_end_trim', 'must lie in [0, 1)')
        if self.ridge < 0:
            raise WorkspaceError(f'{key}.ridge', 'must be non-negative')
        if self.source_layers not in (1, 2):
            raise WorkspaceError(f'{key}.source_layers', 'must be 1 or 2')
        minimum = {'rbf_grid': 1, 'safety_points_per_panel': 2, 'dense_factor': 1,
                   'dense_goal_grid': 2,
                   'cutting_plane_rounds': 0, 'iterations': 0, 'rollout_max_steps': 1,
                   'margin_backoff': 0, 'refine_rounds': 0, 'circulation_holes': 0,
                   'circulation_steps': 1,
                   'boundary_starts': 4, 'pgd_steps_per_refresh': 1,
                   'pgd_projection_sweeps': 1, 'pgd_batch': 1}
        for name, low in minimum.items():
            if getattr(self, name) < low:
                raise WorkspaceError(f'{key}.{name}', f'must be at least {low}')

    def to_dict(self):
        """Return every setting as a plain dict (JSON-serialisable)."""
        return asdict(self)
