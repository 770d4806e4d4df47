"""A round robot on the posted map at its own resolution: clearance checks and local path repair.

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

Repair re-plans each blocked run of segments on the inflated grid (cells whose whole square
keeps r clear, `ClearanceMap.traversable`) with scikit-image's minimum-cost path, in windows
of REPAIR_MARGINS around the run (the last one the whole map), shortcuts the result with the
exact check, and resamples the path to its N poses so that every vertex is a pose (the
resampled polyline is the checked one). Large windows are routed on blocks of cells first
(kept only when exactly clear), then on the cells up to MAX_REPAIR_CELLS; a path blocked in
more than MAX_LOCAL_RUNS runs on a large map is re-planned from start to goal at once.
"""

import heapq
import itertools
import math

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree
from skimage.graph import MCP_Geometric

from diffnav.maps import OccupancyMap
from diffnav.paths import arclength, project
from diffnav.se2 import wrap_angle

REPAIR_MARGINS = (1.0, 4.0, np.inf)  # meters around a blocked run: the re-plan's windows, tried in turn
MAX_REPAIR_CELLS = 1 << 22  # a window larger than this (2048 x 2048 cells) is searched on blocks only
MAX_COARSE_CELLS = 1 << 24  # the largest map side (4096 x 4096): whole-map windows on blocks
CONNECT_CELLS = 4  # cells searched around an anchor pose for a traversable cell it reaches straight
# On maps larger than REPAIR_COARSE_CELLS, a path blocked in more runs than this is re-planned
# from start to goal at once: repairing each run took 3-6 window searches apiece (a model path
# across a 30 m map at 0.02 m: 8-10 runs). Small maps (the synthetic scenes) repair run by run.
MAX_LOCAL_RUNS = 3
# A window larger than this is first searched on blocks of cells (a block is traversable when all
# its cells are): MCP on a 0.02 m map's 4 m window took ~1 s, the repair half of a 30 m plan.
REPAIR_COARSE_CELLS = 1 << 17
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


def repair_path(clearance: ClearanceMap, path: np.ndarray, radius: float) -> tuple[np.ndarray, bool]:
    """A metric path (N, 3) that keeps `radius` clear of the map's obstacle squares, and whether it does.

    A clear path comes back unchanged. Otherwise each run of blocked segments is re-planned
    between the last clear pose before it and the first after it, on the inflated grid in a
    window around the run; the result is shortcut, and resampled to N poses that include every
    vertex (headings along the path; the first and last pose keep their headings). When the
    start or goal itself is within `radius`, or no local re-plan exists, the path comes back
    unchanged with False.
    """
    path = np.asarray(path, np.float64)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) < 2:
        raise ValueError(f"path must have shape (N, 3) with N >= 2, got {path.shape}")
    if not np.isfinite(path).all():
        return path, False
    xy = path[:, :2]
    blocked = ~clearance.segments_clear(xy[:-1], xy[1:], radius)  # (N - 1,)
    if not blocked.any():
        return path, True
    if not clearance.points_clear(xy[[0, -1]], radius).all():
        return path, False
    runs = _runs(blocked)  # (start, end) of each run of blocked segments
    large = clearance.shape[0] * clearance.shape[1] > REPAIR_COARSE_CELLS  # real maps, not 64 x 64 ones
    if large and len(runs) > MAX_LOCAL_RUNS:  # the path is no guide: one re-plan from start to goal
        runs, blocked = [(0, len(blocked) - 1)], np.ones_like(blocked)
    vertices, j = [xy[0]], 0
    while j < len(blocked):
        if not blocked[j]:
            vertices.append(xy[j + 1])
            j += 1
            continue
        # The first clear pose after this run, else after a later run (the end of this run may
        # sit in a pocket the robot cannot reach); last of all, start to goal in one re-plan.
        choices = [(j, end + 1) for start, end in runs if start >= j] + [(0, len(xy) - 1)]
        for a, b in choices:
            detour = _replan(clearance, xy[a], xy[b], xy[a : b + 1], radius)  # (M, 2) a .. b
            if detour is not None:
                break
        else:
            return path, False
        if a == 0:
            vertices = [xy[0]]
        vertices.extend(detour[1:])
        j = b
    polyline = np.array(vertices)  # (V, 2)
    if len(polyline) > len(path):
        polyline = _shortcut(clearance, polyline, radius)
    out = _resample(polyline, len(path), path[0, 2], path[-1, 2])
    return out, clearance.path_clear(out, radius)


