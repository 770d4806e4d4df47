"""Local repair of a path blocked on the posted map at a robot radius (diffnav.footprint's exact
check), and what is left of a clear path for a robot that drove part of it.

Repair re-plans each blocked run of segments on the inflated grid (cells whose whole square
keeps r clear, `ClearanceMap.traversable`) with scikit-image's minimum-cost path, in windows
of REPAIR_MARGINS around the run (the last one the whole map), shortcuts the result with the
exact check, and resamples the path to its N poses so that every vertex is a pose (the
resampled polyline is the checked one). Large windows are routed on blocks of cells first
(kept only when exactly clear), then on the cells up to MAX_REPAIR_CELLS; a path blocked in
more than MAX_LOCAL_RUNS runs on a large map is re-planned from start to goal at once.
"""

import heapq
import math

import numpy as np
from skimage.graph import MCP_Geometric

from diffnav.footprint import ClearanceMap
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
