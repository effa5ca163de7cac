"""The BEV-raster collision checks of the legacy open-loop planners, rule for rule.

Each legacy style rasterises GT agent boxes into an occupancy grid with ``cv2.fillPoly`` and probes the
cells under the ego footprint (box collision) or under the waypoint (point collision). Inputs here are in
vatools' ego frame (x forward, y left); the LiDAR-frame styles convert with ``x_l = -y``, ``y_l = x``.

========== ====== ===== ============================== ====================================================
style      grid   dx    label vertex -> cell            ego footprint cells at waypoint w
========== ====== ===== ============================== ====================================================
stp3       200²   0.5   round((p - bx + dx/2) / dx)    trunc(rc + (x, y) / dx); grid [forward, left]
uniad      200²   0.5   same, LiDAR axes               trunc(rc + (y_l, x_l) / dx); grid [y_l, x_l]
vad        200²   0.5   same, rows through diag(1,-1)  rows trunc(200 - (rc_f + y_l/dx)), cols trunc(rc_l + x_l/dx)
bevplanner 1000²  0.1   trunc((p - bx) / dx)           footprint rotated by the waypoint heading, rounded
                                                        half-to-even, then trunc(w/dx + rc); grid [left, forward]
universe   200²   0.5   as vad                         as vad, with a PIL-filled footprint
universe_  1000²  0.1   PIL, float vertices            the oriented box drawn by PIL at float vertices, per step
nuscenes
========== ====== ===== ============================== ====================================================

``bx`` is the centre of the first cell (-49.75 at 0.5 m, -49.95 at 0.1 m). The footprint ``rc`` is the set
of integer cell coordinates strictly inside the ego rectangle ``((±L/2 + offset, ±W/2) - bx) / dx`` (32
cells at 0.5 m for the 4.084 x 1.85 m box with 0.5 m offset). Box cells outside the grid are clipped to its
border; point probes outside the grid are skipped. The ``universe`` style (the UNIVERSE release's
``b2d_planning_metrics.py``) fills labels and the ego footprint with PIL's ``ImageDraw.polygon`` instead of
``cv2.fillPoly``: its footprint is the PIL fill of the rectangle's corners rounded to cells (float32), 40
cells for the 4.084 x 1.85 m box with 0.5 m offset, edges included. The off-by-one-cell quirks of the anchors (labels
rounded, probes truncated) are reproduced on purpose; ``vad_point_probe_bug`` reproduces VAD's ``-bx/2``
point probe, which reads about 25 m forward and 25 m left of the waypoint.

The occupancy is never materialised as full grids. Most (query, box) pairs are decided exactly from geometry
and the fills' own rules (:func:`decided_pairs`: cv2 and Pillow set every vertex and every lattice point of a
strictly convex integer polygon, and nothing beyond a cell of it); each remaining (sample, step) query draws
only the agents whose polygons reach its cells, with the real ``cv2.fillPoly``, into a private tile of a
shared canvas.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from .errors import MetricError

STYLES = ("stp3", "uniad", "vad", "bevplanner", "universe", "universe_nuscenes")
#: styles drawn from float vertices by :func:`float_pil_overlaps` (the timestamp-based path only)
FLOAT_STYLES = ("universe_nuscenes",)
#: styles that fill with PIL's ImageDraw.polygon (the others with cv2.fillPoly)
PIL_STYLES = ("universe",)


@dataclass(frozen=True)
class Grid:
    """A BEV occupancy grid: cell size and extent of one legacy raster style."""
    size: int
    dx: float

    @property
    def bx(self) -> float:
        """The grid's lower x bound in metres (the centre of cell 0)."""
        return -self.size * self.dx / 2 + self.dx / 2


GRID_05 = Grid(200, 0.5)
GRID_01 = Grid(1000, 0.1)


def grid_of(style: str) -> Grid:
    """The :class:`Grid` of raster style ``style``."""
    return GRID_01 if style == "bevplanner" else GRID_05


def _strict_inside_cells(lo, hi) -> np.ndarray:
    """Integer points strictly inside the interval (lo, hi)."""
    return np.arange(int(np.floor(lo)) + 1, int(np.ceil(hi)))


def _pil_fill(mask: np.ndarray, polygons) -> None:
    """Fill integer-vertex polygons ``(col, row)`` into a uint8 ``mask`` in place, one PIL call each."""
    from PIL import Image, ImageDraw

    image = Image.fromarray(mask, mode="L")
    draw = ImageDraw.Draw(image)
    for flat in np.asarray(polygons, np.float64).reshape(len(polygons), -1).tolist():   # [c0, r0, c1, r1, ...]
        draw.polygon(flat, fill=1)
    mask[...] = np.asarray(image, dtype=np.uint8)


