"""Harmonic basis: boundary panels and the source terms placed just outside them.

Every boundary ring of the (inflated) free space is split into panels of length about
``h``. Each non-goal basis function is a uniform-strength line source on a copy of one
panel pushed outward by ``delta`` and shortened at both ends,
``phi_k(p) = (1/L) int_0^L ln ||p - q(s)|| ds``, or (selectable) a point source
``ln ||p - c_k||`` at the offset panel midpoint. Sources carry no circulation: with
them alone the field cannot change which side of a hole a route takes. So the basis may
also hold one point vortex per hole, ``theta_i(p) = atan2(y - c_y, x - c_x)`` around a
centre ``c_i`` inside the hole, appended after the ``K`` panel columns. This module holds
the geometry and a plain-numpy reference of the potentials and gradients; :mod:`kernels`
has the compiled versions used in rollouts.
"""

from dataclasses import dataclass

import numpy as np

PANEL = 0
POINT = 1
KIND_CODES = {'panel': PANEL, 'point': POINT}


@dataclass(frozen=True)
class Panels:
    """Straight boundary panels with the free space on their left.

    Attributes
    ----------
    starts : ndarray, shape (K, 2)
        Panel start points, metres.
    tangents : ndarray, shape (K, 2)
        Unit tangents (direction of travel along the ring).
    normals : ndarray, shape (K, 2)
        Unit normals pointing into the free space.
    lengths : ndarray, shape (K,)
        Panel lengths, metres.
    """

    starts: np.ndarray
    tangents: np.ndarray
    normals: np.ndarray
    lengths: np.ndarray

    def __len__(self):
        return len(self.lengths)

    @property
    def ends(self):
        """Panel end points, shape (K, 2)."""
        return self.starts + self.tangents * self.lengths[:, None]

    @property
    def midpoints(self):
        """Panel midpoints, shape (K, 2)."""
        return self.starts + self.tangents * (self.lengths[:, None] / 2)

    def sample(self, fractions):
        """Points at given fractions of each panel.

        Parameters
        ----------
        fractions : array_like, shape (F,)
            Positions along each panel in [0, 1].

        Returns
        -------
        points : ndarray, shape (K * F, 2)
        normals : ndarray, shape (K * F, 2)
            Inward normals at the points.
        """
        f = np.asarray(fractions, dtype=float)
        pts = (self.starts[:, None, :]
               + self.tangents[:, None, :] * (self.lengths[:, None, None] * f[None, :, None]))
        nrm = np.repeat(self.normals[:, None, :], len(f), axis=1)
        return pts.reshape(-1, 2), nrm.reshape(-1, 2)


def boundary_panels(rings, panel_length):
    """Split boundary rings into panels of length at most about ``panel_length``.

    Parameters
    ----------
    rings : list of ndarray, each shape (V, 2)
        Closed rings without the repeated last vertex, free space on the left.
    panel_length : float
        Target panel length ``h``, metres.

    Returns
    -------
    Panels
    """
    starts, tangents, lengths = [], [], []
    for ring in rings:
        ring = np.asarray(ring, dtype=float)
        nxt = np.roll(ring, -1, axis=0)
        for a, b in zip(ring, nxt):
            edge = b - a
            length = float(np.hypot(*edge))
            if length < 1e-9:
                continue
            count = max(1, int(np.ceil(length / panel_length - 1e-9)))
            t = edge / length
            for i in range(count):
                starts.append(a + edge * (i / count))
                tangents.append(t)
                lengths.append(length / count)
    starts = np.array(starts)
    tangents = np.array(tangents)
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    return Panels(starts, tangents, normals, np.array(lengths))


def vortex_gradient(points, centres):
    """Gradients of the vortex angles ``grad theta_i(p) = (-(y - c_y), x - c_x) / |p - c|^2``.

    ``theta_i`` is the angle of ``p`` around ``c_i`` (counter-clockwise positive); its
    gradient is single-valued, harmonic and divergence-free away from ``c_i``, with
    circulation ``2 pi`` around any curve enclosing ``c_i``. In the field
    ``u = -(p - g) - r^2 sum w grad phi``, a positive weight turns the flow clockwise.

    Parameters
    ----------
    points : array_like, shape (N, 2)
        Metres.
    centres : ndarray, shape (H, 2)
        Vortex centres, metres.

    Returns
    -------
    ndarray, shape (N, H, 2)
        1/m.
    """
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    rel = pts[:, None, :] - np.asarray(centres, dtype=float).reshape(-1, 2)[None, :, :]
    d2 = np.sum(rel * rel, axis=2)
    return np.stack([-rel[..., 1], rel[..., 0]], axis=-1) / d2[..., None]


