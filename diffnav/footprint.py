"""A round robot on the posted map at its own resolution: exact clearance checks.

What "keeps `robot_radius` clear of every obstacle cell" means here (contract v1.1): a path is
the polyline through its poses (x, y in the map frame, meters); it is clear at radius r when
every point of that polyline is at Euclidean distance >= r from every point of every obstacle
cell's closed square [x0, x0 + res] x [y0, y0 + res]. At r = 0 a path that touches an obstacle
square (even at a corner) counts as blocked. Unknown cells and space outside the map are free.

The check is exact, in two phases:

1. a rigorous lower bound on the clearance from the Euclidean distance transform between cell
   centers (`ClearanceMap.edt`, built once per map): for p in the cell of center c, any
   obstacle square Q of center q has dist(p, Q) >= |c - q| - |p - c| - res / sqrt(2). The
   distance is 1-Lipschitz along a segment: one whose midpoint's bound clears r plus half its
   length is clear (most segments of a path), and one whose samples every <= half a cell all
   clear r plus half the sample spacing is clear;
2. the remaining segments are measured exactly against the obstacle cells on the boundary of
   the obstacles (a k-d tree of their centers, built on first use), with the exact distance
   between a segment and a square, each (segment, square) pair once, all segments at once.

Repairing a blocked path is diffnav.path_repair's.
"""

import itertools
import math

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from diffnav.maps import OccupancyMap

_TOUCH = 1e-9  # cells: at radius 0, touching a square is blocked