def _pil_footprint(length: float, width: float, offset: float) -> np.ndarray:
    """The UNIVERSE release's footprint: PIL fill of the corners, float32, rounded to cells."""
    g = GRID_05
    f32 = np.float32
    pts = np.array([[-length / 2 + offset, width / 2], [length / 2 + offset, width / 2],
                    [length / 2 + offset, -width / 2], [-length / 2 + offset, -width / 2]], f32)
    pts = (pts - f32(g.bx)) / f32(g.dx)
    poly = np.round(pts[:, ::-1]).astype(np.int32)          # (lateral, forward) = PIL (x, y)
    mask = np.zeros((g.size, g.size), np.uint8)
    _pil_fill(mask, [poly])
    rows, cols = np.nonzero(mask)
    return np.stack([rows, cols], -1).astype(np.int64)      # (forward index, lateral index)


@functools.lru_cache(maxsize=64)
def footprint_cells(style: str, length: float, width: float, offset: float) -> np.ndarray:
    """``(C, 2)`` footprint cells ``(forward index, lateral index)`` of the ego rectangle at the origin.

    Computed once per footprint and returned read-only (the PIL footprint is a drawing).
    """
    if style in PIL_STYLES:
        cells = _pil_footprint(length, width, offset)
    else:
        g = grid_of(style)
        f = _strict_inside_cells((-length / 2 + offset - g.bx) / g.dx, (length / 2 + offset - g.bx) / g.dx)
        lat = _strict_inside_cells((-width / 2 - g.bx) / g.dx, (width / 2 - g.bx) / g.dx)
        ff, ll = np.meshgrid(f, lat, indexing="ij")
        cells = np.stack([ff.ravel(), ll.ravel()], -1)
    cells.flags.writeable = False
    return cells


def footprint_corner_cells(rc: np.ndarray) -> np.ndarray:
    """The 4 corner cells of a rectangular footprint.

    Every rule maps cells monotonically per axis (a rotation then rounding or truncation), so these keep
    the row and column extremes of all cells.
    """
    f, lat = rc[:, 0], rc[:, 1]
    return np.array([[f.min(), lat.min()], [f.min(), lat.max()], [f.max(), lat.min()], [f.max(), lat.max()]])


def label_vertices(style: str, corners: np.ndarray) -> np.ndarray:
    """Agent box corners ``(..., 4, 2)`` (ego frame) -> integer ``cv2.fillPoly`` vertices ``(col, row)``."""
    g = grid_of(style)
    x, y = corners[..., 0], corners[..., 1]
    if style == "bevplanner":
        cell = lambda p: np.trunc((p - g.bx) / g.dx)  # noqa: E731
        return np.stack([cell(x), cell(y)], -1).astype(np.int64)  # grid [left, forward]: col = forward
    cell = lambda p: np.rint((p - g.bx + g.dx / 2) / g.dx)  # noqa: E731  (round half to even)
    if style == "stp3":
        return np.stack([cell(y), cell(x)], -1).astype(np.int64)  # grid [forward, left]
    x_l, y_l = -y, x
    if style == "uniad":
        return np.stack([cell(x_l), cell(y_l)], -1).astype(np.int64)  # grid [y_l, x_l]
    if style in ("vad", "universe"):
        return np.stack([cell(x_l), cell(-y_l)], -1).astype(np.int64)  # drawn through diag(1, -1)
    raise MetricError(f"unknown raster style {style!r}; expected one of {STYLES}")


def ego_cells(style: str, xy: np.ndarray, heading: np.ndarray | None, rc: np.ndarray) -> np.ndarray:
    """Occupied cells ``(..., C, 2)`` as ``(row, col)`` of the ego footprint ``rc`` at waypoints ``xy (..., 2)``.

    ``rc`` is ``(C, 2)`` footprint offsets shared by every waypoint, or ``(..., C, 2)``: a subset per waypoint.
    """
    g = grid_of(style)
    x, y = xy[..., 0][..., None], xy[..., 1][..., None]
    rf, rl = rc[..., 0].astype(np.float64), rc[..., 1].astype(np.float64)
    if style == "stp3":
        rows, cols = np.trunc(rf + x / g.dx), np.trunc(rl + y / g.dx)
    elif style in ("uniad", "vad", "universe"):
        x_l, y_l = -y, x
        u = rf + y_l / g.dx
        rows = np.trunc(u) if style == "uniad" else np.trunc(g.size - u)
        cols = np.trunc(rl + x_l / g.dx)
    elif style == "bevplanner":
        theta = np.zeros(xy.shape[:2]) if heading is None else heading
        c, s = np.cos(theta)[..., None], np.sin(theta)[..., None]
        shift = g.bx / g.dx  # -499.5
        of, ol = rf + shift, rl + shift
        # the anchor's float64 arithmetic, in place: (P, C) temporaries of a ~780-cell footprint dominate
        fwd = c * of
        fwd -= s * ol
        fwd -= shift
        np.rint(fwd, out=fwd)
        fwd += x / g.dx
        lat = s * of
        lat += c * ol
        lat -= shift
        np.rint(lat, out=lat)
        lat += y / g.dx
        rows, cols = np.trunc(lat, out=lat), np.trunc(fwd, out=fwd)  # grid [left, forward]
    else:
        raise MetricError(f"unknown raster style {style!r}")
    # int32 cells (the grids have at most 1,000 rows): half the memory traffic of int64 for the lookups
    cells = np.empty((*rows.shape, 2), np.int32)
    np.clip(rows, 0, g.size - 1, out=rows)
    np.clip(cols, 0, g.size - 1, out=cols)
    cells[..., 0] = rows
    cells[..., 1] = cols
    return cells