@dataclass(frozen=True)
class HarmonicBasis:
    """The non-goal harmonic basis functions of one workspace.

    Columns ``0 .. K - 1`` are the sources, ``K .. K + H - 1`` the vortices.

    Attributes
    ----------
    kind : str
        ``'panel'`` or ``'point'``.
    sources : Panels
        The ``K`` source copies (panels pushed outward and trimmed). For point sources
        only ``sources.midpoints`` matter.
    vortices : ndarray, shape (H, 2)
        Centres of the point vortices, one inside each hole of the free space, metres;
        ``(0, 2)`` for a basis without circulation.
    """

    kind: str
    sources: Panels
    vortices: np.ndarray = None

    def __post_init__(self):
        v = np.zeros((0, 2)) if self.vortices is None else self.vortices
        object.__setattr__(self, 'vortices',
                           np.ascontiguousarray(np.asarray(v, dtype=float).reshape(-1, 2)))

    def __len__(self):
        return len(self.sources) + len(self.vortices)

    @property
    def n_sources(self):
        """``K``, the number of source columns (the vortex columns follow them)."""
        return len(self.sources)

    @property
    def n_vortices(self):
        """``H``, the number of vortex columns."""
        return len(self.vortices)

    def with_vortices(self, centres):
        """The same sources with the given vortex centres, shape (H, 2)."""
        return HarmonicBasis(self.kind, self.sources, centres)

    @property
    def kind_code(self):
        """Integer code of :attr:`kind` for the compiled kernels."""
        return KIND_CODES[self.kind]

    @classmethod
    def from_panels(cls, panels, offset, trim, kind='panel'):
        """Place sources outside the boundary panels.

        Parameters
        ----------
        panels : Panels
            Boundary panels, free space on their left.
        offset : float or ndarray, shape (K,)
            Outward offset ``delta`` (per panel), metres.
        trim : float or ndarray, shape (K,)
            Shortening at each end, metres (capped at a quarter of the panel).
        kind : str
            ``'panel'`` or ``'point'``.
        """
        if kind not in KIND_CODES:
            raise ValueError(f"kind must be 'panel' or 'point', got {kind!r}")
        offset = np.broadcast_to(np.asarray(offset, dtype=float), panels.lengths.shape)
        cut = np.minimum(trim, panels.lengths / 4)
        starts = (panels.starts + panels.tangents * cut[:, None]
                  - offset[:, None] * panels.normals)
        sources = Panels(starts, panels.tangents.copy(), panels.normals.copy(),
                         panels.lengths - 2 * cut)
        return cls(kind, sources)

    def to_arrays(self):
        """Arrays for saving, keyed by name (``vortex_centres`` only when ``H > 0``)."""
        s = self.sources
        out = {'basis_kind': np.array(self.kind_code), 'source_starts': s.starts,
               'source_tangents': s.tangents, 'source_normals': s.normals,
               'source_lengths': s.lengths}
        if self.n_vortices:
            # only when present, so that files without circulation keep their bytes
            out['vortex_centres'] = self.vortices
        return out

    @classmethod
    def from_arrays(cls, arrays):
        """Inverse of :meth:`to_arrays`; files without ``vortex_centres`` have ``H = 0``."""
        code = int(arrays['basis_kind'])
        kind = {v: k for k, v in KIND_CODES.items()}[code]
        vortices = (np.asarray(arrays['vortex_centres'], float) if 'vortex_centres' in arrays
                    else None)
        return cls(kind, Panels(np.asarray(arrays['source_starts'], float),
                                np.asarray(arrays['source_tangents'], float),
                                np.asarray(arrays['source_normals'], float),
                                np.asarray(arrays['source_lengths'], float)), vortices)

    def _local(self, points):
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        s = self.sources
        if self.kind == 'point':
            rel = pts[:, None, :] - s.midpoints[None, :, :]
        else:
            rel = pts[:, None, :] - s.starts[None, :, :]
        x = np.einsum('nkd,kd->nk', rel, s.tangents)
        y = np.einsum('nkd,kd->nk', rel, s.normals)
        return x, y

    def potential(self, points):
        """Basis potentials ``phi_k(p)`` (numpy reference).

        The vortex columns are the angles ``atan2(y - c_y, x - c_x)`` in ``(-pi, pi]``:
        multivalued around their centre, so the branch cut (the ray ``x < c_x`` from the
        centre) jumps by ``2 pi``; their gradients are single-valued.

        Parameters
        ----------
        points : array_like, shape (N, 2)

        Returns
        -------
        ndarray, shape (N, K + H)
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        rel = pts[:, None, :] - self.vortices[None, :, :]
        angles = np.arctan2(rel[..., 1], rel[..., 0])
        return np.concatenate([self._source_potential(pts), angles], axis=1)

    def _source_potential(self, points):
        x, y = self._local(points)
        if self.kind == 'point':
            return 0.5 * np.log(x * x + y * y)
        length = self.sources.lengths[None, :]

        def antiderivative(u):
            # int 0.5 ln(u^2 + y^2) du; the atan term is odd in y, so it stays finite at y=0
            with np.errstate(divide='ignore', invalid='ignore'):
                log = np.where(u * u + y * y > 0, np.log(u * u + y * y), 0.0)
                ang = np.where(y != 0, np.arctan2(u, np.abs(y)) * np.abs(y), 0.0)
            return 0.5 * u * log - u + ang

        return (antiderivative(length - x) - antiderivative(-x)) / length

    def gradient(self, points):
        """Basis gradients ``grad phi_k(p)`` (numpy reference of the compiled kernel).

        Parameters
        ----------
        points : array_like, shape (N, 2)

        Returns
        -------
        ndarray, shape (N, K + H, 2)
            1/m; the vortex columns are :func:`vortex_gradient`.
        """
        x, y = self._local(points)
        s = self.sources
        if self.kind == 'point':
            d2 = x * x + y * y
            gx, gy = x / d2, y / d2
        else:
            length = s.lengths[None, :]
            gx = np.log((x * x + y * y) / ((x - length) ** 2 + y * y)) / (2 * length)
            gy = np.arctan2(y * length, x * (x - length) + y * y) / length
        grad = gx[..., None] * s.tangents[None] + gy[..., None] * s.normals[None]
        if not self.n_vortices:
            return grad
        return np.concatenate([grad, vortex_gradient(points, self.vortices)], axis=1)


def split_panels(panels, which):
    """Each selected panel replaced by its two halves (order kept).

    Parameters
    ----------
    panels : Panels
    which : ndarray of bool, shape (K,)

    Returns
    -------
    Panels
    index : ndarray of int
        For each new panel, the old panel it came from.
    """
    index = np.repeat(np.arange(len(panels)), np.where(which, 2, 1))
    second = np.zeros(len(index), dtype=bool)
    second[1:] = (index[1:] == index[:-1])
    lengths = panels.lengths[index] / np.where(which[index], 2.0, 1.0)
    starts = panels.starts[index] + np.where(second, lengths, 0.0)[:, None] * \
        panels.tangents[index]
    return Panels(starts, panels.tangents[index], panels.normals[index], lengths), index


def source_clearance(free_space, panels, offset, trim):
    """Distance from each panel's source copy to the free space, metres, shape (K,).

    A source closer to the free space than to its own panel (a wall thinner than the
    offset, a source pushed through a narrow obstacle) makes the field steep where it
    is not constrained.
    """
    import shapely

    basis = HarmonicBasis.from_panels(panels, offset, trim)
    src = basis.sources
    segments = shapely.linestrings(np.stack([src.starts, src.ends], axis=1))
    return shapely.distance(free_space, segments)


def obstacle_thickness(free_space, panels, reach):
    """How far each panel's obstacle extends behind it, metres, shape (K,).

    The distance from the panel's midpoint along its outward normal (into the obstacle)
    to where the free space begins again: the thickness of a wall, the width of a
    pillar; ``inf`` when nothing is within ``reach``.
    """
    import shapely

    mid = panels.midpoints
    start = mid - 1e-6 * panels.normals
    end = mid - reach * panels.normals
    rays = shapely.linestrings(np.stack([start, end], axis=1))
    hits = shapely.intersection(rays, free_space)
    out = np.full(len(panels), np.inf)
    found = ~shapely.is_empty(hits)
    out[found] = shapely.distance(shapely.points(mid[found]), hits[found])
    return out


def adaptive_panels(free_space, rings, config, refine=()):
    """Panels and per-panel source offsets that respect the local feature size.

    Starts from panels of about ``panel_length`` with sources ``panel_offset`` of it
    behind them. A source may lie no deeper than ``THICKNESS_FRACTION`` of its obstacle's
    thickness behind the panel (on a thin wall the two faces' sources would otherwise sit
    close together and act alike, and the weights that tell the faces apart grow large),
    and no closer to the free space than ``SOURCE_CLEARANCE`` times its own offset (the
    far side of a rounded corner, a narrow obstacle). Where an offset shrinks, the panel
    is halved until it is no longer than ``offset / panel_offset``.

    Parameters
    ----------
    free_space : shapely.geometry.Polygon
    rings : list of ndarray
        The free space's boundary rings (:meth:`Workspace.rings`).
    config : TrainingConfig
    refine : sequence of (points, radius)
        Each pair halves panel length and offset within ``radius`` metres of any of
        ``points`` (shape (P, 2)); pairs compound. Used where a waypoint's safety check
        failed with the coarser basis.

    Returns
    -------
    panels : Panels
    offsets : ndarray, shape (K,)
        Metres.
    """
    h = config.panel_length
    panels = boundary_panels(rings, h)
    level = np.zeros(len(panels), dtype=int)
    for points, radius in refine:
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(points):
            near = np.min(np.linalg.norm(panels.midpoints[:, None] - points[None], axis=2),
                          axis=1) <= radius
            level += near
    while True:
        split = panels.lengths > h * 0.5 ** level * (1 + 1e-9)
        if not split.any():
            break
        panels, index = split_panels(panels, split)
        level = level[index]
    base = config.panel_offset * h * 0.5 ** level
    floor = 1e-3
    offsets = None
    for _ in range(40):
        thick = obstacle_thickness(free_space, panels, 4.0 * base.max() / THICKNESS_FRACTION)
        limit = np.minimum(base, THICKNESS_FRACTION * thick)
        offsets = limit if offsets is None else np.minimum(offsets, limit)
        trim = config.panel_end_trim * offsets
        clear = source_clearance(free_space, panels, offsets, trim)
        bad = clear < SOURCE_CLEARANCE * offsets - 1e-12
        offsets = np.where(bad, offsets * 0.7, offsets)
        if np.any(offsets < floor):
            raise ValueError('no panel source offset keeps clear of the free space near '
                             f'{panels.midpoints[np.argmin(offsets)].round(3).tolist()}: '
                             'a zero-width gap or wall?')
        split = panels.lengths > offsets / config.panel_offset * (1 + 1e-9)
        if not bad.any() and not split.any():
            return panels, offsets
        if split.any():
            panels, index = split_panels(panels, split)
            offsets = offsets[index]
            base = base[index]
    raise ValueError('panel source offsets did not settle')


#: A source must be at least this fraction of its offset away from the free space.
SOURCE_CLEARANCE = 0.8
#: A source may sit at most this fraction of the obstacle's thickness behind its panel.
THICKNESS_FRACTION = 0.25


def concat_panels(first, second):
    """``first``'s panels followed by ``second``'s (a :class:`Panels`)."""
    return Panels(*(np.concatenate([getattr(first, f), getattr(second, f)])
                    for f in ('starts', 'tangents', 'normals', 'lengths')))


def build_panels(workspace, config, refine=()):
    """The boundary panels :func:`build_basis` places its sources behind, and their offsets.

    For a caller that has the basis already (a resumed waypoint keeps its initial policy,
    basis included) and needs only the panels.

    Returns
    -------
    panels : Panels
    offsets : ndarray, shape (P,)
        Source offsets behind the panels, m.
    """
    return adaptive_panels(workspace.free_space, workspace.rings(), config, refine)


def build_basis(workspace, config, refine=()):
    """Boundary panels and the harmonic basis of a workspace.

    Sources sit ``panel_offset * panel_length`` behind their panels, or less where the
    obstacle is thinner (:func:`adaptive_panels`); with ``source_layers: 2`` a second
    copy of every panel's source follows the first ``K`` at half that offset. Vortex
    columns follow the sources: one per hole with ``circulation``, then the doublet
    vortices of ``wall_doublets`` (:func:`doublet_centres`).

    Parameters
    ----------
    workspace : Workspace
    config : TrainingConfig
    refine : sequence of (points, radius)
        Local refinements (see :func:`adaptive_panels`).

    Returns
    -------
    panels : Panels
        Boundary panels of the inflated free space.
    basis : HarmonicBasis
    """
    panels, offsets = build_panels(workspace, config, refine)
    basis = HarmonicBasis.from_panels(panels, offsets, config.panel_end_trim * offsets,
                                      kind=config.basis_kind)
    first = basis.sources
    if config.source_layers == 2:
        # a shallower copy: the two depths' difference is a dipole layer, which lets the
        # two faces of a thin wall carry different flux (one layer cannot)
        shallow = HarmonicBasis.from_panels(panels, offsets / 2,
                                            config.panel_end_trim * offsets / 2,
                                            kind=config.basis_kind)
        basis = HarmonicBasis(basis.kind, concat_panels(basis.sources, shallow.sources))
    centres = []
    if config.circulation:
        centres.append(hole_centres(workspace.free_space))
    if config.wall_doublets:
        centres.append(doublet_centres(workspace.free_space, panels, first))
    if centres:
        basis = basis.with_vortices(np.concatenate(centres))
    return panels, basis


#: How far behind a panel the free space must begin again for its obstacle to count as
#: thin (a wall between two rooms, a pillar, a rack), metres.
DOUBLET_REACH = 2.0


def doublet_centres(free_space, panels, sources):
    """Point vortices that make doublet panels of the sources of thin obstacles.

    A constant-strength doublet panel is a pair of opposite point vortices at its ends,
    so vortices at the starts of consecutive source panels span the doublet panels
    along them. A doublet layer lets the field differ between the two faces of a thin
    wall, which sources alone (each feeding both faces) cannot: docs/defaults.md,
    "Where the basis, not the map, caps the margin". The centres lie on the source
    copies, outside the free space, so the columns are harmonic in it; inside a hole
    their weights' sum is a circulation around it, as with ``circulation``.

    Parameters
    ----------
    free_space : shapely.geometry.Polygon
    panels : Panels
        Boundary panels, shape (K,).
    sources : Panels
        Their source copies (:attr:`HarmonicBasis.sources`), shape (K,).

    Returns
    -------
    ndarray, shape (D, 2)
        Metres: the source starts of the panels whose obstacle is thinner than
        :data:`DOUBLET_REACH`.
    """
    thin = obstacle_thickness(free_space, panels, DOUBLET_REACH) < DOUBLET_REACH
    return np.ascontiguousarray(sources.starts[thin])


def hole_centres(free_space):
    """A point well inside each hole of the free space, shape (H, 2), metres.

    The pole of inaccessibility (shapely ``polylabel``): the vortex's gradient falls off
    as ``1 / distance``, so the centre farthest from the hole's boundary keeps the
    column smooth on every panel around it.

    Parameters
    ----------
    free_space : shapely.geometry.Polygon or MultiPolygon
    """
    import shapely
    from shapely.geometry import Polygon
    from shapely.ops import polylabel

    out = []
    for ring in hole_rings(free_space):
        hole = Polygon(ring)
        tol = max(1e-4, 1e-3 * np.sqrt(hole.area))
        c = polylabel(hole, tolerance=tol)
        if not shapely.contains(hole, c):
            c = hole.representative_point()
        out.append([c.x, c.y])
    return np.array(out, dtype=float).reshape(-1, 2)


def hole_rings(free_space):
    """The interior rings of a free space, in the order of :func:`hole_centres`.

    Parameters
    ----------
    free_space : shapely.geometry.Polygon or MultiPolygon

    Returns
    -------
    list of shapely.geometry.LinearRing
    """
    return [ring for part in getattr(free_space, 'geoms', [free_space])
            for ring in part.interiors]