def path_rest(path: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """What is left of a metric path for a robot at `start`, to `end`: the start, the path's
    vertices past the start's projection onto it, the end, resampled to the path's N poses with
    every vertex among them (headings along it, the start's and the end's kept). Of a clear path
    only the first and the last segment are new: resampling at even arclength
    (diffnav.paths.remaining) cuts its corners.  # (N, 3), (3,), (3,) -> (N, 3)
    """
    path = np.asarray(path, np.float64)
    s = arclength(path)  # (N,)
    xy = np.concatenate([start[None, :2], path[1:-1][s[1:-1] > project(path, start, s), :2], end[None, :2]])
    inner = xy[1:-1]  # (V - 2, 2): dropped where it repeats the start or the next vertex
    keep = (np.linalg.norm(inner - xy[2:], axis=1) > 0.0) & (np.linalg.norm(inner - xy[0], axis=1) > 0.0)
    return _resample(np.concatenate([xy[:1], inner[keep], xy[-1:]]), len(path), start[2], end[2])


def _runs(blocked: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True.  # (S,) bool"""
    edges = np.diff(np.concatenate([[0], blocked.astype(np.int8), [0]]))
    first, last = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return list(zip(first.tolist(), last.tolist(), strict=True))


def _replan(clearance, a, b, span, radius) -> np.ndarray | None:
    """A clear polyline a -> b (M, 2) around the blocked `span` of the path, or None."""
    for margin in REPAIR_MARGINS:
        lo = np.floor((span.min(axis=0) - margin - clearance.origin) / clearance.res)  # (2,) x, y cells
        hi = np.ceil((span.max(axis=0) + margin - clearance.origin) / clearance.res)
        c0, r0 = int(max(lo[0], 0)), int(max(lo[1], 0))
        c1, r1 = int(min(hi[0], clearance.shape[1])), int(min(hi[1], clearance.shape[0]))
        if r1 <= r0 or c1 <= c0:
            return None
        if (r1 - r0) * (c1 - c0) > MAX_COARSE_CELLS:
            break
        free = clearance.traversable(radius, slice(r0, r1), slice(c0, c1))  # (h, w)
        starts, ends = (
            _connect(clearance, a, free, r0, c0, radius),
            _connect(clearance, b, free, r0, c0, radius),
        )
        if not starts or not ends:
            continue
        factor = math.ceil(math.sqrt(free.size / REPAIR_COARSE_CELLS))
        if factor > 1:
            detour = _coarse_route(clearance, a, b, free, starts, ends, r0, c0, factor, radius)
            if detour is not None:
                return detour
        if free.size > MAX_REPAIR_CELLS:  # searched on blocks only
            continue
        cells = _route(free, starts, ends)  # (M, 2) rows, cols in the window
        if cells is None:
            continue
        centers = clearance.origin + (cells[:, ::-1] + [c0, r0] + 0.5) * clearance.res  # (M, 2) x, y
        return _shortcut(clearance, np.concatenate([a[None], centers, b[None]]), radius)
    return None


def _route(free: np.ndarray, starts, ends) -> np.ndarray | None:
    """The cells of a cheapest 8-connected route over `free` from any start to an end, or None.  # (M, 2)"""
    mcp = MCP_Geometric(np.where(free, 1.0, np.inf))
    costs, _ = mcp.find_costs(starts, ends, find_all_ends=False)
    reached = [e for e in ends if np.isfinite(costs[e])]
    return np.array(mcp.traceback(reached[0])) if reached else None


def _coarse_route(clearance, a, b, free, starts, ends, r0, c0, factor, radius) -> np.ndarray | None:
    """The route on blocks of factor x factor window cells, kept only when every segment of the
    shortcut polyline a -> b is exactly clear (else None: the caller searches the cells).  # (M, 2)"""
    h, w = free.shape
    padded = np.pad(free, ((0, -h % factor), (0, -w % factor)))  # outside the window: not traversable
    blocks = padded.reshape(padded.shape[0] // factor, factor, padded.shape[1] // factor, factor).all(
        axis=(1, 3)
    )

    def coarse(cells):
        return sorted({(r // factor, c // factor) for r, c in cells if blocks[r // factor, c // factor]})

    cells = _route(blocks, coarse(starts), coarse(ends)) if coarse(starts) and coarse(ends) else None
    if cells is None:
        return None
    centers = clearance.origin + ((cells[:, ::-1] + 0.5) * factor + [c0, r0]) * clearance.res  # (M, 2)
    polyline = _shortcut(clearance, np.concatenate([a[None], centers, b[None]]), radius)
    return polyline if clearance.segments_clear(polyline[:-1], polyline[1:], radius).all() else None


def _connect(clearance, point, free, r0, c0, radius) -> list[tuple[int, int]]:
    """Traversable window cells near `point` that a straight segment from it reaches clear."""
    row, col = clearance.cell_of(point)
    rows, cols = np.mgrid[-CONNECT_CELLS : CONNECT_CELLS + 1, -CONNECT_CELLS : CONNECT_CELLS + 1]
    rows, cols = (rows + row - r0).ravel(), (cols + col - c0).ravel()
    ok = (rows >= 0) & (rows < free.shape[0]) & (cols >= 0) & (cols < free.shape[1])
    rows, cols = rows[ok], cols[ok]
    ok = free[rows, cols]
    rows, cols = rows[ok], cols[ok]
    if not rows.size:
        return []
    centers = clearance.origin + (np.stack([cols + c0, rows + r0], 1) + 0.5) * clearance.res  # (K, 2)
    reach = clearance.segments_clear(np.broadcast_to(point, centers.shape), centers, radius)
    return list(zip(rows[reach].tolist(), cols[reach].tolist(), strict=True))


def _shortcut(clearance, polyline: np.ndarray, radius: float) -> np.ndarray:
    """Greedy string pulling: from each kept vertex, the farthest one it sees clear.  # (V, 2) -> (V', 2)"""
    turns = np.diff(polyline, axis=0)
    keep = np.ones(len(polyline), bool)  # drop vertices inside straight runs first (cell paths)
    cross = turns[:-1, 0] * turns[1:, 1] - turns[:-1, 1] * turns[1:, 0]
    keep[1:-1] = np.abs(cross) > 1e-12 * clearance.res**2
    polyline = polyline[keep]
    out, i = [polyline[0]], 0
    while i < len(polyline) - 1:
        ahead = polyline[i + 1 :]
        sees = clearance.segments_clear(np.broadcast_to(polyline[i], ahead.shape), ahead, radius)
        i += int(np.flatnonzero(sees).max()) + 1 if sees.any() else 1
        out.append(polyline[i])
    return np.array(out)


def _resample(polyline: np.ndarray, n: int, first_heading: float, last_heading: float) -> np.ndarray:
    """N poses along a polyline with every vertex among them, steps as even as that allows.

    Each segment gets one step, then each remaining step goes to the segment whose steps are
    longest. With more vertices than N, poses are spread evenly by arclength instead.  # (V, 2) -> (n, 3)
    """
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)  # (V - 1,)
    if len(polyline) <= n:
        steps = np.ones(len(seg), np.int64)
        heap = [(-length, k) for k, length in enumerate(seg)]
        heapq.heapify(heap)
        for _ in range(n - 1 - len(seg)):
            _, k = heapq.heappop(heap)
            steps[k] += 1
            heapq.heappush(heap, (-seg[k] / steps[k], k))
        k = np.repeat(np.arange(len(seg)), steps)  # (n - 1,) each step's segment
        t = (np.arange(n - 1) - np.repeat(np.cumsum(steps) - steps, steps)) / steps[k]  # (n - 1,)
        xy = np.concatenate([polyline[k] + (polyline[k + 1] - polyline[k]) * t[:, None], polyline[-1:]])
    else:
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        at = np.linspace(0.0, arc[-1], n)
        xy = np.stack([np.interp(at, arc, polyline[:, 0]), np.interp(at, arc, polyline[:, 1])], axis=1)
    d = np.diff(xy, axis=0)  # (n - 1, 2)
    heading = np.arctan2(d[:, 1], d[:, 0])
    mid = np.arctan2(np.sin(heading[:-1]) + np.sin(heading[1:]), np.cos(heading[:-1]) + np.cos(heading[1:]))
    theta = np.concatenate([[first_heading], mid, [last_heading]])
    return np.concatenate([xy, wrap_angle(theta)[:, None]], axis=1)