class ClearanceMap:
    """Per map (radius-independent, cacheable): the distance transform and the boundary cells.

    `edt` is float32 (H, W): 4 bytes a cell (64 MiB for 4096 x 4096); `nbytes` reports it.
    """

    def __init__(self, occ_map: OccupancyMap):
        self.occ_map = occ_map
        self.grid = occ_map.grid  # (H, W) bool
        self.res = occ_map.resolution
        self.origin = np.array([occ_map.origin_x, occ_map.origin_y])  # (2,)
        self.shape = self.grid.shape
        if self.grid.any():
            self.edt = ndimage.distance_transform_edt(~self.grid, sampling=self.res).astype(np.float32)
        else:
            self.edt = np.full(self.shape, np.inf, np.float32)
        self._tree: cKDTree | None = None

    @property
    def nbytes(self) -> int:
        tree = 0 if self._tree is None else self._tree.data.nbytes * 3
        return self.edt.nbytes + self.grid.nbytes + tree

    def _boundary_tree(self) -> cKDTree:
        """Obstacle cells with a free 4-neighbor (or on the map's edge): the only squares that can
        be nearest to a point outside the obstacles."""
        if self._tree is None:
            padded = np.pad(self.grid, 1, constant_values=False)
            interior = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
            rows, cols = np.nonzero(self.grid & ~interior)
            centers = self.origin + (np.stack([cols, rows], axis=1) + 0.5) * self.res  # (K, 2) x, y
            self._tree = cKDTree(centers if len(centers) else np.zeros((0, 2)))
        return self._tree

    def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of the cell containing each point, clipped to the grid.  # (..., 2) -> 2 x (...)"""
        ij = np.floor((points - self.origin) / self.res).astype(np.int64)
        return np.clip(ij[..., 1], 0, self.shape[0] - 1), np.clip(ij[..., 0], 0, self.shape[1] - 1)

    def bounds(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Lower and upper bounds on each point's distance to the obstacle squares (meters), and
        whether it lies in an obstacle cell (half-open cells, outside the map free).

        With c the center of p's cell and q the obstacle center nearest c (|c - q| = edt(c)):
        every square Q of center q' has dist(p, Q) >= |p - q'| - res / sqrt(2) >= edt(c) - |p - c|
        - res / sqrt(2), and dist(p, Q_q) <= |p - q| <= edt(c) + |p - c|.  # (..., 2) -> 3 x (...)
        """
        u, v = (points[..., 0] - self.origin[0]) / self.res, (points[..., 1] - self.origin[1]) / self.res
        col, row = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        height, width = self.shape
        col_in, row_in = np.minimum(np.maximum(col, 0), width - 1), np.minimum(np.maximum(row, 0), height - 1)
        off = np.hypot(u - col_in - 0.5, v - row_in - 0.5) * self.res  # from the (clipped) cell's center
        gap_u = np.maximum(np.maximum(-u, u - width), 0.0)  # cells beyond the map's rectangle
        gap_v = np.maximum(np.maximum(-v, v - height), 0.0)
        outside = np.hypot(gap_u, gap_v) * self.res
        edt = self.edt[row_in, col_in]
        low = np.maximum(edt - off - self.res / math.sqrt(2.0), outside)
        inside = (col_in == col) & (row_in == row)  # not clipped: on the grid
        return low, edt + off, self.grid[row_in, col_in] & inside

    def segments_clear(self, p0: np.ndarray, p1: np.ndarray, radius: float, stop_early: bool = False):
        """Whether each segment p0 -> p1 keeps `radius` from every obstacle square.  # (K, 2) x 2 -> (K,)

        Its midpoint's bounds decide most segments (the distance is 1-Lipschitz along it: a lower
        bound there, less half the length, holds everywhere on it); the rest are sampled.
        `stop_early`: when one segment is surely blocked the unsure ones are left False, unmeasured
        (for `path_clear`, which only needs whether all are clear).
        """
        p0, p1 = np.asarray(p0, np.float64).reshape(-1, 2), np.asarray(p1, np.float64).reshape(-1, 2)
        radius = max(float(radius), _TOUCH * self.res)
        length = np.hypot(*(p1 - p0).T)  # (K,)
        low, high, inside = self.bounds((p0 + p1) / 2.0)  # (K,) each, at the midpoints
        clear = (high >= radius) & ~inside
        unsure = np.flatnonzero(clear & (low < radius + length / 2.0))
        if unsure.size and stop_early and not clear.all():
            clear[unsure] = False  # unmeasured
        elif unsure.size:
            clear[unsure] = self._sampled_clear(p0[unsure], p1[unsure], radius, stop_early)
        return clear

    def _sampled_clear(self, p0, p1, radius: float, stop_early: bool) -> np.ndarray:
        """`segments_clear` from points every <= half a cell along each segment, then the exact
        distance for the segments whose points' bounds leave them unsure.  # (K, 2) x 2 -> (K,)"""
        length = np.hypot(*(p1 - p0).T)  # (K,)
        pieces = np.maximum(np.ceil(length / (self.res / 2.0)).astype(np.int64), 1)  # (K,)
        owner = np.repeat(np.arange(len(p0)), pieces + 1)  # every piece's points, both ends
        first = np.repeat(np.cumsum(pieces + 1) - (pieces + 1), pieces + 1)
        t = (np.arange(owner.size) - first) / np.repeat(pieces, pieces + 1)  # (P,)
        points = p0[owner] + t[:, None] * (p1 - p0)[owner]  # (P, 2)
        slack = np.repeat(length / pieces / 2.0, pieces + 1)  # half the spacing: the Lipschitz margin
        low, high, inside = self.bounds(points)  # (P,) each
        clear = np.ones(len(p0), bool)
        clear[owner[(high < radius) | inside]] = False  # surely blocked
        suspect = low < radius + slack  # (P,)
        if stop_early and not clear.all():
            unsure = np.zeros(len(p0), bool)
            unsure[owner[suspect]] = True
            return clear & ~unsure
        near = suspect & clear[owner]  # (P,) the points of the segments left to measure
        reach = radius + slack[near] + self.res / math.sqrt(2.0)  # square centers that could be within r
        return clear & ~self._exact_blocked(p0, p1, points[near], owner[near], reach, radius)

    def _exact_blocked(self, p0, p1, points, owner, reach, radius) -> np.ndarray:
        """Exact: which segments come within `radius` of a boundary square whose center lies within
        `reach` of one of their suspect points (every square within `radius` of a segment is among
        those). Each (segment, square) pair is measured once.  # (K, 2) x 2, (P, 2), (P,), (P,) -> (K,)
        """
        blocked = np.zeros(len(p0), bool)
        tree = self._boundary_tree()
        if tree.n == 0 or not len(points):
            return blocked
        found = tree.query_ball_point(points, reach, return_sorted=False)  # (P,) lists of cells
        counts = np.fromiter(map(len, found), np.int64, len(found))
        cells = np.fromiter(itertools.chain.from_iterable(found), np.int64, int(counts.sum()))
        segment, cell = np.divmod(np.unique(np.repeat(owner, counts) * tree.n + cells), tree.n)
        distance = segment_square_distance(p0[segment], p1[segment], tree.data[cell], self.res / 2.0)
        blocked[segment[distance < radius]] = True
        return blocked

    def points_clear(self, points: np.ndarray, radius: float) -> np.ndarray:
        """Whether single points keep `radius` clear.  # (K, 2) -> (K,)"""
        return self.segments_clear(points, points, radius)

    def path_clear(self, path: np.ndarray, radius: float) -> bool:
        """Whether a metric path (N, 3) keeps `radius` clear of every obstacle square."""
        xy = np.asarray(path, np.float64)[:, :2]
        if not np.isfinite(xy).all():
            return False
        if len(xy) == 1:
            return bool(self.points_clear(xy, radius)[0])
        return bool(self.segments_clear(xy[:-1], xy[1:], radius, stop_early=True).all())

    def traversable(self, radius: float, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """Cells whose whole closed square keeps `radius` clear (the inflated grid, inverted).

        For p in the cell of center c: dist(p, Q) >= edt(c) - |p - c| - res / sqrt(2) and
        |p - c| <= res / sqrt(2), so edt(c) >= radius + sqrt(2) * res suffices.  # (h, w) bool
        """
        return self.edt[rows, cols] >= max(float(radius), _TOUCH * self.res) + math.sqrt(2.0) * self.res


def segment_square_distance(a: np.ndarray, b: np.ndarray, centers: np.ndarray, half: float) -> np.ndarray:
    """Exact distance between segments a-b and axis-aligned squares.  # (2,) or (K, 2) x 2, (K, 2) -> (K,)

    Two disjoint convex sets in the plane are nearest at a vertex of one of them: the distance
    is the least of the endpoints' distances to the square and the corners' to the segment,
    or 0 where the segment crosses the square (slab test). One segment against every square,
    or segment k against square k.
    """
    lo, hi = centers - half, centers + half  # (K, 2)
    a = np.broadcast_to(np.asarray(a, np.float64), lo.shape)
    b = np.broadcast_to(np.asarray(b, np.float64), lo.shape)

    def to_square(p):  # (K, 2) -> (K,)
        return np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0.0), axis=1)

    d = b - a  # (K, 2)
    corners = np.stack(
        [lo, hi, np.stack([lo[:, 0], hi[:, 1]], 1), np.stack([hi[:, 0], lo[:, 1]], 1)], axis=1
    )  # (K, 4, 2)
    denom = (d * d).sum(axis=1)  # (K,)
    along = ((corners - a[:, None]) * d[:, None]).sum(axis=2)  # (K, 4)
    t = np.clip(along / np.where(denom > 0, denom, 1.0)[:, None], 0.0, 1.0) * (denom > 0)[:, None]
    to_segment = np.linalg.norm(corners - (a[:, None] + t[..., None] * d[:, None]), axis=-1).min(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - a) / d, (hi - a) / d  # (K, 2)
    inside_axis = (a >= lo) & (a <= hi)  # for axis-parallel segments
    t_in = np.where(d != 0, np.minimum(t0, t1), np.where(inside_axis, -np.inf, np.inf)).max(axis=1)
    t_out = np.where(d != 0, np.maximum(t0, t1), np.where(inside_axis, np.inf, -np.inf)).min(axis=1)
    crosses = (t_in <= t_out) & (t_out >= 0.0) & (t_in <= 1.0)
    return np.where(crosses, 0.0, np.minimum(np.minimum(to_square(a), to_square(b)), to_segment))