def probe_cells(style: str, xy: np.ndarray, *, vad_point_probe_bug: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Point-probe cells ``(N, T, 1, 2)`` ``(row, col)`` and whether each lies inside the grid ``(N, T)``."""
    g = grid_of(style)
    x, y = xy[..., 0], xy[..., 1]
    x_l, y_l = -y, x
    if style == "stp3":
        r, c = (x - g.bx) / g.dx, (y - g.bx) / g.dx
    elif style == "uniad":
        r, c = (y_l - g.bx) / g.dx, (x_l - g.bx) / g.dx
    elif style in ("vad", "universe"):
        if vad_point_probe_bug:
            r, c = (-y_l - g.bx / 2) / g.dx, (x_l - g.bx / 2) / g.dx
        else:
            r, c = g.size - (y_l - g.bx) / g.dx, (x_l - g.bx) / g.dx
    elif style == "bevplanner":
        r, c = (y - g.bx) / g.dx, (x - g.bx) / g.dx
    else:
        raise MetricError(f"unknown raster style {style!r}")
    inside = (r >= 0) & (r < g.size) & (c >= 0) & (c < g.size)
    cells = np.stack([np.trunc(r), np.trunc(c)], -1)
    cells = np.clip(np.nan_to_num(cells), 0, g.size - 1).astype(np.int64)
    return cells[..., None, :], inside


def cells_to_ego(style: str, cells: np.ndarray) -> np.ndarray:
    """Approximate ego-frame position ``(..., 2)`` (metres) of cells ``(..., 2)`` ``(row, col)`` (within a cell)."""
    g = grid_of(style)
    r, c = cells[..., 0] * g.dx + g.bx, cells[..., 1] * g.dx + g.bx
    if style == "stp3":
        x, y = r, c
    elif style == "uniad":
        x, y = r, -c                        # row = y_l = x, col = x_l = -y
    elif style in ("vad", "universe"):
        x, y = (g.size - cells[..., 0]) * g.dx + g.bx, -c
    else:
        x, y = c, r                          # bevplanner: row = left, col = forward
    return np.stack([x, y], -1)


# reductions over the 4 vertices of (..., 4, 2) arrays, slice by slice: numpy reduces short axes slowly

def _min4(a):
    return np.minimum(np.minimum(a[..., 0, :], a[..., 1, :]), np.minimum(a[..., 2, :], a[..., 3, :]))


def _max4(a):
    return np.maximum(np.maximum(a[..., 0, :], a[..., 1, :]), np.maximum(a[..., 2, :], a[..., 3, :]))


def _mean4(a):
    return (a[..., 0, :] + a[..., 1, :] + a[..., 2, :] + a[..., 3, :]) / 4


def _extent(cells):
    """Row/column minima and maxima ``(P, 2)`` of ``(P, c, 2)`` cells (c = 4 corners or 1 probe)."""
    return (_min4(cells), _max4(cells)) if cells.shape[1] == 4 else (cells.min(1), cells.max(1))


def footprint_bounds(style: str, xy: np.ndarray, heading: np.ndarray | None, length: float, width: float,
                     offset: float) -> tuple[np.ndarray, np.ndarray]:
    """A metric centre ``(..., 2)`` and radius ``(...)`` around the ego footprint's cells at ``xy``.

    They contain every cell after clipping to the grid, so clipped footprints are found where their cells are:
    a footprint whose disc lies inside the grid keeps that disc; one that reaches the border gets the disc
    around its square clipped to the grid.
    """
    g = grid_of(style)
    theta = np.zeros(xy.shape[:-1]) if heading is None else heading
    centre = xy + offset * np.stack([np.cos(theta), np.sin(theta)], -1)
    reach = 0.5 * np.hypot(length, width) + 2 * g.dx
    half = g.size * g.dx / 2
    lo = np.clip(centre - reach, -half, half)
    hi = np.clip(centre + reach, -half, half)
    span = hi - lo
    unclipped = (np.abs(centre) < half - reach - g.dx).all(-1)
    return (np.where(unclipped[..., None], centre, (lo + hi) / 2),
            np.where(unclipped, reach + g.dx, 0.5 * np.hypot(span[..., 0], span[..., 1]) + g.dx))


@dataclass(frozen=True)
class NearBoxes:
    """Agent boxes listed with the query they may touch.

    Indices ``n, a, t (K,)`` into ``(N, A, T)``, the boxes ``(K, 5)`` ``(x, y, yaw, length, width)`` and
    their half-diagonals ``(K,)`` (ego frame, metres); :attr:`corners` ``(K, 4, 2)`` on first use.
    """

    n: np.ndarray
    a: np.ndarray
    t: np.ndarray
    boxes: np.ndarray
    half_diagonal: np.ndarray

    @classmethod
    def of(cls, agent_boxes: np.ndarray, n, a, t) -> NearBoxes:
        """The boxes ``agent_boxes[n, a, t]`` of ``(N, A, T, 5)`` boxes."""
        boxes = agent_boxes[n, a, t]
        return cls(n, a, t, boxes, 0.5 * np.hypot(boxes[:, 3], boxes[:, 4]))

    @functools.cached_property
    def corners(self) -> np.ndarray:
        """``(K, 4, 2)`` box corners (:func:`~vatools.metrics.geometry.box_corners`)."""
        from .geometry import box_corners

        return box_corners(*(self.boxes[:, i] for i in range(5)))

    @classmethod
    def concat(cls, first: NearBoxes, second: NearBoxes) -> NearBoxes:
        """The boxes of ``first`` then those of ``second``."""
        out = cls(*(np.concatenate([getattr(first, k), getattr(second, k)])
                    for k in ("n", "a", "t", "boxes", "half_diagonal")))
        if "corners" in first.__dict__:
            out.__dict__["corners"] = np.concatenate([first.corners, second.corners])
        return out

    def subset(self, keep) -> NearBoxes:
        """The boxes selected by a mask or index array ``keep`` (corners shared once computed)."""
        part = NearBoxes(self.n[keep], self.a[keep], self.t[keep], self.boxes[keep], self.half_diagonal[keep])
        if "corners" in self.__dict__:
            part.__dict__["corners"] = self.corners[keep]
        return part


#: how far (cells) a fill reaches beyond its integer-vertex polygon: at most 0.5 for ``cv2.fillPoly`` and 0.943
#: for PIL's polygon fill over 3,000 random boxes; both fill every vertex and every cell inside or on the
#: boundary of a strictly convex polygon (over 20,000 random boxes; ``tests/test_planning.py`` checks all
#: three rules). The miss test keeps a margin on top of the reach.
FILL_REACH = 1.0
PIL_FILL_REACH = 1.5


@dataclass(frozen=True)
class FootprintQueries:
    """The ego footprint cells at each waypoint of a trajectory (box collisions), computed on demand.

    ``xy (N, T, 2)`` waypoints, ``heading (N, T)`` (``bevplanner`` only, else None), ``rc (C, 2)`` the
    footprint offsets of :func:`footprint_cells` (a full rectangle of offsets).
    """

    style: str
    xy: np.ndarray
    heading: np.ndarray | None
    rc: np.ndarray

    def __post_init__(self):
        span = np.ptp(self.rc, axis=0) + 1
        if len(self.rc) != span[0] * span[1]:     # hull() and cells_towards() rely on it
            raise MetricError(f"footprint of {len(self.rc)} cells is not a full rectangle of offsets "
                              f"({span[0]} x {span[1]})")

    def cells(self, n, t, rc=None) -> np.ndarray:
        """``(P, C, 2)`` ``(row, col)`` cells of queries ``(n, t)`` (of offsets ``rc`` when given)."""
        return ego_cells(self.style, self.xy[n, t], None if self.heading is None else self.heading[n, t],
                         self.rc if rc is None else rc)

    def corners(self, n, t) -> np.ndarray:
        """``(P, 4, 2)`` the cells of the footprint's corner offsets (they hold the row and column extremes)."""
        return self.cells(n, t, footprint_corner_cells(self.rc))

    def hull(self, corners: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """A convex quadrilateral ``(P, 4, 2)`` (cyclic), its margin (cells, per axis) and where it holds.

        Every query cell lies within the margin of the quadrilateral where the mask is True. Without a
        rotation the cells are the full rectangle of the corners' rows x columns (margin 0). The
        ``bevplanner`` cells are the rotated offsets rounded, then shifted by one integer vector: within one
        cell of the corner cells' quadrilateral, wherever no cell reaches the grid's border (clipping would
        break the shift).
        """
        quad = corners[:, [0, 1, 3, 2]].astype(np.float64)
        if self.style != "bevplanner":
            return quad, 0.0, np.ones(len(corners), bool)
        size = grid_of(self.style).size
        inside = np.asarray(((corners >= 2) & (corners <= size - 3)).all((1, 2)))
        return quad, 1.0, inside

    def cells_towards(self, n, t, corners: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """``(P, m, 2)`` footprint cells of queries ``(n, t)`` near ``targets (P, m, 2)`` (row, col)."""
        if self.style != "bevplanner":   # the full rectangle of the corners: clamp into it
            lo, hi = _extent(corners)
            return np.clip(np.rint(targets), lo[:, None], hi[:, None]).astype(np.int64)
        g = grid_of(self.style)
        shift = g.bx / g.dx
        # invert the rotation of ego_cells (row = lateral, col = forward) to the nearest offsets, then
        # compute those offsets' cells exactly
        assert self.heading is not None, "bevplanner footprints rotate with the heading"
        theta = self.heading[n, t][:, None]
        c, s = np.cos(theta), np.sin(theta)
        u = targets[..., 1] + shift - self.xy[n, t, 0][:, None] / g.dx
        v = targets[..., 0] + shift - self.xy[n, t, 1][:, None] / g.dx
        lo, hi = self.rc.min(0), self.rc.max(0)
        rf = np.clip(np.rint(c * u + s * v - shift), lo[0], hi[0])
        rl = np.clip(np.rint(-s * u + c * v - shift), lo[1], hi[1])
        return self.cells(n, t, np.stack([rf, rl], -1)).astype(np.int64)


@dataclass(frozen=True)
class ProbeQueries:
    """One probed cell per waypoint (point collisions): ``probe (N, T, 1, 2)`` ``(row, col)``."""

    probe: np.ndarray

    def cells(self, n, t) -> np.ndarray:
        """``(P, 1, 2)`` the probed cells of queries ``(n, t)``."""
        return self.probe[n, t]

    corners = cells

    def hull(self, corners: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """The cell as a degenerate quadrilateral, margin 0 (see :meth:`FootprintQueries.hull`)."""
        return np.repeat(corners, 4, 1).astype(np.float64), 0.0, np.ones(len(corners), bool)

    def cells_towards(self, n, t, corners: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """The probed cell itself for every target: ``(P, m, 2)``."""
        return np.broadcast_to(corners.astype(np.int64), (*targets.shape[:2], 2))


def separated(polys: np.ndarray, quad: np.ndarray, margin: np.ndarray | float, reach: float) -> np.ndarray:
    """``(K,)``: whether a separating axis keeps polygons apart from quadrilaterals, both grown.

    Args:
        polys: ``(K, 4, 2)`` polygon vertices ``(col, row)``, grown by ``reach`` (Euclidean).
        quad: ``(K, 4, 2)`` quadrilateral vertices ``(row, col)`` in cyclic order.
        margin: how far (cells, per axis) the quadrilateral is grown, scalar or ``(K,)``.
        reach: how far (cells) a fill may reach beyond the polygon.

    The axes tried are the edge normals of both (any axis that separates proves the sets disjoint).
    """
    # vertex-major (4, K) components: numpy reduces over a short leading axis much faster than a trailing one
    pc, pr = np.ascontiguousarray(polys.transpose(2, 1, 0), dtype=np.float64)         # (4, K) col, row
    qr, qc = np.ascontiguousarray(quad.transpose(2, 1, 0), dtype=np.float64)
    er, ec = np.roll(pr, -1, 0) - pr, np.roll(pc, -1, 0) - pc
    margin = np.asarray(margin, np.float64)
    apart = np.zeros(len(polys), bool)
    axes = [(ec[i], -er[i]) for i in range(4)] + [(qc[i + 1] - qc[i], qr[i] - qr[i + 1]) for i in range(2)]
    for ar, ac in axes:
        p_proj = ar * pr + ac * pc
        q_proj = ar * qr + ac * qc
        grow = reach * np.hypot(ar, ac) + margin * (np.abs(ar) + np.abs(ac))
        apart |= (q_proj.max(0) + grow < p_proj.min(0)) | (p_proj.max(0) + grow < q_proj.min(0))
    return apart


def closed_contains(polys: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(K, m)``: whether integer ``points (K, m, 2)`` lie in or on strictly convex integer ``polys (K, 4, 2)``.

    Both ``(col, row)``. A polygon that is not strictly convex (degenerate, crossed) contains nothing here.
    Integer coordinates make every cross product, hence the answer, exact.
    """
    pc, pr = np.ascontiguousarray(polys.transpose(2, 1, 0), dtype=np.float64)         # (4, K)
    er, ec = np.roll(pr, -1, 0) - pr, np.roll(pc, -1, 0) - pc
    turn = er * np.roll(ec, -1, 0) - ec * np.roll(er, -1, 0)
    sign = np.sign(turn[0])
    convex = (turn * sign > 0).all(0)
    xc, xr = np.ascontiguousarray(points.transpose(2, 1, 0), dtype=np.float64)       # (m, K)
    inside = np.broadcast_to(convex, xc.shape).copy()
    for i in range(4):                                 # on the inner side of every edge
        inside &= sign * (er[i] * (xc - pc[i]) - ec[i] * (xr - pr[i])) >= 0
    return inside.T


def decided_pairs(style: str, queries: FootprintQueries | ProbeQueries, n: np.ndarray, t: np.ndarray,
                  corners: np.ndarray, polys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(surely hit, surely missed)`` ``(K,)`` of query ``(n, t)`` (corner cells ``corners``) against ``polys``.

    Missed: :func:`separated` with the fill's reach. Hit: a query cell the fill surely sets, a vertex or a
    cell in or on the (strictly convex) polygon. The query cells tried are those nearest to the polygon's
    vertices, to its centroid, to the midpoints between the centroid and each vertex, to the query's own
    centre and to the middle of the overlap.
    """
    quad, margin, holds = queries.hull(corners)
    p = polys[..., ::-1].astype(np.float64)
    # the footprint cells nearest the vertices bound the overlap; their mean is a good guess at its middle
    near_vertices = queries.cells_towards(n, t, corners, p)
    hit = (near_vertices == p).all(-1).any(-1)                # a vertex (always filled) is a query cell
    rest = np.flatnonzero(~hit)                               # each further test only where none decided yet
    mid = _mean4(p[rest])[:, None]
    overlap_mid = _mean4(near_vertices[rest])[:, None]
    targets = np.concatenate([mid, (mid + p[rest]) / 2, _mean4(quad[rest])[:, None], overlap_mid,
                              (overlap_mid + mid) / 2], 1)
    cells = queries.cells_towards(n[rest], t[rest], corners[rest], targets)            # (K', 8, 2) row, col
    hit[rest] = closed_contains(polys[rest], cells[..., ::-1]).any(1)
    miss = np.zeros(len(polys), bool)
    rest = np.flatnonzero(~hit & holds)
    miss[rest] = separated(polys[rest], quad[rest], margin, PIL_FILL_REACH if style in PIL_STYLES else FILL_REACH)
    return hit, miss


def occupancy_hits(style: str, candidates: NearBoxes, centre: np.ndarray, radius: np.ndarray,
                   queries: FootprintQueries | ProbeQueries,
                   max_canvas_cells: int = 1 << 24) -> np.ndarray:
    """Whether any cell of each query is painted by an active agent box of its (sample, step).

    Boxes are filled with ``cv2.fillPoly``, or PIL's polygon fill for :data:`PIL_STYLES`.

    Args:
        style: the raster style (labels are drawn with its vertex rule).
        candidates: the active boxes that may come near a query (ego frame): every active box within
            ``radius`` + its half-diagonal + three cells of its query's ``centre`` must be listed.
        centre: ``(N, T, 2)`` centre of a disc (metres, ego frame) containing each query's cells.
        radius: ``(N, T)`` radius of that disc.
        queries: the cells each query reads (:class:`FootprintQueries` or :class:`ProbeQueries`).
        max_canvas_cells: the largest tile canvas drawn at once (memory bound).

    Returns:
        ``(N, T)`` hits; queries with no agent nearby are False without their cells being computed.

    Equivalent to drawing every active box of a (sample, step) into its own full grid with one
    ``fillPoly`` call per box and reading the query cells, but only the boxes geometry cannot decide are
    drawn: a conservative metric-distance test, the exact cell bounding-box test and :func:`decided_pairs`
    come first; the rest go through the real ``fillPoly`` into a private tile of a shared canvas (one call
    draws at most one box per tile, so overlapping boxes unite instead of cancelling under fillPoly's
    even-odd rule).
    """
    import cv2

    g = grid_of(style)
    N, T = centre.shape[:2]
    hits = np.zeros((N, T), bool)
    n_all, t_all, near_boxes = candidates.n, candidates.t, candidates.boxes
    reach = candidates.half_diagonal + radius[n_all, t_all] + 3 * g.dx
    d = near_boxes[:, :2] - centre[n_all, t_all]
    near = (d * d).sum(1) < reach * reach
    n_idx, t_idx = n_all[near], t_all[near]
    if n_idx.size == 0:
        return hits
    pair_key = n_idx * T + t_idx
    pairs, pair_of = np.unique(pair_key, return_inverse=True)
    pn, pt = pairs // T, pairs % T
    extremes = queries.corners(pn, pt)                                          # (P, c, 2)
    q_lo, q_hi = _extent(extremes)                                              # (P, 2) row, col
    polys = label_vertices(style, candidates.corners[near])                     # (K, 4, 2) col, row
    p_lo, p_hi = _min4(polys)[:, ::-1], _max4(polys)[:, ::-1]                      # (K, 2) row, col
    ql, qh = q_lo[pair_of], q_hi[pair_of]
    keep = (p_lo[:, 0] <= qh[:, 0]) & (p_lo[:, 1] <= qh[:, 1]) & (p_hi[:, 0] >= ql[:, 0]) & (p_hi[:, 1] >= ql[:, 1])
    if not keep.any():
        return hits
    pair_of, polys, p_lo, p_hi = pair_of[keep], polys[keep], p_lo[keep], p_hi[keep]
    # decide by geometry what it can: a hit query needs no drawing, a surely missing box is not drawn
    sure_hit, sure_miss = decided_pairs(style, queries, pn[pair_of], pt[pair_of], extremes[pair_of], polys)
    hits[pn[pair_of[sure_hit]], pt[pair_of[sure_hit]]] = True
    keep = ~sure_miss & ~hits[pn[pair_of], pt[pair_of]]
    if not keep.any():
        return hits
    pair_of, polys, p_lo, p_hi = pair_of[keep], polys[keep], p_lo[keep], p_hi[keep]
    order = np.argsort(pair_of, kind="stable")
    pair_of, polys, p_lo, p_hi = pair_of[order], polys[order], p_lo[order], p_hi[order]
    first = np.searchsorted(pair_of, pair_of, side="left")
    rank = np.arange(len(pair_of)) - first
    lo, hi = q_lo.copy(), q_hi.copy()
    np.minimum.at(lo, pair_of, p_lo)
    np.maximum.at(hi, pair_of, p_hi)
    used = np.unique(pair_of)
    ext = hi[used] - lo[used] + 1
    tile_h, tile_w = int(ext[:, 0].max()), int(ext[:, 1].max())
    per_canvas = max(1, max_canvas_cells // (tile_h * tile_w))
    slot = np.full(len(pairs), -1)
    slot[used] = np.arange(len(used))
    for start in range(0, len(used), per_canvas):
        stop = min(start + per_canvas, len(used))
        canvas = np.zeros(((stop - start) * tile_h, tile_w), np.uint8)
        mine = (slot[pair_of] >= start) & (slot[pair_of] < stop)
        owner = pair_of[mine]
        row0 = (slot[owner] - start) * tile_h
        shift = np.stack([-lo[owner, 1], -lo[owner, 0] + row0], -1)
        moved = (polys[mine] + shift[:, None, :]).astype(np.int32)
        ranks = rank[mine]
        if style in PIL_STYLES:
            _pil_fill(canvas, moved)
        else:
            for r in range(int(ranks.max()) + 1):
                cv2.fillPoly(canvas, list(moved[ranks == r]), 1)
        tiles = used[start:stop]
        q = queries.cells(pn[tiles], pt[tiles])                                 # (P', C, 2)
        rows = q[..., 0] - lo[tiles, 0][:, None] + ((slot[tiles] - start) * tile_h)[:, None]
        cols = q[..., 1] - lo[tiles, 1][:, None]
        hits[pn[tiles], pt[tiles]] = canvas[rows, cols].any(-1)
    return hits


#: the UNIVERSE release's nuScenes raster (``infer_nuscenes.py``): 1000 x 1000 cells of 0.1 m over ±50 m, a
#: point (x, y) in metres at image position ((x + 50) / 0.1, (y + 50) / 0.1) = (column, row), float vertices
FLOAT_PIL_SIZE = 1000
FLOAT_PIL_DX = 0.1


def to_float_pixels(xy: np.ndarray) -> np.ndarray:
    """Ego-frame metres ``(..., 2)`` -> the float PIL image coordinates (column, row) of the nuScenes raster."""
    return (np.asarray(xy, np.float64) + FLOAT_PIL_SIZE * FLOAT_PIL_DX / 2) / FLOAT_PIL_DX


def _float_fill(shape, polygons, offsets) -> np.ndarray:
    """PIL's ``polygon(fill=1, outline=1)`` of float-vertex polygons into one image of ``shape``.

    Polygon ``i`` is drawn at its image coordinates minus ``offsets[i]`` (integers: Pillow truncates float
    vertices toward zero, so a translation that keeps them non-negative moves the fill along). The release
    draws into mode ``"1"`` images; Pillow rasterises polygons the same way in every mode, and reading a mode
    ``"L"`` image into numpy is a copy where mode ``"1"`` is a bit-unpacking encoder (the tests check the
    pixels agree).
    """
    from PIL import Image, ImageDraw

    image = Image.new("L", (int(shape[1]), int(shape[0])), 0)
    draw = ImageDraw.Draw(image)
    shifted = np.asarray(polygons, np.float64) - np.asarray(offsets, np.float64)[:, None, :]
    for flat in shifted.reshape(len(shifted), -1).tolist():                          # [c0, r0, c1, r1, ...]
        draw.polygon(flat, fill=1, outline=1)
    return np.asarray(image) > 0


#: how far (pixels) PIL's ``polygon(fill=1, outline=1)`` reaches beyond its integer-vertex polygon, with margin
#: (0.82 at most over 3,000 random boxes; the tests check it)
PIL_OUTLINE_REACH = 1.25


def float_pil_decided(ego: np.ndarray, agents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(surely overlapping, surely apart)`` ``(K,)`` of the PIL fills of two float-vertex polygons.

    ``ego``, ``agents``: ``(K, 4, 2)`` image coordinates (:func:`to_float_pixels`), filled with PIL's
    ``polygon(fill=1, outline=1)``.

    Pillow truncates float vertices toward zero before it draws (the tests check this), so each fill is
    that of an integer polygon: it sets that polygon's vertices, every lattice point in or on it when it is
    strictly convex, and nothing farther than :data:`PIL_OUTLINE_REACH` from it. Overlapping: a lattice
    point both fills set (the vertices of each, and the rounded middles between the polygons, tried against
    the other). Apart: the integer polygons are farther apart than both reaches. Only pairs drawn whole
    inside the image are decided; the others are False in both.
    """
    e, a = np.trunc(ego), np.trunc(agents)
    whole = ((e >= 0) & (e <= FLOAT_PIL_SIZE - 1)).all((1, 2)) & ((a >= 0) & (a <= FLOAT_PIL_SIZE - 1)).all((1, 2))
    e_mid, a_mid = e.mean(1, keepdims=True), a.mean(1, keepdims=True)
    both = np.rint((e_mid + a_mid) / 2)
    points = np.concatenate([e, a, both, np.rint((both + e_mid) / 2), np.rint((both + a_mid) / 2)], 1)
    in_e, in_a = closed_contains(e, points), closed_contains(a, points)
    in_e[:, :4] = True
    in_a[:, 4:8] = True
    hit = (in_e & in_a).any(1) & whole
    apart = separated(a, e[..., ::-1], 0.0, 2 * PIL_OUTLINE_REACH) & whole
    return hit, apart


def float_pil_overlaps(ego: np.ndarray, agents: np.ndarray, pair_n: np.ndarray, pair_a: np.ndarray,
                       max_canvas_cells: int = 1 << 22) -> np.ndarray:
    """Whether each ego polygon's PIL fill shares a pixel with the union of its agents' fills.

    Args:
        ego: ``(Q, 4, 2)`` ego corners, float image coordinates (:func:`to_float_pixels`).
        agents: ``(K, 4, 2)`` agent corners, same coordinates.
        pair_n: the ego query of each candidate pair.
        pair_a: the agent of each candidate pair (which may touch that query's ego box).
        max_canvas_cells: the largest canvas drawn at once (memory bound).

    Returns:
        ``(Q,)`` bools, equal to drawing each query's ego box and every candidate box into two full
        1000 x 1000 images (mode ``"1"``, ``fill=1, outline=1``) and testing the AND.

    Pillow truncates float vertices toward zero, so an integer translation moves a fill along only where
    the coordinates stay non-negative (negative ones truncate upwards). So the polygons of a query that all
    lie inside the image (one pixel of margin) are drawn, shifted by an integer offset, into a private band
    of rows of two shared canvases (egos, agents) that holds them whole; a query with a polygon across the
    border is drawn into full images.
    """
    hits = np.zeros(len(ego), bool)
    if len(pair_n) == 0:
        return hits
    order = np.argsort(pair_n, kind="stable")
    pair_n, pair_a = pair_n[order], pair_a[order]
    starts = np.flatnonzero(np.r_[True, pair_n[1:] != pair_n[:-1]])
    ends = np.r_[starts[1:], len(pair_n)]
    queries = pair_n[starts]
    size = FLOAT_PIL_SIZE
    lo = np.minimum(ego[queries].min(1), np.minimum.reduceat(agents[pair_a].min(1), starts))
    hi = np.maximum(ego[queries].max(1), np.maximum.reduceat(agents[pair_a].max(1), starts))
    inside = (lo >= 1).all(1) & (hi <= size - 2).all(1)
    for j in np.flatnonzero(~inside):                 # across the border: full images, as the anchor draws
        q, own = int(queries[j]), agents[pair_a[starts[j]:ends[j]]]
        zero = [(0, 0)]
        mine = _float_fill((size, size), ego[q:q + 1], zero)
        hits[q] = bool(mine.any() and (mine & _float_fill((size, size), own, zero * len(own))).any())
    tiles = np.flatnonzero(inside)
    if len(tiles) == 0:
        return hits
    origin = np.floor(lo[tiles]) - 2                                   # (P, 2) column, row
    extent = (np.ceil(hi[tiles]) - origin + 3).astype(np.int64)        # (P, 2) width, height
    width = int(extent[:, 0].max())
    heights = extent[:, 1]
    first = 0
    while first < len(tiles):
        stop = first + 1
        rows = int(heights[first])
        while stop < len(tiles) and (rows + heights[stop]) * width <= max_canvas_cells:
            rows += int(heights[stop])
            stop += 1
        band0 = np.concatenate([[0], np.cumsum(heights[first:stop])[:-1]])
        shift = origin[first:stop] - np.stack([np.zeros(stop - first), band0], -1)   # image -> canvas offsets
        egos = ego[queries[tiles[first:stop]]]
        own = [(pair_a[starts[j]:ends[j]], shift[i]) for i, j in enumerate(tiles[first:stop])]
        others = agents[np.concatenate([a for a, _ in own])]
        other_shift = np.concatenate([np.repeat(o[None], len(a), 0) for a, o in own])
        both = _float_fill((rows, width), egos, shift) & _float_fill((rows, width), others, other_shift)
        per_row = both.any(1)
        hits[queries[tiles[first:stop]]] = np.add.reduceat(per_row, band0) > 0
        first = stop
    return hits
